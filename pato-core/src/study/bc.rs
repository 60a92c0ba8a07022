//! Behavioural cloning on collected data: what the paper measures a collection method by in the
//! end. The policy is the flat policy's network with one member (a Gaussian MLP, pi(a | s),
//! trained by likelihood on the session's successful episodes only), executed by its mean, the
//! gripper by a draw from its Gaussian (see `act`). It knows nothing of D_pre: only what the session collected.

use std::path::Path;

use burn::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::bridge::{Env, Worker};
use crate::config::ExperimentConfig;
use crate::data::{Dataset, Normalizer};
use crate::model::FlatEnsemble;
use crate::train::{self, FLAT_ENSEMBLE, RunFolder, TrainingData};
use crate::Error;
use crate::seeds::{self, Stream};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcOutcome {
    /// Successful episodes of the session: the training set.
    pub demonstrations: usize,
    pub frames: usize,
    pub rollouts: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// None when the session collected nothing to train on. (A NaN here was written as JSON's
    /// null, which the report then could not read back.)
    #[serde(default)]
    pub final_train_loss: Option<f64>,
    /// Training steps: the config's epochs over the frames at the batch size.
    #[serde(default)]
    pub steps: usize,
    pub train_seconds: f64,
}

/// A BC rollout's step cap in mean lengths of the demonstrations the policy learned from.
pub const ROLLOUT_CAP_LENGTHS: usize = 3;

/// The step cap of a BC rollout: `ROLLOUT_CAP_LENGTHS` times the mean length of the policy's
/// `demonstrations` (`frames` in all), rounded up, and never past the sessions' `session_cap`.
fn rollout_cap(frames: usize, demonstrations: usize, session_cap: usize) -> usize {
    (ROLLOUT_CAP_LENGTHS * frames).div_ceil(demonstrations.max(1)).min(session_cap)
}

/// Trains a BC policy on the demonstrations in `dataset_dir` with `seed` for `epochs` passes
/// over their frames into `out_dir`, then rolls it out `rollouts` times on the config's
/// intended tasks.
pub fn train_and_evaluate(config: &ExperimentConfig, dataset_dir: &Path, seed: u64, epochs: usize, rollouts: usize, out_dir: &Path, device: &Device) -> Result<BcOutcome, Error> {
    let dataset = Dataset::open(dataset_dir)?;
    let spec = dataset.spec().clone();
    let all = dataset.load_episodes()?;
    // Each demonstration's index in the dataset, for errors that name one.
    let index: Vec<usize> = (0..all.len()).filter(|&i| all[i].success).collect();
    let demos: Vec<_> = all.into_iter().filter(|e| e.success).collect();
    let frames: usize = demos.iter().map(|e| e.frames.len()).sum();
    if demos.is_empty() {
        // Nothing to clone: a policy that never succeeds, stated as such.
        return Ok(BcOutcome { demonstrations: 0, frames: 0, rollouts, successes: 0, success_rate: 0.0, final_train_loss: None, steps: 0, train_seconds: 0.0 });
    }
    let mut c = config.clone();
    c.model.ensemble_size = 1;
    c.model.flat.steps = (epochs * frames).div_ceil(c.train.batch_size.max(1)).max(1);
    c.train.seed = seed;
    // Every demonstration trains: with a dozen episodes a held-out one is too costly.
    c.train.validation_fraction = 0.0;
    let data = TrainingData::from_episodes(&c, spec.clone(), &demos, Some(dataset_dir)).map_err(|e| match e {
        Error::NonFiniteData { origin, episode, frame, what, value } => Error::NonFiniteData { origin, episode: index[episode], frame, what, value },
        e => e,
    })?;
    let run = RunFolder::new(out_dir);
    let (curve, train_seconds) = train::train_flat(&c, &data, device, seed, &run, None)?;
    train::write_curve(&run, FLAT_ENSEMBLE, &curve)?;
    let policy: FlatEnsemble = train::load(|| train::flat_config(&c, &spec).init(device), &run, FLAT_ENSEMBLE)?;

    let mut env = Worker::spawn(&config.simulator("the BC study's rollouts")?.worker_options(seeds::derive(Stream::BcWorker { seed })))?;
    let tasks = config.intended_tasks();
    let mut successes = 0;
    let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::BcDraws { seed }));
    // The policy moves as the demonstrations it learned from did, at the operator's pace, so its
    // cap comes from them (the environment's is D_pre's at the script's speed): 3x their mean
    // length, the sessions' own rule for caps, and never past the sessions' cap. It decides as
    // often as the other policies.
    let cap = rollout_cap(frames, demos.len(), config.fleet.max_episode_steps);
    let steps = c.model.action_repeat;
    let continuous = data.norm.continuous_actions();
    for r in 0..rollouts {
        let task = &tasks[r % tasks.len()];
        // The same evaluation scenes for every policy, none of them a session's.
        let mut t = env.reset(Some(seeds::derive(Stream::BcEvaluationScene { rollout: r })), Some(task))?;
        let ended = |t: &crate::bridge::Transition| t.success || t.failed || t.step >= cap;
        while !ended(&t) {
            let mut action = act(&policy, &data.norm, &t.observation, device, &mut rng);
            for a in action.iter_mut().take(continuous) {
                *a /= steps as f32;
            }
            for _ in 0..steps {
                t = env.step(&action)?;
                if ended(&t) {
                    break;
                }
            }
        }
        successes += t.success as usize;
    }
    Ok(BcOutcome {
        demonstrations: demos.len(),
        frames,
        rollouts,
        successes,
        success_rate: successes as f64 / rollouts.max(1) as f64,
        final_train_loss: Some(curve.final_train() as f64),
        steps: c.model.flat.steps,
        train_seconds,
    })
}

