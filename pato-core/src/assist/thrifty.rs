//! ThriftyDAgger++'s signals and its preparation stage (part of `pato-train train`).
//!
//! The signals follow ThriftyDAgger (Hoque et al. 2021): novelty is the ensemble's action
//! variance at the state (our skill ensemble's disagreement on the next action), risk is
//! 1 - min(Q1, Q2)(s, a) with Q the probability of succeeding from s after a.
//!
//! Preparing it, once per run folder: autonomous rollouts of the hierarchical policy (which
//! bring the failures D_pre lacks), the twin Q trained on D_pre plus those rollouts with the
//! policy's own next actions pi(s') in its targets, and the two values ThriftyDAgger takes from
//! its offline data before collecting: the mean discrepancy between the policy's and the
//! demonstrated actions on the training states (the switch-back distance) and the novelty
//! quantile at the target rate on the held-out states (the first novelty threshold). Everything
//! is cached in the run folder under a fingerprint of its settings, the Q-function's training
//! rows too (with their pi(s')), since ThriftyDAgger retrains Q on them plus the session's own
//! episodes between episodes; agents only load it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::assistive_policy::AssistivePolicy;
use crate::bridge::{PipelinedEnv, Transition};
use crate::config::ExperimentConfig;
use crate::data::{Dataset, Episode, Frame, Transitions};
use crate::model::TwinQ;
use crate::train::{self, ModelEntry, ModelReport, Q_FUNCTION, RunError, RunFolder, TrainingData};
use crate::{Error, progress};
use crate::seeds::{self, Stream};

/// What the policy proposes at one state: a subgoal, the latent it came from, the first action.
pub struct Proposal {
    pub goal: Tensor<2>,
    pub latent: Vec<f32>,
    pub action: Vec<f32>,
}

/// Per state (one subgoal each): the novelty and the policy's proposal.
pub fn propose(policy: &AssistivePolicy, observations: &[&[f32]]) -> (Vec<f32>, Vec<Proposal>) {
    let signals = policy.signals_batch(observations, 1);
    let novelty = signals.iter().map(|s| s.policy_uncertainty).collect();
    let proposals = signals.into_iter().map(|s| Proposal { action: s.plans.mean_actions().swap_remove(0), goal: s.subgoal, latent: s.latent }).collect();
    (novelty, proposals)
}

/// An action in the networks' space: continuous dimensions standardised, the gripper's +-1 as
/// is, so that every dimension has about unit scale (as in ThriftyDAgger's [-1, 1] actions).
pub fn normalized_action(policy: &AssistivePolicy, action: &[f32], out: &mut Vec<f32>) {
    let c = policy.norm.continuous_actions();
    policy.norm.continuous_action(&action[..c], out);
    out.extend_from_slice(&action[c..]);
}

/// ThriftyDAgger's discrepancy sum((a - a*)^2), over all action dimensions in the networks' space.
pub fn discrepancy(policy: &AssistivePolicy, a: &[f32], b: &[f32]) -> f32 {
    let (mut x, mut y) = (Vec::with_capacity(a.len()), Vec::with_capacity(b.len()));
    normalized_action(policy, a, &mut x);
    normalized_action(policy, b, &mut y);
    x.iter().zip(&y).map(|(p, q)| (p - q).powi(2)).sum()
}

/// 1 - min(Q1, Q2)(s, a) for raw states and actions.
pub fn risk(policy: &AssistivePolicy, q: &TwinQ, observations: &[&[f32]], actions: &[&[f32]]) -> Vec<f32> {
    let n = observations.len();
    let mut act = Vec::with_capacity(n * policy.spec.action_size);
    for x in actions {
        normalized_action(policy, x, &mut act);
    }
    let actions = Tensor::from_data(TensorData::new(act, [n, policy.spec.action_size]), &policy.device);
    let v: Vec<f32> = q.min_q(policy.states(observations), actions).into_data().try_into_vec::<f32>().expect("f32 tensor");
    v.into_iter().map(|p| 1.0 - p).collect()
}

