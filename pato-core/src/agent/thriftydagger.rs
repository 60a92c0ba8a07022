//! ThriftyDAgger++ (the paper's baseline): the same hierarchical policy, asking when its state is
//! novel (ensemble disagreement above delta) or risky (1 - Q(s, a) above beta), with both
//! thresholds set, as ThriftyDAgger does, to the quantiles at which the held-out D_pre states
//! would ask at the target rate. It has no task uncertainty, so at a decision point it picks a
//! branch. Control goes back to the robot when the operator's and robot's motions agree and the
//! state is neither novel nor risky.

use std::sync::Arc;

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::skill_runner::{Boundary, SkillRunner};
use super::{Agent, AgentDecision, PatoNoUncertainty, RequestReason};
use crate::assistive_policy::AssistivePolicy;
use crate::bridge::Env;
use crate::config::{ExperimentConfig, Method};
use crate::data::{Dataset, Episode, Frame, Transitions};
use crate::model::TwinQ;
use crate::train::{self, Q_FUNCTION, RunFolder, TrainingData, write_atomic};
use crate::{Error, progress};

/// The thresholds ThriftyDAgger++ runs with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThriftyThresholds {
    /// delta: novelty (ensemble disagreement, (m/step)^2).
    pub novelty: f32,
    /// beta: risk, 1 - Q.
    pub risk: f32,
    /// Held-out states the quantiles were taken over.
    pub states: usize,
}

pub struct ThriftyDagger {
    policy: Arc<AssistivePolicy>,
    q: TwinQ,
    pub thresholds: ThriftyThresholds,
    handback_distance: f32,
    skills: SkillRunner,
}

impl ThriftyDagger {
    pub fn new(policy: Arc<AssistivePolicy>, q: TwinQ, thresholds: ThriftyThresholds, handback_distance: f32) -> Self {
        let skills = SkillRunner::new(policy.skill_horizon, false);
        Self { policy, q, thresholds, handback_distance, skills }
    }

    /// Sets both thresholds from `states` (held-out D_pre states) so that each alone would ask
    /// at `target_rate` of them.
    pub fn tune(policy: &AssistivePolicy, q: &TwinQ, states: &[Vec<f32>], target_rate: f64) -> ThriftyThresholds {
        let (mut novelty, mut risk) = (vec![], vec![]);
        for chunk in states.chunks(64) {
            let obs: Vec<&[f32]> = chunk.iter().map(Vec::as_slice).collect();
            let (n, r, _) = assess(policy, q, &obs);
            novelty.extend(n);
            risk.extend(r);
        }
        let quantile = |v: &mut Vec<f32>| {
            v.sort_by(f32::total_cmp);
            let i = (((1.0 - target_rate) * v.len() as f64).ceil() as usize).clamp(1, v.len().max(1)) - 1;
            v.get(i).copied().unwrap_or(0.0)
        };
        ThriftyThresholds { novelty: quantile(&mut novelty), risk: quantile(&mut risk), states: states.len() }
    }
}

/// What the policy proposes for one state: a subgoal, the latent it came from, the first action.
struct Proposal {
    goal: Tensor<2>,
    latent: Vec<f32>,
    action: Vec<f32>,
}

/// Per state (one subgoal each): novelty, risk and the policy's proposal.
fn assess(policy: &AssistivePolicy, q: &TwinQ, observations: &[&[f32]]) -> (Vec<f32>, Vec<f32>, Vec<Proposal>) {
    let signals = policy.signals_batch(observations, 1);
    let novelty = signals.iter().map(|s| s.policy_uncertainty).collect();
    let proposals: Vec<Proposal> = signals.into_iter().map(|s| Proposal { action: s.plans.mean_actions().swap_remove(0), goal: s.subgoal, latent: s.latent }).collect();
    let first: Vec<&[f32]> = proposals.iter().map(|p| p.action.as_slice()).collect();
    (novelty, risk(policy, q, observations, &first), proposals)
}

/// 1 - min(Q1, Q2)(s, a) for raw states and actions.
fn risk(policy: &AssistivePolicy, q: &TwinQ, observations: &[&[f32]], actions: &[&[f32]]) -> Vec<f32> {
    let n = observations.len();
    let a = policy.spec.action_size;
    let c = policy.norm.continuous_actions();
    let mut act = Vec::with_capacity(n * a);
    for x in actions {
        policy.norm.continuous_action(&x[..c], &mut act);
        act.extend_from_slice(&x[c..]);
    }
    let actions = Tensor::from_data(TensorData::new(act, [n, a]), &policy.device);
    let v: Vec<f32> = q.min_q(policy.states(observations), actions).into_data().try_into_vec::<f32>().expect("f32 tensor");
    v.into_iter().map(|p| 1.0 - p).collect()
}

impl Agent for ThriftyDagger {
    fn method(&self) -> Method {
        Method::Thriftydagger
    }

