//! The "PATO w/o hierarchy" ablation: the flat-policy ensemble acts every step (ensemble-mean
//! action) and the gate asks on its signals (`assist::FlatPolicy`), with the thresholds
//! `pato-train calibrate` chose for it by PATO's rule on PATO's calibration trajectories.

use burn::prelude::*;

use super::{Agent, AgentDecision, RequestReason};
use crate::Error;
use crate::assist::{FlatPolicy, FlatSignals, Gate};
use crate::config::{ExperimentConfig, Method};

pub struct PatoFlat {
    policy: FlatPolicy,
    gate: Gate,
}

impl PatoFlat {
    /// Loads the flat ensemble of the run folder; `gate` holds its calibrated thresholds.
    pub fn load(config: &ExperimentConfig, gate: Gate, device: &Device) -> Result<Self, Error> {
        Ok(Self { policy: FlatPolicy::load(config, device)?, gate })
    }
}

impl Agent for PatoFlat {
    fn method(&self) -> Method {
        Method::PatoFlat
    }

    fn restart(&mut self, _robot: usize) {}

    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<super::HandbackCheck>> {
        let observations: Vec<&[f32]> = robots.iter().map(|r| r.1).collect();
        let gate = self.gate;
        self.policy
            .signals(&observations)
            .into_iter()
            .map(|s| Some(super::HandbackCheck { task_uncertainty: Some(s.task_uncertainty), policy_uncertainty: Some(s.policy_uncertainty), accepted: gate.decide(s.policy_uncertainty, s.task_uncertainty, false).assist }))
            .collect()
    }

    fn resume(&mut self, _robot: usize, observation: &[f32]) -> bool {
        let s = self.policy.signals(&[observation]).swap_remove(0);
        self.gate.decide(s.policy_uncertainty, s.task_uncertainty, false).assist
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        debug_assert!(robots.iter().all(|r| r.1.len() == self.policy.norm.observation_mean.len()));
        let obs: Vec<&[f32]> = robots.iter().map(|r| r.1).collect();
        let gate = self.gate;
        self.policy
            .signals(&obs)
            .into_iter()
            .map(|FlatSignals { action, task_uncertainty: tu, policy_uncertainty: pu }| {
                debug_assert_eq!(action.len(), self.policy.action_size);
                let d = gate.decide(pu, tu, false);
                match (d.unseen_state, d.uncertain_task) {
                    (true, _) => AgentDecision::ask(RequestReason::UnseenState, Some(tu), Some(pu)),
                    (false, true) => AgentDecision::ask(RequestReason::UncertainTask, Some(tu), Some(pu)),
                    _ => AgentDecision::act(action, Some(tu), Some(pu)),
                }
            })
            .collect()
    }
}
