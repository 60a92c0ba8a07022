//! Unassisted teleoperation: no policy. Every robot asks from the start of its episode and is
//! driven by the operator until the episode ends; a robot nobody drives stands still.

use super::{Agent, AgentDecision, RequestReason};
use crate::config::Method;

#[derive(Debug, Default)]
pub struct Unassisted;

impl Agent for Unassisted {
    fn method(&self) -> Method {
        Method::Unassisted
    }

    fn restart(&mut self, _robot: usize) {}

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        robots.iter().map(|_| AgentDecision::ask(RequestReason::Teleoperation, None, None)).collect()
    }

    fn accepts_handback(&self) -> bool {
        false
    }
}
