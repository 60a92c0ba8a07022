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
    /// The simulator's joint positions in this state, where its worker sends them: what the
    /// dataset's camera frames are rendered from when it records cameras. Not stored itself,
    /// so a frame read back has none.
    pub pose: Option<Vec<f64>>,
}

impl Frame {
    /// A demonstration's step with no PATO labels (no decision point, seen, no operator or gate):
    /// what a dataset without the simulator's labels holds. `last` ends the episode in success.
    pub fn demonstration(observation: Vec<f32>, action: Vec<f32>, subtask: String, last: bool) -> Self {
        Self {
            observation,
            action,
            subtask,
            decision_point: false,
            unseen: false,
            intervention: false,
            task_uncertainty: None,
            policy_uncertainty: None,
            gate_reason: None,
            done: last,
            success: last,
            pose: None,
        }
    }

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
            pose: state.pose.take(),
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

    /// The episode as a policy deciding every `k` control steps sees it (`[model]
    /// action_repeat`): every `k`-th frame, with the first `continuous` action dimensions (motion
    /// deltas) summed over its `k` steps and the rest (the gripper) as commanded on the last of
    /// them. The labels are those of the state decided in; `done` and `success` those of the
    /// last step. A short last group covers what remains. `k = 1` is the episode itself.
    pub fn at_decision_rate(&self, k: usize, continuous: usize) -> Episode {
        assert!(k >= 1, "a decision spans at least one step");
        let frames = self
            .frames
            .chunks(k)
            .map(|group| {
                let (first, last) = (&group[0], &group[group.len() - 1]);
                let mut frame = first.clone();
                for (j, a) in frame.action.iter_mut().enumerate() {
                    *a = if j < continuous { group.iter().map(|f| f.action[j]).sum() } else { last.action[j] };
                }
                (frame.done, frame.success) = (last.done, last.success);
                frame
            })
            .collect();
        Episode { task: self.task.clone(), seed: self.seed, success: self.success, frames }
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t: usize, action: [f32; 2], done: bool) -> Frame {
        Frame { decision_point: t == 3, ..Frame::demonstration(vec![t as f32], action.to_vec(), format!("s{t}"), done) }
    }

    #[test]
    fn a_decision_sums_the_motion_of_its_steps_and_keeps_the_last_gripper_command() {
        let grips = [-1.0, -1.0, 1.0, 1.0, 1.0];
        let frames = (0..5).map(|t| frame(t, [0.5 * t as f32, grips[t]], t == 4)).collect();
        let e = Episode { task: "stack_left".into(), seed: Some(7), success: true, frames };
        let d = e.at_decision_rate(2, 1);
        assert_eq!(d.frames.len(), 3, "5 steps in decisions of 2: the last covers one");
        assert_eq!(d.frames.iter().map(|f| f.observation[0]).collect::<Vec<_>>(), [0.0, 2.0, 4.0], "the states decided in");
        assert_eq!(d.frames.iter().map(|f| f.action[0]).collect::<Vec<_>>(), [0.5, 2.5, 2.0], "0+0.5, 1+1.5, 2");
        assert_eq!(d.frames.iter().map(|f| f.action[1]).collect::<Vec<_>>(), [-1.0, 1.0, 1.0], "the gripper as on each group's last step");
        assert_eq!(d.frames.iter().map(|f| f.subtask.as_str()).collect::<Vec<_>>(), ["s0", "s2", "s4"]);
        assert_eq!(d.frames.iter().map(|f| f.done).collect::<Vec<_>>(), [false, false, true]);
        assert!(!d.frames[1].decision_point, "the state decided in is step 2's, not step 3's");
        assert_eq!((d.task.as_str(), d.seed, d.success), ("stack_left", Some(7), true));
        assert_eq!(e.at_decision_rate(1, 1), e, "one step per decision is the episode itself");
    }
}
