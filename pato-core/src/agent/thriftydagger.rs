//! ThriftyDAgger++ (the paper's baseline: ThriftyDAgger with our hierarchical policy), with
//! ThriftyDAgger's own rules (Hoque et al. 2021):
//! - switch to the operator when the state is novel (ensemble action variance above its
//!   threshold) or, if not novel, risky (1 - min Q above its threshold);
//! - switch back when the operator's action and the policy's are within the mean training
//!   discrepancy and the risk of the policy's action is below its median-based threshold;
//! - after every episode, both switch-to thresholds become the (1 - alpha) quantiles and the
//!   switch-back risk the median of the novelty and risk at the states the robot drove so far
//!   in the session (all robots), once there are more than `min_states` of them;
//! - once per iteration of `retrain_every_steps` environment steps (its code: 2000), at the end
//!   of the episode that completes it, Q is retrained from fresh networks (its code makes a new
//!   actor-critic every iteration and keeps the target networks) for `q_update_steps` (its
//!   code: 12500) on D_pre, the prepared rollouts and the session's finished episodes
//!   (operator-driven steps included, each episode ending in its outcome), and the risk at
//!   every state seen so far is re-scored by the new Q.
//!
//! Where it departs from the original, and why: the original also retrains its policy from
//! scratch every iteration; ThriftyDAgger++ here keeps PATO's hierarchical policy as trained on
//! D_pre, as the paper's PATO keeps its own, so that the comparison is of the rules that ask, not
//! of policies that learn (and a retraining of the skill ensemble costs minutes per iteration).
//! An iteration ends at an episode's end, not mid-episode as in the original, since an episode
//! of the study is a demonstration the operator is collecting.
//! The signals are taken where the hierarchical policy decides, at its skill boundaries. It
//! has no task uncertainty, so at a decision point it picks a branch.
//!
//! Where Q learns: the house rule is that agents load and do not train. ThriftyDAgger's
//! retraining of Q during collection is part of the method itself (the original retrains Q on
//! the data collected so far after every iteration), so this agent does update Q, but only by
//! calling `train::update_q`: the training code stays in `train/`, the prepared rows come
//! from `pato-train train`'s cache, and the agent only holds the session's own rows.

use std::sync::Arc;
use std::time::Instant;

use burn::prelude::Device;
use serde::{Deserialize, Serialize};

use super::skill_runner::{Boundary, SkillRunner};
use super::{Agent, AgentDecision, RequestReason, SessionLearning};
use crate::assist::thrifty::{Proposal, ThriftyPreparation, discrepancy, median, propose, risk, session_transitions, upper_quantile};
use crate::assistive_policy::AssistivePolicy;
use crate::config::{ExperimentConfig, Method, ThriftyConfig};
use crate::data::{Episode, Transitions};
use crate::model::TwinQ;
use crate::{Error, train};

/// ThriftyDAgger's switching rules with their thresholds as they stand in the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThriftyRules {
    /// Switch to the operator when the novelty is above this.
    pub novelty: f32,
    /// ... or, not novel, when the risk is above this.
    pub risk: f32,
    /// Switch back when the discrepancy is below this ...
    pub handback_discrepancy: f32,
    /// ... and the risk below this.
    pub handback_risk: f32,
    pub target_rate: f64,
    pub min_states: usize,
    /// Times the thresholds were recomputed.
    pub updates: usize,
    /// Novelty and risk at every state the robot drove in the session so far.
    #[serde(skip)]
    seen: Vec<(f32, f32)>,
}

impl ThriftyRules {
    /// The rules before the session: the prepared novelty quantile and switch-back discrepancy,
    /// the a-priori risk thresholds.
    pub fn new(prep: &ThriftyPreparation, config: &ThriftyConfig) -> Self {
        Self {
            novelty: prep.initial_novelty,
            risk: config.initial_risk,
            handback_discrepancy: prep.switch_back_discrepancy,
            handback_risk: config.initial_handback_risk,
            target_rate: config.target_rate,
            min_states: config.min_states,
            updates: 0,
            seen: vec![],
        }
    }

    /// Whether the robot, driving, asks at a state with these signals, and why. A NaN signal asks.
    pub fn switch_to_human(&self, novelty: f32, risk: f32) -> Option<RequestReason> {
        if !(novelty <= self.novelty) {
            Some(RequestReason::UnseenState)
        } else if !(risk <= self.risk) {
            Some(RequestReason::Risk)
        } else {
            None
        }
    }

