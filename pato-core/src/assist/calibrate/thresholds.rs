//! The chosen thresholds: the calibrated values, the values in effect with where each came
//! from, and how the gate does with them.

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

/// Where a threshold in effect came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ThresholdSource {
    /// The last calibration's choice.
    #[serde(rename = "calibrated")]
    Calibrated,
    /// Saved on the console's tune page.
    #[serde(rename = "by hand")]
    ByHand,
    /// Changed in the thresholds file itself: the value there differs from the one PATO wrote.
    #[serde(rename = "edited")]
    Edited,
    /// Recalibrated between the rounds of a continual collection.
    #[serde(rename = "continual")]
    Continual,
    /// `[gate] gamma` or `omega` in the config, which wins over the file.
    #[serde(rename = "config")]
    Config,
}

impl ThresholdSource {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Calibrated => "calibrated",
            Self::ByHand => "by hand",
            Self::Edited => "edited",
            Self::Continual => "continual",
            Self::Config => "config",
        }
    }

    /// A person chose the value: a new calibration keeps it in effect.
    pub fn is_a_persons(self) -> bool {
        matches!(self, Self::ByHand | Self::Edited | Self::Config)
    }
}

impl std::fmt::Display for ThresholdSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The two values a thresholds file holds in effect, with their sources.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InEffect {
    pub omega: f32,
    pub gamma: f32,
    pub omega_source: ThresholdSource,
    pub gamma_source: ThresholdSource,
}

/// One method's thresholds (`thresholds.toml` for PATO, `thresholds_<method>.toml` for the
/// others): what calibration chose, and what the gate uses.
#[derive(Debug, Clone, PartialEq)]
pub struct Thresholds {
    /// The method these thresholds gate.
    pub method: Method,
    /// Policy-uncertainty threshold the gate uses, (m/step)^2: the file's value in effect, or
    /// the config's `[gate] gamma` where set (PATO only).
    pub gamma: f32,
    /// Task-uncertainty threshold the gate uses, m^2.
    pub omega: f32,
    pub gamma_source: ThresholdSource,
    pub omega_source: ThresholdSource,
    /// The last calibration's choices and how each does on its trajectories.
    pub calibrated_gamma: ThresholdChoice,
    pub calibrated_omega: ThresholdChoice,
    /// The rule the calibrated values were chosen by.
    pub rule: ThresholdRule,
    pub data: CalibrationData,
    /// The file's own values in effect, before the config's: what it keeps when written.
    pub own: InEffect,
}

pub(super) fn pato_method() -> Method {
    Method::Pato
}

/// The file as stored. The top-level values are the ones in effect; their sources there are
/// for the reader, since the source in effect is worked out from `written` (a value that
/// differs from the one PATO wrote was edited).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct OnDisk {
    #[serde(default = "pato_method")]
    method: Method,
    omega: f32,
    gamma: f32,
    #[serde(default)]
    omega_source: String,
    #[serde(default)]
    gamma_source: String,
    rule: ThresholdRule,
    calibrated_omega: ThresholdChoice,
    calibrated_gamma: ThresholdChoice,
    /// What PATO last wrote as the values in effect (absent in files of older PATO).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    written: Option<InEffect>,
    #[serde(default)]
    data: CalibrationData,
}

impl Thresholds {
    /// Thresholds chosen by calibration, all of them in effect as calibrated.
    pub(super) fn calibrated(method: Method, rule: ThresholdRule, calibrated_gamma: ThresholdChoice, calibrated_omega: ThresholdChoice, data: CalibrationData) -> Self {
        let own = InEffect { omega: calibrated_omega.value, gamma: calibrated_gamma.value, omega_source: ThresholdSource::Calibrated, gamma_source: ThresholdSource::Calibrated };
        Self { method, gamma: own.gamma, omega: own.omega, gamma_source: own.gamma_source, omega_source: own.omega_source, calibrated_gamma, calibrated_omega, rule, data, own }
    }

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

    /// Reads PATO's thresholds in effect; values set in the config win.
    pub fn load(config: &ExperimentConfig) -> Result<Self, Error> {
        Self::load_method(config, Method::Pato)
    }

