//! A person at the web console as the session's operator: the other implementation of
//! [`Operator`] beside the simulated one. It knows nothing of the web: the page's messages
//! arrive, already parsed, through a channel ([`ConsoleInput`]), and what the page should show
//! leaves through a callback ([`ServerMessage`]), so the session loop, the recording and the
//! metrics are the ones `pato-train collect` uses.
//!
//! The person's commands are checked here (a take-over of a robot that is resetting, a
//! hand-back under a method without a policy) and refused with an error message rather than
//! passed on. The robot selected and under control steps with the person's current input at
//! every tick while a page is connected and shows the robot view; with no page (a closed
//! tab) or on the side task it holds still, and reconnecting resumes. The clock is paced to
//! real time here, the one operator that lives in it; the session starts when the first page
//! connects.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::console_protocol::{ClientMessage, ConsoleState, ConsoleView, Hello, PageState, RobotState, ServerMessage, SideTaskItem, ThresholdLines};
use super::event_log::{Event, EventKind, EventLog};
use super::operator::{FleetView, Operator, OperatorCommand, RobotStatus, RobotView};
use crate::bridge::EnvSpec;
use crate::seeds::{self, Stream};

/// What reaches the operator from the pages, each named by the id the server gave its socket.
#[derive(Debug, Clone, PartialEq)]
pub enum ConsoleInput {
    /// A page opened its socket.
    Connected { page: u64 },
    /// A page's socket closed: the robot it drove stops and has no driver.
    Disconnected { page: u64 },
    /// Nothing came from the page for longer than the heartbeat: the robot it drives stops
    /// until the page speaks again (dead man).
    Silent { page: u64 },
    Message { page: u64, message: ClientMessage },
}

/// One open page: the person at it looks at their own robot and drives it with their own input.
#[derive(Debug, Clone, PartialEq)]
struct Page {
    selected: usize,
    view: ConsoleView,
    axes: [f32; 3],
    silent: bool,
}

/// Pairs of look-alike characters for the odd-character game: the item is a string of the
/// first with one of the second.
const LOOK_ALIKES: [(char, char); 8] = [('O', 'Q'), ('E', 'F'), ('b', 'd'), ('l', '1'), ('M', 'N'), ('p', 'q'), ('8', 'B'), ('C', 'G')];
/// Characters per side-task item.
const ITEM_LENGTH: usize = 14;

/// How the console operator runs; the CLI fills it from its flags.
#[derive(Debug, Clone)]
pub struct ConsoleSettings {
    /// The share of the action bound a full stick or a held key moves per step.
    pub teleop_scale: f32,
    /// Pace the clock to real time (a person); off only in unit tests.
    pub real_time: bool,
    /// Wait for the first page before the clock starts.
    pub wait_for_page: bool,
    pub seed: u64,
    /// Set from outside (Ctrl-C) to end the session as the page's End button does.
    pub stop: Option<&'static AtomicBool>,
}

struct SideTask {
    id: u64,
    text: String,
    odd: usize,
}

/// The robots' joint positions at one tick, for camera views rendered elsewhere.
#[derive(Debug, Clone, PartialEq)]
pub struct Poses {
    /// Simulated seconds.
    pub time: f64,
    /// The robots the open pages look at.
    pub selected: Vec<usize>,
    /// Per robot; None where its worker sends no poses or it has no state yet.
    pub poses: Vec<Option<Vec<f64>>>,
}

pub struct ConsoleOperator<'a> {
    inputs: Receiver<ConsoleInput>,
    publish: Box<dyn FnMut(ServerMessage) + 'a>,
    on_poses: Option<Box<dyn FnMut(Poses) + 'a>>,
    hello: Hello,
    settings: ConsoleSettings,
    /// Observation offsets: end effector, finger opening, and each object's position.
    eef: Option<usize>,
    opening: Option<usize>,
    objects: Vec<usize>,
    action_low: Vec<f32>,
    action_high: Vec<f32>,
    /// Whether the action's last dimension is the gripper (Space), else every one is an axis.
    gripper: bool,
    pages: std::collections::BTreeMap<u64, Page>,
    /// The page that spoke last: its selection and view are the operator's in the event log
    /// and the metrics (one person, the paper's case, has one page).
    active: Option<u64>,
    /// Per robot: the page that holds it (took it over), which alone drives it.
    drivers: Vec<Option<u64>>,
    gripper_closed: Vec<bool>,
    signals: Vec<(Option<f32>, Option<f32>)>,
    /// Per robot: whether the gate would take it back now, while the person holds it.
    handbacks: Vec<Option<bool>>,
    /// Per robot: the models its episode runs, where they can change.
    models: Vec<Option<crate::agent::ModelsLabel>>,
    side_task: SideTask,
    answered: usize,
    misses: usize,
    demonstrations: usize,
    commands: VecDeque<OperatorCommand>,
    /// This tick's drives beyond the one `tick` returned (several people, one robot each).
    more_drives: Vec<OperatorCommand>,
    /// Events of the log already turned into notices.
    seen_events: usize,
    ended: bool,
    /// Wall time of simulated time 0, once the clock runs.
    clock: Option<Instant>,
    lag: f64,
    rng: StdRng,
}

