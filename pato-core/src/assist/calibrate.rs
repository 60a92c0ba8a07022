//! `pato-train calibrate`: both signals along labelled trajectories, thresholds chosen from
//! them, and one plot per trajectory in the style of the paper's qualitative figure.
//!
//! Trajectories: held-out D_pre episodes (the validation split; their decision points are where
//! task uncertainty must ask), expert episodes of D_pre's tasks, recorded as D_pre was, from
//! scenes off the training distribution (the objects moved; their unseen steps are where
//! policy uncertainty must ask), and autonomous rollouts
//! of the policy itself from D_pre's start states (the states it actually visits; where it
//! succeeds, it should not ask). Omega is calibrated on held-out and rollout steps (decision
//! point vs not), gamma on unseen steps vs held-out steps and the steps of successful rollouts.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::{FlatPolicy, Gate};
use std::sync::Arc;

use crate::assistive_policy::AssistivePolicy;
use crate::bridge::{Env, ExpertQuery};
use crate::config::{ExperimentConfig, Method, ThresholdRule};
use crate::data::Dataset;
use crate::report::{Band, HLine, LineChart, PALETTE, Series, draw_stacked};
use crate::stored::{FileKind, StoredFileError, read_json, read_toml};
use crate::train::{RunFolder, RunError, write_atomic};
use crate::{Error, progress};

/// The signals and labels at one step of a calibration trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepSignals {
    pub step: usize,
    pub task_uncertainty: f32,
    pub policy_uncertainty: f32,
    pub decision_point: bool,
    pub unseen: bool,
    /// The dataset's subtask label of the step, where calibration shows one (a lab dataset's
    /// mapped `subtask`); the simulator's trajectories shade decision points instead.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subtask: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajectoryKind {
    HeldOut,
    Perturbed,
    Rollout,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationTrajectory {
    pub name: String,
    pub kind: TrajectoryKind,
    /// Whether the episode achieved a task (always for the expert's).
    #[serde(default)]
    pub success: bool,
    pub steps: Vec<StepSignals>,
}

/// A chosen threshold and how it does on the calibration steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThresholdChoice {
    pub value: f32,
    /// Should-ask steps above the threshold, of all should-ask steps.
    pub caught: usize,
    pub should_ask: usize,
    /// Should-not-ask steps above the threshold, of all such steps.
    pub false_asks: usize,
    pub should_not_ask: usize,
    /// Whether some threshold separates the two sets completely.
    pub separable: bool,
}

impl ThresholdChoice {
    fn evaluate(value: f32, positives: &[f32], negatives: &[f32], separable: bool) -> Self {
        let above = |v: &[f32]| v.iter().filter(|x| !(**x <= value)).count();
        Self { value, caught: above(positives), should_ask: positives.len(), false_asks: above(negatives), should_not_ask: negatives.len(), separable }
    }

    /// How `value`, chosen by hand, does on the labelled values.
    pub fn at(value: f32, positives: &[f32], negatives: &[f32]) -> Self {
        Self::evaluate(value, positives, negatives, max_margin(positives, negatives).separable)
    }

    pub fn catch_rate(&self) -> f64 {
        self.caught as f64 / self.should_ask.max(1) as f64
    }

    pub fn false_ask_rate(&self) -> f64 {
        self.false_asks as f64 / self.should_not_ask.max(1) as f64
    }
}

impl ThresholdChoice {
    /// The choice in words, naming what its should-ask values are ("should-ask steps", or
    /// "unseen stretches" when each stretch counts once).
    pub fn describe(&self, should_ask: &str) -> String {
        format!(
            "{:.3e}: catches {}/{} {should_ask} ({:.0} %), false asks {}/{} steps ({:.1} %){}",
            self.value,
            self.caught,
            self.should_ask,
            100.0 * self.catch_rate(),
            self.false_asks,
            self.should_not_ask,
            100.0 * self.false_ask_rate(),
            if self.separable { ", fully separable" } else { "" }
        )
    }
}

impl std::fmt::Display for ThresholdChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe("should-ask steps"))
    }
}

/// The paper's rule, automated: among thresholds between consecutive observed values (in log
/// space), the one with the best catch rate minus false-ask rate, ties going to the widest gap.
/// When the sets separate, that is the geometric midpoint of the gap between them.
pub fn max_margin(positives: &[f32], negatives: &[f32]) -> ThresholdChoice {
    let floor = 1e-12f64;
    let mut all: Vec<(f64, bool)> = positives.iter().map(|v| (*v as f64, true)).chain(negatives.iter().map(|v| (*v as f64, false))).filter(|p| p.0.is_finite()).collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    if all.is_empty() || positives.is_empty() || negatives.is_empty() {
        let value = all.last().map_or(0.0, |p| p.0) as f32;
        return ThresholdChoice::evaluate(value, positives, negatives, false);
    }
    let (np, nn) = (positives.len() as f64, negatives.len() as f64);
    // Counts above a split after index i (exclusive).
    let mut pos_above = all.iter().filter(|p| p.1).count() as f64;
    let mut neg_above = all.iter().filter(|p| !p.1).count() as f64;
    let mut best: Option<(f64, f64, f64)> = None; // (score, gap, threshold)
    for i in 0..all.len() {
        if all[i].1 {
            pos_above -= 1.0;
        } else {
            neg_above -= 1.0;
        }
        let lo = all[i].0.max(floor);
        let hi = all.get(i + 1).map_or(lo * 10.0, |p| p.0.max(floor));
        if hi <= lo {
            continue;
        }
        let score = pos_above / np - neg_above / nn;
        let gap = hi.ln() - lo.ln();
        let t = (lo.ln() + 0.5 * gap).exp();
        if best.is_none_or(|(s, g, _)| score > s + 1e-12 || ((score - s).abs() <= 1e-12 && gap > g)) {
            best = Some((score, gap, t));
        }
    }
    let (score, _, t) = best.unwrap_or((0.0, 0.0, all.last().unwrap().0));
    ThresholdChoice::evaluate(t as f32, positives, negatives, (score - 1.0).abs() < 1e-12)
}

