//! Calibration trajectories: labelled frames from held-out, perturbed and rollout episodes, and
//! both signals along them.

use super::*;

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

pub(super) fn collect_with(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env, actor: &mut Actor<'_>, expert: &[LabelledFrames]) -> Result<Vec<CalibrationTrajectory>, Error> {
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
pub(super) fn flat_signals_along(flat: &FlatPolicy, frames: &[(Vec<f32>, bool, bool)]) -> Vec<StepSignals> {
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
    let episodes = dataset.demonstrations()?;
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
    let mut rng = rand::rngs::StdRng::seed_from_u64(seeds::derive(Stream::CalibrationPerturbedDraws { gate_seed: g.seed }));
    for j in 0..g.perturbed_episodes {
        let task = &tasks[j % tasks.len()];
        let seed = seeds::derive(Stream::CalibrationPerturbedScene { gate_seed: g.seed, episode: j, jitter: rand::Rng::random_range(&mut rng, 0..1000) });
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
        let seed = seeds::derive(Stream::CalibrationRollout { gate_seed: g.seed, episode: j });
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