    fn restart(&mut self, robot: usize) {
        self.skills.clear(robot);
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        let (policy, q, th) = (&self.policy, &self.q, self.thresholds);
        self.skills.decide(policy, robots, |obs| {
            let (novelty, risk, plans) = assess(policy, q, obs);
            plans
                .into_iter()
                .zip(novelty.into_iter().zip(risk))
                .map(|(Proposal { goal, latent, action }, (n, r))| {
                    let ask = if !(n <= th.novelty) {
                        Some(RequestReason::UnseenState)
                    } else if !(r <= th.risk) {
                        Some(RequestReason::Risk)
                    } else {
                        None
                    };
                    Boundary { goal, latent, action, task_uncertainty: None, policy_uncertainty: Some(n), ask }
                })
                .collect()
        })
    }

    fn robot_gated_handback(&self) -> bool {
        true
    }

    fn takes_back(&mut self, _robot: usize, observation: &[f32], operator_action: &[f32]) -> Option<bool> {
        let (novelty, risk, plans) = assess(&self.policy, &self.q, &[observation]);
        let c = self.policy.norm.continuous_actions();
        let distance: f32 = plans[0].action[..c].iter().zip(&operator_action[..c]).map(|(r, h)| (r - h).powi(2)).sum();
        Some(distance < self.handback_distance && novelty[0] <= self.thresholds.novelty && risk[0] <= self.thresholds.risk)
    }
}

const Q_THRIFTY: &str = "q_function_thriftydagger";

/// The Q-function ThriftyDAgger++ runs with: the D_pre Q-function's training plus
/// `fleet.q_rollouts` autonomous episodes of the hierarchical policy, labelled by the
/// environment's success. Reused from the run folder while its settings match.
pub fn q_with_rollouts(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env, device: &Device) -> Result<(TwinQ, RolloutSummary), Error> {
    let dataset = Dataset::open(&config.dataset_dir())?;
    let run = RunFolder::new(config.run_dir());
    let settings = serde_json::json!({
        "q": train::model_settings(config, &dataset, Q_FUNCTION),
        "skill_ensemble": train::model_settings(config, &dataset, train::SKILL_ENSEMBLE),
        "subgoal_cvae": train::model_settings(config, &dataset, train::SUBGOAL_CVAE),
        // The rollouts are the policy's own behaviour, which the tracking changes.
        "subgoal_tracking": config.gate.subgoal_tracking,
        "rollouts": config.fleet.q_rollouts,
        "seed": config.fleet.seed,
    });
    let fingerprint = train::fingerprint(&settings);
    let meta_path = run.root.join(format!("{Q_THRIFTY}.json"));
    let fresh = train::q_config(config, dataset.spec()).init(device);
    if let Ok(text) = std::fs::read_to_string(&meta_path)
        && let Ok(summary) = serde_json::from_str::<RolloutSummary>(&text)
        && summary.fingerprint == fingerprint
        && run.model_path(Q_THRIFTY).exists()
    {
        return Ok((train::load(fresh, &run, Q_THRIFTY)?, summary));
    }
    let episodes = autonomous_rollouts(config, policy, env)?;
    let data = TrainingData::new(config, &dataset)?;
    let refs: Vec<&Episode> = episodes.iter().collect();
    let extra = Transitions::from_episodes(&refs, &data.norm);
    let seed = config.train.seed.wrapping_mul(1_000_003).wrapping_add(17);
    device.seed(seed);
    let (curve, _) = train::train_q(config, &data, device, seed, &run, Q_THRIFTY, &[&extra])?;
    train::write_curve(&run, Q_THRIFTY, &curve)?;
    let summary = RolloutSummary { fingerprint, rollouts: episodes.len(), successes: episodes.iter().filter(|e| e.success).count(), frames: extra.len };
    write_atomic(&meta_path, serde_json::to_string_pretty(&summary).expect("summary serialises").as_bytes())?;
    Ok((train::load(fresh, &run, Q_THRIFTY)?, summary))
}

/// What the Q-function's rollouts were.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutSummary {
    pub fingerprint: String,
    pub rollouts: usize,
    pub successes: usize,
    pub frames: usize,
}

/// Episodes of the hierarchical policy alone (it never asks), from resets without a task;
/// success is whatever task the environment sees achieved (the episodes' task names only
/// label them for the dataset types).
fn autonomous_rollouts(config: &ExperimentConfig, policy: &Arc<AssistivePolicy>, env: &mut dyn Env) -> Result<Vec<Episode>, Error> {
    let mut agent = PatoNoUncertainty::new(Arc::clone(policy));
    let n = config.fleet.q_rollouts;
    let bar = progress::bar(n as u64, "Q-function rollouts");
    let limit = env.spec().max_episode_steps;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let task = config.dataset.tasks[i % config.dataset.tasks.len()].clone();
        let mut t = env.reset_with(Some(900_000 + config.fleet.seed * 1000 + i as u64), None, false, None)?;
        agent.restart(0);
        let mut frames = vec![];
        while frames.len() < limit {
            let action = agent.decide(&[(0, &t.observation)]).remove(0).action.expect("never asks");
            let next = env.step(&action)?;
            frames.push(Frame::step(&mut t, action, &next));
            t = next;
            if t.done {
                break;
            }
        }
        out.push(Episode { task, seed: None, success: t.success, frames });
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(out)
}