impl<'a> ConsoleOperator<'a> {
    /// `hello` is completed from `spec` (objects, subtasks, the step at full deflection).
    pub fn new(spec: &EnvSpec, mut hello: Hello, settings: ConsoleSettings, inputs: Receiver<ConsoleInput>, publish: impl FnMut(ServerMessage) + 'a) -> Self {
        let offset = |name: &str| spec.slice(name).map(|s| s.start);
        let movable: Vec<_> = spec.observation_slices.iter().filter(|s| s.name != "eef_pos" && s.name.ends_with("_pos") && s.size == 3).collect();
        hello.objects = movable.iter().map(|s| s.name.trim_end_matches("_pos").trim_start_matches("block_").to_string()).collect();
        hello.subtasks = spec.subtasks.clone();
        let robots = hello.robots;
        for k in 0..3 {
            hello.max_step[k] = spec.action_high.get(k).copied().unwrap_or(0.0) * settings.teleop_scale;
        }
        let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::ConsoleSideTask { seed: settings.seed }));
        let side_task = new_item(&mut rng, 0);
        Self {
            inputs,
            publish: Box::new(publish),
            on_poses: None,
            settings,
            eef: offset("eef_pos"),
            opening: offset("gripper"),
            objects: movable.iter().map(|s| s.start).collect(),
            action_low: spec.action_low.clone(),
            action_high: spec.action_high.clone(),
            gripper: spec.gripper,
            hello,
            pages: Default::default(),
            active: None,
            drivers: vec![None; robots],
            gripper_closed: vec![false; robots],
            signals: vec![(None, None); robots],
            handbacks: vec![None; robots],
            models: vec![None; robots],
            side_task,
            answered: 0,
            misses: 0,
            demonstrations: 0,
            commands: VecDeque::new(),
            more_drives: vec![],
            seen_events: 0,
            ended: false,
            clock: None,
            lag: 0.0,
            rng,
        }
    }

    /// Hands every tick's poses to `f` as soon as the step that made them is done: before the
    /// clock waits for real time, so that a camera view of a state is on its way up to one
    /// control step before the state's own message.
    pub fn on_poses(mut self, f: impl FnMut(Poses) + 'a) -> Self {
        self.on_poses = Some(Box::new(f));
        self
    }

    /// What a page is sent first.
    pub fn hello(&self) -> &Hello {
        &self.hello
    }

    fn error(&mut self, message: impl Into<String>) {
        (self.publish)(ServerMessage::Error { message: message.into() });
    }

    /// Waits for real time to reach the simulated `time`; a clock that fell behind (a slow
    /// tick) is moved on rather than made up in a burst.
    fn pace(&mut self, time: f64, dt: f64) {
        if !self.settings.real_time {
            return;
        }
        let Some(start) = self.clock else {
            self.clock = Some(Instant::now() - Duration::from_secs_f64(time));
            return;
        };
        let due = start + Duration::from_secs_f64(time + self.lag);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        } else if (now - due).as_secs_f64() > dt {
            self.lag += (now - due).as_secs_f64();
        }
    }

    /// The operator's view: the active page's (robots when no page is open).
    fn view(&self) -> ConsoleView {
        self.active.and_then(|p| self.pages.get(&p)).map_or(ConsoleView::Robots, |p| p.view)
    }

    /// The operator's selection: the active page's.
    fn selected(&self) -> usize {
        self.active.and_then(|p| self.pages.get(&p)).map_or(0, |p| p.selected)
    }

    fn input(&mut self, input: ConsoleInput, view: &FleetView<'_>, log: &mut EventLog) {
        match input {
            ConsoleInput::Connected { page } => {
                self.pages.insert(page, Page { selected: 0, view: ConsoleView::Robots, axes: [0.0; 3], silent: false });
                self.active.get_or_insert(page);
            }
            ConsoleInput::Disconnected { page } => {
                self.pages.remove(&page);
                // Its robots hold still and wait for someone to take them over.
                self.drivers.iter_mut().filter(|d| **d == Some(page)).for_each(|d| *d = None);
                if self.active == Some(page) {
                    self.active = self.pages.keys().next().copied();
                }
            }
            ConsoleInput::Silent { page } => {
                if let Some(p) = self.pages.get_mut(&page) {
                    p.silent = true;
                    p.axes = [0.0; 3];
                }
            }
            ConsoleInput::Message { page, message } => {
                if let Some(p) = self.pages.get_mut(&page) {
                    p.silent = false;
                    self.active = Some(page);
                    self.handle(page, message, view, log);
                }
            }
        }
    }

    /// Handles one page's message; commands for the session are queued, one goes out per tick.
    fn handle(&mut self, page: u64, message: ClientMessage, view: &FleetView<'_>, log: &mut EventLog) {
        let n = view.robots.len();
        let robot_of = |m: &ClientMessage| match m {
            ClientMessage::Select { robot } | ClientMessage::TakeOver { robot } | ClientMessage::HandBack { robot } | ClientMessage::Reset { robot } => Some(*robot),
            _ => None,
        };
        if let Some(robot) = robot_of(&message)
            && robot >= n
        {
            return self.error(format!("no robot index {robot}: the session has robot indices 0 to {}", n - 1));
        }
        let needs_robot_view = matches!(message, ClientMessage::TakeOver { .. } | ClientMessage::HandBack { .. } | ClientMessage::Reset { .. });
        let page_view = self.pages[&page].view;
        if needs_robot_view && page_view != ConsoleView::Robots {
            return self.error("the side task is on screen: switch to the robot view first");
        }
        // A robot another page holds is theirs until they hand it back or close their page.
        if let ClientMessage::TakeOver { robot } | ClientMessage::HandBack { robot } | ClientMessage::Reset { robot } = message
            && self.drivers[robot].is_some_and(|d| d != page)
        {
            return self.error(format!("robot {} is driven from another page: it is theirs until they hand it back or close their page", robot + 1));
        }
        match message {
            ClientMessage::Select { robot } => self.pages.get_mut(&page).expect("an open page").selected = robot,
            ClientMessage::TakeOver { robot } => {
                let r = &view.robots[robot];
                self.pages.get_mut(&page).expect("an open page").selected = robot;
                match r.status {
                    RobotStatus::Waiting if view.requests.iter().any(|q| q.robot == robot) => {
                        self.drivers[robot] = Some(page);
                        self.commands.push_back(OperatorCommand::TakeOver { robot, overriding: false });
                    }
                    RobotStatus::Autonomous => {
                        log.push(Event::new(view.time, EventKind::Override).robot(robot, r.episode, step(r)));
                        self.drivers[robot] = Some(page);
                        self.commands.push_back(OperatorCommand::TakeOver { robot, overriding: true });
                    }
                    // Under control with nobody driving (its page closed): this page holds it now.
                    RobotStatus::Teleoperated => self.drivers[robot] = Some(page),
                    status => self.error(format!("robot {} is {}: nothing to take over", robot + 1, status_name(status))),
                }
            }
            ClientMessage::HandBack { robot } => {
                let r = &view.robots[robot];
                if !r.accepts_handback {
                    self.error(format!("the {} method has no policy to hand robot {} back to", self.hello.method, robot + 1));
                } else if r.takes_back_itself {
                    self.error(format!("under {} the robot takes control back itself", self.hello.method));
                } else if r.status != RobotStatus::Teleoperated {
                    self.error(format!("robot {} is {}, not under your control", robot + 1, status_name(r.status)));
                } else {
                    self.commands.push_back(OperatorCommand::HandBack { robot });
                }
            }
            ClientMessage::Reset { robot } => match view.robots[robot].status {
                RobotStatus::Autonomous | RobotStatus::Waiting | RobotStatus::Teleoperated => self.commands.push_back(OperatorCommand::Reset { robot }),
                status => self.error(format!("robot {} is {}: nothing to reset", robot + 1, status_name(status))),
            },
            ClientMessage::Input { axes, gripper_closed } => {
                if axes.iter().any(|a| !a.is_finite()) {
                    return self.error("input axes must be finite numbers");
                }
                let p = self.pages.get_mut(&page).expect("an open page");
                p.axes = axes.map(|a| a.clamp(-1.0, 1.0));
                // The gripper of the robot this page drives; another's is not its to move.
                let robot = p.selected;
                if self.drivers[robot] == Some(page) {
                    self.gripper_closed[robot] = gripper_closed;
                }
            }
            ClientMessage::View { view: to } => {
                let p = self.pages.get_mut(&page).expect("an open page");
                if to != p.view {
                    p.view = to;
                    // The hand on the stick leaves it.
                    p.axes = [0.0; 3];
                    log.push(Event::new(view.time, EventKind::ViewSwitch).detail(to.as_str()));
                }
            }
            ClientMessage::Answer { item, position } => {
                if page_view != ConsoleView::SideTask {
                    self.error("the robot view is on screen: switch to the side task to answer");
                } else if item != self.side_task.id {
                    self.error(format!("item {item} is no longer on screen (item {} is)", self.side_task.id));
                } else if position >= self.side_task.text.chars().count() {
                    self.error(format!("position {position} is beyond the item's {} characters (0 to {})", self.side_task.text.chars().count(), self.side_task.text.chars().count() - 1));
                } else if position == self.side_task.odd {
                    log.push(Event::new(view.time, EventKind::SideTaskAnswer));
                    self.answered += 1;
                    self.side_task = new_item(&mut self.rng, item + 1);
                } else {
                    self.misses += 1;
                    (self.publish)(ServerMessage::Notice { robot: None, text: format!("not the odd one (character {})", position + 1) });
                }
            }
            ClientMessage::EndSession => self.ended = true,
            ClientMessage::Ping { id } => (self.publish)(ServerMessage::Pong { id, time: view.time }),
        }
    }

    /// Notices for what the person should know from the events since the last tick.
    fn notices(&mut self, log: &EventLog) {
        let new: Vec<Event> = log.events[self.seen_events.min(log.events.len())..].to_vec();
        self.seen_events = log.events.len();
        for e in new {
            let text = match e.kind {
                EventKind::HandbackRefused => "the hand-back was refused: the robot would ask again at once; keep driving".to_string(),
                EventKind::Success => {
                    self.demonstrations += 1;
                    "success: a demonstration".to_string()
                }
                EventKind::WrongTask => format!("the scene satisfies {}, not the intended task: undo it or reset", e.detail.clone().unwrap_or_default()),
                EventKind::WrongSubtask => format!("it committed to {}, not the task it should do: take over and steer it back, or reset", e.detail.clone().unwrap_or_default()),
                EventKind::Failure => "the episode failed".to_string(),
                EventKind::StepCap => "the episode reached the step cap".to_string(),
                EventKind::Error => format!("its simulator failed: {}", e.detail.clone().unwrap_or_default()),
                _ => continue,
            };
            (self.publish)(ServerMessage::Notice { robot: e.robot, text });
        }
    }

    fn robot_state(&self, i: usize, r: &RobotView<'_>, view: &FleetView<'_>) -> RobotState {
        let obs = r.transition.map(|t| t.observation.as_slice()).unwrap_or(&[]);
        let xyz = |at: Option<usize>| at.and_then(|k| obs.get(k..k + 3)).map_or([0.0; 3], |v| [v[0], v[1], v[2]]);
        RobotState {
            status: status_name(r.status).to_string(),
            episode: r.episode,
            step: step(r),
            intended: r.intended_task.to_string(),
            subtask: r.transition.map(|t| t.subtask.clone()).unwrap_or_default(),
            asking: view.requests.iter().find(|q| q.robot == i).map(|q| q.reason.as_str().to_string()),
            driven: r.status == RobotStatus::Teleoperated && self.driving_page(i).is_some(),
            driver: self.drivers[i],
            task_uncertainty: self.signals[i].0,
            policy_uncertainty: self.signals[i].1,
            eef: xyz(self.eef),
            opening: self.opening.and_then(|k| obs.get(k).copied()).unwrap_or(0.0),
            gripper_closed: self.gripper_closed[i],
            objects: self.objects.iter().map(|&k| xyz(Some(k))).collect(),
            consistent: r.transition.map(|t| t.consistent.clone()).unwrap_or_default(),
            handback_accepted: if matches!(r.status, RobotStatus::Waiting | RobotStatus::Teleoperated) && r.accepts_handback { self.handbacks[i] } else { None },
            models: self.models[i].as_ref().map(|m| m.label.clone()),
            thresholds: self.models[i].as_ref().and_then(|m| m.thresholds).map(|(omega, gamma)| ThresholdLines { omega, gamma }),
        }
    }

    /// The page driving `robot` now: its holder, open, heard from within the heartbeat, on the
    /// robot view and looking at it.
    fn driving_page(&self, robot: usize) -> Option<&Page> {
        let page = self.pages.get(&self.drivers[robot]?)?;
        (!page.silent && page.view == ConsoleView::Robots && page.selected == robot).then_some(page)
    }

    /// The action for the driven robot from its page's input.
    fn action(&self, robot: usize, axes: [f32; 3]) -> Vec<f32> {
        let n = self.action_high.len();
        let axes_driven = n - self.gripper as usize;
        let mut action: Vec<f32> = (0..axes_driven).map(|k| axes.get(k).copied().unwrap_or(0.0) * self.action_high[k] * self.settings.teleop_scale).collect();
        if self.gripper {
            action.push(if self.gripper_closed[robot] { self.action_high[n - 1] } else { self.action_low[n - 1] });
        }
        action
    }
}

