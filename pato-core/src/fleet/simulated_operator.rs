//! The simulated operator: reacts to requests after a reaction time (plus a switch cost when it
//! moves to another robot), teleoperates through the scripted expert toward its own intended
//! task, slower and noisier than the script, hands back once the decision point or unseen part
//! is behind (after a question about the task or an override: once the episode has committed
//! to the operator's task), watches the robot it just left and overrides it when it pursues the
//! wrong subtask, and plays side tasks (the paper's odd-character game) when nothing needs it,
//! glancing at the next robot working on its own after each one. It never hands back a robot
//! headed for the wrong branch, and once it has seen a robot go wrong on a task (an override,
//! or an episode failing off course) it keeps an eye on robots doing that task until they have
//! committed to a branch: the distrust a person learns.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use super::event_log::{Event, EventKind, EventLog};
use super::operator::{FleetView, Operator, OperatorCommand, RobotStatus};
use crate::agent::RequestReason;
use crate::bridge::Transition;
use crate::config::{AttendRule, OperatorConfig};

#[derive(Debug, Clone, PartialEq)]
enum Mode {
    Idle,
    SideTask,
    Moving { robot: usize, arrive: f64, reason: RequestReason },
    /// `settle`: after a question about the task or an override, the operator keeps driving
    /// until the episode has committed on the operator's side: fewer tasks consistent than
    /// this many (the count at a question's takeover; one more than the wrong branch had at an
    /// override), the intended one among them.
    Driving { robot: usize, clear_steps: usize, settle: Option<usize> },
    Watching { robot: usize, until: f64, wrong_since: Option<f64> },
}

pub struct SimulatedOperator {
    config: OperatorConfig,
    continuous_actions: usize,
    mode: Mode,
    last_robot: Option<usize>,
    /// Time left on the side task in progress (kept while the operator helps a robot).
    side_task_left: Option<f64>,
    /// After each side task the operator glances at the next robot working on its own.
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
        Self { config, continuous_actions, mode: Mode::Idle, last_robot: None, side_task_left: None, glance_due: false, next_glance: 0, distrust: vec![], rng: StdRng::seed_from_u64(seed) }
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
                    return Some(OperatorCommand::TakeOver { robot, overriding: false });
                }
                self.mode = Mode::Idle;
                return None;
            }
            _ => {}
        }
        // Free (idle, watching, or in a side task): requests come first.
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
                    let wrong_branch = r.transition.map_or(0, |t| t.consistent.len());
                    self.mode = Mode::Driving { robot, clear_steps: 0, settle: Some(wrong_branch + 1) };
                    return Some(OperatorCommand::TakeOver { robot, overriding: true });
                }
                // Keep watching while the robot is off course or the watch time lasts.
                self.mode = if wrong_since.is_some() || now < until { Mode::Watching { robot, until, wrong_since } } else { Mode::Idle };
                None
            }
            Mode::Idle => {
                let n = view.robots.len();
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
                let left = match self.side_task_left.take() {
                    Some(left) => left,
                    None => self.log_normal(self.config.side_task_seconds, self.config.side_task_spread),
                };
                self.side_task_left = Some(left);
                log.push(Event::new(now, EventKind::SideTaskStart));
                self.mode = Mode::SideTask;
                None
            }
            Mode::SideTask => {
                let left = self.side_task_left.unwrap_or(0.0) - view.dt;
                if left <= 0.0 {
                    log.push(Event::new(now, EventKind::SideTaskDone));
                    self.side_task_left = None;
                    self.glance_due = true;
                    self.mode = Mode::Idle;
                } else {
                    self.side_task_left = Some(left);
                }
                None
            }
            Mode::Driving { .. } | Mode::Moving { .. } => unreachable!("handled above"),
        }
    }

    fn attending(&self) -> Option<usize> {
        match self.mode {
            Mode::Moving { robot, .. } | Mode::Driving { robot, .. } | Mode::Watching { robot, .. } => Some(robot),
            Mode::Idle | Mode::SideTask => None,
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
    use crate::fleet::RobotView;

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
        // A failure on course (a fumble, the step limit) teaches nothing.
        let mut unmoved = SimulatedOperator::new(OperatorConfig::default(), 3, 0);
        unmoved.episode_ended(0, "veg_plate", false, Some(&state(&["veg_plate"])));
        let mut robots = vec![];
        unmoved.tick(&view(0.0, RobotStatus::Autonomous, &undecided, &mut robots), &mut log);
        assert_eq!(unmoved.attending(), None);
    }
}
