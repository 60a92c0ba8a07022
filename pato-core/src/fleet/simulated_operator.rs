//! The simulated operator. Its screen shows one view at a time, as in the paper: the robot
//! views or the side task (the odd-character game), switched with a button
//! (`view_switch_seconds`). Requests and wrong branches show only in the robot view; on the
//! side task the operator answers items (`side_task_seconds` each) and looks back at the robots
//! after every `side_task_items_per_look` of them.
//!
//! In the robot view it reacts to requests after a reaction time (plus a switch cost when it
//! moves to another robot), teleoperates through the scripted expert toward its own intended
//! task, slower and noisier than the script, hands back once the decision point or unseen part
//! is behind (after a question about the task or an override: once the episode has committed
//! to the operator's task), watches the robot it just left and glances at the next robot working
//! on its own after each look away from the side task. A robot it sees pursuing the wrong task
//! it corrects (`wrong_branch_correction`): it takes over and undoes the branch by
//! teleoperation, or it resets the scene (`reset_seconds` of its own time) and demonstrates the
//! intended branch in the new episode, except while the robot still holds what it is taking the
//! wrong way (`redirect_subtasks`): then it drives it the intended way from there. It never
//! hands back a robot headed for the wrong branch, and once it has seen a robot go wrong on a task (an override, or an episode failing
//! off course) it keeps an eye on robots doing that task until they have committed to a branch:
//! the distrust a person learns.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use super::event_log::{Event, EventKind, EventLog};
use super::operator::{FleetView, Operator, OperatorCommand, RobotStatus};
use crate::agent::RequestReason;
use crate::bridge::Transition;
use crate::config::{AttendRule, OperatorConfig, WrongBranchCorrection};

/// What the operator's screen shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// The robots' camera views, with their request (red) and control (green) indicators.
    Robots,
    /// The side task.
    SideTask,
}