fn step(r: &RobotView<'_>) -> usize {
    r.transition.map_or(0, |t| t.step)
}

fn status_name(s: RobotStatus) -> &'static str {
    match s {
        RobotStatus::Resetting => "resetting",
        RobotStatus::Autonomous => "autonomous",
        RobotStatus::Waiting => "waiting",
        RobotStatus::Teleoperated => "teleoperated",
        RobotStatus::Dead => "dead",
    }
}

fn new_item(rng: &mut StdRng, id: u64) -> SideTask {
    let (common, odd_char) = LOOK_ALIKES[rng.random_range(0..LOOK_ALIKES.len())];
    let odd = rng.random_range(0..ITEM_LENGTH);
    let text = (0..ITEM_LENGTH).map(|k| if k == odd { odd_char } else { common }).collect();
    SideTask { id, text, odd }
}

impl Operator for ConsoleOperator<'_> {
    fn tick(&mut self, view: &FleetView<'_>, log: &mut EventLog) -> Option<OperatorCommand> {
        if self.clock.is_none() && self.settings.wait_for_page {
            // The session starts when the person is there.
            while self.pages.is_empty() && !self.ends_session() {
                match self.inputs.recv_timeout(Duration::from_millis(200)) {
                    Ok(input) => self.input(input, view, log),
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => self.ended = true,
                }
            }
        }
        if let Some(f) = &mut self.on_poses {
            let mut selected: Vec<usize> = self.pages.values().map(|p| p.selected).collect();
            selected.sort_unstable();
            selected.dedup();
            f(Poses { time: view.time, selected, poses: view.robots.iter().map(|r| r.transition.and_then(|t| t.pose.clone())).collect() });
        }
        self.pace(view.time, view.dt);
        loop {
            match self.inputs.try_recv() {
                Ok(input) => self.input(input, view, log),
                Err(TryRecvError::Empty) => break,
                // The server is gone: nobody can operate any more.
                Err(TryRecvError::Disconnected) => {
                    self.ended = true;
                    break;
                }
            }
        }
        self.notices(log);
        // A robot no longer under control has no driver, unless a take-over of it is queued.
        for (i, r) in view.robots.iter().enumerate() {
            let queued = self.commands.iter().any(|c| matches!(c, OperatorCommand::TakeOver { robot, .. } if *robot == i));
            if r.status != RobotStatus::Teleoperated && !queued {
                self.drivers[i] = None;
            }
        }
        let state = ConsoleState {
            time: view.time,
            view: self.view(),
            selected: self.selected(),
            pages: self.pages.iter().map(|(&id, p)| PageState { id, selected: p.selected, view: p.view }).collect(),
            robots: view.robots.iter().enumerate().map(|(i, r)| self.robot_state(i, r, view)).collect(),
            side_task: SideTaskItem { id: self.side_task.id, text: self.side_task.text.clone() },
            side_tasks_answered: self.answered,
            side_task_misses: self.misses,
            demonstrations: self.demonstrations,
            lag_seconds: self.lag,
        };
        (self.publish)(ServerMessage::State(state));
        // Every held robot its page drives steps with that page's input.
        let mut drives: VecDeque<OperatorCommand> = (0..view.robots.len())
            .filter(|&i| view.robots[i].status == RobotStatus::Teleoperated)
            .filter_map(|i| self.driving_page(i).map(|p| OperatorCommand::Drive { robot: i, action: self.action(i, p.axes) }))
            .collect();
        let command = self.commands.pop_front().or_else(|| drives.pop_front());
        self.more_drives = drives.into();
        command
    }

    fn more_drives(&mut self) -> Vec<OperatorCommand> {
        std::mem::take(&mut self.more_drives)
    }

    fn attending(&self) -> Option<usize> {
        (!self.pages.is_empty() && self.view() == ConsoleView::Robots).then(|| self.selected())
    }

    fn models_in_use(&mut self, robot: usize, models: &crate::agent::ModelsLabel) {
        if let Some(m) = self.models.get_mut(robot) {
            *m = Some(models.clone());
        }
    }

    fn signals(&mut self, robot: usize, task_uncertainty: Option<f32>, policy_uncertainty: Option<f32>) {
        if let Some(s) = self.signals.get_mut(robot) {
            *s = (task_uncertainty, policy_uncertainty);
        }
    }

    fn wants_live_gate(&self) -> bool {
        self.hello.accepts_handback
    }

    fn handback_check(&mut self, robot: usize, accepted: Option<bool>) {
        if let Some(h) = self.handbacks.get_mut(robot) {
            *h = accepted;
        }
    }

    fn ends_session(&self) -> bool {
        self.ended || self.settings.stop.is_some_and(|s| s.load(Ordering::Relaxed))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    //! The operator against hand-made fleet views (the session loop with the real simulator is
    //! tested end to end through the browser).

    use std::sync::mpsc::{Sender, channel};

    use super::*;
    use crate::agent::RequestReason;
    use crate::bridge::{ObservationSlice, Transition};
    use crate::fleet::OpenRequest;

    fn spec() -> EnvSpec {
        let slice = |name: &str, start, size| ObservationSlice { name: name.into(), start, size };
        EnvSpec {
            name: "blocks".into(),
            observation_size: 14,
            observation_slices: vec![slice("eef_pos", 0, 3), slice("eef_vel", 3, 3), slice("gripper", 6, 1), slice("block_middle_pos", 7, 3), slice("block_middle_quat", 10, 4)],
            observation_names: (0..14).map(|k| format!("o{k}")).collect(),
            action_size: 4,
            action_low: vec![-0.03, -0.03, -0.03, -1.0],
            action_high: vec![0.03, 0.03, 0.03, 1.0],
            action_names: vec!["dx".into(), "dy".into(), "dz".into(), "gripper".into()],
            control_hz: 10.0,
            max_episode_steps: 120,
            tasks: vec!["stack_left".into(), "stack_right".into()],
            subtasks: vec!["reach".into(), "grasp".into()],
            default_expert_noise: 0.1,
            robot_state_size: None,
            gripper: true,
        }
    }

    pub(crate) fn hello(robots: usize) -> Hello {
        Hello {
            experiment: "t".into(),
            environment: "blocks".into(),
            method: "pato".into(),
            robots,
            control_hz: 10.0,
            accepts_handback: true,
            thresholds: None,
            objects: vec![],
            subtasks: vec![],
            max_step: [0.0; 3],
            session_seconds: 60.0,
            cameras: vec![],
            workspace: None,
            fixtures: vec![],
        }
    }

    fn transition() -> Transition {
        let mut observation = vec![0.0; 14];
        observation[..3].copy_from_slice(&[0.01, 0.02, 0.18]);
        observation[6] = 0.9;
        observation[7..10].copy_from_slice(&[0.0, 0.0, 0.025]);
        Transition {
            observation,
            subtask: "reach".into(),
            decision_point: false,
            unseen: false,
            achieved: None,
            success: false,
            done: false,
            step: 3,
            consistent: vec!["stack_left".into(), "stack_right".into()],
            failed: false,
            situation: String::new(),
            expert_action: None,
            pose: None,
        }
    }

    struct Rig {
        op: ConsoleOperator<'static>,
        tx: Sender<ConsoleInput>,
        out: std::rc::Rc<std::cell::RefCell<Vec<ServerMessage>>>,
        log: EventLog,
    }

    /// A console off the real-time clock that starts at once: for tests of the bookkeeping.
    pub(crate) fn settings() -> ConsoleSettings {
        ConsoleSettings { teleop_scale: 0.5, real_time: false, wait_for_page: false, seed: 0, stop: None }
    }

    fn rig(robots: usize) -> Rig {
        let (tx, rx) = channel();
        let out = std::rc::Rc::new(std::cell::RefCell::new(vec![]));
        let sink = out.clone();
        let op = ConsoleOperator::new(&spec(), hello(robots), settings(), rx, move |m| sink.borrow_mut().push(m));
        Rig { op, tx, out, log: EventLog::default() }
    }

    impl Rig {
        fn send(&self, m: ClientMessage) {
            self.tx.send(ConsoleInput::Message { page: 1, message: m }).unwrap();
        }

        /// One tick over robots in these states (robot `k` asks when `Waiting`).
        fn tick(&mut self, statuses: &[RobotStatus]) -> Option<OperatorCommand> {
            let t = transition();
            let requests: Vec<OpenRequest> = statuses.iter().enumerate().filter(|(_, s)| **s == RobotStatus::Waiting).map(|(robot, _)| OpenRequest { robot, since: 0.0, reason: RequestReason::UncertainTask }).collect();
            let robots: Vec<RobotView<'_>> = statuses.iter().map(|&status| RobotView { status, episode: 0, transition: Some(&t), intended_task: "stack_left", accepts_handback: true, takes_back_itself: false }).collect();
            self.op.tick(&FleetView { time: 1.0, dt: 0.1, requests: &requests, robots: &robots }, &mut self.log)
        }

        fn errors(&self) -> Vec<String> {
            self.out.borrow().iter().filter_map(|m| if let ServerMessage::Error { message } = m { Some(message.clone()) } else { None }).collect()
        }

        fn last_state(&self) -> ConsoleState {
            self.out.borrow().iter().rev().find_map(|m| if let ServerMessage::State(s) = m { Some(s.clone()) } else { None }).expect("a state was published")
        }
    }

    use RobotStatus::{Autonomous, Resetting, Teleoperated, Waiting};

    #[test]
    fn every_message_with_extreme_values_is_answered_without_a_panic() {
        let extremes_usize = [0, 1, 13, 14, usize::MAX / 2, usize::MAX];
        let extremes_u64 = [0, 1, u64::MAX];
        let extremes_f32 = [0.0, -0.0, 1.0, f32::MAX, f32::MIN, f32::MIN_POSITIVE, f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
        let mut messages = vec![ClientMessage::EndSession];
        for &robot in &extremes_usize {
            messages.extend([ClientMessage::Select { robot }, ClientMessage::TakeOver { robot }, ClientMessage::HandBack { robot }, ClientMessage::Reset { robot }]);
        }
        for &item in &extremes_u64 {
            messages.push(ClientMessage::Ping { id: item });
            for &position in &extremes_usize {
                messages.push(ClientMessage::Answer { item, position });
            }
        }
        for &a in &extremes_f32 {
            messages.push(ClientMessage::Input { axes: [a, -a, a], gripper_closed: true });
        }
        for view in [ConsoleView::SideTask, ConsoleView::Robots] {
            let mut r = rig(2);
            r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
            r.send(ClientMessage::View { view });
            r.tick(&[Teleoperated, Waiting]);
            let id = r.last_state().side_task.id;
            // The item on screen, at every extreme position (beyond it first: a right answer
            // moves on to the next item).
            for &position in extremes_usize.iter().rev() {
                r.send(ClientMessage::Answer { item: id, position });
            }
            for m in &messages {
                r.send(m.clone());
                if let Some(OperatorCommand::Drive { action, .. }) = r.tick(&[Teleoperated, Waiting]) {
                    assert!(action.iter().all(|a| a.is_finite() && a.abs() <= 1.0), "{m:?} drove with {action:?}");
                }
            }
            assert!(r.errors().iter().any(|e| e.contains("beyond the item")) || view == ConsoleView::Robots, "{:?}", r.errors());
        }
    }

    #[test]
    fn the_page_sees_whether_a_hand_back_would_be_taken_while_the_person_holds_a_robot() {
        let mut r = rig(3);
        assert!(r.op.wants_live_gate(), "a method with a policy: the gate runs on held robots");
        r.op.handback_check(0, Some(true));
        r.op.handback_check(1, Some(false));
        r.op.handback_check(2, Some(true));
        r.tick(&[Teleoperated, Waiting, Autonomous]);
        let held: Vec<Option<bool>> = r.last_state().robots.iter().map(|s| s.handback_accepted).collect();
        assert_eq!(held, [Some(true), Some(false), None], "an autonomous robot is not held: nothing to hand back");
        // The signals the live gate reports move the traces while the robot waits.
        r.op.signals(1, Some(3e-3), Some(1e-4));
        r.tick(&[Teleoperated, Waiting, Autonomous]);
        let waiting = &r.last_state().robots[1];
        assert_eq!((waiting.task_uncertainty, waiting.policy_uncertainty), (Some(3e-3), Some(1e-4)));
        let mut without = ConsoleOperator::new(&spec(), Hello { accepts_handback: false, ..hello(1) }, settings(), channel().1, |_| {});
        assert!(!without.wants_live_gate(), "unassisted: no gate to run");
        without.handback_check(0, None);
    }

    #[test]
    fn takeover_answers_a_request_or_overrides_and_the_input_drives_the_selected_robot() {
        let mut r = rig(2);
        r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
        r.send(ClientMessage::TakeOver { robot: 1 });
        assert_eq!(r.tick(&[Autonomous, Waiting]), Some(OperatorCommand::TakeOver { robot: 1, overriding: false }));
        assert_eq!(r.log.count(EventKind::Override), 0);
        r.send(ClientMessage::Input { axes: [1.0, -0.5, 3.0], gripper_closed: true });
        let drive = r.tick(&[Autonomous, Teleoperated]);
        assert_eq!(drive, Some(OperatorCommand::Drive { robot: 1, action: vec![0.015, -0.0075, 0.015, 1.0] }), "clamped to the bound, scaled by 0.5");
        let state = r.last_state();
        assert!(state.robots[1].driven && !state.robots[0].driven);
        assert_eq!(state.robots[1].eef, [0.01, 0.02, 0.18]);
        assert_eq!(state.robots[1].objects, vec![[0.0, 0.0, 0.025]]);
        // Robot 0 does not ask: taking it over is the override, logged as such.
        r.send(ClientMessage::TakeOver { robot: 0 });
        assert_eq!(r.tick(&[Autonomous, Teleoperated]), Some(OperatorCommand::TakeOver { robot: 0, overriding: true }));
        assert_eq!(r.log.count(EventKind::Override), 1);
        r.send(ClientMessage::HandBack { robot: 0 });
        assert_eq!(r.tick(&[Teleoperated, Teleoperated]), Some(OperatorCommand::HandBack { robot: 0 }));
        r.send(ClientMessage::Reset { robot: 1 });
        assert_eq!(r.tick(&[Autonomous, Teleoperated]), Some(OperatorCommand::Reset { robot: 1 }));
        assert!(r.errors().is_empty(), "{:?}", r.errors());
    }

    #[test]
    fn a_closed_tab_stops_its_robot_and_the_robot_waits_for_a_page_to_take_it() {
        let mut r = rig(1);
        r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
        // Under control with nobody driving: taking it over makes this page its driver.
        r.send(ClientMessage::TakeOver { robot: 0 });
        r.send(ClientMessage::Input { axes: [1.0, 0.0, 0.0], gripper_closed: false });
        let Some(OperatorCommand::Drive { action, .. }) = r.tick(&[Teleoperated]) else { panic!("the page drives its robot") };
        assert!(action[0] > 0.0);
        assert_eq!(r.last_state().robots[0].driver, Some(1));
        r.tx.send(ConsoleInput::Disconnected { page: 1 }).unwrap();
        assert_eq!(r.tick(&[Teleoperated]), None, "no page: the robot holds still");
        assert_eq!(r.op.attending(), None);
        assert_eq!(r.last_state().robots[0].driver, None, "nobody holds it now");
        r.tx.send(ConsoleInput::Connected { page: 2 }).unwrap();
        assert_eq!(r.tick(&[Teleoperated]), None, "a new page watches until it takes the robot over");
        r.tx.send(ConsoleInput::Message { page: 2, message: ClientMessage::TakeOver { robot: 0 } }).unwrap();
        let Some(OperatorCommand::Drive { action, .. }) = r.tick(&[Teleoperated]) else { panic!("the new page drives it") };
        assert_eq!(&action[..3], &[0.0; 3], "the old page's input does not survive it");
    }

    #[test]
    fn two_pages_drive_a_robot_each_one_driver_per_robot_and_a_silent_page_stops_its_robot() {
        let mut r = rig(2);
        let page = |r: &Rig, id: u64, message: ClientMessage| r.tx.send(ConsoleInput::Message { page: id, message }).unwrap();
        r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
        r.tx.send(ConsoleInput::Connected { page: 2 }).unwrap();
        page(&r, 1, ClientMessage::TakeOver { robot: 0 });
        page(&r, 1, ClientMessage::Input { axes: [1.0, 0.0, 0.0], gripper_closed: true });
        page(&r, 2, ClientMessage::TakeOver { robot: 1 });
        page(&r, 2, ClientMessage::Input { axes: [0.0, -1.0, 0.0], gripper_closed: false });
        let mut drives = vec![r.tick(&[Teleoperated, Teleoperated]).expect("a drive")];
        drives.extend(r.op.more_drives());
        let by_robot: Vec<(usize, f32, f32, f32)> = drives.iter().map(|d| match d {
            OperatorCommand::Drive { robot, action } => (*robot, action[0], action[1], action[3]),
            other => panic!("{other:?}"),
        }).collect();
        assert_eq!(by_robot, [(0, 0.015, 0.0, 1.0), (1, 0.0, -0.015, -1.0)], "each robot with its own page's input and gripper");
        let state = r.last_state();
        assert_eq!(state.pages.iter().map(|p| (p.id, p.selected)).collect::<Vec<_>>(), [(1, 0), (2, 1)], "each page its own selection");
        // Robot 1 is page 1's: page 2 can neither take it nor hand it back nor reset it.
        for m in [ClientMessage::TakeOver { robot: 0 }, ClientMessage::HandBack { robot: 0 }, ClientMessage::Reset { robot: 0 }] {
            page(&r, 2, m);
        }
        r.tick(&[Teleoperated, Teleoperated]);
        r.op.more_drives();
        assert_eq!(r.errors().iter().filter(|e| e.contains("driven from another page")).count(), 3, "{:?}", r.errors());
        // Page 1 goes silent: its robot stops at once; page 2's drives on.
        r.tx.send(ConsoleInput::Silent { page: 1 }).unwrap();
        let mut drives = vec![r.tick(&[Teleoperated, Teleoperated]).expect("a drive")];
        drives.extend(r.op.more_drives());
        assert_eq!(drives.iter().map(|d| if let OperatorCommand::Drive { robot, .. } = d { *robot } else { 9 }).collect::<Vec<_>>(), [1]);
        assert!(!r.last_state().robots[0].driven && r.last_state().robots[0].driver == Some(1), "stopped, still page 1's");
        // It speaks again, with fresh input: it drives again.
        page(&r, 1, ClientMessage::Input { axes: [0.0, 0.0, 1.0], gripper_closed: true });
        let mut drives = vec![r.tick(&[Teleoperated, Teleoperated]).expect("a drive")];
        drives.extend(r.op.more_drives());
        assert_eq!(drives.len(), 2);
    }

    #[test]
    fn impossible_commands_are_refused_with_an_error_and_nothing_is_sent() {
        let mut r = rig(2);
        r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
        r.send(ClientMessage::TakeOver { robot: 5 });
        r.send(ClientMessage::TakeOver { robot: 0 });
        r.send(ClientMessage::HandBack { robot: 1 });
        r.send(ClientMessage::Reset { robot: 0 });
        r.send(ClientMessage::Answer { item: 0, position: 0 });
        assert_eq!(r.tick(&[Resetting, Autonomous]), None);
        let errors = r.errors();
        assert_eq!(errors.len(), 5, "{errors:?}");
        assert!(errors[0].contains("no robot index 5") && errors[1].contains("resetting") && errors[2].contains("not under your control"), "{errors:?}");
        assert!(errors[4].contains("switch to the side task"), "{errors:?}");
    }

    #[test]
    fn the_side_task_is_exclusive_and_counts_right_answers_only() {
        let mut r = rig(1);
        r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
        r.send(ClientMessage::View { view: ConsoleView::SideTask });
        assert_eq!(r.tick(&[Teleoperated]), None, "on the side task nobody drives");
        let item = r.last_state().side_task;
        let odd = item.text.chars().position(|c| item.text.chars().filter(|&d| d == c).count() == 1).unwrap();
        r.send(ClientMessage::Answer { item: item.id, position: (odd + 1) % ITEM_LENGTH });
        r.send(ClientMessage::Answer { item: item.id, position: odd });
        r.send(ClientMessage::Answer { item: item.id, position: odd });
        r.send(ClientMessage::TakeOver { robot: 0 });
        r.tick(&[Waiting]);
        let state = r.last_state();
        assert_eq!((state.side_tasks_answered, state.side_task_misses), (1, 1));
        assert_eq!(state.side_task.id, item.id + 1);
        assert_eq!(r.log.count(EventKind::SideTaskAnswer), 1);
        assert_eq!(r.log.count(EventKind::ViewSwitch), 1);
        let errors = r.errors();
        assert!(errors.iter().any(|e| e.contains("no longer on screen")) && errors.iter().any(|e| e.contains("switch to the robot view")), "{errors:?}");
    }

    #[test]
    fn end_session_and_a_gone_server_end_the_session() {
        let mut r = rig(1);
        r.tx.send(ConsoleInput::Connected { page: 1 }).unwrap();
        r.send(ClientMessage::EndSession);
        r.tick(&[Autonomous]);
        assert!(r.op.ends_session());
        let Rig { mut op, tx, .. } = rig(1);
        drop(tx);
        let t = transition();
        let robots = [RobotView { status: Autonomous, episode: 0, transition: Some(&t), intended_task: "stack_left", accepts_handback: true, takes_back_itself: false }];
        op.tick(&FleetView { time: 0.0, dt: 0.1, requests: &[], robots: &robots }, &mut EventLog::default());
        assert!(op.ends_session());
    }
}
