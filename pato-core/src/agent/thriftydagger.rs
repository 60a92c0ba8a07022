//! ThriftyDAgger++ (the paper's baseline: ThriftyDAgger with our hierarchical policy), with
//! ThriftyDAgger's own rules (Hoque et al. 2021):
//! - switch to the operator when the state is novel (ensemble action variance above its
//!   threshold) or, if not novel, risky (1 - min Q above its threshold);
//! - switch back when the operator's action and the policy's are within the mean training
//!   discrepancy and the risk of the policy's action is below its median-based threshold;
//! - after every episode, both switch-to thresholds become the (1 - alpha) quantiles and the
//!   switch-back risk the median of the novelty and risk at the states the robot drove so far
//!   in the session (all robots), once there are more than `min_states` of them.
//! The signals are taken where the hierarchical policy decides, at its skill boundaries. It
//! has no task uncertainty, so at a decision point it picks a branch.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::skill_runner::{Boundary, SkillRunner};
use super::{Agent, AgentDecision, RequestReason};
use crate::assist::thrifty::{Proposal, ThriftyPreparation, discrepancy, median, propose, risk, upper_quantile};
use crate::assistive_policy::AssistivePolicy;
use crate::config::{Method, ThriftyConfig};
use crate::model::TwinQ;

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

pub struct ThriftyDagger {
    policy: Arc<AssistivePolicy>,
    q: TwinQ,
    pub rules: ThriftyRules,
    skills: SkillRunner,
    /// Per robot: it took control back, so its next restart is not a new episode.
    taking_back: Vec<bool>,
    /// Per robot: an episode has started (the next start ends it).
    started: Vec<bool>,
}

impl ThriftyDagger {
    pub fn new(policy: Arc<AssistivePolicy>, q: TwinQ, rules: ThriftyRules) -> Self {
        let skills = SkillRunner::new(policy.skill_horizon, false);
        Self { policy, q, rules, skills, taking_back: vec![], started: vec![] }
    }

    fn flags(&mut self, robot: usize) {
        if self.started.len() <= robot {
            self.started.resize(robot + 1, false);
            self.taking_back.resize(robot + 1, false);
        }
    }
}

impl Agent for ThriftyDagger {
    fn method(&self) -> Method {
        Method::Thriftydagger
    }

    /// Called when an episode starts and when the robot has taken control back; the first
    /// kind ends the robot's previous episode.
    fn restart(&mut self, robot: usize) {
        self.flags(robot);
        let took_back = std::mem::take(&mut self.taking_back[robot]);
        if !took_back && std::mem::replace(&mut self.started[robot], true) {
            self.rules.episode_ended();
        }
        self.skills.clear(robot);
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        let (policy, q, rules) = (&self.policy, &self.q, &mut self.rules);
        self.skills.decide(policy, robots, |obs| {
            let (novelty, proposals) = propose(policy, obs);
            let actions: Vec<&[f32]> = proposals.iter().map(|p| p.action.as_slice()).collect();
            let risks = risk(policy, q, obs, &actions);
            proposals
                .into_iter()
                .zip(novelty.into_iter().zip(risks))
                .map(|(Proposal { goal, latent, action }, (n, r))| {
                    rules.observe(n, r);
                    let ask = rules.switch_to_human(n, r);
                    Boundary { goal, latent, action, task_uncertainty: None, policy_uncertainty: Some(n), ask }
                })
                .collect()
        })
    }

    fn robot_gated_handback(&self) -> bool {
        true
    }

    fn takes_back(&mut self, robot: usize, observation: &[f32], operator_action: &[f32]) -> Option<bool> {
        let (_, proposals) = propose(&self.policy, &[observation]);
        let action = proposals[0].action.as_slice();
        let r = risk(&self.policy, &self.q, &[observation], &[action])[0];
        let back = self.rules.switch_back(discrepancy(&self.policy, action, operator_action), r);
        self.flags(robot);
        self.taking_back[robot] = back;
        Some(back)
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
        };
        ThriftyRules::new(&prep, &ThriftyConfig { target_rate: 0.1, initial_risk: 0.52, initial_handback_risk: 0.505, min_states: 25 })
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
}