/// What the preparation stage wrote (`thriftydagger.toml` in the run folder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThriftyPreparation {
    /// Of the settings below (`settings`); a preparation with another one is stale.
    pub fingerprint: String,
    /// alpha the first novelty threshold was taken at.
    pub target_rate: f64,
    /// Autonomous rollouts for the Q-function, and how many achieved their task.
    pub rollouts: usize,
    pub rollout_successes: usize,
    /// Transitions the Q-function was trained on: D_pre's training split and the rollouts.
    pub d_pre_transitions: usize,
    pub rollout_transitions: usize,
    /// Switch-back distance: the mean sum((pi(s) - a)^2) over the training states (networks'
    /// action space).
    pub switch_back_discrepancy: f32,
    pub discrepancy_states: usize,
    /// The novelty threshold before the session has seen enough states: the (1 - alpha)
    /// quantile over the held-out D_pre states.
    pub initial_novelty: f32,
    pub held_out_states: usize,
    /// Where this run's preparation time went (wall-clock seconds, not stored: the file is the
    /// same for the same settings): the rollouts, over how many simulator workers, and the
    /// policy's next actions pi(s') for the Q targets. Zero when the preparation was reused.
    #[serde(skip)]
    pub rollout_workers: usize,
    #[serde(skip)]
    pub rollout_seconds: f64,
    #[serde(skip)]
    pub targets_seconds: f64,
}

impl ThriftyPreparation {
    pub fn path(run: &RunFolder) -> PathBuf {
        run.root.join("thriftydagger.toml")
    }

    /// The rows Q was trained on (D_pre's training split, then the rollouts), with pi(s').
    pub fn transitions_path(run: &RunFolder) -> PathBuf {
        run.root.join("q_transitions.bin")
    }

    /// Reads the preparation, refusing one made with other settings than the config has now. A
    /// missing one says how to make it; a damaged one is an error naming it, never "not prepared".
    pub fn load(config: &ExperimentConfig) -> Result<Self, Error> {
        let run = RunFolder::new(config.run_dir());
        let path = Self::path(&run);
        let dataset = || Dataset::open_for(config);
        match Self::read_current(config, &run, dataset)? {
            Current::Prepared(prep) => Ok(prep),
            Current::Missing => Err(RunError::NotPrepared(path).into()),
            Current::Stale(now) => {
                // The manifest names the settings that changed, when it has them.
                let manifest = run.read_manifest()?;
                run.checked_entry(&manifest, Q_FUNCTION, &now)?;
                Err(RunError::PreparedForOtherSettings(path).into())
            }
        }
    }

    /// The stored preparation if it is there and matches the config's settings. The file is read
    /// before the dataset is opened, so a damaged file is named first.
    fn read_current(config: &ExperimentConfig, run: &RunFolder, dataset: impl FnOnce() -> Result<Dataset, crate::data::DatasetError>) -> Result<Current, Error> {
        let Some(prep) = crate::stored::read_toml::<Self>(&Self::path(run), PREPARATION_FILE)? else { return Ok(Current::Missing) };
        prep.check_values(&Self::path(run))?;
        let now = settings(config, &dataset()?);
        Ok(if prep.fingerprint == train::fingerprint(&now) { Current::Prepared(prep) } else { Current::Stale(now) })
    }

    /// Refuses a value no preparation writes (a NaN switch-back distance would hand control back
    /// never, a negative novelty threshold would ask always), naming the file, line, key and value.
    fn check_values(&self, path: &Path) -> Result<(), crate::stored::StoredFileError> {
        let problem = [
            ("target_rate", self.target_rate, self.target_rate > 0.0 && self.target_rate < 1.0, "is not a rate strictly between 0 and 1"),
            ("switch_back_discrepancy", self.switch_back_discrepancy as f64, self.switch_back_discrepancy.is_finite() && self.switch_back_discrepancy >= 0.0, "is not a finite distance of at least 0"),
            // Infinite when no held-out state was drawn: then the session's own states decide.
            ("initial_novelty", self.initial_novelty as f64, self.initial_novelty >= 0.0, "is not a threshold of at least 0"),
        ]
        .into_iter()
        .find(|(_, _, ok, _)| !ok);
        let Some((key, value, _, problem)) = problem else { return Ok(()) };
        let text = std::fs::read_to_string(path).unwrap_or_default();
        Err(crate::stored::StoredFileError::Value {
            path: path.to_path_buf(),
            line: crate::config::toml_position::line_of_key(&text, key),
            key: key.into(),
            value: value.to_string(),
            problem: problem.into(),
            remedy: PREPARATION_FILE.remedy.into(),
        })
    }

