//! The "PATO w/o uncertainty" ablation: the hierarchical policy that never asks; only the
//! operator's override stops it. One subgoal per skill (no task uncertainty is needed).

use std::sync::Arc;

use super::skill_runner::{Boundary, SkillRunner};
use super::{Agent, AgentDecision};
use crate::assistive_policy::AssistivePolicy;
use crate::config::Method;

pub struct PatoNoUncertainty {
    policy: Arc<AssistivePolicy>,
    skills: SkillRunner,
}

impl PatoNoUncertainty {
    pub fn new(policy: Arc<AssistivePolicy>) -> Self {
        let skills = SkillRunner::new(policy.skill_horizon, false);
        Self { policy, skills }
    }
}

impl Agent for PatoNoUncertainty {
    fn method(&self) -> Method {
        Method::PatoNoUncertainty
    }

    fn restart(&mut self, robot: usize) {
        self.skills.clear(robot);
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        let policy = &self.policy;
        self.skills.decide(policy, robots, |obs| {
            // The policy uncertainty comes with the plans; it is recorded, never used.
            policy
                .signals_batch(obs, 1)
                .into_iter()
                .map(|s| {
                    let action = s.plans.mean_actions().swap_remove(0);
                    Boundary { goal: s.subgoal, latent: s.latent, action, task_uncertainty: None, policy_uncertainty: Some(s.policy_uncertainty), ask: None }
                })
                .collect()
        })
    }
}
