//! The fleet runtime: R robots, each with its own simulator worker, one agent serving them and
//! one operator, on a simulated clock at the environment's control rate, as fast as the
//! machine allows. Robots that need a decision on the same tick are decided in one batch, and
//! the workers simulate their steps in parallel (every step is sent before any answer is read).
//!
//! An episode ends only on success on the intended task, an operator's reset, a failure (an
//! object off the table), the session's step cap (`fleet.max_episode_steps`) or the optional
//! `fleet.episode_seconds`. A scene that satisfies another task ends nothing: it stays as the
//! robot left it (a `wrong_task` event) until the operator undoes it or resets. Such an
//! episode is never a demonstration: reaching the intended task afterwards ends it with
//! `success_after_wrong_task` and records it with `success = false`.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::event_log::{Event, EventKind, EventLog};
use super::operator::{FleetView, OpenRequest, Operator, OperatorCommand, RobotStatus, RobotView};
use crate::Error;
use crate::agent::{Agent, AgentDecision};
use crate::bridge::{BridgeError, Env, ExpertQuery, Transition, Worker};
use crate::config::ExperimentConfig;
use crate::data::{Episode, Frame};
use crate::seeds::{self, Stream};

/// How the session went; the metrics come from `log` alone.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionOutcome {
    pub log: EventLog,
    /// Simulated seconds the session lasted.
    pub seconds: f64,
    pub robots: usize,
    /// Episodes recorded (finished, or cut off by the session's end after more than one frame).
    pub episodes: usize,
}

struct Robot {
    worker: Worker,
    status: RobotStatus,
    transition: Option<Transition>,
    /// Episodes started so far; the current one is `episodes - 1`.
    episodes: usize,
    episode_start: f64,
    reset_until: f64,
    frames: Vec<Frame>,
    intended: String,
    seed: u64,
    /// While teleoperated: the request's reason, or `override`.
    control_reason: Option<String>,
    decision_seen: bool,
    /// A decision point was passed since the episode last narrowed to a branch.
    decision_pending: bool,
    wrong_logged: bool,
    /// The scene satisfied another task than the intended one in this episode.
    wrong_task: bool,
    /// The operator reset the scene: the next episode is the same task again.
    repeat_task: bool,
    successes: usize,
}

impl Robot {
    fn episode(&self) -> usize {
        self.episodes.saturating_sub(1)
    }

    fn step(&self) -> usize {
        self.transition.as_ref().map_or(0, |t| t.step)
    }

    fn event(&self, time: f64, kind: EventKind, index: usize) -> Event {
        Event::new(time, kind).robot(index, self.episode(), self.step())
    }
}

