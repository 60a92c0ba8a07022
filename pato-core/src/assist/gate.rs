//! The assist gate: the robot keeps control only while it is sure about both the state and the
//! task, and the operator has not taken over.
//!
//! Assist = not(policy_uncertainty > gamma) and not(task_uncertainty > omega) and not(override)

use serde::{Deserialize, Serialize};

/// Why the gate hands control to the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AskReason {
    /// The operator took over (human override).
    Override,
    /// Policy uncertainty above gamma: a state the policy has not seen.
    UnseenState,
    /// Task uncertainty above omega: several tasks continue from here.
    UncertainTask,
}

impl AskReason {
    pub fn as_str(self) -> &'static str {
        match self {
            AskReason::Override => "override",
            AskReason::UnseenState => "unseen_state",
            AskReason::UncertainTask => "uncertain_task",
        }
    }
}

/// The two thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gate {
    /// gamma: policy-uncertainty threshold, (m/step)^2.
    pub gamma: f32,
    /// omega: task-uncertainty threshold, m^2.
    pub omega: f32,
}

/// One decision with every cause that fired; `reason` is the one it is counted under
/// (override first, then unseen state, then uncertain task).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub assist: bool,
    pub reason: Option<AskReason>,
    pub unseen_state: bool,
    pub uncertain_task: bool,
    pub human_override: bool,
}

impl Gate {
    pub fn decide(&self, policy_uncertainty: f32, task_uncertainty: f32, human_override: bool) -> Decision {
        // NaN compares false: a NaN signal must ask, not assist.
        let unseen_state = !(policy_uncertainty <= self.gamma);
        let uncertain_task = !(task_uncertainty <= self.omega);
        let reason = if human_override {
            Some(AskReason::Override)
        } else if unseen_state {
            Some(AskReason::UnseenState)
        } else if uncertain_task {
            Some(AskReason::UncertainTask)
        } else {
            None
        };
        Decision { assist: reason.is_none(), reason, unseen_state, uncertain_task, human_override }
    }
}

pub use crate::config::{SignalSchedule, SubgoalTracking};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_table() {
        let gate = Gate { gamma: 1.0, omega: 2.0 };
        for (policy, task, over, assist, reason) in [
            (0.5, 1.0, false, true, None),
            (1.0, 2.0, false, true, None), // at the threshold is not above it
            (1.5, 1.0, false, false, Some(AskReason::UnseenState)),
            (0.5, 2.5, false, false, Some(AskReason::UncertainTask)),
            (1.5, 2.5, false, false, Some(AskReason::UnseenState)),
            (0.5, 1.0, true, false, Some(AskReason::Override)),
            (1.5, 2.5, true, false, Some(AskReason::Override)),
            (f32::NAN, 1.0, false, false, Some(AskReason::UnseenState)),
        ] {
            let d = gate.decide(policy, task, over);
            assert_eq!((d.assist, d.reason), (assist, reason), "policy {policy}, task {task}, override {over}");
        }
        let both = gate.decide(1.5, 2.5, false);
        assert!(both.unseen_state && both.uncertain_task && !both.human_override);
    }
}
