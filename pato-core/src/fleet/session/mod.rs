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
use crate::bridge::{BridgeError, ExpertQuery, PipelinedEnv, Transition};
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

struct Robot<W> {
    worker: W,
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

impl<W> Robot<W> {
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
pub fn run_session<W: PipelinedEnv>(
    config: &ExperimentConfig,
    workers: Vec<W>,
    agent: &mut dyn Agent,
    operator: &mut dyn Operator,
    record: impl FnMut(&Episode) -> Result<(), Error>,
    mut on_tick: impl FnMut(f64),
) -> Result<SessionOutcome, Error> {
    let spec = workers.first().map(|w| w.spec().clone()).ok_or(Error::NoRobots)?;
    let fleet = &config.fleet;
    let dt = 1.0 / spec.control_hz;
    let ticks = (fleet.minutes * 60.0 / dt).round() as u64;
    let episode_seconds = fleet.episode_seconds.unwrap_or(f64::INFINITY);
    let intended = config.intended_tasks();
    let all_tasks = spec.tasks.len();
    let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::SessionDraws { fleet_seed: fleet.seed }));
    let mut books = Books { log: EventLog::default(), requests: vec![], record, recorded: 0 };
    let mut robots: Vec<Robot<W>> = workers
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
    fn end_episode<W>(&mut self, r: &mut Robot<W>, index: usize, now: f64, end: (EventKind, Option<String>), reset_seconds: f64, agent: &mut dyn Agent) -> Result<(), Error> {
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
    fn kill<W>(&mut self, r: &mut Robot<W>, index: usize, now: f64, error: BridgeError, agent: &mut dyn Agent) -> Result<(), Error> {
        let first_line = error.to_string().lines().next().unwrap_or_default().to_string();
        self.end_episode(r, index, now, (EventKind::Error, Some(first_line)), 0.0, agent)?;
        r.status = RobotStatus::Dead;
        Ok(())
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod scripted_tests;
