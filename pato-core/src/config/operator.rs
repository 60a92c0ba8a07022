//! `[operator]`: the simulated operator's constants.

use serde::{Deserialize, Serialize};

/// Which waiting robot the operator serves first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AttendRule {
    /// The oldest open request first (first come, first served).
    #[default]
    OldestRequest,
    /// The newest request first (the notification just seen).
    NewestRequest,
}

/// How the simulated operator corrects a robot it sees pursuing the wrong task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WrongBranchCorrection {
    /// Take over and teleoperate from where the robot left the scene (pick the block up again,
    /// take the food out again), then on to the intended task.
    #[default]
    Undo,
    /// Take over, reset the scene (`operator.reset_seconds`, then the scene's
    /// `fleet.reset_seconds`), and demonstrate the intended branch in the new episode.
    Reset,
}

/// The simulated operator. Times are simulated seconds; reaction and side-task times are
/// log-normal with the given median and log-space spread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Median time from a request to the operator starting to respond.
    pub reaction_seconds: f64,
    pub reaction_spread: f64,
    /// Extra time to move to another robot's console.
    pub switch_seconds: f64,
    /// Std of the operator's action noise, as a fraction of the action bound.
    pub teleop_noise: f32,
    /// The operator's commanded motion as a fraction of the scripted expert's.
    pub teleop_speed: f32,
    /// The operator hands back after this many steps past the decision point or unseen part.
    pub handback_steps: usize,
    /// After handing back, the operator watches that robot this long before a side task.
    pub watch_seconds: f64,
    /// Time for a watching operator to notice a robot pursuing the wrong subtask.
    pub detection_seconds: f64,
    /// After each side task, a look at the next robot working on its own (longer if it is off
    /// course, until the operator has noticed).
    pub glance_seconds: f64,
    /// Median time to answer one side-task item (one string of the paper's odd-character game).
    pub side_task_seconds: f64,
    pub side_task_spread: f64,
    /// Items answered in a row before the operator switches back to the robot view to look
    /// (requests and wrong branches show only there).
    pub side_task_items_per_look: usize,
    /// Time to switch the screen between the robot view and the side task (a button press).
    pub view_switch_seconds: f64,
    /// The operator's own time to reset a robot's scene, before the scene settles.
    pub reset_seconds: f64,
    /// Undo a wrong branch by teleoperation, or reset the scene.
    pub wrong_branch_correction: WrongBranchCorrection,
    /// With `wrong_branch_correction = "reset"`: the subtasks in which a robot seen going wrong
    /// is not reset but taken over and driven to the intended branch from where it is (the
    /// object still in its hand: carrying it elsewhere undoes nothing). Empty: always reset.
    pub redirect_subtasks: Vec<String>,
    pub attend: AttendRule,
    /// Whether the operator has a side task (the kitchen study's odd-character game). Without
    /// one (the paper's multi-robot study) it stays in the robot view when it has nothing to do.
    pub side_task: bool,
    /// The chance that an operator who has seen robots go wrong in a situation (a choice, a
    /// transition) takes a robot over as it reaches that situation, before it commits there;
    /// drawn once each time a robot reaches it while the operator is looking.
    pub preempt_probability: f64,
    /// A robot on its own whose labelled subtask has not changed, and whose end effector has
    /// stayed within `stall_distance` metres, for `stall_seconds` is taken over, as a person
    /// who sees it stuck would, instead of left to the step cap.
    pub stall_seconds: f64,
    pub stall_distance: f64,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            reaction_seconds: 1.0,
            reaction_spread: 0.3,
            switch_seconds: 1.0,
            teleop_noise: 0.2,
            teleop_speed: 0.7,
            handback_steps: 5,
            watch_seconds: 2.0,
            detection_seconds: 1.0,
            glance_seconds: 1.0,
            side_task_seconds: 2.5,
            side_task_spread: 0.3,
            side_task_items_per_look: 2,
            view_switch_seconds: 0.5,
            reset_seconds: 3.0,
            wrong_branch_correction: WrongBranchCorrection::Undo,
            redirect_subtasks: vec![],
            attend: AttendRule::OldestRequest,
            side_task: true,
            preempt_probability: 0.5,
            stall_seconds: 10.0,
            stall_distance: 0.02,
        }
    }
}

impl OperatorConfig {
    /// The constants a study may scale (sensitivity variants, per-operator differences).
    pub const SCALABLE: [&'static str; 11] = [
        "reaction_seconds",
        "switch_seconds",
        "side_task_seconds",
        "detection_seconds",
        "watch_seconds",
        "glance_seconds",
        "view_switch_seconds",
        "reset_seconds",
        "preempt_probability",
        "stall_seconds",
        "stall_distance",
    ];

    /// A copy with the constant `key` multiplied by `factor` (a probability capped at 1);
    /// `None` for another key.
    pub fn scaled(&self, key: &str, factor: f64) -> Option<Self> {
        let mut o = self.clone();
        if key == "preempt_probability" {
            o.preempt_probability = (o.preempt_probability * factor).min(1.0);
            return Some(o);
        }
        let v = match key {
            "stall_seconds" => &mut o.stall_seconds,
            "stall_distance" => &mut o.stall_distance,
            "reaction_seconds" => &mut o.reaction_seconds,
            "switch_seconds" => &mut o.switch_seconds,
            "side_task_seconds" => &mut o.side_task_seconds,
            "detection_seconds" => &mut o.detection_seconds,
            "watch_seconds" => &mut o.watch_seconds,
            "glance_seconds" => &mut o.glance_seconds,
            "view_switch_seconds" => &mut o.view_switch_seconds,
            "reset_seconds" => &mut o.reset_seconds,
            _ => return None,
        };
        *v *= factor;
        Some(o)
    }
}
