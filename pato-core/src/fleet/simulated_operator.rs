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
//! hands back a robot headed for the wrong branch.
//!
//! It learns, as the paper's participants do in their practice and over their tasks: once it has
//! seen a robot go wrong in a situation (a branch choice it took the wrong way, a transition it
//! got stuck in; the situation labels of the task, so what it learns carries across tasks and
//! from a practice session), it distrusts that situation. It keeps an eye on robots approaching
//! it instead of turning to the side task, and takes one over as it reaches it, before it
//! commits there, with `preempt_probability`. A robot it sees make no progress for
//! `stall_seconds` it takes over. Without a side task it stays in the robot view.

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
    /// `past`: after taking over a stuck robot, the subtask it was stuck in, which the operator
    /// drives it out of before handing back.
    Driving { robot: usize, clear_steps: usize, settle: Option<usize>, past: Option<String> },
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
    /// Situations (`distrust_key`) in which this operator has seen a robot go wrong.
    distrust: Vec<String>,
    /// Where the observation holds the end effector's position, for noticing a stuck robot.
    eef: Option<std::ops::Range<usize>>,
    /// Per robot: its subtask and end effector when it last made progress, and since when.
    anchors: Vec<Option<Anchor>>,
    /// The (robot, episode, situation) whose chance of a takeover ahead of it was drawn.
    preempt_drawn: std::collections::HashSet<(usize, usize, String)>,
    rng: StdRng,
}

/// Why the operator takes a robot over without being asked or seeing it go wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EarlyTakeover {
    /// It made no progress for `stall_seconds`.
    Stalled,
    /// It reached a situation this operator distrusts (`preempt_probability`).
    Preempt,
}