    /// Reads the thresholds in effect of `method`.
    pub fn load_method(config: &ExperimentConfig, method: Method) -> Result<Self, Error> {
        let path = Self::path_for(&RunFolder::new(config.run_dir()), method);
        Self::load_method_if_calibrated(config, method)?.ok_or_else(|| RunError::NotCalibrated(path).into())
    }

    /// The thresholds in effect of `method`; `None` before calibration, an error when the file
    /// is damaged or holds a value no gate can use.
    pub fn load_method_if_calibrated(config: &ExperimentConfig, method: Method) -> Result<Option<Self>, Error> {
        let Some(mut t) = Self::read(&Self::path_for(&RunFolder::new(config.run_dir()), method), method)? else { return Ok(None) };
        t.apply_config(config);
        Ok(Some(t))
    }

    /// The file at `path` as it stands, the config not applied; `None` when there is none.
    /// Refused, naming the file, the key and the value: a file that does not parse, a value
    /// that is not a finite number >= 0, or a file of another method.
    pub fn read(path: &Path, method: Method) -> Result<Option<Self>, StoredFileError> {
        let Some(bytes) = crate::stored::read_bytes(path)? else { return Ok(None) };
        let text = String::from_utf8_lossy(&bytes);
        let d: OnDisk = toml::from_str(&text).map_err(|source| StoredFileError::Toml { path: path.to_path_buf(), kind: THRESHOLDS_FILE.name, remedy: THRESHOLDS_FILE.remedy, source })?;
        let refuse = |key: &str, value: String, problem: String| StoredFileError::Value {
            path: path.to_path_buf(),
            line: crate::config::toml_position::line_of_key(&text, key),
            key: key.into(),
            value,
            problem,
            remedy: format!("correct it in the file (the files it replaced are in {}), or delete it and run `pato-train calibrate <config>`", history_dir(path).display()),
        };
        if d.method != method {
            return Err(refuse("method", format!("\"{}\"", d.method.as_str()), format!("names another method than this file's, `{}`", method.as_str())));
        }
        let mut values = vec![("omega", d.omega), ("gamma", d.gamma), ("calibrated_omega.value", d.calibrated_omega.value), ("calibrated_gamma.value", d.calibrated_gamma.value)];
        if let Some(w) = &d.written {
            values.extend([("written.omega", w.omega), ("written.gamma", w.gamma)]);
        }
        for (key, v) in values {
            if !(v.is_finite() && v >= 0.0) {
                return Err(refuse(key, v.to_string(), "is not a threshold: it must be a finite number >= 0 (the signals are variances)".into()));
            }
        }
        let own = match d.written {
            Some(w) => InEffect {
                omega: d.omega,
                gamma: d.gamma,
                // Compared as parsed: the same text gives the same value, any edit another.
                omega_source: if d.omega == w.omega { w.omega_source } else { ThresholdSource::Edited },
                gamma_source: if d.gamma == w.gamma { w.gamma_source } else { ThresholdSource::Edited },
            },
            // An older PATO's file: the calibrated values were the ones in effect, or, saved by
            // hand, the section held the person's values.
            None if d.rule == ThresholdRule::ByHand => InEffect { omega: d.omega, gamma: d.gamma, omega_source: ThresholdSource::ByHand, gamma_source: ThresholdSource::ByHand },
            None => InEffect { omega: d.calibrated_omega.value, gamma: d.calibrated_gamma.value, omega_source: ThresholdSource::Calibrated, gamma_source: ThresholdSource::Calibrated },
        };
        Ok(Some(Self {
            method,
            gamma: own.gamma,
            omega: own.omega,
            gamma_source: own.gamma_source,
            omega_source: own.omega_source,
            calibrated_gamma: d.calibrated_gamma,
            calibrated_omega: d.calibrated_omega,
            rule: d.rule,
            data: d.data,
            own,
        }))
    }