    /// Whether the robot takes control back while the operator drives.
    pub fn switch_back(&self, discrepancy: f32, risk: f32) -> bool {
        discrepancy < self.handback_discrepancy && risk < self.handback_risk
    }

    /// A state the robot drove.
    pub fn observe(&mut self, novelty: f32, risk: f32) {
        self.seen.push((novelty, risk));
    }

    /// The risks of the states seen so far, in the order observed, as a retrained Q scores them
    /// (the thresholds then come from the Q the robot will ask with).
    pub fn rescore_risk(&mut self, risks: &[f32]) {
        assert_eq!(risks.len(), self.seen.len(), "one risk per state seen");
        for (s, &r) in self.seen.iter_mut().zip(risks) {
            s.1 = r;
        }
    }

    /// An episode ended: the thresholds from the states seen so far.
    pub fn episode_ended(&mut self) {
        if self.seen.len() <= self.min_states {
            return;
        }
        let (novelty, risk): (Vec<f32>, Vec<f32>) = self.seen.iter().copied().unzip();
        let (Some(n), Some(r), Some(m)) = (upper_quantile(&novelty, self.target_rate), upper_quantile(&risk, self.target_rate), median(&risk)) else {
            return;
        };
        (self.novelty, self.risk, self.handback_risk) = (n, r, m);
        self.updates += 1;
    }

    pub fn states_seen(&self) -> usize {
        self.seen.len()
    }
}

impl std::fmt::Display for ThriftyRules {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "asks at novelty > {:.3e} or risk > {:.3}; takes back at discrepancy < {:.3} and risk < {:.3}; alpha {}, recomputed after every episode from the states driven (> {})",
            self.novelty, self.risk, self.handback_discrepancy, self.handback_risk, self.target_rate, self.min_states
        )
    }
}

/// ThriftyDAgger's Q as it learns in the session: its target networks, the rows it learns from
/// and what the updates cost.
pub struct OnlineQ {
    config: ExperimentConfig,
    target: TwinQ,
    /// D_pre's training rows and the rollouts', as the preparation trained Q on them.
    prepared: Transitions,
    /// The session's finished episodes.
    session: Transitions,
    /// Environment steps of the finished episodes since Q was last retrained (`iteration_complete`).
    steps_since: usize,
    /// The session's seed (the operator's, in a study): each update draws its batches from it.
    seed: u64,
    device: Device,
    learning: SessionLearning,
}

impl OnlineQ {
    /// Learning from `prepared` onwards, `q` being the prepared Q. The preparation keeps no
    /// target networks, so they start as a copy of Q (after its 12500 steps at tau = 0.005 the
    /// two are close).
    pub fn new(config: &ExperimentConfig, q: &TwinQ, prepared: Transitions, device: &Device) -> Self {
        let learning = SessionLearning { q_update_steps: config.thriftydagger.q_update_steps, prepared_transitions: prepared.len, ..Default::default() };
        Self { config: config.clone(), target: q.clone(), prepared, session: Transitions::default(), steps_since: 0, seed: config.fleet.seed, device: device.clone(), learning }
    }

    /// Adds an episode's rows (`decisions` decisions long); retrains `q` on all rows so far
    /// from fresh networks once an iteration's steps are complete. Whether it retrained.
    fn update(&mut self, q: &mut TwinQ, rows: &Transitions, decisions: usize) -> Result<bool, Error> {
        self.session.extend(rows);
        let (every, per_decision) = (self.config.thriftydagger.retrain_every_steps, self.config.model.action_repeat);
        if !iteration_complete(&mut self.steps_since, decisions, per_decision, every) {
            return Ok(false);
        }
        let seed = self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(self.learning.q_updates as u64 + 1);
        let fresh = seed ^ 0x0f4e_54a1;
        let steps = self.config.thriftydagger.q_update_steps;
        let u = train::update_q(&self.config, q, &self.target, &[&self.prepared, &self.session], steps, seed, Some(fresh), &self.device)?;
        (*q, self.target) = (u.q, u.target);
        self.learning.q_updates += 1;
        self.learning.session_transitions = self.session.len;
        self.learning.last_loss = u.final_loss.is_finite().then_some(u.final_loss);
        Ok(true)
    }
}