    /// The Q-function the preparation trained.
    pub fn q_function(config: &ExperimentConfig, device: &Device) -> Result<TwinQ, Error> {
        let dataset = Dataset::open_for(config)?;
        let run = RunFolder::new(config.run_dir());
        Ok(train::load(|| train::q_config(config, dataset.spec()).init(device), &run, Q_FUNCTION)?)
    }

    /// The rows the preparation trained Q on, for the session's between-episode retraining.
    pub fn q_transitions(config: &ExperimentConfig) -> Result<Transitions, Error> {
        let path = Self::transitions_path(&RunFolder::new(config.run_dir()));
        let Some(bytes) = crate::stored::read_bytes(&path)? else { return Err(RunError::NotPrepared(path).into()) };
        let dataset = Dataset::open_for(config)?;
        let spec = dataset.spec();
        Ok(Transitions::from_bytes(&bytes, spec.observation_size, spec.action_size).ok_or(RunError::Damaged {
            path,
            what: "not a transitions file of this dataset's observation and action sizes (truncated?)",
            remedy: "run `pato-train train <config> --retrain`",
        })?)
    }
}

const PREPARATION_FILE: crate::stored::FileKind = crate::stored::FileKind {
    name: "ThriftyDAgger++ preparation",
    remedy: "delete it and run `pato-train train <config>` to prepare ThriftyDAgger++ again (the other models are reused)",
};

/// What the run folder holds of the preparation.
enum Current {
    Prepared(ThriftyPreparation),
    Missing,
    /// Made with other settings; the config's are given.
    Stale(serde_json::Value),
}

/// Everything the preparation depends on.
pub fn settings(config: &ExperimentConfig, dataset: &Dataset) -> serde_json::Value {
    serde_json::json!({
        "q": train::model_settings(config, dataset, train::ModelKind::QFunction),
        // The rollouts and pi(s') are the policy's own behaviour.
        "skill_ensemble": train::model_settings(config, dataset, train::ModelKind::SkillEnsemble),
        "subgoal_cvae": train::model_settings(config, dataset, train::ModelKind::SubgoalCvae),
        "subgoal_tracking": config.gate.subgoal_tracking,
        "disagreement_steps": config.gate.disagreement_steps,
        "rollouts": config.fleet.q_rollouts,
        "target_rate": config.thriftydagger.target_rate,
    })
}

/// Several robots' next actions at once: each robot's index, its observation and whether its
/// episode has just started (its plan restarts).
pub type FleetActor<'a> = dyn FnMut(&[(usize, &[f32], bool)]) -> Vec<Vec<f32>> + 'a;