/// ThriftyDAgger's rule: the threshold above which `rate` of all steps lie.
pub fn target_rate(positives: &[f32], negatives: &[f32], rate: f64) -> ThresholdChoice {
    let mut all: Vec<f32> = positives.iter().chain(negatives).copied().filter(|v| v.is_finite()).collect();
    all.sort_by(f32::total_cmp);
    // The largest value that must not ask: the `asks` values above it are the target share.
    let asks = ((rate * all.len() as f64).round() as usize).min(all.len());
    let value = match all.len().checked_sub(asks + 1) {
        Some(i) => all[i],
        None => all.first().map_or(0.0, |v| v - v.abs().max(f32::MIN_POSITIVE)),
    };
    let sep = max_margin(positives, negatives).separable;
    ThresholdChoice::evaluate(value, positives, negatives, sep)
}

/// The highest threshold that still catches `rate` of the positives: just below the positive
/// that has to be caught last, in the middle (log space) of the gap to the next lower value.
/// Separable sets get the max-margin split, which catches them all with no false ask.
pub fn catch_rate(positives: &[f32], negatives: &[f32], rate: f64) -> ThresholdChoice {
    let mut pos: Vec<f64> = positives.iter().map(|v| *v as f64).filter(|v| v.is_finite()).collect();
    pos.sort_by(f64::total_cmp);
    // Separable sets: the max-margin split already catches every positive with no false ask.
    let margin = max_margin(positives, negatives);
    let Some(&top) = pos.last().filter(|_| !margin.separable) else {
        return margin;
    };
    let need = ((rate * pos.len() as f64).ceil() as usize).clamp(1, pos.len());
    let last_caught = pos[pos.len() - need];
    let below = positives.iter().chain(negatives).map(|v| *v as f64).filter(|v| v.is_finite() && *v < last_caught).fold(f64::NEG_INFINITY, f64::max);
    let floor = 1e-12f64;
    let hi = last_caught.max(floor);
    let lo = if below.is_finite() { below.max(floor).min(hi) } else { hi / 10.0 };
    let t = if lo < hi { (lo * hi).sqrt() } else { hi * (1.0 - 1e-6) };
    debug_assert!(t <= top);
    ThresholdChoice::evaluate(t as f32, positives, negatives, false)
}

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
    fn of(trajectories: &[CalibrationTrajectory], rollout_policy: &str, seed: u64) -> Self {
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

fn pato_method() -> Method {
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

    fn apply_overrides(&mut self, config: &ExperimentConfig) {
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
    let before = std::fs::read(&path).map_err(|e| RunError::Io { path: path.clone(), message: e.to_string() })?;
    write_atomic(&backup, &before)?;
    let note = "Set by hand on the console's tune page; the file before is beside it as .previous.toml. A new `pato-train calibrate` replaces these; to keep them, set gate.gamma and gate.omega in the config.";
    write_thresholds(run, th, note)?;
    Ok(backup)
}

const THRESHOLDS_FILE: FileKind = FileKind { name: "thresholds file", remedy: "delete it and run `pato-train calibrate <config>` to calibrate again" };
const SIGNALS_FILE: FileKind = FileKind { name: "calibration signals file", remedy: "delete it and run `pato-train calibrate <config>` to record it again" };

/// The signals of the last calibration (`calibration_signals.json` in the run folder); `None`
/// before calibration, an error when the file is damaged.
pub fn read_calibration_signals(run: &RunFolder) -> Result<Option<Vec<CalibrationTrajectory>>, StoredFileError> {
    read_calibration_signals_for(run, Method::Pato)
}

/// Both signals at each of `observations`, with their labels.
pub fn signals_along(policy: &AssistivePolicy, frames: &[(Vec<f32>, bool, bool)], samples: usize) -> Vec<StepSignals> {
    frames
        .iter()
        .enumerate()
        .map(|(step, (obs, decision_point, unseen))| {
            let s = policy.signals(obs, samples);
            StepSignals { step, task_uncertainty: s.task_uncertainty, policy_uncertainty: s.policy_uncertainty, decision_point: *decision_point, unseen: *unseen, subtask: None }
        })
        .collect()
}

/// States of one calibration trajectory with their labels (observation, decision point, unseen).
pub struct LabelledFrames {
    pub name: String,
    pub kind: TrajectoryKind,
    pub success: bool,
    pub frames: Vec<(Vec<f32>, bool, bool)>,
}

/// A policy that drives the calibration rollouts: the next action for a state (the first call
/// of an episode comes with `restart`).
pub type Actor<'a> = dyn FnMut(&[f32], bool) -> Vec<f32> + 'a;

/// Collects PATO's calibration trajectories (see the module docs); `actor` is the hierarchical
/// policy alone, driving the rollouts.
pub fn collect(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env, actor: &mut Actor<'_>) -> Result<Vec<CalibrationTrajectory>, Error> {
    let expert = expert_frames(config, env)?;
    collect_with(config, policy, env, actor, &expert)
}

fn collect_with(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env, actor: &mut Actor<'_>, expert: &[LabelledFrames]) -> Result<Vec<CalibrationTrajectory>, Error> {
    // Seeded, so that calibration is deterministic for a fixed seed.
    policy.reseed(config.gate.seed);
    let rollouts = rollout_frames(config, env, actor)?;
    let bar = progress::stage_bar((expert.len() + rollouts.len()) as u64, "trajectories", "calibrate");
    let out = expert
        .iter()
        .chain(&rollouts)
        .map(|t| {
            let steps = signals_along(policy, &t.frames, config.gate.subgoal_samples);
            bar.inc(1);
            CalibrationTrajectory { name: t.name.clone(), kind: t.kind, success: t.success, steps }
        })
        .collect();
    bar.finish_and_clear();
    Ok(out)
}

/// The flat ablation's calibration trajectories: the same held-out and expert episodes as
/// PATO's, and the flat policy's own rollouts from the same seeds.
pub fn collect_flat(config: &ExperimentConfig, flat: &FlatPolicy, env: &mut dyn Env, expert: &[LabelledFrames]) -> Result<Vec<CalibrationTrajectory>, Error> {
    let mut actor = |obs: &[f32], _restart: bool| flat.signals(&[obs]).swap_remove(0).action;
    let rollouts = rollout_frames(config, env, &mut actor)?;
    Ok(expert.iter().chain(&rollouts).map(|t| CalibrationTrajectory { name: t.name.clone(), kind: t.kind, success: t.success, steps: flat_signals_along(flat, &t.frames) }).collect())
}

/// The flat ablation's signals at each of `frames`, with their labels.
fn flat_signals_along(flat: &FlatPolicy, frames: &[(Vec<f32>, bool, bool)]) -> Vec<StepSignals> {
    let obs: Vec<&[f32]> = frames.iter().map(|f| f.0.as_slice()).collect();
    obs.chunks(256)
        .flat_map(|c| flat.signals(c))
        .zip(frames)
        .enumerate()
        .map(|(step, (s, f))| StepSignals { step, task_uncertainty: s.task_uncertainty, policy_uncertainty: s.policy_uncertainty, decision_point: f.1, unseen: f.2, subtask: None })
        .collect()
}

/// The held-out D_pre episodes, perturbed expert episodes and `actor`'s rollouts calibration
/// runs on.
pub fn labelled_frames(config: &ExperimentConfig, env: &mut dyn Env, actor: &mut Actor<'_>) -> Result<Vec<LabelledFrames>, Error> {
    let mut out = expert_frames(config, env)?;
    out.extend(rollout_frames(config, env, actor)?);
    Ok(out)
}

/// The held-out D_pre episodes and the expert's episodes off D_pre: every method's
/// calibration shares them.
pub fn expert_frames(config: &ExperimentConfig, env: &mut dyn Env) -> Result<Vec<LabelledFrames>, Error> {
    let g = &config.gate;
    let run = RunFolder::new(config.run_dir());
    let manifest = run.read_manifest()?;
    let dataset = Dataset::open_for(config)?;
    let episodes = dataset.load_episodes()?;
    let held_out: Vec<usize> = manifest.validation_episodes.iter().copied().take(g.held_out_episodes).collect();
    let mut out = Vec::with_capacity(held_out.len() + g.perturbed_episodes);
    for &i in &held_out {
        let e = &episodes[i];
        let frames: Vec<_> = e.frames.iter().map(|f| (f.observation.clone(), f.decision_point, f.unseen)).collect();
        out.push(LabelledFrames { name: format!("held_out_{i:03}_{}", e.task), kind: TrajectoryKind::HeldOut, success: true, frames });
    }
    // Off D_pre: perturbed scenes of D_pre's own tasks, never the tasks D_pre leaves out (those
    // are the study's: calibrating on them would fit the gate to the study).
    let tasks = &config.dataset.tasks;
    // Recorded as D_pre was: its noise and pace.
    let pace = crate::data::ExpertPace::of_dataset(config, env.spec());
    let (noise, speed) = (pace.noise, pace.speed);
    let continuous = crate::data::continuous_actions(env.spec());
    let limit = pace.step_cap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(g.seed);
    for j in 0..g.perturbed_episodes {
        let task = &tasks[j % tasks.len()];
        let seed = 500_000 + g.seed * 1000 + j as u64 + rand::Rng::random_range(&mut rng, 0..1000);
        let query = Some(ExpertQuery { task, noise });
        let mut t = env.reset_with(Some(seed), Some(task), true, query)?;
        let mut frames = vec![];
        while frames.len() < limit {
            frames.push((t.observation.clone(), t.decision_point, t.unseen));
            let mut action = t.expert_action.take().expect("asked for the expert's action");
            for a in action.iter_mut().take(continuous) {
                *a *= speed;
            }
            t = env.step_with(&action, query)?;
            if pace.ends_episode(&t) {
                break;
            }
        }
        out.push(LabelledFrames { name: format!("perturbed_{j:02}_{task}"), kind: TrajectoryKind::Perturbed, success: true, frames });
    }
    Ok(out)
}

/// `actor`'s rollouts from D_pre-like resets, seeded by `gate.seed`.
pub fn rollout_frames(config: &ExperimentConfig, env: &mut dyn Env, actor: &mut Actor<'_>) -> Result<Vec<LabelledFrames>, Error> {
    let g = &config.gate;
    // The policy moves at D_pre's pace.
    let pace = crate::data::ExpertPace::of_dataset(config, env.spec());
    let limit = pace.step_cap();
    let mut out = Vec::with_capacity(g.rollout_episodes);
    for j in 0..g.rollout_episodes {
        let seed = 600_000 + g.seed * 1000 + j as u64;
        let mut t = env.reset_with(Some(seed), None, false, None)?;
        let mut frames = vec![];
        while frames.len() < limit {
            frames.push((t.observation.clone(), t.decision_point, t.unseen));
            let action = actor(&t.observation, frames.len() == 1);
            t = env.step(&action)?;
            if pace.ends_episode(&t) || t.achieved.is_some() {
                break;
            }
        }
        let success = t.achieved.is_some();
        let outcome = t.achieved.as_deref().unwrap_or("failed");
        out.push(LabelledFrames { name: format!("rollout_{j:02}_{outcome}"), kind: TrajectoryKind::Rollout, success, frames });
    }
    Ok(out)
}

/// Should-ask and should-not-ask values of one signal.
pub type Labelled = (Vec<f32>, Vec<f32>);

/// The should-ask / should-not-ask values for omega and gamma. With `per_segment`, each unseen
/// stretch of a trajectory is one should-ask value for gamma, its highest policy uncertainty:
/// one ask is all it needs, since the operator then drives through the rest of it, while
/// every false ask costs the operator a reaction and a switch. Counting every unseen step
/// instead pulls gamma down to where the gate asks at a good share of ordinary steps too.
pub fn labelled_values(trajectories: &[CalibrationTrajectory], per_segment: bool) -> (Labelled, Labelled) {
    let (mut task_pos, mut task_neg, mut pol_pos, mut pol_neg) = (vec![], vec![], vec![], vec![]);
    for t in trajectories {
        if per_segment && t.kind == TrajectoryKind::Perturbed {
            let mut stretch: Option<f32> = None;
            for s in &t.steps {
                if s.unseen {
                    stretch = Some(stretch.map_or(s.policy_uncertainty, |m: f32| m.max(s.policy_uncertainty)));
                } else if let Some(m) = stretch.take() {
                    pol_pos.push(m);
                }
            }
            pol_pos.extend(stretch);
            continue;
        }
        for s in &t.steps {
            match t.kind {
                TrajectoryKind::HeldOut => {
                    if s.decision_point { task_pos.push(s.task_uncertainty) } else { task_neg.push(s.task_uncertainty) }
                    pol_neg.push(s.policy_uncertainty);
                }
                TrajectoryKind::Perturbed if s.unseen => pol_pos.push(s.policy_uncertainty),
                TrajectoryKind::Perturbed => {}
                TrajectoryKind::Rollout => {
                    if s.decision_point { task_pos.push(s.task_uncertainty) } else { task_neg.push(s.task_uncertainty) }
                    // Where the policy succeeds on its own, asking only costs the operator.
                    if t.success && !s.unseen {
                        pol_neg.push(s.policy_uncertainty);
                    }
                }
            }
        }
    }
    ((task_pos, task_neg), (pol_pos, pol_neg))
}

/// Chooses PATO's thresholds by the config's rule.
pub fn choose(config: &ExperimentConfig, trajectories: &[CalibrationTrajectory]) -> Thresholds {
    choose_for(config, Method::Pato, trajectories).expect("PATO has thresholds")
}

/// Chooses `method`'s thresholds by the config's rule (`gate.rule`, the same for every method
/// with a gate); `None` for a method that never asks or has no uncertainty gate.
pub fn choose_for(config: &ExperimentConfig, method: Method, trajectories: &[CalibrationTrajectory]) -> Option<Thresholds> {
    choose_by(config, config.gate.rule, method, trajectories)
}

/// `method`'s thresholds by `rule`.
fn choose_by(config: &ExperimentConfig, rule: ThresholdRule, method: Method, trajectories: &[CalibrationTrajectory]) -> Option<Thresholds> {
    let rollout_policy = match method {
        Method::Pato => "hierarchical",
        Method::PatoFlat => "flat",
        Method::Unassisted | Method::PatoNoUncertainty | Method::Thriftydagger => return None,
    };
    let ((tp, tn), (pp, pn)) = labelled_values(trajectories, config.gate.unseen_per_segment);
    let pick = |p: &[f32], n: &[f32]| match rule {
        ThresholdRule::MaxMargin => max_margin(p, n),
        ThresholdRule::TargetRate => target_rate(p, n, config.gate.target_rate),
        ThresholdRule::CatchRate(rate) => catch_rate(p, n, rate),
        ThresholdRule::ByHand => unreachable!("config validation refuses a `by_hand` rule"),
    };
    let (calibrated_omega, calibrated_gamma) = (pick(&tp, &tn), pick(&pp, &pn));
    let data = CalibrationData::of(trajectories, rollout_policy, config.gate.seed);
    let mut t = Thresholds { method, gamma: 0.0, omega: 0.0, calibrated_gamma, calibrated_omega, gamma_source: String::new(), omega_source: String::new(), rule, data };
    t.apply_overrides(config);
    Some(t)
}

fn write_thresholds(run: &RunFolder, th: &Thresholds, note: &str) -> Result<(), Error> {
    let mut text = format!("# Written by `pato-train calibrate` for `{}`. {note}\n", th.method.as_str());
    text.push_str(&toml::to_string_pretty(th).expect("thresholds serialise"));
    write_atomic(&Thresholds::path_for(run, th.method), text.as_bytes())?;
    Ok(())
}

/// What `calibrate` produced.
pub struct Calibration {
    pub pato: Thresholds,
    pub trajectories: Vec<CalibrationTrajectory>,
    pub plots: Vec<PathBuf>,
    /// The flat ablation's, by the same rule on the same held-out and expert episodes.
    pub flat: Thresholds,
    pub flat_trajectories: Vec<CalibrationTrajectory>,
    /// Set when the thresholds were chosen by another rule than the config's, saying why.
    pub fallback: Option<RuleFallback>,
}

/// Calibration chose by `used` instead of the config's `configured` rule.
#[derive(Debug, Clone, PartialEq)]
pub struct RuleFallback {
    pub configured: ThresholdRule,
    pub used: ThresholdRule,
    pub reason: String,
}

/// Runs calibration end to end: PATO's trajectories and thresholds (written to the run folder,
/// with the trajectories as JSON), one plot per trajectory under `reports/<name>/calibration/`,
/// and the flat ablation's thresholds by the same rule (`thresholds_pato_flat.toml`, its
/// trajectories in `calibration_signals_pato_flat.json`). `actor` is the hierarchical policy
/// alone; the flat ablation's rollouts are the flat policy's own.
pub fn calibrate(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env, actor: &mut Actor<'_>, device: &burn::prelude::Device) -> Result<Calibration, Error> {
    let expert = expert_frames(config, env)?;
    let trajectories = collect_with(config, policy, env, actor, &expert)?;
    let thresholds = choose(config, &trajectories);
    let flat = FlatPolicy::load(config, device)?;
    let flat_trajectories = collect_flat(config, &flat, env, &expert)?;
    let flat_thresholds = choose_for(config, Method::PatoFlat, &flat_trajectories).expect("the flat ablation has thresholds");
    write_calibration(config, Calibration { pato: thresholds, trajectories, plots: vec![], flat: flat_thresholds, flat_trajectories, fallback: None })
}

/// Calibration without a simulator, for an experiment on a lab's LeRobot dataset: the dataset's
/// held-out episodes (the validation split, at most `gate.held_out_episodes`) are the only
/// trajectories, since perturbed scenes and the policy's own rollouts need a simulator. Nor do
/// they label decision points or unseen states, so no step is known to need an ask and a rule
/// that separates such steps from the others has nothing to work with: both thresholds are then
/// the quantile rule's (`target_rate`), each asking at `gate.target_rate` of the held-out steps,
/// and `fallback` says so.
pub fn calibrate_on_dataset(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, device: &burn::prelude::Device) -> Result<Calibration, Error> {
    let run = RunFolder::new(config.run_dir());
    let manifest = run.read_manifest()?;
    let dataset = Dataset::open_for(config)?;
    let episodes = dataset.load_episodes()?;
    let held_out: Vec<usize> = manifest.validation_episodes.iter().copied().take(config.gate.held_out_episodes).collect();
    if held_out.is_empty() {
        return Err(Error::Calibration(format!(
            "no held-out episode of {} to calibrate on: train.validation_fraction = {} of its {} episodes leaves none out of training; raise it (each task keeps at least one training episode) and train again",
            dataset.root.display(),
            config.train.validation_fraction,
            episodes.len()
        )));
    }
    policy.reseed(config.gate.seed);
    let flat = FlatPolicy::load(config, device)?;
    let bar = progress::stage_bar(held_out.len() as u64, "trajectories", "calibrate");
    let (mut trajectories, mut flat_trajectories) = (vec![], vec![]);
    for &i in &held_out {
        let e = &episodes[i];
        let frames: Vec<_> = e.frames.iter().map(|f| (f.observation.clone(), f.decision_point, f.unseen)).collect();
        let labelled = |mut steps: Vec<StepSignals>| {
            for (s, f) in steps.iter_mut().zip(&e.frames) {
                s.subtask = Some(f.subtask.clone());
            }
            CalibrationTrajectory { name: format!("held_out_{i:03}"), kind: TrajectoryKind::HeldOut, success: e.success, steps }
        };
        trajectories.push(labelled(signals_along(policy, &frames, config.gate.subgoal_samples)));
        flat_trajectories.push(labelled(flat_signals_along(&flat, &frames)));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let labels = trajectories.iter().flat_map(|t| &t.steps).any(|s| s.decision_point || s.unseen);
    let (rule, fallback) = if labels || config.gate.rule == ThresholdRule::TargetRate {
        (config.gate.rule, None)
    } else {
        let reason = format!(
            "the {} held-out episodes of {} label no decision point and no unseen state (a LeRobot dataset has no such labels, and without a simulator there are no perturbed scenes or rollouts), so the {} rule has no should-ask steps to separate",
            held_out.len(),
            dataset.root.display(),
            config.gate.rule
        );
        (ThresholdRule::TargetRate, Some(RuleFallback { configured: config.gate.rule, used: ThresholdRule::TargetRate, reason }))
    };
    let pato = choose_by(config, rule, Method::Pato, &trajectories).expect("PATO has thresholds");
    let flat = choose_by(config, rule, Method::PatoFlat, &flat_trajectories).expect("the flat ablation has thresholds");
    write_calibration(config, Calibration { pato, trajectories, plots: vec![], flat, flat_trajectories, fallback })
}

/// Writes a calibration's thresholds and signals (PATO's and the flat ablation's) into the run
/// folder and its plots into the reports, returning it with the plots' paths.
fn write_calibration(config: &ExperimentConfig, mut cal: Calibration) -> Result<Calibration, Error> {
    let run = RunFolder::new(config.run_dir());
    write_thresholds(&run, &cal.pato, "Thresholds set in the config's [gate] section win over these.")?;
    write_atomic(&signals_path_for(&run, Method::Pato), serde_json::to_string(&cal.trajectories).expect("signals serialise").as_bytes())?;
    write_thresholds(&run, &cal.flat, "Chosen by PATO's rule ([gate] rule) on its own signals; [gate] gamma and omega do not apply.")?;
    write_atomic(&signals_path_for(&run, Method::PatoFlat), serde_json::to_string(&cal.flat_trajectories).expect("signals serialise").as_bytes())?;
    let dir = config.reports_dir().join("calibration");
    // Plots of an earlier calibration (other trajectory names) would mix with these.
    if let Ok(entries) = std::fs::read_dir(&dir) {
        for entry in entries.flatten() {
            if entry.path().extension().is_some_and(|e| e == "png") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    for t in &cal.trajectories {
        let path = dir.join(format!("{}.png", t.name));
        plot_trajectory(&path, t, &cal.pato, config.model.skill_horizon)?;
        cal.plots.push(path);
    }
    plot_threshold_sweep(&threshold_sweep_path(config), &cal.trajectories, &cal.pato, config.gate.unseen_per_segment)?;
    Ok(cal)
}

/// Runs of consecutive steps where `pred` holds, as x-intervals [start - 0.5, end + 0.5].
fn bands(steps: &[StepSignals], pred: impl Fn(&StepSignals) -> bool) -> Vec<(f64, f64)> {
    let mut out = vec![];
    let mut start = None;
    for (i, s) in steps.iter().enumerate() {
        match (pred(s), start) {
            (true, None) => start = Some(i),
            (false, Some(a)) => {
                out.push((a as f64 - 0.5, i as f64 - 0.5));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(a) = start {
        out.push((a as f64 - 0.5, steps.len() as f64 - 0.5));
    }
    out
}

/// The paper's qualitative figure for one trajectory: task uncertainty (top) and policy
/// uncertainty (bottom) over time on log scales, thresholds as dashed lines (calibrated and,
/// when the config overrides, the value in effect), shaded decision-point and unseen steps,
/// and dots where the gate would ask.
pub fn plot_trajectory(path: &Path, t: &CalibrationTrajectory, th: &Thresholds, skill_horizon: usize) -> Result<(), Error> {
    let gate = th.gate();
    let asks: Vec<&StepSignals> = t.steps.iter().filter(|s| !gate.decide(s.policy_uncertainty, s.task_uncertainty, false).assist).collect();
    let panel = |title: &str, y: &str, value: fn(&StepSignals) -> f32, threshold: (&str, f32, f32, &str)| {
        let mut c = LineChart::new(title, "control step (10 Hz)", y);
        c.log_y = true;
        c.series.push(Series { name: y.split(" [").next().unwrap_or(y).into(), points: t.steps.iter().map(|s| (s.step as f64, value(s).max(1e-12) as f64)).collect(), color: PALETTE[0], dots: false });
        c.series.push(Series { name: "gate asks".into(), points: asks.iter().map(|s| (s.step as f64, value(s).max(1e-12) as f64)).collect(), color: PALETTE[3], dots: true });
        let (name, in_effect, calibrated, source) = threshold;
        c.hlines.push(HLine { name: format!("{name} = {in_effect:.2e} ({source})"), y: in_effect as f64, color: PALETTE[1] });
        if source == "config" {
            c.hlines.push(HLine { name: format!("calibrated {name} = {calibrated:.2e}"), y: calibrated as f64, color: PALETTE[4] });
        }
        c.bands.push(Band { name: "decision point".into(), ranges: bands(&t.steps, |s| s.decision_point), color: PALETTE[2] });
        c.bands.push(Band { name: "unseen state".into(), ranges: bands(&t.steps, |s| s.unseen), color: PALETTE[5] });
        // A dataset's own subtask labels, where it has them, one shade each.
        let mut subtasks: Vec<&str> = vec![];
        for label in t.steps.iter().filter_map(|s| s.subtask.as_deref()) {
            if !subtasks.contains(&label) {
                subtasks.push(label);
            }
        }
        for (k, label) in subtasks.into_iter().enumerate() {
            c.bands.push(Band { name: format!("subtask {label}"), ranges: bands(&t.steps, |s| s.subtask.as_deref() == Some(label)), color: PALETTE[[2, 4, 5, 0][k % 4]] });
        }
        c
    };
    let kind = match t.kind {
        TrajectoryKind::HeldOut => "held-out D_pre episode",
        TrajectoryKind::Perturbed => "expert, off D_pre",
        TrajectoryKind::Rollout => "the policy on its own",
    };
    let top = panel(
        &format!("{} ({kind}): task uncertainty", t.name),
        "subgoal variance [m^2]",
        |s| s.task_uncertainty,
        ("omega", th.omega, th.calibrated_omega.value, &th.omega_source),
    );
    let bottom = panel(
        &format!("policy uncertainty (gate evaluated every step; PATO replans every {skill_horizon})"),
        "ensemble disagreement [(m/step)^2]",
        |s| s.policy_uncertainty,
        ("gamma", th.gamma, th.calibrated_gamma.value, &th.gamma_source),
    );
    draw_stacked(path, &[top, bottom], 430)?;
    Ok(())
}

/// Where calibration draws its threshold sweep (beside the per-trajectory plots).
pub fn threshold_sweep_path(config: &ExperimentConfig) -> PathBuf {
    config.reports_dir().join("calibration").join(THRESHOLD_SWEEP)
}

const THRESHOLD_SWEEP: &str = "thresholds.png";

/// Whether a file of the calibration folder is a trajectory's plot (not the threshold sweep).
pub fn is_trajectory_plot(file_name: &str) -> bool {
    // Hidden names are temporary files of a write that did not finish.
    file_name.ends_with(".png") && file_name != THRESHOLD_SWEEP && !file_name.starts_with('.')
}

/// What every threshold would do, one panel per signal: the share of the should-ask values it
/// catches and of the should-not-ask steps it asks at, over the values the rule chose from, with
/// the threshold in effect (and the calibrated one, when the config overrides it) as a vertical
/// line. Tuning by eye starts here; the per-trajectory plots show where the asks fall.
pub fn plot_threshold_sweep(path: &Path, trajectories: &[CalibrationTrajectory], th: &Thresholds, per_segment: bool) -> Result<(), Error> {
    let ((tp, tn), (pp, pn)) = labelled_values(trajectories, per_segment);
    let panel = |title: &str, x_label: &str, positives: &[f32], negatives: &[f32], caught: &str, (name, in_effect, calibrated, source): (&str, f32, f32, &str)| {
        let values: Vec<f64> = positives.iter().chain(negatives).map(|v| *v as f64).filter(|v| v.is_finite() && *v > 0.0).collect();
        let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
        let (lo, hi) = if lo.is_finite() { (lo / 2.0, hi * 2.0) } else { (1e-9, 1.0) };
        let grid: Vec<f64> = (0..=240).map(|i| lo * (hi / lo).powf(i as f64 / 240.0)).collect();
        let share = |set: &[f32], t: f64| 100.0 * set.iter().filter(|v| **v as f64 > t).count() as f64 / set.len().max(1) as f64;
        let mut c = LineChart::new(title, x_label, "share of steps or stretches [%]");
        c.log_x = true;
        c.series.push(Series { name: format!("{caught} caught ({})", positives.len()), points: grid.iter().map(|&t| (t, share(positives, t))).collect(), color: PALETTE[2], dots: false });
        c.series.push(Series { name: format!("false asks ({} should-not-ask steps)", negatives.len()), points: grid.iter().map(|&t| (t, share(negatives, t))).collect(), color: PALETTE[3], dots: false });
        let vertical = |label: String, x: f32, color| Series { name: label, points: vec![(x as f64, 0.0), (x as f64, 100.0)], color, dots: false };
        c.series.push(vertical(format!("{name} in effect = {in_effect:.2e} ({source})"), in_effect, PALETTE[1]));
        if source == "config" {
            c.series.push(vertical(format!("calibrated {name} = {calibrated:.2e}"), calibrated, PALETTE[4]));
        }
        c
    };
    let top = panel(
        &format!("omega: what each threshold would do ({} rule; all calibration trajectories)", th.rule),
        "omega, task-uncertainty threshold [m^2]",
        &tp,
        &tn,
        "decision-point steps",
        ("omega", th.omega, th.calibrated_omega.value, &th.omega_source),
    );
    let bottom = panel("gamma: what each threshold would do (all calibration trajectories)", "gamma, policy-uncertainty threshold [(m/step)^2]", &pp, &pn, gamma_positives(per_segment), ("gamma", th.gamma, th.calibrated_gamma.value, &th.gamma_source));
    draw_stacked(path, &[top, bottom], 430)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gate_rates_count_decision_steps_and_false_asks_of_one_kind() {
        let step = |task_uncertainty: f32, policy_uncertainty: f32, decision_point: bool, unseen: bool| StepSignals { step: 0, task_uncertainty, policy_uncertainty, decision_point, unseen, subtask: None };
        let held_out = CalibrationTrajectory {
            name: "h".into(),
            kind: TrajectoryKind::HeldOut,
            success: true,
            // Asked at 1 of 2 decision steps; of 3 other steps, one ask for the task and one
            // for the state; the unseen step counts in neither.
            steps: vec![step(2.0, 0.0, true, false), step(0.5, 0.0, true, false), step(2.0, 0.0, false, false), step(0.0, 2.0, false, false), step(0.0, 0.0, false, false), step(0.0, 2.0, false, true)],
        };
        let rollout = CalibrationTrajectory { name: "r".into(), kind: TrajectoryKind::Rollout, success: true, steps: vec![step(2.0, 2.0, false, false)] };
        let gate = Gate { gamma: 1.0, omega: 1.0 };
        let r = GateRates::measure(&gate, &[held_out, rollout], TrajectoryKind::HeldOut);
        assert_eq!(r, GateRates { asked_at_decisions: 1, decisions: 2, asked_elsewhere: 2, elsewhere: 3, elsewhere_for_the_task: 1 });
        assert_eq!(r.to_string(), "asks at 1/2 decision-point steps (50 %) and at 2/3 other steps (66.7 %)");
    }

    #[test]
    fn each_unseen_stretch_is_one_should_ask_value_its_highest() {
        let step = |i: usize, policy_uncertainty: f32, unseen: bool| StepSignals { step: i, task_uncertainty: 0.0, policy_uncertainty, decision_point: false, unseen, subtask: None };
        let perturbed = CalibrationTrajectory {
            name: "p".into(),
            kind: TrajectoryKind::Perturbed,
            success: true,
            steps: vec![step(0, 9.0, false), step(1, 2.0, true), step(2, 5.0, true), step(3, 1.0, false), step(4, 3.0, true)],
        };
        let held_out = CalibrationTrajectory { name: "h".into(), kind: TrajectoryKind::HeldOut, success: true, steps: vec![step(0, 1.0, false), step(1, 2.0, false)] };
        let both = [perturbed, held_out];
        let (_, (pos, neg)) = labelled_values(&both, true);
        assert_eq!(pos, vec![5.0, 3.0], "one value per stretch, the stretch's highest");
        assert_eq!(neg, vec![1.0, 2.0]);
        let (_, (pos, _)) = labelled_values(&both, false);
        assert_eq!(pos, vec![2.0, 5.0, 3.0], "every unseen step");
    }

    #[test]
    fn separable_sets_get_the_geometric_midpoint_of_the_gap() {
        let c = max_margin(&[1e-2, 5e-2], &[1e-5, 1e-4]);
        assert!(c.separable);
        assert!((c.value - 1e-3).abs() < 1e-6, "{c}");
        assert_eq!((c.caught, c.false_asks), (2, 0));
    }

    #[test]
    fn overlapping_sets_get_the_best_catch_minus_false_split() {
        let pos = [1.0, 2.0, 3.0, 0.05];
        let neg = [0.01, 0.02, 0.03, 1.5];
        let c = max_margin(&pos, &neg);
        assert!(!c.separable);
        // Best split catches 3 of 4 with 0 or 1 false asks.
        assert!(c.caught >= 3 && c.false_asks <= 1, "{c}");
    }

    #[test]
    fn catch_rate_takes_the_highest_threshold_that_catches_enough() {
        // Positives 1..=10, negatives 0.5 and 4.5: catching 80 % means keeping 3..=10.
        let pos: Vec<f32> = (1..=10).map(|i| i as f32).collect();
        let c = catch_rate(&pos, &[0.5, 4.5], 0.8);
        assert_eq!((c.caught, c.false_asks), (8, 1), "{c}");
        assert!(c.value > 2.0 && c.value < 3.0, "{c}");
        // Catching 60 % (5..=10) drops the false ask at 4.5.
        let c = catch_rate(&pos, &[0.5, 4.5], 0.6);
        assert_eq!((c.caught, c.false_asks), (6, 0), "{c}");
        assert!(c.value > 4.5 && c.value < 5.0, "{c}");
        // Separable sets: the max-margin split, every positive caught.
        let c = catch_rate(&pos, &[0.5], 0.8);
        assert!(c.separable && c.caught == 10 && c.false_asks == 0, "{c}");
    }

    #[test]
    fn the_ablations_are_calibrated_by_patos_rule() {
        let step = |i: usize, tu: f32, pu: f32, decision_point: bool, unseen: bool| StepSignals { step: i, task_uncertainty: tu, policy_uncertainty: pu, decision_point, unseen, subtask: None };
        // Hand-made trajectories; the flat policy's signals are on another scale.
        let trajectories = |scale: f32| {
            vec![
                CalibrationTrajectory { name: "h".into(), kind: TrajectoryKind::HeldOut, success: true, steps: (0..20).map(|i| step(i, scale * (i % 7) as f32, scale * (i % 5) as f32 * 0.1, i % 7 == 6, false)).collect() },
                CalibrationTrajectory { name: "p".into(), kind: TrajectoryKind::Perturbed, success: true, steps: (0..10).map(|i| step(i, 0.0, scale * (0.3 + i as f32 * 0.05), false, i > 3)).collect() },
                CalibrationTrajectory { name: "r".into(), kind: TrajectoryKind::Rollout, success: true, steps: (0..10).map(|i| step(i, scale * 0.5 * i as f32, scale * 0.02, i == 9, false)).collect() },
            ]
        };
        let (pato_data, flat_data) = (trajectories(1.0), trajectories(1e-3));
        for rule in [ThresholdRule::MaxMargin, ThresholdRule::TargetRate, ThresholdRule::CatchRate(0.8)] {
            let text = "name = \"t\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"d\"\nepisodes = 4\ntasks = [\"stack_left\"]\n";
            let mut config = ExperimentConfig::parse(text, std::path::Path::new("t.toml")).unwrap();
            config.gate.rule = rule;
            // A PATO override must not leak into the ablation's thresholds.
            config.gate.gamma = Some(123.0);
            let pato = choose_for(&config, Method::Pato, &pato_data).unwrap();
            let flat = choose_for(&config, Method::PatoFlat, &flat_data).unwrap();
            assert_eq!((pato.rule, flat.rule), (rule, rule));
            assert_eq!((pato.gamma, pato.gamma_source.as_str()), (123.0, "config"));
            assert_eq!((flat.gamma, flat.gamma_source.as_str()), (flat.calibrated_gamma.value, "calibrated"));
            // The same rule on signals scaled by 1e-3 picks thresholds scaled by about 1e-3.
            let ratio = flat.calibrated_omega.value / pato.calibrated_omega.value;
            assert!((ratio - 1e-3).abs() < 1e-4, "{rule}: omega {} vs {}", flat.calibrated_omega.value, pato.calibrated_omega.value);
            assert_eq!((flat.calibrated_omega.caught, flat.calibrated_omega.false_asks), (pato.calibrated_omega.caught, pato.calibrated_omega.false_asks), "{rule}");
            assert_eq!(pato.data.rollouts, flat.data.rollouts);
            assert_eq!((pato.data.held_out, pato.data.perturbed), (flat.data.held_out, flat.data.perturbed));
            assert_eq!((pato.data.rollout_policy.as_str(), flat.data.rollout_policy.as_str()), ("hierarchical", "flat"));
            // Without uncertainty there is no gate to calibrate.
            assert!(choose_for(&config, Method::PatoNoUncertainty, &pato_data).is_none());
        }
    }

    #[test]
    fn target_rate_asks_at_that_rate() {
        let values: Vec<f32> = (1..=100).map(|i| i as f32).collect();
        let c = target_rate(&values[90..], &values[..90], 0.1);
        assert_eq!(c.caught + c.false_asks, 10, "{c}");
    }
}