/// Counts an ended episode of `decisions` decisions, `per_decision` control steps each, into
/// `steps_since`: whether the iteration of `every` environment steps is complete (and the count
/// starts again). The agent sees episodes at its decision rate (`ActionRepeat`), while the
/// iteration is ThriftyDAgger's, in environment steps; an episode's last decision may be short
/// of `per_decision` steps, which shifts an iteration's end by less than one decision.
fn iteration_complete(steps_since: &mut usize, decisions: usize, per_decision: usize, every: usize) -> bool {
    *steps_since += decisions * per_decision;
    let complete = *steps_since >= every;
    if complete {
        *steps_since = 0;
    }
    complete
}

pub struct ThriftyDagger {
    policy: Arc<AssistivePolicy>,
    q: TwinQ,
    pub rules: ThriftyRules,
    skills: SkillRunner,
    /// Learns Q between episodes; without it Q stays as prepared.
    online: Option<OnlineQ>,
    /// Each state in `rules`' seen ones: the observation and the policy's action there, to
    /// re-score its risk after Q changes.
    seen: Vec<(Vec<f32>, Vec<f32>)>,
}

impl ThriftyDagger {
    pub fn new(policy: Arc<AssistivePolicy>, q: TwinQ, rules: ThriftyRules) -> Self {
        let skills = SkillRunner::new(policy.skill_horizon, false);
        Self { policy, q, rules, skills, online: None, seen: vec![] }
    }

    /// Retrains Q after every episode, as ThriftyDAgger does.
    pub fn learning(mut self, online: OnlineQ) -> Self {
        self.online = Some(online);
        self
    }

    /// The risk of every state seen so far under the current Q.
    fn rescore(&mut self) {
        let mut risks = Vec::with_capacity(self.seen.len());
        for chunk in self.seen.chunks(256) {
            let (obs, act): (Vec<&[f32]>, Vec<&[f32]>) = chunk.iter().map(|(o, a)| (o.as_slice(), a.as_slice())).unzip();
            risks.extend(risk(&self.policy, &self.q, &obs, &act));
        }
        self.rules.rescore_risk(&risks);
    }
}

impl Agent for ThriftyDagger {
    fn method(&self) -> Method {
        Method::Thriftydagger
    }

    /// Called when an episode starts and when the robot has taken control back.
    fn restart(&mut self, robot: usize) {
        self.skills.clear(robot);
    }

    /// Keeps the episode's rows and, once an iteration is complete, retrains Q (if learning) and
    /// re-scores the risk of the states seen; then recomputes the thresholds from them.
    fn episode_ended(&mut self, _robot: usize, episode: &Episode) -> Result<(), Error> {
        if let Some(online) = self.online.as_mut() {
            let start = Instant::now();
            let rows = session_transitions(&self.policy, episode);
            if online.update(&mut self.q, &rows, episode.frames.len())? {
                self.rescore();
                let seconds = start.elapsed().as_secs_f64();
                let l = &mut self.online.as_mut().expect("learning").learning;
                l.q_update_seconds += seconds;
                l.q_update_max_seconds = l.q_update_max_seconds.max(seconds);
            }
        }
        self.rules.episode_ended();
        Ok(())
    }

    fn session_learning(&self) -> Option<SessionLearning> {
        self.online.as_ref().map(|o| o.learning.clone())
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        let (policy, q, rules, seen) = (&self.policy, &self.q, &mut self.rules, &mut self.seen);
        self.skills.decide(policy, robots, |obs| {
            let (novelty, proposals) = propose(policy, obs);
            let actions: Vec<&[f32]> = proposals.iter().map(|p| p.action.as_slice()).collect();
            let risks = risk(policy, q, obs, &actions);
            proposals
                .into_iter()
                .zip(novelty.into_iter().zip(risks))
                .zip(obs)
                .map(|((Proposal { goal, latent, action }, (n, r)), o)| {
                    rules.observe(n, r);
                    seen.push((o.to_vec(), action.clone()));
                    let ask = rules.switch_to_human(n, r);
                    Boundary { goal, latent, action, task_uncertainty: None, policy_uncertainty: Some(n), ask }
                })
                .collect()
        })
    }

    fn robot_gated_handback(&self) -> bool {
        true
    }