/// Runs one session. Every finished episode goes to `record` as soon as it ends (so an
/// interrupted session keeps them), then to the agent's `episode_ended`; `on_tick` sees the
/// simulated time (for a progress bar).
pub fn run_session(
    config: &ExperimentConfig,
    workers: Vec<Worker>,
    agent: &mut dyn Agent,
    operator: &mut dyn Operator,
    record: impl FnMut(&Episode) -> Result<(), Error>,
    mut on_tick: impl FnMut(f64),
) -> Result<SessionOutcome, Error> {
    let spec = workers.first().map(|w| w.spec().clone()).ok_or_else(|| Error::Environment("a session needs at least one robot".into()))?;
    let fleet = &config.fleet;
    let dt = 1.0 / spec.control_hz;
    let ticks = (fleet.minutes * 60.0 / dt).round() as u64;
    let episode_seconds = fleet.episode_seconds.unwrap_or(f64::INFINITY);
    let intended = config.intended_tasks();
    let all_tasks = spec.tasks.len();
    let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::SessionDraws { fleet_seed: fleet.seed }));
    let mut books = Books { log: EventLog::default(), requests: vec![], record, recorded: 0 };
    let mut robots: Vec<Robot> = workers
        .into_iter()
        .map(|worker| Robot {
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
            decision_seen: false,
            decision_pending: false,
            wrong_logged: false,
            wrong_task: false,
            repeat_task: false,
            successes: 0,
        })
        .collect();
    let noise = operator.expert_noise();
    let robot_gated = agent.robot_gated_handback();

    let mut demonstrations = 0usize;
    let mut elapsed_ticks = ticks;
    for tick in 0..ticks {
        if fleet.stop_after_demonstrations.is_some_and(|n| demonstrations >= n) || operator.ends_session() {
            elapsed_ticks = tick;
            break;
        }
        let now = tick as f64 * dt;
        on_tick(now);

        // Resets that are due, simulated in parallel.
        let due: Vec<usize> = (0..robots.len()).filter(|&i| robots[i].status == RobotStatus::Resetting && robots[i].reset_until <= now).collect();
        let mut sent = vec![];
        for &i in &due {
            let r = &mut robots[i];
            let k = r.episodes;
            let next = if fleet.retry_failed { r.successes } else { k };
            if !std::mem::take(&mut r.repeat_task) {
                r.intended = intended[(i + next) % intended.len()].clone();
            }
            r.seed = seeds::derive(Stream::SessionScene { fleet_seed: fleet.seed, robot: i, episode: k });
            let perturb = fleet.perturbed_fraction > 0.0 && rng.random::<f64>() < fleet.perturbed_fraction;
            match r.worker.send_reset(Some(r.seed), Some(&r.intended), perturb, None) {
                Ok(()) => sent.push(i),
                Err(e) => books.kill(&mut robots[i], i, now, e, agent)?,
            }
        }
        for i in sent {
            match robots[i].worker.receive() {
                Ok(t) => {
                    let r = &mut robots[i];
                    r.transition = Some(t);
                    r.episodes += 1;
                    r.episode_start = now;
                    r.frames.clear();
                    r.status = RobotStatus::Autonomous;
                    r.control_reason = None;
                    r.decision_seen = false;
                    r.decision_pending = false;
                    r.wrong_logged = false;
                    r.wrong_task = false;
                    agent.restart(i);
                    let event = r.event(now, EventKind::EpisodeStart, i).detail(r.intended.clone());
                    books.log.push(event);
                }
                Err(e) => books.kill(&mut robots[i], i, now, e, agent)?,
            }
        }

        // Episodes out of time, waiting included.
        for i in 0..robots.len() {
            let r = &robots[i];
            if matches!(r.status, RobotStatus::Autonomous | RobotStatus::Waiting | RobotStatus::Teleoperated) && now - r.episode_start >= episode_seconds {
                books.end_episode(&mut robots[i], i, now, (EventKind::Timeout, None), fleet.reset_seconds, agent)?;
            }
        }

        // The operator.
        let accepts = agent.accepts_handback();
        let command = {
            let views: Vec<RobotView<'_>> = robots
                .iter()
                .map(|r| RobotView { status: r.status, episode: r.episode(), transition: r.transition.as_ref(), intended_task: &r.intended, accepts_handback: accepts, takes_back_itself: robot_gated })
                .collect();
            operator.tick(&FleetView { time: now, dt, requests: &books.requests, robots: &views }, &mut books.log)
        };
        let mut drive: Vec<Option<Vec<f32>>> = vec![None; robots.len()];
        match command {
            Some(OperatorCommand::TakeOver { robot, overriding }) => {
                let r = &mut robots[robot];
                let allowed = if overriding { r.status == RobotStatus::Autonomous } else { r.status == RobotStatus::Waiting };
                if allowed {
                    let reason = if overriding {
                        "override".to_string()
                    } else {
                        let at = books.requests.iter().position(|q| q.robot == robot).expect("a waiting robot has an open request");
                        books.requests.remove(at).reason.as_str().to_string()
                    };
                    r.status = RobotStatus::Teleoperated;
                    books.log.push(r.event(now, EventKind::Takeover, robot).reason(reason.clone()));
                    r.control_reason = Some(reason);
                    if let Some(noise) = noise {
                        match r.worker.expert_action(&r.intended, noise) {
                            Ok(a) => r.transition.as_mut().expect("running robots have a state").expert_action = Some(a),
                            Err(e) => books.kill(&mut robots[robot], robot, now, e, agent)?,
                        }
                    }
                }
            }
            Some(OperatorCommand::Drive { robot, action }) => {
                if robots[robot].status == RobotStatus::Teleoperated {
                    drive[robot] = Some(action);
                }
            }
            Some(OperatorCommand::Reset { robot }) => {
                if matches!(robots[robot].status, RobotStatus::Autonomous | RobotStatus::Waiting | RobotStatus::Teleoperated) {
                    robots[robot].repeat_task = true;
                    books.end_episode(&mut robots[robot], robot, now, (EventKind::Reset, None), fleet.reset_seconds, agent)?;
                }
            }
            Some(OperatorCommand::HandBack { robot }) => {
                let r = &mut robots[robot];
                if r.status == RobotStatus::Teleoperated && accepts {
                    // The robot takes over only if it would not ask again right away; otherwise
                    // the operator, still at its console, keeps driving.
                    let obs = &r.transition.as_ref().expect("running").observation;
                    if agent.resume(robot, obs) {
                        r.status = RobotStatus::Autonomous;
                        r.control_reason = None;
                        books.log.push(r.event(now, EventKind::Handback, robot).detail("operator"));
                    } else {
                        books.log.push(r.event(now, EventKind::HandbackRefused, robot));
                    }
                }
            }
            None => {}
        }

        // The agent decides for every robot it drives, in one batch.
        let autonomous: Vec<usize> = (0..robots.len()).filter(|&i| robots[i].status == RobotStatus::Autonomous).collect();
        let mut decisions: Vec<Option<AgentDecision>> = vec![None; robots.len()];
        if !autonomous.is_empty() {
            let inputs: Vec<(usize, &[f32])> = autonomous.iter().map(|&i| (i, robots[i].transition.as_ref().expect("running").observation.as_slice())).collect();
            for (&i, d) in autonomous.iter().zip(agent.decide(&inputs)) {
                operator.signals(i, d.task_uncertainty, d.policy_uncertainty);
                if let Some(reason) = d.ask {
                    let r = &mut robots[i];
                    r.status = RobotStatus::Waiting;
                    books.requests.push(OpenRequest { robot: i, since: now, reason });
                    let subtask = r.transition.as_ref().map(|t| t.subtask.clone()).unwrap_or_default();
                    books.log.push(r.event(now, EventKind::Request, i).reason(reason.as_str()).detail(subtask));
                }
                decisions[i] = Some(d);
            }
        }

        // Every moving robot steps; the workers simulate at once.
        let mut stepping = vec![];
        for i in 0..robots.len() {
            let r = &mut robots[i];
            let (action, intervention) = match (r.status, &decisions[i], drive[i].take()) {
                (RobotStatus::Autonomous, Some(d), _) => match &d.action {
                    Some(a) => (a.clone(), false),
                    None => continue,
                },
                (RobotStatus::Teleoperated, _, Some(a)) => (a, true),
                _ => continue,
            };
            let mut gated_back = false;
            if intervention && robot_gated {
                let obs = &r.transition.as_ref().expect("running").observation;
                gated_back = agent.takes_back(i, obs, &action) == Some(true);
            }
            // The expert's next action is needed while the operator keeps driving.
            let query = match noise {
                Some(noise) if intervention && !gated_back => Some(ExpertQuery { task: &r.intended, noise }),
                _ => None,
            };
            match r.worker.send_step(&action, query) {
                Ok(()) => stepping.push((i, action, intervention, gated_back)),
                Err(e) => books.kill(&mut robots[i], i, now, e, agent)?,
            }
        }
        // From the tick count, not now + dt: the next tick's `now` must equal it exactly.
        let time = (tick + 1) as f64 * dt;
        for (i, action, intervention, gated_back) in stepping {
            let next = match robots[i].worker.receive() {
                Ok(t) => t,
                Err(e) => {
                    books.kill(&mut robots[i], i, time, e, agent)?;
                    continue;
                }
            };
            let r = &mut robots[i];
            let mut state = r.transition.take().expect("a stepping robot has a state");
            let (task_uncertainty, policy_uncertainty) = decisions[i].as_ref().map_or((None, None), |d| (d.task_uncertainty, d.policy_uncertainty));
            let gate_reason = if intervention { r.control_reason.clone() } else { None };
            r.frames.push(Frame { intervention, task_uncertainty, policy_uncertainty, gate_reason, ..Frame::step(&mut state, action, &next) });
            let narrowed = next.consistent.len() < state.consistent.len() || (state.consistent.is_empty() && !next.consistent.is_empty() && next.consistent.len() < all_tasks);
            r.transition = Some(next);
            let t = r.transition.as_ref().expect("just set");
            if t.decision_point {
                if !r.decision_seen {
                    r.decision_seen = true;
                    books.log.push(r.event(time, EventKind::DecisionPoint, i));
                }
                r.decision_pending = true;
            }
            if narrowed {
                // Who chose the branch: the robot, or the operator and why it was driving; and
                // whether D_pre branched there (a decision point) or shows one way only.
                let by = if intervention { r.control_reason.clone().unwrap_or_default() } else { "robot".into() };
                let kind = if r.decision_pending { EventKind::Commit } else { EventKind::OverrideOnlyChoice };
                r.decision_pending = false;
                books.log.push(r.event(time, kind, i).reason(by).detail(t.consistent.join(",")));
            }
            if !intervention && !r.wrong_logged && !t.consistent.is_empty() && !t.consistent.contains(&r.intended) {
                r.wrong_logged = true;
                books.log.push(r.event(time, EventKind::WrongSubtask, i).detail(t.consistent.join(",")));
            }
            if gated_back {
                r.status = RobotStatus::Autonomous;
                r.control_reason = None;
                agent.restart(i);
                books.log.push(r.event(time, EventKind::Handback, i).detail("robot"));
            }
            if let Some(other) = t.achieved.as_ref().filter(|a| **a != r.intended)
                && !r.wrong_task
            {
                // Not an end: the scene stays as the robot left it, for the operator to undo or reset.
                r.wrong_task = true;
                let event = r.event(time, EventKind::WrongTask, i).detail(other.clone());
                books.log.push(event);
            }
            // The environment's own step limit (D_pre's) does not apply here: only the session's cap.
            let (success, failed, capped) = (t.success, t.failed, t.step >= fleet.max_episode_steps);
            if success || failed || capped {
                operator.episode_ended(i, &robots[i].intended, success, robots[i].transition.as_ref());
            }
            let end = if success && !robots[i].wrong_task {
                robots[i].successes += 1;
                demonstrations += 1;
                Some((EventKind::Success, None))
            } else if success {
                Some((EventKind::SuccessAfterWrongTask, None))
            } else if failed {
                Some((EventKind::Failure, Some("the task failed".to_string())))
            } else if capped {
                Some((EventKind::StepCap, None))
            } else {
                None
            };
            if let Some((kind, detail)) = end {
                books.end_episode(&mut robots[i], i, time, (kind, detail), fleet.reset_seconds, agent)?;
            }
        }
    }
    // Episodes cut off by the end of the session are kept, flagged as unsuccessful; one cut to a
    // single frame holds no transition (and LeRobot's tools cannot compute its statistics).
    for r in &mut robots {
        if r.frames.len() > 1 {
            (books.record)(&Episode { task: r.intended.clone(), seed: Some(r.seed), success: false, frames: std::mem::take(&mut r.frames) })?;
            books.recorded += 1;
        }
    }
    Ok(SessionOutcome { log: books.log, seconds: elapsed_ticks as f64 * dt, robots: robots.len(), episodes: books.recorded })
}