impl View {
    fn as_str(self) -> &'static str {
        match self {
            View::Robots => "robots",
            View::SideTask => "side_task",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Mode {
    /// In the robot view with nothing to do.
    Idle,
    /// On the side task: `left` seconds to go on the current item, `answered` items since the
    /// last look at the robots.
    SideTask { left: f64, answered: usize },
    /// Pressing the view button: the screen shows `to` from `until` on, and nothing before.
    Switching { to: View, until: f64 },
    Moving { robot: usize, arrive: f64, reason: RequestReason },
    /// `settle`: after a question about the task, an override or a reset, the operator keeps
    /// driving until the episode has committed on the operator's side: fewer tasks consistent
    /// than this many (the count at a question's takeover or a new episode's start; one more
    /// than the wrong branch had at an override), the intended one among them.
    Driving { robot: usize, clear_steps: usize, settle: Option<usize> },
    Watching { robot: usize, until: f64, wrong_since: Option<f64> },
    /// Resetting a robot's scene (taken over, so it holds still) until `until`.
    Resetting { robot: usize, until: f64 },
    /// The reset scene settles; the operator waits to demonstrate the episode after `after`.
    AwaitingEpisode { robot: usize, after: usize },
}

pub struct SimulatedOperator {
    config: OperatorConfig,
    continuous_actions: usize,
    mode: Mode,
    last_robot: Option<usize>,
    /// After each look away from the side task the operator glances at the next robot working
    /// on its own.
    glance_due: bool,
    next_glance: usize,
    /// Intended tasks on which this operator has seen a robot go wrong.
    distrust: Vec<String>,
    rng: StdRng,
}

fn off_course(t: &Transition, intended: &str) -> bool {
    !t.consistent.is_empty() && !t.consistent.iter().any(|c| c == intended)
}

impl SimulatedOperator {
    pub fn new(config: OperatorConfig, continuous_actions: usize, seed: u64) -> Self {
        Self { config, continuous_actions, mode: Mode::Idle, last_robot: None, glance_due: false, next_glance: 0, distrust: vec![], rng: StdRng::seed_from_u64(seed) }
    }

    /// What the screen shows now. While the view button is pressed it shows neither view.
    pub fn view(&self) -> Option<View> {
        match self.mode {
            Mode::SideTask { .. } => Some(View::SideTask),
            Mode::Switching { .. } => None,
            _ => Some(View::Robots),
        }
    }

    /// Remembers the task: the wrong branch often shows only at a later stage than the one
    /// that went wrong (the meat in the wrong place is noticed while the robot reaches for the
    /// vegetable), so the whole task is watched, not a stage of it.
    fn distrust(&mut self, intended: &str) {
        if !self.distrust.iter().any(|t| t == intended) {
            self.distrust.push(intended.to_string());
        }
    }

    fn log_normal(&mut self, median: f64, spread: f64) -> f64 {
        let z: f64 = self.rng.sample(StandardNormal);
        median * (spread * z).exp()
    }

    fn side_task_item(&mut self) -> f64 {
        self.log_normal(self.config.side_task_seconds, self.config.side_task_spread)
    }

    /// Starts moving to the request the attend rule picks, if any.
    fn respond(&mut self, view: &FleetView<'_>) -> bool {
        let pick = match self.config.attend {
            AttendRule::OldestRequest => view.requests.first(),
            AttendRule::NewestRequest => view.requests.last(),
        };
        let Some(request) = pick else { return false };
        let mut delay = self.log_normal(self.config.reaction_seconds, self.config.reaction_spread);
        if self.last_robot != Some(request.robot) {
            delay += self.config.switch_seconds;
        }
        self.mode = Mode::Moving { robot: request.robot, arrive: view.time + delay, reason: request.reason };
        self.last_robot = Some(request.robot);
        true
    }

    /// The robot is on the wrong branch: the operator has taken it over; now it undoes the
    /// branch by driving, or resets the scene. `wrong_branch`: tasks consistent with the
    /// robot's state (the wrong branch's).
    /// `subtask`: the robot's, as the operator sees it; in one of `redirect_subtasks` the
    /// wrong branch is still in the robot's hand, so even a resetting operator drives it on to
    /// the intended branch instead.
    fn correct(&mut self, robot: usize, now: f64, wrong_branch: usize, subtask: &str) {
        let redirect = self.config.redirect_subtasks.iter().any(|s| s == subtask);
        self.mode = match self.config.wrong_branch_correction {
            WrongBranchCorrection::Reset if !redirect => Mode::Resetting { robot, until: now + self.config.reset_seconds },
            WrongBranchCorrection::Undo | WrongBranchCorrection::Reset => Mode::Driving { robot, clear_steps: 0, settle: Some(wrong_branch + 1) },
        };
    }
}

impl Operator for SimulatedOperator {
    fn tick(&mut self, view: &FleetView<'_>, log: &mut EventLog) -> Option<OperatorCommand> {
        let now = view.time;
        match self.mode.clone() {
            Mode::Driving { robot, clear_steps, settle } => {
                let r = &view.robots[robot];
                if r.status != RobotStatus::Teleoperated {
                    // The episode ended or the robot took control back.
                    self.mode = Mode::Watching { robot, until: now + self.config.watch_seconds, wrong_since: None };
                    return None;
                }
                let t = r.transition.expect("a teleoperated robot has a state");
                let on_course = !off_course(t, r.intended_task);
                if !on_course {
                    self.distrust(r.intended_task);
                }
                let settled = settle.is_none_or(|before| on_course && t.consistent.len() < before);
                let passed = !t.decision_point && !t.unseen && settled && on_course;
                let clear_steps = if passed { clear_steps + 1 } else { 0 };
                if r.accepts_handback && !r.takes_back_itself && clear_steps >= self.config.handback_steps {
                    // If the robot declines, the operator drives on and offers again later.
                    self.mode = Mode::Driving { robot, clear_steps: 0, settle };
                    return Some(OperatorCommand::HandBack { robot });
                }
                self.mode = Mode::Driving { robot, clear_steps, settle };
                let mut action = t.expert_action.clone().expect("the runtime asks for the expert's action while teleoperating");
                for a in action.iter_mut().take(self.continuous_actions) {
                    *a *= self.config.teleop_speed;
                }
                return Some(OperatorCommand::Drive { robot, action });
            }
            Mode::Moving { robot, arrive, reason } => {
                if now < arrive {
                    return None;
                }
                let r = &view.robots[robot];
                let asked = view.requests.iter().any(|q| q.robot == robot);
                log.push(Event::new(now, EventKind::Arrival).robot(robot, r.episode, r.transition.map_or(0, |t| t.step)));
                if asked && r.status == RobotStatus::Waiting {
                    let settle = (reason == RequestReason::UncertainTask).then(|| r.transition.map_or(usize::MAX, |t| t.consistent.len()));
                    self.mode = Mode::Driving { robot, clear_steps: 0, settle };
                    if let Some(t) = r.transition.filter(|t| off_course(t, r.intended_task)) {
                        // The robot went wrong before it asked: corrected like a wrong branch seen
                        // while watching (its own driving afterwards the operator trusts).
                        self.distrust(r.intended_task);
                        self.correct(robot, now, t.consistent.len(), &t.subtask);
                    }
                    return Some(OperatorCommand::TakeOver { robot, overriding: false });
                }
                self.mode = Mode::Idle;
                return None;
            }
            Mode::Resetting { robot, until } => {
                if now < until {
                    return None;
                }
                self.mode = Mode::AwaitingEpisode { robot, after: view.robots[robot].episode };
                return Some(OperatorCommand::Reset { robot });
            }
            Mode::AwaitingEpisode { robot, after } => {
                let r = &view.robots[robot];
                if r.episode <= after && r.status == RobotStatus::Resetting {
                    return None;
                }
                let consistent = r.transition.map_or(usize::MAX, |t| t.consistent.len());
                // Demonstrates the intended branch from the start, as the robot went wrong
                // from here before.
                let overriding = match r.status {
                    RobotStatus::Autonomous => true,
                    RobotStatus::Waiting if view.requests.iter().any(|q| q.robot == robot) => false,
                    _ => {
                        self.mode = Mode::Idle;
                        return None;
                    }
                };
                self.mode = Mode::Driving { robot, clear_steps: 0, settle: Some(consistent) };
                return Some(OperatorCommand::TakeOver { robot, overriding });
            }
            Mode::SideTask { left, answered } => {
                let left = left - view.dt;
                if left > 0.0 {
                    self.mode = Mode::SideTask { left, answered };
                    return None;
                }
                log.push(Event::new(now, EventKind::SideTaskAnswer));
                if answered + 1 >= self.config.side_task_items_per_look {
                    self.mode = Mode::Switching { to: View::Robots, until: now + self.config.view_switch_seconds };
                } else {
                    let next = self.side_task_item();
                    self.mode = Mode::SideTask { left: next, answered: answered + 1 };
                }
                return None;
            }
            Mode::Switching { to, until } => {
                if now < until {
                    return None;
                }
                log.push(Event::new(now, EventKind::ViewSwitch).detail(to.as_str()));
                if to == View::SideTask {
                    let item = self.side_task_item();
                    self.mode = Mode::SideTask { left: item, answered: 0 };
                    return None;
                }
                // Back in the robot view: see what needs the operator, then glance.
                self.glance_due = true;
                self.mode = Mode::Idle;
            }
            Mode::Idle | Mode::Watching { .. } => {}
        }
        // In the robot view and free (idle or watching): requests come first.
        if self.respond(view) {
            return None;
        }
        match self.mode.clone() {
            Mode::Watching { robot, until, wrong_since } => {
                let r = &view.robots[robot];
                let wrong = r.status == RobotStatus::Autonomous && r.transition.is_some_and(|t| off_course(t, r.intended_task));
                let wrong_since = if wrong { Some(wrong_since.unwrap_or(now)) } else { None };
                if let Some(since) = wrong_since
                    && now - since >= self.config.detection_seconds
                {
                    log.push(Event::new(now, EventKind::Override).robot(robot, r.episode, r.transition.map_or(0, |t| t.step)));
                    self.distrust(r.intended_task);
                    let (wrong_branch, subtask) = r.transition.map_or((0, ""), |t| (t.consistent.len(), t.subtask.as_str()));
                    self.correct(robot, now, wrong_branch, subtask);
                    self.last_robot = Some(robot);
                    return Some(OperatorCommand::TakeOver { robot, overriding: true });
                }
                // Keep watching while the robot is off course or the watch time lasts.
                self.mode = if wrong_since.is_some() || now < until { Mode::Watching { robot, until, wrong_since } } else { Mode::Idle };
                None
            }
            Mode::Idle => {
                let n = view.robots.len();
                // The robot view shows every robot: one seen off course is watched until it is
                // noticed, before robots that are merely suspect.
                let astray = (0..n).find(|&i| {
                    let r = &view.robots[i];
                    r.status == RobotStatus::Autonomous && r.transition.is_some_and(|t| off_course(t, r.intended_task))
                });
                if let Some(robot) = astray {
                    self.mode = Mode::Watching { robot, until: now + self.config.glance_seconds, wrong_since: None };
                    return None;
                }
                let suspect = (0..n).find(|&i| {
                    let r = &view.robots[i];
                    r.status == RobotStatus::Autonomous
                        && r.transition.is_some_and(|t| t.consistent.len() > 1)
                        && self.distrust.iter().any(|task| task == r.intended_task)
                });
                if let Some(robot) = suspect {
                    self.mode = Mode::Watching { robot, until: now + self.config.glance_seconds, wrong_since: None };
                    return None;
                }
                let autonomous = (0..n).map(|k| (self.next_glance + k) % n).find(|&i| view.robots[i].status == RobotStatus::Autonomous);
                if self.glance_due
                    && let Some(robot) = autonomous
                {
                    self.glance_due = false;
                    self.next_glance = robot + 1;
                    self.mode = Mode::Watching { robot, until: now + self.config.glance_seconds, wrong_since: None };
                    return None;
                }
                self.glance_due = false;
                self.mode = Mode::Switching { to: View::SideTask, until: now + self.config.view_switch_seconds };
                None
            }
            _ => unreachable!("the other modes return above"),
        }
    }

    fn attending(&self) -> Option<usize> {
        match self.mode {
            Mode::Moving { robot, .. } | Mode::Driving { robot, .. } | Mode::Watching { robot, .. } | Mode::Resetting { robot, .. } | Mode::AwaitingEpisode { robot, .. } => Some(robot),
            Mode::Idle | Mode::SideTask { .. } | Mode::Switching { .. } => None,
        }
    }

    fn expert_noise(&self) -> Option<f32> {
        Some(self.config.teleop_noise)
    }

    fn episode_ended(&mut self, _robot: usize, intended: &str, success: bool, last: Option<&Transition>) {
        if last.is_some_and(|t| !success && off_course(t, intended)) {
            self.distrust(intended);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::{OpenRequest, RobotView};

    fn state(consistent: &[&str]) -> Transition {
        Transition {
            observation: vec![0.0; 4],
            subtask: "carry_veg".into(),
            decision_point: false,
            unseen: false,
            achieved: None,
            success: false,
            done: false,
            step: 10,
            consistent: consistent.iter().map(|s| s.to_string()).collect(),
            failed: false,
            situation: String::new(),
            expert_action: Some(vec![0.01, 0.0, 0.0, 1.0]),
        }
    }

    fn view<'a>(time: f64, status: RobotStatus, t: &'a Transition, robots: &'a mut Vec<RobotView<'a>>) -> FleetView<'a> {
        robots.push(RobotView { status, episode: 0, transition: Some(t), intended_task: "veg_plate", accepts_handback: true, takes_back_itself: false });
        FleetView { time, dt: 0.1, requests: &[], robots }
    }

    #[test]
    fn a_robot_headed_for_the_wrong_branch_is_not_handed_back() {
        let config = OperatorConfig::default();
        let steps = config.handback_steps + 3;
        for (consistent, hands_back) in [(vec!["veg_oven"], false), (vec!["veg_plate"], true)] {
            let mut op = SimulatedOperator::new(config.clone(), 3, 0);
            op.mode = Mode::Driving { robot: 0, clear_steps: 0, settle: None };
            let t = state(&consistent);
            let mut log = EventLog::default();
            let handed = (0..steps).any(|k| {
                let mut robots = vec![];
                matches!(op.tick(&view(k as f64 * 0.1, RobotStatus::Teleoperated, &t, &mut robots), &mut log), Some(OperatorCommand::HandBack { .. }))
            });
            assert_eq!(handed, hands_back, "consistent with {consistent:?}");
        }
    }

    #[test]
    fn after_a_failure_off_course_the_operator_watches_that_task_instead_of_a_side_task() {
        let undecided = state(&["veg_oven", "veg_plate"]);
        let mut log = EventLog::default();
        let mut trusting = SimulatedOperator::new(OperatorConfig::default(), 3, 0);
        let mut robots = vec![];
        trusting.tick(&view(0.0, RobotStatus::Autonomous, &undecided, &mut robots), &mut log);
        assert_eq!(trusting.attending(), None, "no reason to watch yet: a side task");

        let mut wary = SimulatedOperator::new(OperatorConfig::default(), 3, 0);
        wary.episode_ended(0, "veg_plate", false, Some(&state(&["veg_oven"])));
        let mut robots = vec![];
        wary.tick(&view(0.0, RobotStatus::Autonomous, &undecided, &mut robots), &mut log);
        assert_eq!(wary.attending(), Some(0));
        // A failure on course (a fumble, the step cap) teaches nothing.
        let mut unmoved = SimulatedOperator::new(OperatorConfig::default(), 3, 0);
        unmoved.episode_ended(0, "veg_plate", false, Some(&state(&["veg_plate"])));
        let mut robots = vec![];
        unmoved.tick(&view(0.0, RobotStatus::Autonomous, &undecided, &mut robots), &mut log);
        assert_eq!(unmoved.attending(), None);
    }

    /// The operator's times without spread, so that waits can be compared exactly.
    fn exact() -> OperatorConfig {
        OperatorConfig { reaction_spread: 0.0, side_task_spread: 0.0, ..OperatorConfig::default() }
    }

    /// Ticks `op` over one robot that works on its own and asks from `ask_at` on; returns when
    /// the operator takes it over.
    fn takeover_time(op: &mut SimulatedOperator, ask_at: f64, log: &mut EventLog) -> f64 {
        let t = state(&["veg_oven", "veg_plate"]);
        for k in 0..1000 {
            let now = k as f64 * 0.1;
            let asking = now >= ask_at;
            let requests = if asking { vec![OpenRequest { robot: 0, since: ask_at, reason: RequestReason::UncertainTask }] } else { vec![] };
            let status = if asking { RobotStatus::Waiting } else { RobotStatus::Autonomous };
            let robots = [RobotView { status, episode: 0, transition: Some(&t), intended_task: "veg_plate", accepts_handback: true, takes_back_itself: false }];
            if let Some(OperatorCommand::TakeOver { .. }) = op.tick(&FleetView { time: now, dt: 0.1, requests: &requests, robots: &robots }, log) {
                return now;
            }
        }
        panic!("never taken over")
    }

    #[test]
    fn a_request_made_during_a_side_task_waits_for_the_switch() {
        let config = exact();
        let ask_at = 1.0;
        // On the side task when the robot asks (the view switched at 0.5 s).
        let mut playing = SimulatedOperator::new(config.clone(), 3, 0);
        let mut log = EventLog::default();
        let on_side_task = takeover_time(&mut playing, ask_at, &mut log) - ask_at;
        let back = log.events.iter().find(|e| e.kind == EventKind::ViewSwitch && e.detail.as_deref() == Some("robots")).expect("switched back to the robots");
        assert!(back.time > ask_at);
        assert_eq!(log.events.iter().filter(|e| e.kind == EventKind::SideTaskAnswer && e.time < back.time).count(), config.side_task_items_per_look, "it finishes its items first");
        assert!(!log.events.iter().any(|e| e.kind == EventKind::Arrival && e.time < back.time));

        // Watching the robot (it distrusts the task) when it asks: no switch to wait for.
        let mut watching = SimulatedOperator::new(config.clone(), 3, 0);
        watching.episode_ended(0, "veg_plate", false, Some(&state(&["veg_oven"])));
        let mut log = EventLog::default();
        let in_robot_view = takeover_time(&mut watching, ask_at, &mut log) - ask_at;
        assert!(!log.events.iter().any(|e| e.kind == EventKind::ViewSwitch));
        assert!((in_robot_view - config.reaction_seconds - config.switch_seconds).abs() < 0.15, "{in_robot_view:.2} s");
        assert!(on_side_task >= in_robot_view + config.view_switch_seconds, "on the side task {on_side_task:.1} s, in the robot view {in_robot_view:.1} s");
    }

    #[test]
    fn a_reset_costs_the_operator_its_reset_time_then_it_demonstrates() {
        let config = OperatorConfig { wrong_branch_correction: WrongBranchCorrection::Reset, reset_seconds: 3.0, ..exact() };
        let mut op = SimulatedOperator::new(config.clone(), 3, 0);
        op.mode = Mode::Watching { robot: 0, until: 100.0, wrong_since: None };
        let (wrong, fresh) = (state(&["veg_oven"]), state(&["veg_oven", "veg_plate"]));
        let mut log = EventLog::default();
        let (mut status, mut episode) = (RobotStatus::Autonomous, 0);
        let (mut took, mut reset, mut demonstrated) = (None, None, None);
        for k in 0..200 {
            let now = k as f64 * 0.1;
            // The scene settles for 1 s after the reset.
            if status == RobotStatus::Resetting && reset.is_some_and(|r| now >= r + 1.0) {
                (status, episode) = (RobotStatus::Autonomous, 1);
            }
            let t = if episode == 0 { &wrong } else { &fresh };
            let robots = [RobotView { status, episode, transition: Some(t), intended_task: "veg_plate", accepts_handback: true, takes_back_itself: false }];
            match op.tick(&FleetView { time: now, dt: 0.1, requests: &[], robots: &robots }, &mut log) {
                Some(OperatorCommand::TakeOver { overriding: true, .. }) if took.is_none() => {
                    took = Some(now);
                    status = RobotStatus::Teleoperated;
                }
                Some(OperatorCommand::Reset { .. }) => {
                    reset = Some(now);
                    status = RobotStatus::Resetting;
                }
                Some(OperatorCommand::TakeOver { overriding: true, .. }) => {
                    demonstrated = Some(now);
                    break;
                }
                Some(OperatorCommand::Drive { .. }) => panic!("drove the wrong branch instead of resetting it"),
                _ => {}
            }
        }
        let (took, reset, demonstrated) = (took.unwrap(), reset.expect("reset"), demonstrated.expect("took the new episode over"));
        assert!(took >= config.detection_seconds - 1e-9, "noticed after {took:.1} s");
        assert!((reset - took - config.reset_seconds).abs() < 0.15, "reset {:.2} s after the takeover", reset - took);
        assert!(demonstrated - reset >= 1.0 - 1e-9 && demonstrated - reset < 1.15);
        assert!(!log.events.iter().any(|e| e.kind == EventKind::SideTaskAnswer), "busy throughout");
        assert_eq!(log.count(EventKind::Override), 1);
    }

    #[test]
    fn a_wrong_branch_still_in_hand_is_driven_the_intended_way_not_reset() {
        // `state` is carrying the vegetable; once it lies in the wrong place the operator resets.
        for (subtask, redirects) in [("carry_veg", true), ("release_veg", false)] {
            let config = OperatorConfig { wrong_branch_correction: WrongBranchCorrection::Reset, redirect_subtasks: vec!["carry_veg".into()], ..exact() };
            let mut op = SimulatedOperator::new(config, 3, 0);
            op.mode = Mode::Watching { robot: 0, until: 100.0, wrong_since: None };
            let wrong = Transition { subtask: subtask.into(), ..state(&["veg_oven"]) };
            let mut log = EventLog::default();
            let mut status = RobotStatus::Autonomous;
            let mut commands = vec![];
            for k in 0..100 {
                let robots = [RobotView { status, episode: 0, transition: Some(&wrong), intended_task: "veg_plate", accepts_handback: true, takes_back_itself: false }];
                match op.tick(&FleetView { time: k as f64 * 0.1, dt: 0.1, requests: &[], robots: &robots }, &mut log) {
                    Some(OperatorCommand::TakeOver { .. }) => status = RobotStatus::Teleoperated,
                    Some(OperatorCommand::Drive { .. }) => commands.push("drive"),
                    Some(OperatorCommand::Reset { .. }) => commands.push("reset"),
                    _ => {}
                }
            }
            assert_eq!(log.count(EventKind::Override), 1, "{subtask}");
            assert_eq!(commands.first().copied(), Some(if redirects { "drive" } else { "reset" }), "{subtask}");
            assert!(!redirects || !commands.contains(&"reset"), "{subtask}: redirected, then reset");
        }
    }

    #[test]
    fn in_the_robot_view_a_robot_off_course_is_noticed_while_another_is_watched() {
        let mut op = SimulatedOperator::new(exact(), 3, 0);
        // It distrusts the task, so the undecided robot 0 would hold its eye for ever.
        op.episode_ended(0, "veg_plate", false, Some(&state(&["veg_oven"])));
        let (undecided, astray) = (state(&["veg_oven", "veg_plate"]), state(&["veg_oven"]));
        let mut log = EventLog::default();
        let overridden = (0..100).find_map(|k| {
            let robots = [undecided.clone(), astray.clone()];
            let views: Vec<RobotView<'_>> = robots.iter().map(|t| RobotView { status: RobotStatus::Autonomous, episode: 0, transition: Some(t), intended_task: "veg_plate", accepts_handback: true, takes_back_itself: false }).collect();
            match op.tick(&FleetView { time: k as f64 * 0.1, dt: 0.1, requests: &[], robots: &views }, &mut log) {
                Some(OperatorCommand::TakeOver { robot, overriding: true }) => Some((robot, k as f64 * 0.1)),
                _ => None,
            }
        });
        let (robot, at) = overridden.expect("the robot off course was overridden");
        assert_eq!(robot, 1);
        assert!(at <= exact().detection_seconds + 0.2, "after {at:.1} s");
    }
}
