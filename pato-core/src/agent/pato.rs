//! PATO: the hierarchical policy follows a sampled subgoal for L steps and, at every skill
//! boundary, the gate hands control to the operator if either uncertainty is above its threshold.

use std::sync::Arc;

use super::skill_runner::{Boundary, SkillRunner};
use super::{Agent, AgentDecision, RequestReason};
use crate::assist::{AskReason, Gate, SignalSchedule};
use crate::assistive_policy::AssistivePolicy;
use crate::config::Method;

pub struct Pato {
    policy: Arc<AssistivePolicy>,
    gate: Gate,
    samples: usize,
    skills: SkillRunner,
}

impl Pato {
    pub fn new(policy: Arc<AssistivePolicy>, gate: Gate, samples: usize, schedule: SignalSchedule) -> Self {
        let skills = SkillRunner::new(policy.skill_horizon, schedule == SignalSchedule::EveryStep);
        Self { policy, gate, samples, skills }
    }
}

/// The gate at a skill boundary, for a batch of states.
fn boundaries(policy: &AssistivePolicy, gate: Gate, samples: usize, observations: &[&[f32]]) -> Vec<Boundary> {
    policy
        .signals_batch(observations, samples)
        .into_iter()
        .map(|s| {
            let d = gate.decide(s.policy_uncertainty, s.task_uncertainty, false);
            let ask = d.reason.map(|r| match r {
                AskReason::UnseenState => RequestReason::UnseenState,
                AskReason::UncertainTask => RequestReason::UncertainTask,
                AskReason::Override => unreachable!("no override passed to the gate"),
            });
            let action = s.plans.mean_actions().swap_remove(0);
            Boundary { goal: s.subgoal, latent: s.latent, action, task_uncertainty: Some(s.task_uncertainty), policy_uncertainty: Some(s.policy_uncertainty), ask }
        })
        .collect()
}

impl Agent for Pato {
    fn method(&self) -> Method {
        Method::Pato
    }

    fn restart(&mut self, robot: usize) {
        self.skills.clear(robot);
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        let (policy, gate, samples) = (&self.policy, self.gate, self.samples);
        self.skills.decide(policy, robots, |obs| boundaries(policy, gate, samples, obs))
    }

    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<super::HandbackCheck>> {
        let observations: Vec<&[f32]> = robots.iter().map(|r| r.1).collect();
        boundaries(&self.policy, self.gate, self.samples, &observations)
            .into_iter()
            .map(|b| Some(super::HandbackCheck { task_uncertainty: b.task_uncertainty, policy_uncertainty: b.policy_uncertainty, accepted: b.ask.is_none() }))
            .collect()
    }

    fn resume(&mut self, robot: usize, observation: &[f32]) -> bool {
        let b = boundaries(&self.policy, self.gate, self.samples, &[observation]).swap_remove(0);
        let ready = b.ask.is_none();
        if ready {
            // The robot's next action will be one closed-loop step toward this subgoal.
            self.skills.begin(robot, b);
        }
        ready
    }
}