/// What a session keeps beside its robots: the event log, the open requests, and where each
/// finished episode goes.
struct Books<R> {
    log: EventLog,
    requests: Vec<OpenRequest>,
    record: R,
    recorded: usize,
}

impl<R: FnMut(&Episode) -> Result<(), Error>> Books<R> {
    /// Ends robot `index`'s episode at `now` with `end` (its event and detail): the episode is
    /// recorded, the agent sees it, and the scene resets for `reset_seconds`.
    fn end_episode(&mut self, r: &mut Robot, index: usize, now: f64, end: (EventKind, Option<String>), reset_seconds: f64, agent: &mut dyn Agent) -> Result<(), Error> {
        let (kind, detail) = end;
        let mut event = r.event(now, kind, index);
        event.detail = detail;
        self.log.push(event);
        if let Some(at) = self.requests.iter().position(|q| q.robot == index) {
            self.requests.remove(at);
            self.log.push(r.event(now, EventKind::RequestClosed, index));
        }
        if !r.frames.is_empty() {
            let episode = Episode { task: r.intended.clone(), seed: Some(r.seed), success: kind == EventKind::Success, frames: std::mem::take(&mut r.frames) };
            (self.record)(&episode)?;
            self.recorded += 1;
            // The agent may learn from it (ThriftyDAgger retrains its Q); a simulator's error is
            // no outcome of the task.
            if kind != EventKind::Error {
                agent.episode_ended(index, &episode)?;
            }
        }
        r.status = RobotStatus::Resetting;
        r.reset_until = now + reset_seconds;
        r.control_reason = None;
        Ok(())
    }