    /// The gate's values: the file's own, or the config's `[gate] gamma` and `omega` where set.
    /// Those are PATO's (its signals' units); the ablation's thresholds are its file's alone.
    pub(super) fn apply_config(&mut self, config: &ExperimentConfig) {
        (self.gamma, self.gamma_source, self.omega, self.omega_source) = (self.own.gamma, self.own.gamma_source, self.own.omega, self.own.omega_source);
        if self.method != Method::Pato {
            return;
        }
        if let Some(g) = config.gate.gamma {
            (self.gamma, self.gamma_source) = (g, ThresholdSource::Config);
        }
        if let Some(o) = config.gate.omega {
            (self.omega, self.omega_source) = (o, ThresholdSource::Config);
        }
    }

    /// After a new calibration into `self`: the values a person chose in `previous` (by hand or
    /// edited) stay in effect; the rest take the new calibrated values.
    pub fn keep_persons_values(&mut self, previous: &Thresholds) {
        if previous.own.omega_source.is_a_persons() {
            (self.own.omega, self.own.omega_source) = (previous.own.omega, previous.own.omega_source);
        }
        if previous.own.gamma_source.is_a_persons() {
            (self.own.gamma, self.own.gamma_source) = (previous.own.gamma, previous.own.gamma_source);
        }
    }

    /// The values a person set on the tune page in effect; the calibrated ones stay as they are.
    pub fn set_by_hand(&mut self, omega: f32, gamma: f32) {
        self.own = InEffect { omega, gamma, omega_source: ThresholdSource::ByHand, gamma_source: ThresholdSource::ByHand };
        (self.gamma, self.gamma_source, self.omega, self.omega_source) = (gamma, ThresholdSource::ByHand, omega, ThresholdSource::ByHand);
    }

    /// The calibrated values in effect again (`calibrate --use-calibrated`, the tune page's
    /// "restore calibrated").
    pub fn use_calibrated(&mut self) {
        self.own = InEffect { omega: self.calibrated_omega.value, gamma: self.calibrated_gamma.value, omega_source: ThresholdSource::Calibrated, gamma_source: ThresholdSource::Calibrated };
    }

    /// Whether a person's value is in effect where the calibrated one differs.
    pub fn differs_from_calibrated(&self) -> bool {
        self.own.omega != self.calibrated_omega.value || self.own.gamma != self.calibrated_gamma.value
    }

    /// How the file's values in effect do on `trajectories` (omega, gamma).
    pub fn in_effect_choices(&self, trajectories: &[CalibrationTrajectory], per_segment: bool) -> (ThresholdChoice, ThresholdChoice) {
        let ((tp, tn), (pp, pn)) = labelled_values(trajectories, per_segment);
        (ThresholdChoice::at(self.own.omega, &tp, &tn), ThresholdChoice::at(self.own.gamma, &pp, &pn))
    }

    /// The file's text: the values in effect at the top, then the calibrated section and what
    /// was written (to tell an edit from PATO's own value on reading).
    fn to_text(&self, trajectories: Option<&[CalibrationTrajectory]>, per_segment: bool) -> String {
        let m = self.method.as_str();
        let mut text = format!(
            "# The thresholds of `{m}`'s gate, written by `pato-train calibrate` or the console's tune page.\n\
             # `omega` and `gamma` below are the values in effect; each source says where it came from:\n\
             # calibrated, by hand (the tune page), edited (changed here), continual (recalibrated between\n\
             # continual rounds). Change one here to set it yourself: a later calibration keeps your value\n\
             # in effect and prints the new calibrated one beside it; `pato-train calibrate <config>\n\
             # --use-calibrated` or the tune page's \"restore calibrated\" goes back to calibrated values.\n"
        );
        text.push_str(if self.method == Method::Pato {
            "# The config's [gate] gamma and omega win over both, where set.\n"
        } else {
            "# Chosen by PATO's rule ([gate] rule) on this method's own signals; [gate] gamma and omega do not apply.\n"
        });
        text.push_str("# Every file this one replaced is in thresholds.history/ beside it. [calibrated_*]: the last\n# calibration's choice and how it does; [written]: what PATO last wrote above.\n");
        if let Some(t) = trajectories {
            let (o, g) = self.in_effect_choices(t, per_segment);
            text.push_str(&format!("# In effect on the calibration trajectories: omega {o}; gamma {}.\n", g.describe(gamma_positives(per_segment))));
        }
        let own = self.own;
        let d = OnDisk {
            method: self.method,
            omega: own.omega,
            gamma: own.gamma,
            omega_source: own.omega_source.as_str().into(),
            gamma_source: own.gamma_source.as_str().into(),
            rule: self.rule,
            calibrated_omega: self.calibrated_omega,
            calibrated_gamma: self.calibrated_gamma,
            written: Some(own),
            data: self.data.clone(),
        };
        text.push_str(&toml::to_string_pretty(&d).expect("thresholds serialise"));
        text
    }