/// Prepares ThriftyDAgger++ into the run folder, or reuses the preparation whose settings
/// match. `actor` drives the autonomous rollouts (the hierarchical policy alone), spread over
/// `workers`.
pub fn prepare<W: PipelinedEnv>(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, workers: &mut [W], actor: &mut FleetActor<'_>, device: &Device, retrain: bool) -> Result<(ThriftyPreparation, ModelReport), Error> {
    let dataset = Dataset::open_for(config)?;
    let run = RunFolder::new(config.run_dir());
    let settings = settings(config, &dataset);
    let fingerprint = train::fingerprint(&settings);
    let mut manifest = run.read_manifest()?;
    // A damaged preparation stops here with its name (as a damaged manifest does); `--retrain`
    // writes a new one without reading it.
    if !retrain
        && let Current::Prepared(prep) = ThriftyPreparation::read_current(config, &run, || Ok(dataset.clone()))?
        && let Some(entry) = manifest.models.get(Q_FUNCTION)
        && entry.fingerprint == fingerprint
        && run.model_path(Q_FUNCTION).exists()
        && ThriftyPreparation::transitions_path(&run).exists()
    {
        let report = ModelReport { name: Q_FUNCTION.into(), steps: entry.steps, train_loss: entry.final_train_loss, validation_loss: entry.final_validation_loss, seconds: entry.seconds, reused: true };
        return Ok((prep, report));
    }
    policy.reseed(config.train.seed);
    let clock = std::time::Instant::now();
    let episodes = autonomous_rollouts(config, workers, actor)?;
    let rollout_seconds = clock.elapsed().as_secs_f64();
    let data = TrainingData::new(config, &dataset)?;
    // Q learns at the policies' decision rate, as D_pre's rows have it.
    let decided = train::at_decision_rate(config, &data.spec, &episodes);
    let refs: Vec<&Episode> = decided.iter().collect();
    let mut rollouts = Transitions::from_episodes(&refs, &data.norm);
    let (mut pre, mut validation) = (data.train_transitions.clone(), data.validation_transitions.clone());
    let bar = progress::stage_bar((pre.len + rollouts.len + validation.len) as u64, "pi(s') for the Q targets", "Q targets");
    for t in [&mut pre, &mut rollouts, &mut validation] {
        policy_next_actions(policy, &data.norm, t, &bar);
    }
    bar.finish_and_clear();
    let targets_seconds = clock.elapsed().as_secs_f64() - rollout_seconds;
    let seed = config.train.seed.wrapping_mul(1_000_003).wrapping_add(17);
    let (curve, seconds) = train::train_q(config, &data.spec, &[&pre, &rollouts], &validation, device, seed, &run, Q_FUNCTION)?;
    train::write_curve(&run, Q_FUNCTION, &curve)?;
    let (d_pre_transitions, rollout_transitions) = (pre.len, rollouts.len);
    pre.extend(&rollouts);
    crate::files::write_bytes(&ThriftyPreparation::transitions_path(&run), &pre.to_bytes())?;
    let entry = ModelEntry { fingerprint: fingerprint.clone(), settings, steps: curve.rows.last().map_or(0, |r| r.0), final_train_loss: curve.final_train(), final_validation_loss: curve.final_validation(), seconds, loss_terms: train::ModelKind::QFunction.loss_terms(&data.spec) };
    let report = ModelReport { name: Q_FUNCTION.into(), steps: entry.steps, train_loss: entry.final_train_loss, validation_loss: entry.final_validation_loss, seconds, reused: false };
    manifest.models.insert(Q_FUNCTION.into(), entry);
    run.write_manifest(&manifest)?;

    let loaded = dataset.demonstrations()?;
    let all = train::at_decision_rate(config, &data.spec, &loaded);
    let observations = |idx: &[usize]| idx.iter().flat_map(|&i| all[i].frames.iter()).collect::<Vec<&Frame>>();
    let (train_frames, held_out) = (observations(&data.train_episodes), observations(&data.validation_episodes));
    let (switch_back_discrepancy, discrepancy_states) = mean_discrepancy(policy, &train_frames);
    let mut novelty = vec![];
    for chunk in held_out.chunks(256) {
        let obs: Vec<&[f32]> = chunk.iter().map(|f| f.observation.as_slice()).collect();
        novelty.extend(propose(policy, &obs).0);
    }
    let prep = ThriftyPreparation {
        fingerprint,
        target_rate: config.thriftydagger.target_rate,
        rollouts: episodes.len(),
        rollout_successes: episodes.iter().filter(|e| e.success).count(),
        d_pre_transitions,
        rollout_transitions,
        switch_back_discrepancy,
        discrepancy_states,
        initial_novelty: upper_quantile(&novelty, config.thriftydagger.target_rate).unwrap_or(f32::INFINITY),
        held_out_states: novelty.len(),
        rollout_workers: workers.len(),
        rollout_seconds,
        targets_seconds,
    };
    let mut text = String::from("# Written by `pato-train train`: ThriftyDAgger++'s Q-function data and its thresholds' starting values.\n");
    text.push_str(&toml::to_string_pretty(&prep).expect("preparation serialises"));
    crate::files::write_bytes(&ThriftyPreparation::path(&run), text.as_bytes())?;
    Ok((prep, report))
}