    /// A robot whose simulator failed: its episode ends with an error event and it leaves the
    /// session; the rest go on.
    fn kill(&mut self, r: &mut Robot, index: usize, now: f64, error: BridgeError, agent: &mut dyn Agent) -> Result<(), Error> {
        let first_line = error.to_string().lines().next().unwrap_or_default().to_string();
        self.end_episode(r, index, now, (EventKind::Error, Some(first_line)), 0.0, agent)?;
        r.status = RobotStatus::Dead;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    //! Sessions in the real blocks simulator with scripted stand-ins for the policy: one that
    //! stacks the middle block on the right (the wrong task), one that asks at a given step.

    use std::path::Path;

    use super::*;
    use crate::agent::RequestReason;
    use crate::bridge::spawn_fleet;
    use crate::config::Method;
    use crate::fleet::SimulatedOperator;

    /// The blocks observation: end-effector position, then each block's position and quaternion.
    const EEF: usize = 0;
    const MIDDLE: usize = 14;
    const RIGHT: usize = 21;

    fn xyz(o: &[f32], at: usize) -> [f32; 3] {
        [o[at], o[at + 1], o[at + 2]]
    }

    fn distance(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt()
    }

    /// Grasps the middle block and stacks it on the right one, from the observation alone;
    /// declines the operator's hand-back so that a correction runs to its end.
    #[derive(Default)]
    struct StacksRight {
        phase: u8,
        count: u32,
    }

    impl StacksRight {
        fn act(&mut self, o: &[f32]) -> Vec<f32> {
            let (eef, mid, right) = (xyz(o, EEF), xyz(o, MIDDLE), xyz(o, RIGHT));
            let mut grip = -1.0;
            let mut target = eef;
            if self.phase == 0 {
                target = [mid[0], mid[1], mid[2] + 0.07];
                if distance(&eef, &target) < 0.01 {
                    self.phase = 1;
                }
            }
            if self.phase == 1 {
                target = [mid[0], mid[1], mid[2] + 0.01];
                if distance(&eef, &target) < 0.005 {
                    (self.phase, self.count) = (2, 0);
                }
            }
            if self.phase == 2 {
                grip = 1.0;
                self.count += 1;
                if self.count >= 5 {
                    self.phase = 3;
                }
            }
            if self.phase == 3 {
                grip = 1.0;
                target = [eef[0], eef[1], 0.125];
                if eef[2] > 0.119 {
                    self.phase = 4;
                }
            }
            if self.phase == 4 || self.phase == 5 {
                grip = 1.0;
                let goal = [right[0] + eef[0] - mid[0], right[1] + eef[1] - mid[1]];
                if self.phase == 4 {
                    target = [goal[0], goal[1], 0.125];
                    if distance(&mid[..2], &right[..2]) < 0.005 {
                        self.phase = 5;
                    }
                }
                if self.phase == 5 {
                    let rest = right[2] + 0.05 + (eef[2] - mid[2]) + 0.003;
                    target = [goal[0], goal[1], rest];
                    if (eef[2] - rest).abs() < 0.004 {
                        (self.phase, self.count) = (6, 0);
                    }
                }
            }
            if self.phase == 6 {
                self.count += 1;
                if self.count >= 4 {
                    self.phase = 7;
                }
            }
            if self.phase == 7 {
                target = [eef[0], eef[1], mid[2] + 0.08];
            }
            let mut action: Vec<f32> = (0..3).map(|k| (0.5 * (target[k] - eef[k])).clamp(-0.014, 0.014)).collect();
            action.push(grip);
            action
        }
    }

    impl Agent for StacksRight {
        fn method(&self) -> Method {
            Method::PatoNoUncertainty
        }
        fn restart(&mut self, _robot: usize) {
            *self = Self::default();
        }
        fn resume(&mut self, _robot: usize, _observation: &[f32]) -> bool {
            false
        }
        fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
            robots.iter().map(|(_, o)| AgentDecision::act(self.act(o), None, None)).collect()
        }
    }