/// The policy's action for one raw observation, in environment units: continuous dimensions by
/// the mean, the gripper by a draw from its Gaussian. Driven by the mean the gripper never
/// closes: where the demonstrations hover over the object they mostly still wait with the hand
/// open, so the mean says "open" for ever and the rollout stalls there.
pub fn act(policy: &FlatEnsemble, norm: &Normalizer, observation: &[f32], device: &Device, rng: &mut StdRng) -> Vec<f32> {
    let state = norm.observation_vec(observation);
    let d = state.len();
    let dist = policy.forward(Tensor::<3>::from_data(TensorData::new(state, [1, 1, d]), device));
    let mean: Vec<f32> = dist.mean.into_data().try_into_vec::<f32>().expect("f32 tensor");
    let log_std: Vec<f32> = dist.log_std.into_data().try_into_vec::<f32>().expect("f32 tensor");
    let c = norm.continuous_actions();
    mean.iter()
        .zip(&log_std)
        .enumerate()
        .map(|(j, (&m, &ls))| {
            if j < c {
                norm.denormalize_action(j, m)
            } else {
                let z: f32 = rng.sample(StandardNormal);
                if m + ls.exp() * z > 0.0 { 1.0 } else { -1.0 }
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rollout_gets_three_mean_demonstration_lengths_within_the_sessions_cap() {
        // 10 demonstrations of 210 steps on average (operator-paced blocks).
        assert_eq!(rollout_cap(2100, 10, 1000), 630);
        assert_eq!(rollout_cap(2101, 10, 1000), 631, "rounded up");
        assert_eq!(rollout_cap(5000, 10, 1000), 1000, "never past the sessions' cap");
    }

    #[test]
    fn the_outcome_of_a_session_with_nothing_to_train_on_reads_back() {
        // A slow operator can collect no demonstration in a count-matched session: the BC job
        // has no loss to report, and its result file must still be a readable result.
        let empty = BcOutcome { demonstrations: 0, frames: 0, rollouts: 100, successes: 0, success_rate: 0.0, final_train_loss: None, steps: 0, train_seconds: 0.0 };
        assert_eq!(serde_json::from_str::<BcOutcome>(&serde_json::to_string(&empty).unwrap()).unwrap(), empty);
        // As the first full blocks run wrote it: its NaN loss became JSON's null.
        let written = r#"{"demonstrations":0,"frames":0,"rollouts":100,"successes":0,"success_rate":0.0,"final_train_loss":null,"steps":0,"train_seconds":0.0}"#;
        assert_eq!(serde_json::from_str::<BcOutcome>(written).unwrap(), empty);
        let trained = BcOutcome { final_train_loss: Some(-0.5), demonstrations: 3, ..empty };
        assert_eq!(serde_json::from_str::<BcOutcome>(&serde_json::to_string(&trained).unwrap()).unwrap(), trained);
    }
}