impl EarlyTakeover {
    /// The `override` event's detail, which the metrics count by.
    fn detail(self) -> &'static str {
        match self {
            Self::Stalled => "stalled",
            Self::Preempt => "preempt",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Anchor {
    episode: usize,
    subtask: String,
    eef: Vec<f32>,
    since: f64,
}

/// What a state's situation is, for what the operator learns: the situation label without its
/// layout, with a branch choice's carry folded into its lift (`veg@plate/lift`); without labels,
/// the intended task (a person then learns per task).
fn distrust_key(t: &Transition, intended: &str) -> String {
    if t.situation.is_empty() {
        return intended.to_string();
    }
    let kind = super::metrics::situation_kind(&t.situation);
    match kind.rsplit_once('/') {
        Some((food, "carry")) => format!("{food}/lift"),
        _ => kind.to_string(),
    }
}

/// The food (or object) part of a situation key: `veg@plate/lift` -> `veg@plate`.
fn choice_of(key: &str) -> &str {
    key.rsplit_once('/').map_or(key, |(food, _)| food)
}

fn off_course(t: &Transition, intended: &str) -> bool {
    !t.consistent.is_empty() && !t.consistent.iter().any(|c| c == intended)
}

impl SimulatedOperator {
    pub fn new(config: OperatorConfig, continuous_actions: usize, seed: u64) -> Self {
        Self {
            config,
            continuous_actions,
            mode: Mode::Idle,
            last_robot: None,
            glance_due: false,
            next_glance: 0,
            distrust: vec![],
            eef: None,
            anchors: vec![],
            preempt_drawn: Default::default(),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// Where the observation holds the end effector's position (`eef_pos`): with it, the
    /// operator notices a robot that has stopped making progress.
    pub fn with_end_effector(mut self, eef: std::ops::Range<usize>) -> Self {
        self.eef = Some(eef);
        self
    }

    /// The situations this operator distrusts, in the order it learnt them.
    pub fn distrusted(&self) -> &[String] {
        &self.distrust
    }

    /// What the screen shows now. While the view button is pressed it shows neither view.
    pub fn view(&self) -> Option<View> {
        match self.mode {
            Mode::SideTask { .. } => Some(View::SideTask),
            Mode::Switching { .. } => None,
            _ => Some(View::Robots),
        }
    }

    /// Remembers the situation a robot went wrong in.
    fn distrust(&mut self, t: &Transition, intended: &str) {
        let key = distrust_key(t, intended);
        if !self.distrust.contains(&key) {
            self.distrust.push(key);
        }
    }

    /// Whether a robot in state `t` is approaching or in a distrusted situation it has not yet
    /// committed past.
    fn suspect(&self, t: &Transition, intended: &str) -> bool {
        if t.consistent.len() <= 1 {
            return false;
        }
        if t.situation.is_empty() {
            return self.distrust.iter().any(|d| d == intended);
        }
        let food = choice_of(&distrust_key(t, intended)).to_string();
        self.distrust.iter().any(|d| choice_of(d) == food)
    }

    /// Follows each robot's progress: a new subtask or a move beyond `stall_distance` is progress.
    fn track_progress(&mut self, view: &FleetView<'_>) {
        let Some(eef) = self.eef.clone() else { return };
        self.anchors.resize(view.robots.len(), None);
        for (i, r) in view.robots.iter().enumerate() {
            let Some(t) = r.transition.filter(|_| r.status != RobotStatus::Resetting) else {
                self.anchors[i] = None;
                continue;
            };
            let Some(pos) = t.observation.get(eef.clone()) else { continue };
            let moved = |a: &Anchor| a.episode != r.episode || a.subtask != t.subtask || a.eef.iter().zip(pos).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt() as f64 > self.config.stall_distance;
            // Only the robot's own driving can stall; waiting for the operator is not its fault.
            if r.status != RobotStatus::Autonomous || self.anchors[i].as_ref().is_none_or(moved) {
                self.anchors[i] = Some(Anchor { episode: r.episode, subtask: t.subtask.clone(), eef: pos.to_vec(), since: view.time });
            }
        }
    }

    /// A robot working on its own that has made no progress for `stall_seconds`.
    fn stalled(&self, view: &FleetView<'_>) -> Option<usize> {
        (0..view.robots.len()).find(|&i| view.robots[i].status == RobotStatus::Autonomous && self.anchors.get(i).and_then(Option::as_ref).is_some_and(|a| view.time - a.since >= self.config.stall_seconds))
    }

    /// A robot on its own that has just reached a situation this operator distrusts, where the
    /// draw says it takes the robot over before it commits.
    fn preempt(&mut self, view: &FleetView<'_>) -> Option<usize> {
        for (i, r) in view.robots.iter().enumerate() {
            let Some(t) = r.transition.filter(|t| r.status == RobotStatus::Autonomous && !t.situation.is_empty() && t.consistent.len() > 1) else { continue };
            let key = distrust_key(t, r.intended_task);
            let at_it = key.ends_with("/lift") || key.ends_with("/transition");
            if !at_it || !self.distrust.contains(&key) || !self.preempt_drawn.insert((i, r.episode, key)) {
                continue;
            }
            if self.rng.random::<f64>() < self.config.preempt_probability {
                return Some(i);
            }
        }
        None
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
            WrongBranchCorrection::Undo | WrongBranchCorrection::Reset => Mode::Driving { robot, clear_steps: 0, settle: Some(wrong_branch + 1), past: None },
        };
    }
}

impl Operator for SimulatedOperator {
    fn tick(&mut self, view: &FleetView<'_>, log: &mut EventLog) -> Option<OperatorCommand> {
        let now = view.time;
        self.track_progress(view);
        match self.mode.clone() {
            Mode::Driving { robot, clear_steps, settle, past } => {
                let r = &view.robots[robot];
                if r.status != RobotStatus::Teleoperated {
                    // The episode ended or the robot took control back.
                    self.mode = Mode::Watching { robot, until: now + self.config.watch_seconds, wrong_since: None };
                    return None;
                }
                let t = r.transition.expect("a teleoperated robot has a state");
                let on_course = !off_course(t, r.intended_task);
                if !on_course {
                    self.distrust(t, r.intended_task);
                }
                let settled = settle.is_none_or(|before| on_course && t.consistent.len() < before) && past.as_ref().is_none_or(|s| *s != t.subtask);
                let passed = !t.decision_point && !t.unseen && settled && on_course;
                let clear_steps = if passed { clear_steps + 1 } else { 0 };
                if r.accepts_handback && !r.takes_back_itself && clear_steps >= self.config.handback_steps {
                    // If the robot declines, the operator drives on and offers again later.
                    self.mode = Mode::Driving { robot, clear_steps: 0, settle, past };
                    return Some(OperatorCommand::HandBack { robot });
                }
                self.mode = Mode::Driving { robot, clear_steps, settle, past };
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
                    self.mode = Mode::Driving { robot, clear_steps: 0, settle, past: None };
                    if let Some(t) = r.transition.filter(|t| off_course(t, r.intended_task)) {
                        // The robot went wrong before it asked: corrected like a wrong branch seen
                        // while watching (its own driving afterwards the operator trusts).
                        self.distrust(t, r.intended_task);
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
                self.mode = Mode::Driving { robot, clear_steps: 0, settle: Some(consistent), past: None };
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
        // Then a robot seen stuck, or one reaching a situation this operator distrusts.
        let ahead = match self.stalled(view) {
            Some(robot) => Some((robot, EarlyTakeover::Stalled)),
            None => self.preempt(view).map(|robot| (robot, EarlyTakeover::Preempt)),
        };
        if let Some((robot, why)) = ahead {
            let r = &view.robots[robot];
            log.push(Event::new(now, EventKind::Override).robot(robot, r.episode, r.transition.map_or(0, |t| t.step)).detail(why.detail()));
            if let Some(a) = self.anchors.get_mut(robot) {
                *a = None;
            }
            // Stuck: the operator drives it out of the subtask it was stuck in, and distrusts
            // where it got stuck. Ahead of a choice: until the choice is made the operator's way.
            let (settle, past) = match why {
                EarlyTakeover::Stalled => {
                    if let Some(t) = r.transition {
                        self.distrust(t, r.intended_task);
                    }
                    (None, r.transition.map(|t| t.subtask.clone()))
                }
                EarlyTakeover::Preempt => (r.transition.map(|t| t.consistent.len()), None),
            };
            self.mode = Mode::Driving { robot, clear_steps: 0, settle, past };
            self.last_robot = Some(robot);
            return Some(OperatorCommand::TakeOver { robot, overriding: true });
        }
        match self.mode.clone() {
            Mode::Watching { robot, until, wrong_since } => {
                let r = &view.robots[robot];
                let wrong = r.status == RobotStatus::Autonomous && r.transition.is_some_and(|t| off_course(t, r.intended_task));
                let wrong_since = if wrong { Some(wrong_since.unwrap_or(now)) } else { None };
                if let Some(since) = wrong_since
                    && now - since >= self.config.detection_seconds
                {
                    log.push(Event::new(now, EventKind::Override).robot(robot, r.episode, r.transition.map_or(0, |t| t.step)).detail("wrong_branch"));
                    if let Some(t) = r.transition {
                        self.distrust(t, r.intended_task);
                    }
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
                    r.status == RobotStatus::Autonomous && r.transition.is_some_and(|t| self.suspect(t, r.intended_task))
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
                // Nothing to do: to the side task, where the study has one.
                if self.config.side_task {
                    self.mode = Mode::Switching { to: View::SideTask, until: now + self.config.view_switch_seconds };
                }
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
        if let Some(t) = last.filter(|t| !success && off_course(t, intended)) {
            self.distrust(t, intended);
        }
    }

    fn learnt(&self) -> Vec<String> {
        self.distrust.clone()
    }

    fn begin_session(&mut self) {
        // What it learnt stays; where it was looking and what it was doing do not.
        (self.mode, self.last_robot, self.glance_due, self.next_glance) = (Mode::Idle, None, false, 0);
        self.anchors.clear();
        self.preempt_drawn.clear();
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
            pose: None,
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
            op.mode = Mode::Driving { robot: 0, clear_steps: 0, settle: None, past: None };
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

    /// A state in a labelled situation, with the tasks it is consistent with.
    fn at(situation: &str, consistent: &[&str]) -> Transition {
        Transition { situation: situation.into(), ..state(consistent) }
    }

    fn one<'a>(status: RobotStatus, t: &'a Transition, intended: &'static str) -> [RobotView<'a>; 1] {
        [RobotView { status, episode: 0, transition: Some(t), intended_task: intended, accepts_handback: true, takes_back_itself: false }]
    }

    #[test]
    fn distrust_is_learnt_per_situation_and_carries_to_other_tasks_and_layouts() {
        let mut op = SimulatedOperator::new(exact(), 3, 0);
        // Seen going the wrong way with the vegetable, in layout 1, on one task.
        op.episode_ended(0, "meat_plate_veg_oven_1", false, Some(&at("1/veg@plate/carry", &["meat_plate_veg_plate_1"])));
        assert_eq!(op.distrusted(), ["veg@plate/lift"], "the choice, not the carry nor the task");
        // Another task in the other layout, approaching the same choice: watched, no side task.
        let approaching = at("2/veg@plate/transition", &["meat_plate_veg_oven_2", "meat_plate_veg_plate_2"]);
        let mut log = EventLog::default();
        op.tick(&FleetView { time: 0.0, dt: 0.1, requests: &[], robots: &one(RobotStatus::Autonomous, &approaching, "meat_plate_veg_plate_2") }, &mut log);
        assert_eq!(op.attending(), Some(0));
        // The meat's choice, which it has not seen go wrong, it trusts.
        let mut op2 = SimulatedOperator::new(exact(), 3, 0);
        op2.episode_ended(0, "meat_plate_veg_oven_1", false, Some(&at("1/veg@plate/carry", &["meat_plate_veg_plate_1"])));
        let meat = at("2/meat/reach", &["meat_plate_veg_oven_2", "meat_plate_veg_plate_2", "meat_oven_veg_oven_2"]);
        op2.tick(&FleetView { time: 0.0, dt: 0.1, requests: &[], robots: &one(RobotStatus::Autonomous, &meat, "meat_plate_veg_plate_2") }, &mut log);
        assert_eq!(op2.attending(), None, "off to the side task");
        // A new session keeps what was learnt.
        op.begin_session();
        assert_eq!(op.distrusted(), ["veg@plate/lift"]);
    }

    #[test]
    fn a_distrusted_choice_is_taken_over_before_the_robot_commits_as_often_as_the_prior_says() {
        let lift = at("2/veg@plate/lift", &["meat_plate_veg_oven_2", "meat_plate_veg_plate_2"]);
        let takeovers = |p: f64, seed: u64| {
            let mut op = SimulatedOperator::new(OperatorConfig { preempt_probability: p, ..exact() }, 3, seed);
            op.episode_ended(0, "meat_plate_veg_oven_1", false, Some(&at("1/veg@plate/carry", &["meat_plate_veg_plate_1"])));
            let mut log = EventLog::default();
            // Looking at the robots, one robot reaches the choice; ticks until the operator acts.
            let first = (0..30).find_map(|k| match op.tick(&FleetView { time: k as f64 * 0.1, dt: 0.1, requests: &[], robots: &one(RobotStatus::Autonomous, &lift, "meat_plate_veg_plate_2") }, &mut log) {
                Some(OperatorCommand::TakeOver { overriding: true, .. }) => Some(k),
                _ => None,
            });
            (first, log)
        };
        let (first, log) = takeovers(1.0, 0);
        assert_eq!(first, Some(0), "at once, before the commit");
        assert!(log.events.iter().any(|e| e.kind == EventKind::Override && e.detail.as_deref() == Some("preempt")));
        assert_eq!(takeovers(0.0, 0).0, None, "never at 0");
        // Drawn once per reaching: at 0.5, about half of 200 operators take it over.
        let taken = (0..200).filter(|&seed| takeovers(0.5, seed).0.is_some()).count();
        assert!((70..=130).contains(&taken), "{taken} of 200");
    }

    #[test]
    fn a_robot_stuck_for_the_stall_time_is_taken_over_and_driven_out_of_its_subtask() {
        let config = OperatorConfig { side_task: false, ..exact() };
        let mut op = SimulatedOperator::new(config.clone(), 3, 0).with_end_effector(0..3);
        let stuck = Transition { observation: vec![0.1, 0.2, 0.05, 0.0], subtask: "reach_veg".into(), ..at("1/veg@plate/transition", &["a", "b"]) };
        let mut log = EventLog::default();
        let mut status = RobotStatus::Autonomous;
        let mut took = None;
        for k in 0..200 {
            let now = k as f64 * 0.1;
            match op.tick(&FleetView { time: now, dt: 0.1, requests: &[], robots: &one(status, &stuck, "a") }, &mut log) {
                Some(OperatorCommand::TakeOver { overriding: true, .. }) => {
                    took = Some(now);
                    status = RobotStatus::Teleoperated;
                }
                Some(OperatorCommand::HandBack { .. }) => panic!("handed back while still in the subtask it was stuck in"),
                _ => {}
            }
        }
        let took = took.expect("taken over");
        assert!((took - config.stall_seconds).abs() < 0.15, "after {took:.1} s");
        assert!(log.events.iter().any(|e| e.kind == EventKind::Override && e.detail.as_deref() == Some("stalled")));
        assert_eq!(op.distrusted(), ["veg@plate/transition"], "where it got stuck");
        // Moving on resets the clock: a robot that advances a little each second is no stall.
        let mut op = SimulatedOperator::new(config.clone(), 3, 0).with_end_effector(0..3);
        for k in 0..300 {
            let x = 0.03 * (k / 10) as f32;
            let moving = Transition { observation: vec![x, 0.2, 0.05, 0.0], subtask: "reach_veg".into(), ..at("1/veg@plate/transition", &["a", "b"]) };
            let c = op.tick(&FleetView { time: k as f64 * 0.1, dt: 0.1, requests: &[], robots: &one(RobotStatus::Autonomous, &moving, "a") }, &mut log);
            assert!(!matches!(c, Some(OperatorCommand::TakeOver { .. })), "a moving robot taken over at {k}");
        }
    }

    #[test]
    fn without_a_side_task_the_operator_stays_in_the_robot_view() {
        let t = state(&["veg_oven", "veg_plate"]);
        for (side_task, switches) in [(true, true), (false, false)] {
            let mut op = SimulatedOperator::new(OperatorConfig { side_task, ..exact() }, 3, 0);
            let mut log = EventLog::default();
            let mut always_robots = true;
            for k in 0..100 {
                op.tick(&FleetView { time: k as f64 * 0.1, dt: 0.1, requests: &[], robots: &one(RobotStatus::Autonomous, &t, "veg_plate") }, &mut log);
                always_robots &= op.view() == Some(View::Robots);
            }
            assert_eq!(log.count(EventKind::SideTaskAnswer) > 0, switches, "side task {side_task}");
            assert_eq!(always_robots, !switches, "side task {side_task}");
        }
    }
}