    /// Holds still until step `ask_at` of its episode, then asks about the task.
    struct AsksAt {
        ask_at: usize,
        steps: usize,
    }

    impl Agent for AsksAt {
        fn method(&self) -> Method {
            Method::Pato
        }
        fn restart(&mut self, _robot: usize) {
            self.steps = 0;
        }
        fn resume(&mut self, _robot: usize, _observation: &[f32]) -> bool {
            false
        }
        fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
            self.steps += 1;
            let ask = self.steps > self.ask_at;
            robots.iter().map(|_| if ask { AgentDecision::ask(RequestReason::UncertainTask, None, None) } else { AgentDecision::act(vec![0.0, 0.0, 0.0, -1.0], None, None) }).collect()
        }
    }

    /// One robot, the middle block wanted on the left, the operator's times without spread.
    fn config(extra: &str) -> ExperimentConfig {
        let text = format!(
            "name = \"session-test\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
             [fleet]\nrobots = 1\nminutes = 1.0\nintended_tasks = [\"stack_left\"]\nreset_seconds = 1.0\n\
             [operator]\nreaction_spread = 0.0\nside_task_spread = 0.0\nside_task_seconds = 2.5\nside_task_items_per_look = 2\nview_switch_seconds = 0.5\nreset_seconds = 3.0\n{extra}"
        );
        ExperimentConfig::parse(&text, Path::new("session-test.toml")).unwrap()
    }

    fn run(config: &ExperimentConfig, agent: &mut dyn Agent) -> (EventLog, Vec<Episode>) {
        let workers = spawn_fleet("blocks", 0, config.fleet.robots).unwrap();
        let actions = crate::train::continuous_actions(workers[0].spec());
        let mut operator = SimulatedOperator::new(config.operator.clone(), actions, 0);
        let mut episodes = vec![];
        let outcome = run_session(config, workers, agent, &mut operator, |e| {
            episodes.push(e.clone());
            Ok(())
        }, |_| {})
        .unwrap();
        (outcome.log, episodes)
    }

    fn first(log: &EventLog, kind: EventKind, episode: usize) -> &Event {
        log.events.iter().find(|e| e.kind == kind && e.episode == Some(episode)).unwrap_or_else(|| panic!("no {} in episode {episode}: {:#?}", kind.as_str(), log.events))
    }

    fn ends(kind: EventKind) -> bool {
        matches!(kind, EventKind::Success | EventKind::SuccessAfterWrongTask | EventKind::Failure | EventKind::StepCap | EventKind::Reset | EventKind::Timeout | EventKind::Error)
    }

    #[test]
    fn a_wrong_branch_does_not_end_the_episode_and_the_operator_undoes_it() {
        let config = config("wrong_branch_correction = \"undo\"");
        let (log, episodes) = run(&config, &mut StacksRight::default());
        let wrong = first(&log, EventKind::WrongTask, 0);
        assert_eq!(wrong.detail.as_deref(), Some("stack_right"));
        let end = log.events.iter().find(|e| e.episode == Some(0) && ends(e.kind)).expect("episode 0 ends");
        assert_eq!(end.kind, EventKind::SuccessAfterWrongTask, "the operator undid the branch and stacked left: {:#?}", log.events);
        let takeover = first(&log, EventKind::Takeover, 0);
        assert!(wrong.time < takeover.time && takeover.reason.as_deref() == Some("override"), "{takeover:?} after {wrong:?}");
        // The correction is the operator's work: it drove from the takeover to the end.
        assert!(end.step.unwrap() >= wrong.step.unwrap() + 20, "undo took {:?} steps", end.step.unwrap() - wrong.step.unwrap());
        let recorded = &episodes[0];
        assert!(!recorded.success, "an episode that achieved the wrong task is not a demonstration");
        let driven = recorded.frames.iter().filter(|f| f.intervention).count();
        assert!(driven >= 20, "{driven} frames teleoperated");
        let metrics = crate::fleet::Metrics::from_log(&log, 60.0, 1, 10.0);
        assert!(metrics.wrong_tasks >= 1 && metrics.human_input_seconds >= 2.0, "{metrics}");
        assert_eq!(metrics.demonstrations, log.count(EventKind::Success));
    }

    #[test]
    fn a_reset_costs_the_operator_its_time_and_the_scene_its_settling() {
        let config = config("wrong_branch_correction = \"reset\"");
        let (log, episodes) = run(&config, &mut StacksRight::default());
        let wrong = first(&log, EventKind::WrongTask, 0);
        let takeover = first(&log, EventKind::Takeover, 0);
        let reset = first(&log, EventKind::Reset, 0);
        let next = first(&log, EventKind::EpisodeStart, 1);
        assert!(wrong.time < takeover.time);
        let (operator, scene) = (config.operator.reset_seconds, config.fleet.reset_seconds);
        assert!(reset.time - takeover.time >= operator - 1e-6 && reset.time - takeover.time <= operator + 0.2, "reset {:.1} s after the takeover", reset.time - takeover.time);
        assert!(next.time - reset.time >= scene - 1e-6, "the scene settles");
        // Busy resetting: no side-task item answered meanwhile.
        assert!(!log.events.iter().any(|e| e.kind == EventKind::SideTaskAnswer && e.time > takeover.time && e.time < next.time));
        assert!(!episodes[0].success);
        // Then the operator demonstrates the intended branch from the new episode's start.
        let demo = first(&log, EventKind::Takeover, 1);
        assert!(demo.time - next.time < 0.2, "takes over at once: {demo:?}");
        assert!(crate::fleet::Metrics::from_log(&log, 60.0, 1, 10.0).resets >= 1);
    }

    #[test]
    fn a_request_during_a_side_task_waits_for_the_view_switch() {
        let config = config("");
        let (log, _) = run(&config, &mut AsksAt { ask_at: 20, steps: 0 });
        let request = first(&log, EventKind::Request, 0);
        let takeover = first(&log, EventKind::Takeover, 0);
        let o = &config.operator;
        // The operator was on the side task: it sees the request only back in the robot view.
        let back = log.events.iter().find(|e| e.kind == EventKind::ViewSwitch && e.time >= request.time).expect("a switch back to the robots");
        assert_eq!(back.detail.as_deref(), Some("robots"));
        assert!(back.time <= takeover.time);
        assert!(log.events.iter().any(|e| e.kind == EventKind::SideTaskAnswer && e.time > request.time && e.time <= back.time), "it finished its item first");
        let waited = takeover.time - request.time;
        assert!(waited >= o.view_switch_seconds + o.reaction_seconds, "waited {waited:.1} s");
    }

    #[test]
    fn the_session_caps_episodes_itself_beyond_the_environments_limit() {
        let mut config = config("");
        config.fleet.max_episode_steps = 200;
        config.fleet.minutes = 0.5;
        let (log, episodes) = run(&config, &mut AsksAt { ask_at: usize::MAX, steps: 0 });
        let cap = first(&log, EventKind::StepCap, 0);
        assert_eq!(cap.step, Some(200), "the environment's 120 steps do not end it");
        assert!(!log.events.iter().any(|e| e.kind == EventKind::Failure));
        assert_eq!(episodes[0].frames.len(), 200);
    }
}