/// ThriftyDAgger's quantile: the value at index floor((1 - rate) n) of the sorted values, above
/// which about `rate` of them lie. `None` without values.
pub fn upper_quantile(values: &[f32], rate: f64) -> Option<f32> {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f32::total_cmp);
    let i = (((1.0 - rate) * v.len() as f64).floor() as usize).min(v.len().checked_sub(1)?);
    Some(v[i])
}

/// The median, as ThriftyDAgger's switch-back risk threshold takes it (index floor(n / 2)).
pub fn median(values: &[f32]) -> Option<f32> {
    upper_quantile(values, 0.5)
}

/// A finished session episode as ThriftyDAgger stores its steps for Q, whoever drove them: no
/// step ends but the last, which ends the episode with reward 1 if it was a demonstration
/// (success on the intended task, never after a wrong task) and 0 otherwise (a failure, an
/// operator's reset, a cap), as the original counts a horizon's end as a failure.
pub fn with_outcome(episode: &Episode) -> Episode {
    let mut e = episode.clone();
    let last = e.frames.len().saturating_sub(1);
    for (i, f) in e.frames.iter_mut().enumerate() {
        f.done = i == last;
        f.success = i == last && episode.success;
    }
    e
}

/// The Q-learning rows of a finished session episode ([`with_outcome`]), with the policy's own
/// next actions pi(s') as the prepared rows have them.
pub fn session_transitions(policy: &AssistivePolicy, episode: &Episode) -> Transitions {
    let mut t = Transitions::from_episodes(&[&with_outcome(episode)], &policy.norm);
    policy_next_actions(policy, &policy.norm, &mut t, &indicatif::ProgressBar::hidden());
    t
}

/// Replaces the transitions' next actions by the policy's own at the next states (pi(s') in the
/// Q target, one subgoal sample each), in the networks' action space.
fn policy_next_actions(policy: &AssistivePolicy, norm: &crate::data::Normalizer, t: &mut Transitions, bar: &indicatif::ProgressBar) {
    let d = norm.observation_mean.len();
    let a = policy.spec.action_size;
    let raw: Vec<Vec<f32>> = t.next_states.chunks(d).map(|z| z.iter().enumerate().map(|(j, v)| norm.denormalize_observation(j, *v)).collect()).collect();
    let mut out = Vec::with_capacity(t.len * a);
    for chunk in raw.chunks(256) {
        let obs: Vec<&[f32]> = chunk.iter().map(Vec::as_slice).collect();
        for p in propose(policy, &obs).1 {
            normalized_action(policy, &p.action, &mut out);
        }
        bar.inc(chunk.len() as u64);
    }
    t.next_actions = out;
}

/// Mean discrepancy between the policy's proposal and the demonstrated action over `frames`.
fn mean_discrepancy(policy: &AssistivePolicy, frames: &[&Frame]) -> (f32, usize) {
    let mut total = 0.0f64;
    for chunk in frames.chunks(256) {
        let obs: Vec<&[f32]> = chunk.iter().map(|f| f.observation.as_slice()).collect();
        for (p, f) in propose(policy, &obs).1.iter().zip(chunk) {
            total += discrepancy(policy, &p.action, &f.action) as f64;
        }
    }
    ((total / frames.len().max(1) as f64) as f32, frames.len())
}