    /// Writes the file's own values in effect (never the config's) and the calibrated section
    /// into the run folder. The file it replaces goes to the history first; a write that would
    /// change nothing writes nothing. Returns the history copy, if one was made.
    pub fn write(&self, run: &RunFolder, trajectories: Option<&[CalibrationTrajectory]>, per_segment: bool) -> Result<Option<PathBuf>, Error> {
        let path = Self::path_for(run, self.method);
        let text = self.to_text(trajectories, per_segment);
        let before = crate::stored::read_bytes(&path)?;
        if before.as_deref() == Some(text.as_bytes()) {
            return Ok(None);
        }
        let kept = match &before {
            Some(bytes) => Some(keep_in_history(&path, bytes)?),
            None => None,
        };
        crate::files::write_bytes(&path, text.as_bytes())?;
        Ok(kept)
    }
}

/// The folder beside a thresholds file that keeps every file it replaced.
pub fn history_dir(path: &Path) -> PathBuf {
    path.with_file_name("thresholds.history")
}

/// Copies `bytes`, the file at `path` about to be replaced, into the history folder, named by
/// the file's stem and the time (UTC, to the millisecond; a counter where two fall together).
fn keep_in_history(path: &Path, bytes: &[u8]) -> Result<PathBuf, Error> {
    let dir = history_dir(path);
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "thresholds".into());
    let stamp = chrono::Utc::now().format("%Y%m%dT%H%M%S%.3fZ").to_string();
    let mut target = dir.join(format!("{stem}.{stamp}.toml"));
    let mut k = 2;
    while target.exists() {
        target = dir.join(format!("{stem}.{stamp}-{k}.toml"));
        k += 1;
    }
    crate::files::write_bytes(&target, bytes)?;
    Ok(target)
}

/// One file of a thresholds history.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HistoryEntry {
    /// The file's name in the history folder.
    pub name: String,
    /// The values it held in effect, where it still reads.
    pub omega: Option<f32>,
    pub gamma: Option<f32>,
    pub omega_source: Option<ThresholdSource>,
    pub gamma_source: Option<ThresholdSource>,
}

/// The history of `method`'s thresholds file, oldest first.
pub fn history(run: &RunFolder, method: Method) -> Result<Vec<HistoryEntry>, Error> {
    let path = Thresholds::path_for(run, method);
    let dir = history_dir(&path);
    let stem = format!("{}.", path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default());
    let Ok(entries) = std::fs::read_dir(&dir) else { return Ok(vec![]) };
    let mut names: Vec<String> = entries
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        // `thresholds.` would also match `thresholds_pato_flat.`'s neighbours: the stem is followed by the time.
        .filter(|n| n.strip_prefix(&stem).is_some_and(|rest| rest.starts_with(|c: char| c.is_ascii_digit())) && n.ends_with(".toml"))
        .collect();
    names.sort();
    Ok(names
        .into_iter()
        .map(|name| {
            let t = Thresholds::read(&dir.join(&name), method).ok().flatten();
            HistoryEntry { omega: t.as_ref().map(|t| t.own.omega), gamma: t.as_ref().map(|t| t.own.gamma), omega_source: t.as_ref().map(|t| t.own.omega_source), gamma_source: t.as_ref().map(|t| t.own.gamma_source), name }
        })
        .collect())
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
    let path = signals_path_for(run, method);
    let Some(trajectories) = read_json::<Vec<CalibrationTrajectory>>(&path, SIGNALS_FILE)? else { return Ok(None) };
    // An uncertainty is a variance: a negative or infinite one (JSON's 1e300 read as f32) is
    // damage, and would move the thresholds the tune page and the report derive from it.
    for t in &trajectories {
        for (i, step) in t.steps.iter().enumerate() {
            for (name, v) in [("task_uncertainty", step.task_uncertainty), ("policy_uncertainty", step.policy_uncertainty)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(StoredFileError::Value {
                        path,
                        line: None,
                        key: format!("{}: steps[{i}].{name}", t.name),
                        value: v.to_string(),
                        problem: "is not an uncertainty (a finite number >= 0)".into(),
                        remedy: SIGNALS_FILE.remedy.into(),
                    });
                }
            }
        }
    }
    Ok(Some(trajectories))
}

