//! Episodes in memory: what a robot saw and did, frame by frame.

/// One control step: the state, the action taken in it, and PATO's per-step labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub observation: Vec<f32>,
    pub action: Vec<f32>,
    /// The environment's subtask label for this state.
    pub subtask: String,
    /// Whether this state is one where the tasks in D_pre branch.
    pub decision_point: bool,
    /// Whether this state belongs to a transition D_pre never shows (or was perturbed off it).
    pub unseen: bool,
    /// True when the operator produced the action, false when the policy (or scripted expert
    /// generating D_pre) did.
    pub intervention: bool,
    /// Task uncertainty at this step, when an assistive policy computed one.
    pub task_uncertainty: Option<f32>,
    /// Policy uncertainty at this step, when an assistive policy computed one.
    pub policy_uncertainty: Option<f32>,
    /// Why the assist gate handed this step to the operator (`uncertain_task`, `unseen_state`,
    /// `override`, ...); `None` where the policy acted or no gate ran.
    pub gate_reason: Option<String>,
    /// The episode ended after this action.
    pub done: bool,
    /// The task was achieved after this action.
    pub success: bool,
}

impl Frame {
    /// The step from `state` by `action` to `next`, with `state`'s observation and labels (taken
    /// out of it) and no operator or gate involved.
    pub fn step(state: &mut crate::bridge::Transition, action: Vec<f32>, next: &crate::bridge::Transition) -> Self {
        Self {
            observation: std::mem::take(&mut state.observation),
            action,
            subtask: std::mem::take(&mut state.subtask),
            decision_point: state.decision_point,
            unseen: state.unseen,
            intervention: false,
            task_uncertainty: None,
            policy_uncertainty: None,
            gate_reason: None,
            done: next.done,
            success: next.success,
        }
    }
}

/// A whole episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The task the episode was recorded for (one of the environment's tasks).
    pub task: String,
    /// The reset seed, when the episode came from a seeded reset.
    pub seed: Option<u64>,
    /// Whether the episode ended in success of `task`.
    pub success: bool,
    pub frames: Vec<Frame>,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}
