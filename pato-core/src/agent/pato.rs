//! PATO: the hierarchical policy follows a sampled subgoal for L steps and, at every skill
//! boundary, the gate hands control to the operator if either uncertainty is above its threshold.

use std::sync::Arc;

use super::skill_runner::{Boundary, SkillRunner};
use super::{Agent, AgentDecision, RequestReason};
use crate::assist::{AskReason, AutoTune, Gate, SignalSchedule};
use crate::assistive_policy::AssistivePolicy;
use crate::config::Method;

pub struct Pato {
    policy: Arc<AssistivePolicy>,
    gate: Gate,
    samples: usize,
    skills: SkillRunner,
    /// `[gate] hysteresis`: the share of each threshold below which a held robot takes control
    /// back (1: at the thresholds).
    handback_share: f32,
    /// `[gate] auto_tune`: the rates to hold and the boundaries seen, and the calibrated
    /// thresholds a rate of 0 keeps.
    tuning: Option<AutoTune>,
    calibrated: Option<Gate>,
}

impl Pato {
    pub fn new(policy: Arc<AssistivePolicy>, gate: Gate, samples: usize, schedule: SignalSchedule) -> Self {
        let skills = SkillRunner::new(policy.skill_horizon, schedule == SignalSchedule::EveryStep);
        Self { policy, gate, samples, skills, handback_share: 1.0, tuning: None, calibrated: None }
    }

    /// Control returns to a held robot only below `share` of each threshold.
    pub fn with_hysteresis(mut self, share: f32) -> Self {
        self.handback_share = share;
        self
    }

    /// The thresholds follow the session's boundaries to hold `tuning`'s rates.
    pub fn auto_tuned(mut self, tuning: AutoTune) -> Self {
        self.tuning = Some(tuning);
        self.calibrated = Some(self.gate);
        self
    }

    /// The gate a hand-back is checked against.
    fn handback_gate(&self) -> Gate {
        Gate { gamma: self.gate.gamma * self.handback_share, omega: self.gate.omega * self.handback_share }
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
        let (policy, gate, samples, tuning) = (&self.policy, self.gate, self.samples, &mut self.tuning);
        self.skills.decide(policy, robots, |obs| {
            let found = boundaries(policy, gate, samples, obs);
            if let Some(t) = tuning.as_mut() {
                for b in &found {
                    t.record(b.policy_uncertainty.unwrap_or(f32::NAN), b.task_uncertainty.unwrap_or(f32::NAN));
                }
            }
            found
        })
    }

    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<super::HandbackCheck>> {
        let observations: Vec<&[f32]> = robots.iter().map(|r| r.1).collect();
        boundaries(&self.policy, self.handback_gate(), self.samples, &observations)
            .into_iter()
            .map(|b| Some(super::HandbackCheck { task_uncertainty: b.task_uncertainty, policy_uncertainty: b.policy_uncertainty, accepted: b.ask.is_none() }))
            .collect()
    }

    fn episode_ended(&mut self, _robot: usize, _episode: &crate::data::Episode) -> Result<(), crate::Error> {
        // ThriftyDAgger recomputes its thresholds after every episode; so does the tuned gate.
        if let Some((tuning, calibrated)) = self.tuning.as_ref().zip(self.calibrated)
            && let Some(g) = tuning.thresholds(calibrated)
        {
            self.gate = g;
        }
        Ok(())
    }

    fn tuned_thresholds(&self) -> Option<(Gate, usize)> {
        self.tuning.as_ref().map(|t| (self.gate, t.boundaries()))
    }

    fn resume(&mut self, robot: usize, observation: &[f32]) -> bool {
        let b = boundaries(&self.policy, self.handback_gate(), self.samples, &[observation]).swap_remove(0);
        let ready = b.ask.is_none();
        if ready {
            // The robot's next action will be one closed-loop step toward this subgoal.
            self.skills.begin(robot, b);
        }
        ready
    }
}
