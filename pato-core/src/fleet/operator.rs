//! The operator's side of a session: what a person at the console sees, and what they can do.
//! Two implementations: the simulated operator and a person at the web console.

use super::event_log::EventLog;
use crate::agent::RequestReason;
use crate::bridge::Transition;

/// What a robot is doing, as its status light would show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotStatus {
    /// Its scene is being reset between episodes.
    Resetting,
    /// Its policy drives it.
    Autonomous,
    /// It asked for help and holds still.
    Waiting,
    /// The operator drives it.
    Teleoperated,
    /// Its simulator failed; it is out of the session.
    Dead,
}

/// One robot as the operator sees it.
#[derive(Debug, Clone, Copy)]
pub struct RobotView<'a> {
    pub status: RobotStatus,
    /// Its episode number (0, 1, ...).
    pub episode: usize,
    /// Its latest state (with the scripted expert's action toward the intended task while it
    /// is teleoperated).
    pub transition: Option<&'a Transition>,
    /// The task the operator wants from this robot's episode.
    pub intended_task: &'a str,
    /// Whether the method lets the operator hand control back (not without a policy).
    pub accepts_handback: bool,
    /// Whether the robot decides itself when to take control back (ThriftyDAgger).
    pub takes_back_itself: bool,
}

/// An open help request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenRequest {
    pub robot: usize,
    pub since: f64,
    pub reason: RequestReason,
}

/// Everything visible at one tick.
#[derive(Debug, Clone, Copy)]
pub struct FleetView<'a> {
    /// Simulated seconds since the session started.
    pub time: f64,
    /// Seconds per control step.
    pub dt: f64,
    /// Open requests in the order they were made.
    pub requests: &'a [OpenRequest],
    pub robots: &'a [RobotView<'a>],
}

/// What the operator does at a tick.
#[derive(Debug, Clone, PartialEq)]
pub enum OperatorCommand {
    /// Take control of a robot: answering its request, or overriding it.
    TakeOver { robot: usize, overriding: bool },
    /// The action for the robot being driven.
    Drive { robot: usize, action: Vec<f32> },
    /// Give control back to the robot.
    HandBack { robot: usize },
    /// Reset the robot's scene: its episode ends (not a demonstration) and a new one starts
    /// once the scene has settled. The operator's own time for it is spent before the command.
    Reset { robot: usize },
}

pub trait Operator {
    /// One control tick: see the fleet, log what the operator does (arrivals, side tasks,
    /// overrides), and return at most one command.
    fn tick(&mut self, view: &FleetView<'_>, log: &mut EventLog) -> Option<OperatorCommand>;

    /// The robot the operator is attending (moving to, driving or watching), if any.
    fn attending(&self) -> Option<usize>;

    /// A simulated operator drives through the scripted expert with this action noise; the
    /// runtime then asks the simulator for the expert's action with every step. A person
    /// returns `None`.
    fn expert_noise(&self) -> Option<f32> {
        None
    }

    /// An episode of `robot` ended (the scene resets in view of the operator): its intended
    /// task, whether it succeeded, and the last state.
    fn episode_ended(&mut self, _robot: usize, _intended: &str, _success: bool, _last: Option<&Transition>) {}

    /// A new session starts with this operator (after a practice session): what it was doing
    /// ends; what it has learnt stays.
    fn begin_session(&mut self) {}

    /// What a simulated operator has learnt so far: the situations it distrusts.
    fn learnt(&self) -> Vec<String> {
        vec![]
    }

    /// The models a robot's new episode runs (a console session whose assistant retrains in
    /// the background): their label and the thresholds they came with.
    fn models_in_use(&mut self, _robot: usize, _models: &crate::agent::ModelsLabel) {}

    /// The agent decided for `robot` on this tick, on these signals (a console draws them
    /// beside the gate's thresholds).
    fn signals(&mut self, _robot: usize, _task_uncertainty: Option<f32>, _policy_uncertainty: Option<f32>) {}

    /// Drives beyond the command `tick` returned, for this same tick: several people at one
    /// console each drive their own robot. Only `Drive` commands count.
    fn more_drives(&mut self) -> Vec<OperatorCommand> {
        vec![]
    }

    /// Whether the operator wants the gate evaluated for the robots it holds (waiting or
    /// driven) at every tick, to show when a hand-back would be taken; off for simulated
    /// operators, whose sessions then draw nothing extra from the policy.
    fn wants_live_gate(&self) -> bool {
        false
    }

    /// The gate on a robot the operator holds, this tick ([`Operator::wants_live_gate`]):
    /// whether a hand-back would be taken now; None where the method has no gate.
    fn handback_check(&mut self, _robot: usize, _accepted: Option<bool>) {}

    /// The operator ends the session before its minutes are up (a person pressing "end").
    fn ends_session(&self) -> bool {
        false
    }
}