/// Episodes of the hierarchical policy alone, from resets without a task; success is whatever
/// task the environment sees achieved. An episode cut off by the step limit is not ended (its
/// last step has no outcome, as in ThriftyDAgger).
///
/// The workers step in lockstep, each taking the next episode when its own ends, so their
/// simulations run in parallel while the policy decides for all at once. Every scene comes
/// from its episode's seed (the tasks reset the whole simulation); the policy draws its prior
/// samples from one stream in the order the robots decide, so the rollouts are reproducible
/// for a given number of workers, as the policy's evaluation is.
fn autonomous_rollouts<W: PipelinedEnv>(config: &ExperimentConfig, workers: &mut [W], actor: &mut FleetActor<'_>) -> Result<Vec<Episode>, Error> {
    struct Running {
        episode: usize,
        frames: Vec<Frame>,
        at: Transition,
    }
    let n = config.fleet.q_rollouts;
    let bar = progress::stage_bar(n as u64, "rollouts", "Q-function rollouts");
    let Some(first) = workers.first() else { return Ok(vec![]) };
    // The policy moves at D_pre's pace.
    let pace = crate::data::ExpertPace::of_dataset(config, first.spec());
    let limit = pace.step_cap();
    let mut next = 0usize;
    let mut start = |w: &mut W| -> Result<Option<Running>, Error> {
        if next >= n {
            return Ok(None);
        }
        let episode = next;
        next += 1;
        w.send_reset(Some(seeds::derive(Stream::QRollout { train_seed: config.train.seed, episode })), None, false, None)?;
        Ok(Some(Running { episode, frames: vec![], at: w.receive()? }))
    };
    let mut running = Vec::with_capacity(workers.len());
    for w in workers.iter_mut() {
        running.push(start(w)?);
    }
    let mut out: Vec<Option<Episode>> = (0..n).map(|_| None).collect();
    while running.iter().any(Option::is_some) {
        let robots: Vec<(usize, &[f32], bool)> = running.iter().enumerate().filter_map(|(i, r)| r.as_ref().map(|r| (i, r.at.observation.as_slice(), r.frames.is_empty()))).collect();
        let active: Vec<usize> = robots.iter().map(|r| r.0).collect();
        let actions = actor(&robots);
        for (&i, action) in active.iter().zip(&actions) {
            workers[i].send_step(action, None)?;
        }
        for (&i, action) in active.iter().zip(actions) {
            let after = workers[i].receive()?;
            let r = running[i].as_mut().expect("an active worker runs an episode");
            r.frames.push(Frame::step(&mut r.at, action, &after));
            r.at = after;
            if r.frames.len() < limit && !pace.ends_episode(&r.at) {
                continue;
            }
            let Running { episode, mut frames, at } = running[i].take().expect("an active worker runs an episode");
            if !at.success
                && frames.len() >= limit
                && let Some(last) = frames.last_mut()
            {
                last.done = false;
            }
            let task = config.dataset.tasks[episode % config.dataset.tasks.len()].clone();
            out[episode] = Some(Episode { task, seed: None, success: at.success, frames });
            bar.inc(1);
            running[i] = start(&mut workers[i])?;
        }
    }
    bar.finish_and_clear();
    Ok(out.into_iter().map(|e| e.expect("every rollout ran")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge::{BridgeError, EnvSpec, ExpertQuery, ObservationSlice};

    /// A stand-in simulator whose scene is its reset seed: the observation is (seed mod 1000,
    /// step), and the episode succeeds after 2 + seed mod 3 steps. No MuJoCo: the test is about
    /// which episode each worker runs.
    struct Scene {
        spec: EnvSpec,
        seed: u64,
        step: usize,
        answer: Option<Transition>,
    }

    impl Scene {
        fn new() -> Self {
            let spec = EnvSpec {
                name: "scene".into(),
                observation_size: 2,
                observation_slices: vec![ObservationSlice { name: "eef_pos".into(), start: 0, size: 2 }],
                observation_names: vec!["scene".into(), "step".into()],
                action_size: 1,
                action_low: vec![-1.0],
                action_high: vec![1.0],
                action_names: vec!["a".into()],
                control_hz: 10.0,
                max_episode_steps: 100,
                tasks: vec!["left".into(), "right".into()],
                subtasks: vec!["move".into()],
                default_expert_noise: 0.0,
                robot_state_size: None,
                gripper: true,
            };
            Self { spec, seed: 0, step: 0, answer: None }
        }

        fn transition(&self) -> Transition {
            let success = self.step == 2 + (self.seed % 3) as usize;
            Transition {
                observation: vec![(self.seed % 1000) as f32, self.step as f32],
                subtask: "move".into(),
                decision_point: false,
                unseen: false,
                achieved: None,
                success,
                done: success,
                step: self.step,
                consistent: vec![],
                failed: false,
                situation: String::new(),
                expert_action: None,
                pose: None,
            }
        }
    }

    impl PipelinedEnv for Scene {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn send_step(&mut self, _action: &[f32], _expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
            self.step += 1;
            self.answer = Some(self.transition());
            Ok(())
        }
        fn send_reset(&mut self, seed: Option<u64>, _task: Option<&str>, _perturb: bool, _expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
            (self.seed, self.step) = (seed.expect("rollouts reset with their seed"), 0);
            self.answer = Some(self.transition());
            Ok(())
        }
        fn receive(&mut self) -> Result<Transition, BridgeError> {
            Ok(self.answer.take().expect("receive follows a send"))
        }
        fn expert_action(&mut self, _task: &str, _noise: f32) -> Result<Vec<f32>, BridgeError> {
            Ok(vec![0.0])
        }
    }

    /// The rollouts on `workers` stand-ins, with an actor that answers each robot with its own
    /// observation's scene and counts the plan restarts.
    fn rollouts(workers: usize) -> (Vec<Episode>, usize) {
        let text = "name = \"rollouts\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"left\", \"right\"]\n[fleet]\nq_rollouts = 7\n";
        let config = ExperimentConfig::parse(text, std::path::Path::new("rollouts.toml")).unwrap();
        let mut envs: Vec<Scene> = (0..workers).map(|_| Scene::new()).collect();
        let mut restarts = 0;
        let mut actor = |robots: &[(usize, &[f32], bool)]| {
            restarts += robots.iter().filter(|r| r.2).count();
            robots.iter().map(|r| vec![r.1[0]]).collect::<Vec<_>>()
        };
        (autonomous_rollouts(&config, &mut envs, &mut actor).unwrap(), restarts)
    }

    #[test]
    fn rollouts_over_several_workers_are_the_same_episodes_in_the_same_order() {
        let (one, restarts) = rollouts(1);
        assert_eq!((one.len(), restarts), (7, 7));
        for (i, e) in one.iter().enumerate() {
            let scene = (seeds::derive(Stream::QRollout { train_seed: 0, episode: i }) % 1000) as f32;
            assert_eq!(e.task, ["left", "right"][i % 2]);
            assert!(e.success);
            assert_eq!(e.frames.len(), 2 + (scene as usize % 3), "episode {i}");
            // Every step of the episode is its own scene's, acted on with that scene.
            assert!(e.frames.iter().all(|f| f.observation[0] == scene && f.action == [scene]), "episode {i}");
        }
        for workers in [2, 3] {
            let (many, restarts) = rollouts(workers);
            assert_eq!(restarts, 7);
            assert_eq!(many.iter().map(|e| &e.frames).collect::<Vec<_>>(), one.iter().map(|e| &e.frames).collect::<Vec<_>>(), "{workers} workers");
        }
    }

    #[test]
    fn a_session_episode_ends_once_with_its_outcome_whoever_drove() {
        let frame = |intervention: bool, done: bool, success: bool| Frame {
            observation: vec![0.0],
            action: vec![0.0],
            subtask: String::new(),
            decision_point: false,
            unseen: false,
            intervention,
            task_uncertainty: None,
            policy_uncertainty: None,
            gate_reason: None,
            done,
            success,
            pose: None,
        };
        // The environment's own step limit marked a step in the middle done; the operator drove the end.
        let frames = vec![frame(false, false, false), frame(false, true, false), frame(true, false, false), frame(true, true, true)];
        let flags = |e: &Episode| e.frames.iter().map(|f| (f.done, f.success)).collect::<Vec<_>>();
        let demo = Episode { task: "t".into(), seed: None, success: true, frames: frames.clone() };
        assert_eq!(flags(&with_outcome(&demo)), vec![(false, false), (false, false), (false, false), (true, true)]);
        // Success after a wrong task (or a reset, a cap): not a demonstration, so a failure.
        let not_demo = Episode { success: false, ..demo };
        assert_eq!(flags(&with_outcome(&not_demo)), vec![(false, false), (false, false), (false, false), (true, false)]);
    }

    #[test]
    fn quantiles_are_thriftydaggers_indices() {
        let v: Vec<f32> = (0..100).map(|i| i as f32).collect();
        assert_eq!(upper_quantile(&v, 0.01), Some(99.0));
        assert_eq!(upper_quantile(&v, 0.1), Some(90.0));
        assert_eq!(median(&v), Some(50.0));
        assert_eq!(upper_quantile(&[], 0.1), None);
    }
}
