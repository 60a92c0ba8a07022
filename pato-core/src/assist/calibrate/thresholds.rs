//! The chosen thresholds, how the gate does with them, and their files in the run folder.

use super::*;

/// The trajectories a method's thresholds were chosen on.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CalibrationData {
    /// Held-out D_pre episodes and expert episodes off D_pre: the same for every method.
    pub held_out: usize,
    pub perturbed: usize,
    /// Rollouts of the method's own policy from the same seeds, and how many achieved a task.
    pub rollouts: usize,
    pub rollout_successes: usize,
    /// The policy that drove the rollouts ("hierarchical" or "flat").
    pub rollout_policy: String,
    /// Calibration seed (`gate.seed`).
    pub seed: u64,
}

impl CalibrationData {
    pub(super) fn of(trajectories: &[CalibrationTrajectory], rollout_policy: &str, seed: u64) -> Self {
        let count = |k: TrajectoryKind| trajectories.iter().filter(|t| t.kind == k).count();
        let rollout_successes = trajectories.iter().filter(|t| t.kind == TrajectoryKind::Rollout && t.success).count();
        Self { held_out: count(TrajectoryKind::HeldOut), perturbed: count(TrajectoryKind::Perturbed), rollouts: count(TrajectoryKind::Rollout), rollout_successes, rollout_policy: rollout_policy.into(), seed }
    }
}

/// What calibration writes to the run folder for one method (`thresholds.toml` for PATO,
/// `thresholds_<method>.toml` for the others).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Thresholds {
    /// The method these thresholds gate.
    #[serde(default = "pato_method")]
    pub method: Method,
    /// Policy-uncertainty threshold in effect, (m/step)^2.
    pub gamma: f32,
    /// Task-uncertainty threshold in effect, m^2.
    pub omega: f32,
    pub calibrated_gamma: ThresholdChoice,
    pub calibrated_omega: ThresholdChoice,
    /// "calibrated" or "config" for each threshold.
    pub gamma_source: String,
    pub omega_source: String,
    pub rule: ThresholdRule,
    #[serde(default)]
    pub data: CalibrationData,
}

pub(super) fn pato_method() -> Method {
    Method::Pato
}

impl Thresholds {
    pub fn gate(&self) -> Gate {
        Gate { gamma: self.gamma, omega: self.omega }
    }

    /// PATO's thresholds file.
    pub fn path(run: &RunFolder) -> PathBuf {
        Self::path_for(run, Method::Pato)
    }

    /// The thresholds file of `method` (PATO's keeps its name `thresholds.toml`).
    pub fn path_for(run: &RunFolder, method: Method) -> PathBuf {
        match method {
            Method::Pato => run.root.join("thresholds.toml"),
            other => run.root.join(format!("thresholds_{}.toml", other.as_str())),
        }
    }

    /// Reads PATO's calibrated thresholds; values set in the config win.
    pub fn load(config: &ExperimentConfig) -> Result<Self, Error> {
        Self::load_method(config, Method::Pato)
    }

    /// Reads the calibrated thresholds of `method`.
    pub fn load_method(config: &ExperimentConfig, method: Method) -> Result<Self, Error> {
        let path = Self::path_for(&RunFolder::new(config.run_dir()), method);
        Self::load_method_if_calibrated(config, method)?.ok_or_else(|| RunError::NotCalibrated(path).into())
    }

    /// The calibrated thresholds of `method`; `None` before calibration, an error when the file
    /// is damaged.
    pub fn load_method_if_calibrated(config: &ExperimentConfig, method: Method) -> Result<Option<Self>, Error> {
        let path = Self::path_for(&RunFolder::new(config.run_dir()), method);
        let Some(mut t) = read_toml::<Thresholds>(&path, THRESHOLDS_FILE)? else { return Ok(None) };
        t.apply_overrides(config);
        Ok(Some(t))
    }

    pub(super) fn apply_overrides(&mut self, config: &ExperimentConfig) {
        // The config's gamma and omega are PATO's (its signals' units); the ablation's are its own.
        if self.method != Method::Pato {
            (self.gamma, self.gamma_source, self.omega, self.omega_source) = (self.calibrated_gamma.value, "calibrated".into(), self.calibrated_omega.value, "calibrated".into());
            return;
        }
        let own = if self.rule == ThresholdRule::ByHand { "by hand" } else { "calibrated" };
        (self.gamma, self.gamma_source) = match config.gate.gamma {
            Some(g) => (g, "config".into()),
            None => (self.calibrated_gamma.value, own.into()),
        };
        (self.omega, self.omega_source) = match config.gate.omega {
            Some(o) => (o, "config".into()),
            None => (self.calibrated_omega.value, own.into()),
        };
    }
}