/// Writes values a person set on the tune page into `method`'s file, in effect with the source
/// "by hand"; the calibrated section stays. The file before goes to the history. Returns the
/// thresholds written and the history copy.
pub fn write_by_hand(config: &ExperimentConfig, method: Method, omega: f32, gamma: f32) -> Result<(Thresholds, Option<PathBuf>), Error> {
    let run = RunFolder::new(config.run_dir());
    let mut th = Thresholds::read(&Thresholds::path_for(&run, method), method)?.ok_or_else(|| RunError::NotCalibrated(Thresholds::path_for(&run, method)))?;
    th.set_by_hand(omega, gamma);
    let signals = read_calibration_signals_for(&run, method)?;
    let kept = th.write(&run, signals.as_deref(), config.gate.unseen_per_segment)?;
    th.apply_config(config);
    Ok((th, kept))
}

/// Puts the calibrated values of `method` back in effect (`calibrate --use-calibrated`, the
/// tune page's "restore calibrated"). Returns the thresholds and the history copy.
pub fn restore_calibrated(config: &ExperimentConfig, method: Method) -> Result<(Thresholds, Option<PathBuf>), Error> {
    let run = RunFolder::new(config.run_dir());
    let mut th = Thresholds::read(&Thresholds::path_for(&run, method), method)?.ok_or_else(|| RunError::NotCalibrated(Thresholds::path_for(&run, method)))?;
    th.use_calibrated();
    let signals = read_calibration_signals_for(&run, method)?;
    let kept = th.write(&run, signals.as_deref(), config.gate.unseen_per_segment)?;
    th.apply_config(config);
    Ok((th, kept))
}

pub(super) const THRESHOLDS_FILE: FileKind = FileKind { name: "thresholds file", remedy: "correct it, or delete it and run `pato-train calibrate <config>` to calibrate again" };
pub(super) const SIGNALS_FILE: FileKind = FileKind { name: "calibration signals file", remedy: "delete it and run `pato-train calibrate <config>` to record it again" };

/// The signals of the last calibration (`calibration_signals.json` in the run folder); `None`
/// before calibration, an error when the file is damaged.
pub fn read_calibration_signals(run: &RunFolder) -> Result<Option<Vec<CalibrationTrajectory>>, StoredFileError> {
    read_calibration_signals_for(run, Method::Pato)
}

/// Between continual rounds: the values the round's calibration just put in effect are its
/// recalibration, source `continual`; a person's values, which it kept, stay as they are. The
/// file replaced is the one that calibration wrote a moment before, so it goes to no history.
/// Returns PATO's thresholds as they now are.
pub fn mark_continual(config: &ExperimentConfig) -> Result<Thresholds, Error> {
    let run = RunFolder::new(config.run_dir());
    let per_segment = config.gate.unseen_per_segment;
    for method in [Method::Pato, Method::PatoFlat] {
        let path = Thresholds::path_for(&run, method);
        let Some(mut th) = Thresholds::read(&path, method)? else { continue };
        for source in [&mut th.own.omega_source, &mut th.own.gamma_source] {
            if *source == ThresholdSource::Calibrated {
                *source = ThresholdSource::Continual;
            }
        }
        let trajectories = read_calibration_signals_for(&run, method)?;
        crate::files::write_bytes(&path, th.to_text(trajectories.as_deref(), per_segment).as_bytes())?;
    }
    Thresholds::load(config)
}