    fn takes_back(&mut self, _robot: usize, observation: &[f32], operator_action: &[f32]) -> Option<bool> {
        let (_, proposals) = propose(&self.policy, &[observation]);
        let action = proposals[0].action.as_slice();
        let r = risk(&self.policy, &self.q, &[observation], &[action])[0];
        Some(self.rules.switch_back(discrepancy(&self.policy, action, operator_action), r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rules() -> ThriftyRules {
        let prep = ThriftyPreparation {
            fingerprint: String::new(),
            target_rate: 0.1,
            rollouts: 0,
            rollout_successes: 0,
            d_pre_transitions: 0,
            rollout_transitions: 0,
            switch_back_discrepancy: 0.5,
            discrepancy_states: 0,
            initial_novelty: 1.0,
            held_out_states: 0,
            rollout_workers: 0,
            rollout_seconds: 0.0,
            targets_seconds: 0.0,
        };
        ThriftyRules::new(&prep, &ThriftyConfig { target_rate: 0.1, initial_risk: 0.52, initial_handback_risk: 0.505, min_states: 25, retrain_every_steps: 1, q_update_steps: 1 })
    }

    #[test]
    fn an_iteration_counts_environment_steps_not_decisions() {
        // The kitchen's: decisions of 5 control steps, an iteration of 2000 steps.
        let mut since = 0;
        assert!(!iteration_complete(&mut since, 399, 5, 2000), "1995 steps");
        assert!(iteration_complete(&mut since, 1, 5, 2000), "2000 steps");
        assert_eq!(since, 0);
        // Counted in decisions, the kitchen's 15-minute session (1800 decisions) never retrained.
        assert!(iteration_complete(&mut since, 1800, 1, 1800) && !iteration_complete(&mut since, 1800, 1, 2000));
    }

    #[test]
    fn switches_to_the_operator_on_novelty_first_then_on_risk() {
        let r = rules();
        // A hand-made trajectory of (novelty, risk) the robot meets.
        let trajectory = [(0.2, 0.1), (0.9, 0.5), (1.5, 0.1), (1.5, 0.9), (0.5, 0.6), (f32::NAN, 0.1)];
        let asks: Vec<_> = trajectory.iter().map(|&(n, k)| r.switch_to_human(n, k)).collect();
        assert_eq!(asks, vec![None, None, Some(RequestReason::UnseenState), Some(RequestReason::UnseenState), Some(RequestReason::Risk), Some(RequestReason::UnseenState)]);
    }

    #[test]
    fn switches_back_when_the_actions_agree_and_the_risk_is_below_its_median_threshold() {
        let r = rules();
        // (discrepancy, risk) while the operator drives: close but risky, safe but apart, both.
        let trajectory = [(0.1, 0.6), (0.8, 0.1), (0.4, 0.5), (0.5, 0.1)];
        let back: Vec<bool> = trajectory.iter().map(|&(d, k)| r.switch_back(d, k)).collect();
        assert_eq!(back, vec![false, false, true, false], "at the threshold is not below it");
        // No novelty condition: a novel state does not stop the hand-back (ThriftyDAgger's rule).
        assert!(r.switch_back(0.1, 0.2));
    }

    #[test]
    fn thresholds_are_recomputed_after_each_episode_from_the_states_seen_so_far() {
        let mut r = rules();
        for i in 0..20 {
            r.observe(i as f32 * 0.1, 0.01 * i as f32);
        }
        r.episode_ended();
        assert_eq!((r.novelty, r.risk, r.updates), (1.0, 0.52, 0), "too few states: the initial values stay");
        for i in 20..100 {
            r.observe(i as f32 * 0.1, 0.01 * i as f32);
        }
        r.episode_ended();
        // 100 states, alpha 0.1: the values at index 90 and the median at index 50.
        assert_eq!(r.updates, 1);
        assert!((r.novelty - 9.0).abs() < 1e-5 && (r.risk - 0.9).abs() < 1e-5 && (r.handback_risk - 0.5).abs() < 1e-5, "{r}");
        // Each episode adds to what was seen: the quantiles move with the whole session.
        for _ in 0..100 {
            r.observe(0.0, 0.0);
        }
        r.episode_ended();
        assert_eq!(r.updates, 2);
        assert!((r.novelty - 8.0).abs() < 1e-5 && (r.handback_risk - 0.0).abs() < 1e-6, "{r}");
    }

    #[test]
    fn the_risk_thresholds_come_from_the_retrained_q() {
        let mut r = rules();
        for i in 0..100 {
            r.observe(0.0, 0.01 * i as f32);
        }
        // A retrained Q doubles every risk the session's states had.
        let rescored: Vec<f32> = (0..100).map(|i| 0.02 * i as f32).collect();
        r.rescore_risk(&rescored);
        r.episode_ended();
        assert!((r.risk - 1.8).abs() < 1e-5 && (r.handback_risk - 1.0).abs() < 1e-5, "{r}");
    }
}
