//! One robot of a session: its simulator, its state in the fleet and its current episode.

use crate::bridge::Transition;
use crate::data::Frame;
use crate::fleet::{Event, EventKind, RobotStatus};

pub(super) struct Robot<W> {
    pub(super) worker: W,
    pub(super) status: RobotStatus,
    pub(super) transition: Option<Transition>,
    /// Episodes started so far; the current one is `episodes - 1`.
    pub(super) episodes: usize,
    pub(super) episode_start: f64,
    pub(super) reset_until: f64,
    pub(super) frames: Vec<Frame>,
    pub(super) intended: String,
    pub(super) seed: u64,
    /// While teleoperated: the request's reason, or `override`.
    pub(super) control_reason: Option<String>,
    /// A decision point was passed since the episode last narrowed to a branch.
    pub(super) decision_pending: bool,
    pub(super) wrong_logged: bool,
    /// The scene satisfied another task than the intended one in this episode.
    pub(super) wrong_task: bool,
    /// The operator reset the scene: the next episode is the same task again.
    pub(super) repeat_task: bool,
    pub(super) successes: usize,
}

impl<W> Robot<W> {
    /// A robot waiting for its first reset.
    pub(super) fn new(worker: W) -> Self {
        Self {
            worker,
            status: RobotStatus::Resetting,
            transition: None,
            episodes: 0,
            episode_start: 0.0,
            reset_until: 0.0,
            frames: vec![],
            intended: String::new(),
            seed: 0,
            control_reason: None,
            decision_pending: false,
            wrong_logged: false,
            wrong_task: false,
            repeat_task: false,
            successes: 0,
        }
    }

    /// The scene has reset at `now` into `first`: a new episode starts, driven by the robot.
    pub(super) fn begin_episode(&mut self, now: f64, first: Transition) {
        self.transition = Some(first);
        self.episodes += 1;
        self.episode_start = now;
        self.frames.clear();
        self.status = RobotStatus::Autonomous;
        self.control_reason = None;
        self.decision_pending = false;
        self.wrong_logged = false;
        self.wrong_task = false;
    }

    /// In an episode, whoever drives.
    pub(super) fn in_episode(&self) -> bool {
        matches!(self.status, RobotStatus::Autonomous | RobotStatus::Waiting | RobotStatus::Teleoperated)
    }

    pub(super) fn state(&self) -> &Transition {
        self.transition.as_ref().expect("a running robot has a state")
    }

    pub(super) fn episode(&self) -> usize {
        self.episodes.saturating_sub(1)
    }

    pub(super) fn step(&self) -> usize {
        self.transition.as_ref().map_or(0, |t| t.step)
    }

    pub(super) fn event(&self, time: f64, kind: EventKind, index: usize) -> Event {
        Event::new(time, kind).robot(index, self.episode(), self.step())
    }
}