/// How often the whole gate asks along the calibration trajectories of one kind: at the
/// decision-point steps, and at the other steps that are not unseen (where asking is a false ask).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GateRates {
    pub asked_at_decisions: usize,
    pub decisions: usize,
    pub asked_elsewhere: usize,
    pub elsewhere: usize,
    /// Of `asked_elsewhere`, the asks that task uncertainty alone would make.
    pub elsewhere_for_the_task: usize,
}

impl GateRates {
    pub fn measure(gate: &Gate, trajectories: &[CalibrationTrajectory], kind: TrajectoryKind) -> Self {
        let mut r = Self::default();
        for s in trajectories.iter().filter(|t| t.kind == kind).flat_map(|t| &t.steps) {
            let d = gate.decide(s.policy_uncertainty, s.task_uncertainty, false);
            if s.decision_point {
                r.decisions += 1;
                r.asked_at_decisions += !d.assist as usize;
            } else if !s.unseen {
                r.elsewhere += 1;
                r.asked_elsewhere += !d.assist as usize;
                r.elsewhere_for_the_task += d.uncertain_task as usize;
            }
        }
        r
    }
}

impl std::fmt::Display for GateRates {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
        write!(
            f,
            "asks at {}/{} decision-point steps ({:.0} %) and at {}/{} other steps ({:.1} %)",
            self.asked_at_decisions,
            self.decisions,
            pct(self.asked_at_decisions, self.decisions),
            self.asked_elsewhere,
            self.elsewhere,
            pct(self.asked_elsewhere, self.elsewhere)
        )
    }
}

/// What gamma's should-ask values are, in words: one per unseen stretch, or every unseen step.
pub fn gamma_positives(per_segment: bool) -> &'static str {
    if per_segment { "unseen stretches" } else { "unseen steps" }
}

/// The calibration signals `method`'s thresholds were chosen on.
pub fn signals_path_for(run: &RunFolder, method: Method) -> PathBuf {
    match method {
        Method::Pato => run.root.join("calibration_signals.json"),
        other => run.root.join(format!("calibration_signals_{}.json", other.as_str())),
    }
}

/// `method`'s calibration signals; `None` before calibration, an error when the file is damaged.
pub fn read_calibration_signals_for(run: &RunFolder, method: Method) -> Result<Option<Vec<CalibrationTrajectory>>, StoredFileError> {
    read_json(&signals_path_for(run, method), SIGNALS_FILE)
}

/// Thresholds a person set (the console's tune page) on the trajectories `previous` was
/// calibrated on: each value with how it does there, and the rule recorded as by hand.
pub fn by_hand(previous: &Thresholds, trajectories: &[CalibrationTrajectory], per_segment: bool, omega: f32, gamma: f32) -> Thresholds {
    let ((tp, tn), (pp, pn)) = labelled_values(trajectories, per_segment);
    let (calibrated_omega, calibrated_gamma) = (ThresholdChoice::at(omega, &tp, &tn), ThresholdChoice::at(gamma, &pp, &pn));
    Thresholds { omega, gamma, calibrated_omega, calibrated_gamma, omega_source: "by hand".into(), gamma_source: "by hand".into(), rule: ThresholdRule::ByHand, ..previous.clone() }
}

/// Writes thresholds set by hand over `method`'s file, the file before kept beside it as
/// `<name>.previous.toml` (a second save replaces that backup). Returns the backup's path.
pub fn write_by_hand(run: &RunFolder, th: &Thresholds) -> Result<PathBuf, Error> {
    let path = Thresholds::path_for(run, th.method);
    let backup = path.with_extension("previous.toml");
    let before = crate::files::read(&path)?;
    crate::files::write_bytes(&backup, &before)?;
    let note = "Set by hand on the console's tune page; the file before is beside it as .previous.toml. A new `pato-train calibrate` replaces these; to keep them, set gate.gamma and gate.omega in the config.";
    write_thresholds(run, th, note)?;
    Ok(backup)
}

pub(super) const THRESHOLDS_FILE: FileKind = FileKind { name: "thresholds file", remedy: "delete it and run `pato-train calibrate <config>` to calibrate again" };
pub(super) const SIGNALS_FILE: FileKind = FileKind { name: "calibration signals file", remedy: "delete it and run `pato-train calibrate <config>` to record it again" };

/// The signals of the last calibration (`calibration_signals.json` in the run folder); `None`
/// before calibration, an error when the file is damaged.
pub fn read_calibration_signals(run: &RunFolder) -> Result<Option<Vec<CalibrationTrajectory>>, StoredFileError> {
    read_calibration_signals_for(run, Method::Pato)
}
