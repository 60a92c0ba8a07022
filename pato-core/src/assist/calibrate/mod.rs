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
use crate::stored::{FileKind, StoredFileError, read_json};
use crate::train::{RunFolder, RunError};
use crate::{Error, progress};
use crate::seeds::{self, Stream};

mod cache;
mod plots;
mod rules;
mod thresholds;
mod trajectories;

pub use cache::*;
pub use plots::*;
pub use rules::*;
pub use thresholds::*;
pub use trajectories::*;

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
pub(super) fn choose_by(config: &ExperimentConfig, rule: ThresholdRule, method: Method, trajectories: &[CalibrationTrajectory]) -> Option<Thresholds> {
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
    let mut t = Thresholds::calibrated(method, rule, calibrated_gamma, calibrated_omega, data);
    t.apply_config(config);
    Some(t)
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
    /// The outputs of an earlier calibration of the same inputs, reused.
    pub reused: bool,
    /// The thresholds files this calibration replaced, as kept in the history.
    pub history: Vec<PathBuf>,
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
    write_calibration(config, Calibration { pato: thresholds, trajectories, plots: vec![], flat: flat_thresholds, flat_trajectories, fallback: None, reused: false, history: vec![] })
}

/// PATO's thresholds alone, as [`calibrate`] chooses and writes them (signals, plots, stamp),
/// without the flat ablation's: a continual round's retrained gate, which no arm runs flat.
/// A person's values in the thresholds file stay in effect.
pub fn calibrate_gate(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env, actor: &mut Actor<'_>) -> Result<Thresholds, Error> {
    let expert = expert_frames(config, env)?;
    let trajectories = collect_with(config, policy, env, actor, &expert)?;
    let mut thresholds = choose(config, &trajectories);
    let run = RunFolder::new(config.run_dir());
    if let Some(previous) = Thresholds::read(&Thresholds::path_for(&run, Method::Pato), Method::Pato)? {
        thresholds.keep_persons_values(&previous);
    }
    thresholds.apply_config(config);
    thresholds.write(&run, Some(&trajectories), config.gate.unseen_per_segment)?;
    crate::files::write_bytes(&signals_path_for(&run, Method::Pato), serde_json::to_string(&trajectories).expect("signals serialise").as_bytes())?;
    plot_all(config, &trajectories, &thresholds)?;
    write_stamp(&run, &CalibrationStamp { fingerprint: inputs_fingerprint(config)?, plotted: [thresholds.gamma, thresholds.omega] })?;
    Ok(thresholds)
}

/// Calibration without a simulator, for an experiment on a lab's LeRobot dataset or a recorded
/// session's demonstrations (`dataset.source = "session"`): the dataset's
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
    let episodes = dataset.demonstrations()?;
    let held_out: Vec<usize> = manifest.validation_episodes.iter().copied().take(config.gate.held_out_episodes).collect();
    if held_out.is_empty() {
        return Err(Error::NoHeldOutEpisode { dataset: dataset.root.clone(), validation_fraction: config.train.validation_fraction, episodes: episodes.len() });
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
            "the {} held-out episodes of {} label no decision point and no unseen state (a LeRobot dataset or a Gymnasium environment's session has no such labels, and calibrating on a dataset has no perturbed scenes or rollouts), so the {} rule has no should-ask steps to separate",
            held_out.len(),
            dataset.root.display(),
            config.gate.rule
        );
        (ThresholdRule::TargetRate, Some(RuleFallback { configured: config.gate.rule, used: ThresholdRule::TargetRate, reason }))
    };
    let pato = choose_by(config, rule, Method::Pato, &trajectories).expect("PATO has thresholds");
    let flat = choose_by(config, rule, Method::PatoFlat, &flat_trajectories).expect("the flat ablation has thresholds");
    write_calibration(config, Calibration { pato, trajectories, plots: vec![], flat, flat_trajectories, fallback, reused: false, history: vec![] })
}

/// Writes a calibration's thresholds and signals (PATO's and the flat ablation's) into the run
/// folder and its plots into the reports, returning it with the plots' paths. Values a person
/// chose in the files before (by hand or edited) stay in effect; the calibrated sections take
/// the new values. The stamp goes last, so that a calibration killed on the way is not reused.
pub(super) fn write_calibration(config: &ExperimentConfig, mut cal: Calibration) -> Result<Calibration, Error> {
    let run = RunFolder::new(config.run_dir());
    let per_segment = config.gate.unseen_per_segment;
    for th in [&mut cal.pato, &mut cal.flat] {
        if let Some(previous) = Thresholds::read(&Thresholds::path_for(&run, th.method), th.method)? {
            th.keep_persons_values(&previous);
        }
        th.apply_config(config);
    }
    cal.history.extend(cal.pato.write(&run, Some(&cal.trajectories), per_segment)?);
    crate::files::write_bytes(&signals_path_for(&run, Method::Pato), serde_json::to_string(&cal.trajectories).expect("signals serialise").as_bytes())?;
    cal.history.extend(cal.flat.write(&run, Some(&cal.flat_trajectories), per_segment)?);
    crate::files::write_bytes(&signals_path_for(&run, Method::PatoFlat), serde_json::to_string(&cal.flat_trajectories).expect("signals serialise").as_bytes())?;
    draw_plots(config, &mut cal)?;
    write_stamp(&run, &CalibrationStamp { fingerprint: inputs_fingerprint(config)?, plotted: [cal.pato.gamma, cal.pato.omega] })?;
    Ok(cal)
}

/// The plot of one calibration trajectory.
pub fn trajectory_plot_path(config: &ExperimentConfig, t: &CalibrationTrajectory) -> PathBuf {
    config.reports_dir().join("calibration").join(format!("{}.png", t.name))
}

/// PATO's calibration plots, one per trajectory and the threshold sweep, with the thresholds in
/// effect; plots of an earlier calibration (other trajectory names) are removed first.
pub(super) fn draw_plots(config: &ExperimentConfig, cal: &mut Calibration) -> Result<(), Error> {
    let dir = config.reports_dir().join("calibration");
    if let Ok(entries) = std::fs::read_dir(&dir) {
        for entry in entries.flatten() {
            if entry.path().extension().is_some_and(|e| e == "png") {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    cal.plots = plot_all(config, &cal.trajectories, &cal.pato)?;
    Ok(())
}

/// One plot per trajectory and the threshold sweep, with `thresholds`; returns the plots.
fn plot_all(config: &ExperimentConfig, trajectories: &[CalibrationTrajectory], thresholds: &Thresholds) -> Result<Vec<PathBuf>, Error> {
    // The time axis at the data's own rate (a lab's dataset may be 20 or 30 fps).
    let control_hz = crate::data::Dataset::open_for(config)?.spec().control_hz;
    let mut plots = vec![];
    for t in trajectories {
        let path = trajectory_plot_path(config, t);
        plot_trajectory(&path, t, thresholds, config.model.skill_horizon, control_hz)?;
        plots.push(path);
    }
    plot_threshold_sweep(&threshold_sweep_path(config), trajectories, thresholds, config.gate.unseen_per_segment)?;
    Ok(plots)
}

#[cfg(test)]
mod tests;
