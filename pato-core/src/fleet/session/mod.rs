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
use crate::config::{ExperimentConfig, FleetConfig};
use crate::data::{Episode, Frame};
use crate::seeds::{self, Stream};

mod books;
mod robot;

use books::Books;
use robot::Robot;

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

/// Runs one session. Every finished episode goes to `record` as soon as it ends (so an
/// interrupted session keeps them), then to the agent's `episode_ended`; `on_tick` sees the
/// simulated time (for a progress bar) and the events so far (for a journal).
///
/// Each tick has four turns, in this order: the scenes that are due reset; episodes out of
/// time end; the operator acts; the agent decides for the robots it drives, then every moving
/// robot steps.
pub fn run_session<W: PipelinedEnv>(
    config: &ExperimentConfig,
    workers: Vec<W>,
    agent: &mut dyn Agent,
    operator: &mut dyn Operator,
    record: impl FnMut(&Episode) -> Result<(), Error>,
    mut on_tick: impl FnMut(f64, &[Event]) -> Result<(), Error>,
) -> Result<SessionOutcome, Error> {
    let mut session = Session::new(config, workers, agent, operator, record)?;
    let ticks = (config.fleet.minutes * 60.0 / session.dt).round() as u64;
    let mut elapsed_ticks = ticks;
    for tick in 0..ticks {
        if session.is_over() {
            elapsed_ticks = tick;
            break;
        }
        let now = tick as f64 * session.dt;
        on_tick(now, &session.books.log.events)?;
        session.start_due_episodes(now)?;
        session.end_timed_out_episodes(now)?;
        let driven = session.operator_turn(now)?;
        let decisions = session.agent_turn(now);
        session.step(tick, &decisions, driven)?;
    }
    session.finish(elapsed_ticks)
}

/// One session in progress: the robots, the agent and operator serving them, and the books.
struct Session<'a, W, R> {
    fleet: &'a FleetConfig,
    /// Seconds per control step.
    dt: f64,
    episode_seconds: f64,
    intended: Vec<String>,
    /// How many tasks the environment has (a narrowing to fewer is a commitment).
    all_tasks: usize,
    /// Draws that are the session's own (which resets are perturbed).
    rng: StdRng,
    robots: Vec<Robot<W>>,
    agent: &'a mut dyn Agent,
    operator: &'a mut dyn Operator,
    books: Books<R>,
    /// The operator's expert noise, if the operator drives with the scripted expert.
    noise: Option<f32>,
    /// The agent, not the operator, decides when a correction ends (ThriftyDAgger++).
    robot_gated: bool,
    demonstrations: usize,
}

/// A robot sent a step this tick, and what it was sent.
struct Sent {
    robot: usize,
    action: Vec<f32>,
    intervention: bool,
    /// The agent took the robot back from the operator with this step.
    gated_back: bool,
}

impl<'a, W: PipelinedEnv, R: FnMut(&Episode) -> Result<(), Error>> Session<'a, W, R> {
    fn new(config: &'a ExperimentConfig, workers: Vec<W>, agent: &'a mut dyn Agent, operator: &'a mut dyn Operator, record: R) -> Result<Self, Error> {
        let spec = workers.first().map(|w| w.spec().clone()).ok_or(Error::NoRobots)?;
        let fleet = &config.fleet;
        let noise = operator.expert_noise();
        let robot_gated = agent.robot_gated_handback();
        Ok(Self {
            fleet,
            dt: 1.0 / spec.control_hz,
            episode_seconds: fleet.episode_seconds.unwrap_or(f64::INFINITY),
            intended: config.intended_tasks(),
            all_tasks: spec.tasks.len(),
            rng: StdRng::seed_from_u64(seeds::derive(Stream::SessionDraws { fleet_seed: fleet.seed })),
            robots: workers.into_iter().map(Robot::new).collect(),
            agent,
            operator,
            books: Books::new(record),
            noise,
            robot_gated,
            demonstrations: 0,
        })
    }

    /// Enough demonstrations, or the operator is done.
    fn is_over(&self) -> bool {
        self.fleet.stop_after_demonstrations.is_some_and(|n| self.demonstrations >= n) || self.operator.ends_session()
    }

    /// Robot `i`'s episode ends at `now` with `end`; its scene then resets.
    fn end_episode(&mut self, i: usize, now: f64, end: (EventKind, Option<String>)) -> Result<(), Error> {
        self.books.end_episode(&mut self.robots[i], i, now, end, self.fleet.reset_seconds, &mut *self.agent)
    }

    /// Robot `i`'s simulator failed at `now`: the robot leaves the session.
    fn kill(&mut self, i: usize, now: f64, error: BridgeError) -> Result<(), Error> {
        self.books.kill(&mut self.robots[i], i, now, error, &mut *self.agent)
    }

    /// The resets that are due, simulated in parallel: each robot's next task and scene.
    fn start_due_episodes(&mut self, now: f64) -> Result<(), Error> {
        let due: Vec<usize> = (0..self.robots.len()).filter(|&i| self.robots[i].status == RobotStatus::Resetting && self.robots[i].reset_until <= now).collect();
        let fleet = self.fleet;
        let mut sent = vec![];
        for i in due {
            let r = &mut self.robots[i];
            let k = r.episodes;
            let next = if fleet.retry_failed { r.successes } else { k };
            if !std::mem::take(&mut r.repeat_task) {
                r.intended = self.intended[(i + next) % self.intended.len()].clone();
            }
            r.seed = seeds::derive(Stream::SessionScene { fleet_seed: fleet.seed, robot: i, episode: k });
            let perturb = fleet.perturbed_fraction > 0.0 && self.rng.random::<f64>() < fleet.perturbed_fraction;
            match r.worker.send_reset(Some(r.seed), Some(&r.intended), perturb, None) {
                Ok(()) => sent.push(i),
                Err(e) => self.kill(i, now, e)?,
            }
        }
        for i in sent {
            match self.robots[i].worker.receive() {
                Ok(first) => {
                    let r = &mut self.robots[i];
                    r.begin_episode(now, first);
                    self.agent.restart(i);
                    if let Some(models) = self.agent.models_label(i) {
                        self.operator.models_in_use(i, &models);
                    }
                    let event = r.event(now, EventKind::EpisodeStart, i).detail(r.intended.clone());
                    self.books.log.push(event);
                }
                Err(e) => self.kill(i, now, e)?,
            }
        }
        Ok(())
    }

    /// Episodes out of time, waiting included.
    fn end_timed_out_episodes(&mut self, now: f64) -> Result<(), Error> {
        for i in 0..self.robots.len() {
            let r = &self.robots[i];
            if r.in_episode() && now - r.episode_start >= self.episode_seconds {
                self.end_episode(i, now, (EventKind::Timeout, None))?;
            }
        }
        Ok(())
    }

    /// The operator sees the fleet and acts; returns the action it drives each robot with.
    fn operator_turn(&mut self, now: f64) -> Result<Vec<Option<Vec<f32>>>, Error> {
        let accepts = self.agent.accepts_handback();
        let command = {
            let views: Vec<RobotView<'_>> = self
                .robots
                .iter()
                .map(|r| RobotView { status: r.status, episode: r.episode(), transition: r.transition.as_ref(), intended_task: &r.intended, accepts_handback: accepts, takes_back_itself: self.robot_gated })
                .collect();
            self.operator.tick(&FleetView { time: now, dt: self.dt, requests: &self.books.requests, robots: &views }, &mut self.books.log)
        };
        let mut driven: Vec<Option<Vec<f32>>> = vec![None; self.robots.len()];
        for extra in self.operator.more_drives() {
            if let OperatorCommand::Drive { robot, action } = extra
                && self.robots.get(robot).is_some_and(|r| r.status == RobotStatus::Teleoperated)
            {
                driven[robot] = Some(action);
            }
        }
        match command {
            Some(OperatorCommand::TakeOver { robot, overriding }) => self.take_over(robot, overriding, now)?,
            Some(OperatorCommand::Drive { robot, action }) => {
                if self.robots[robot].status == RobotStatus::Teleoperated {
                    driven[robot] = Some(action);
                }
            }
            Some(OperatorCommand::Reset { robot }) => {
                if self.robots[robot].in_episode() {
                    self.robots[robot].repeat_task = true;
                    self.end_episode(robot, now, (EventKind::Reset, None))?;
                }
            }
            Some(OperatorCommand::HandBack { robot }) => {
                let r = &mut self.robots[robot];
                if r.status == RobotStatus::Teleoperated && accepts {
                    // The robot takes over only if it would not ask again right away; otherwise
                    // the operator, still at its console, keeps driving.
                    if self.agent.resume(robot, &r.state().observation) {
                        r.status = RobotStatus::Autonomous;
                        r.control_reason = None;
                        self.books.log.push(r.event(now, EventKind::Handback, robot).detail("operator"));
                    } else {
                        self.books.log.push(r.event(now, EventKind::HandbackRefused, robot));
                    }
                }
            }
            None => {}
        }
        Ok(driven)
    }

    /// The operator takes `robot` over: answering its request, or overriding a robot that did
    /// not ask.
    fn take_over(&mut self, robot: usize, overriding: bool, now: f64) -> Result<(), Error> {
        let r = &mut self.robots[robot];
        let allowed = if overriding { r.status == RobotStatus::Autonomous } else { r.status == RobotStatus::Waiting };
        if !allowed {
            return Ok(());
        }
        let reason = if overriding {
            "override".to_string()
        } else {
            let at = self.books.requests.iter().position(|q| q.robot == robot).expect("a waiting robot has an open request");
            self.books.requests.remove(at).reason.as_str().to_string()
        };
        r.status = RobotStatus::Teleoperated;
        self.books.log.push(r.event(now, EventKind::Takeover, robot).reason(reason.clone()));
        r.control_reason = Some(reason);
        if let Some(noise) = self.noise {
            match r.worker.expert_action(&r.intended, noise) {
                Ok(a) => r.transition.as_mut().expect("a running robot has a state").expert_action = Some(a),
                Err(e) => self.kill(robot, now, e)?,
            }
        }
        Ok(())
    }

    /// The agent decides for every robot it drives, in one batch; a robot it asks for help
    /// waits from now on.
    fn agent_turn(&mut self, now: f64) -> Vec<Option<AgentDecision>> {
        let autonomous: Vec<usize> = (0..self.robots.len()).filter(|&i| self.robots[i].status == RobotStatus::Autonomous).collect();
        let mut decisions: Vec<Option<AgentDecision>> = vec![None; self.robots.len()];
        if autonomous.is_empty() {
            self.live_gate(&decisions);
            return decisions;
        }
        let inputs: Vec<(usize, &[f32])> = autonomous.iter().map(|&i| (i, self.robots[i].state().observation.as_slice())).collect();
        for (&i, d) in autonomous.iter().zip(self.agent.decide(&inputs)) {
            self.operator.signals(i, d.task_uncertainty, d.policy_uncertainty);
            if let Some(reason) = d.ask {
                let r = &mut self.robots[i];
                r.status = RobotStatus::Waiting;
                self.books.requests.push(OpenRequest { robot: i, since: now, reason });
                let subtask = r.transition.as_ref().map(|t| t.subtask.clone()).unwrap_or_default();
                self.books.log.push(r.event(now, EventKind::Request, i).reason(reason.as_str()).detail(subtask));
            }
            decisions[i] = Some(d);
        }
        self.live_gate(&decisions);
        decisions
    }

    /// The gate on the robots the operator holds, for an operator that shows it (a person):
    /// their signals keep moving, and it sees whether a hand-back would be taken now.
    fn live_gate(&mut self, decided: &[Option<AgentDecision>]) {
        if !self.operator.wants_live_gate() {
            return;
        }
        let held: Vec<usize> = (0..self.robots.len()).filter(|&i| decided[i].is_none() && matches!(self.robots[i].status, RobotStatus::Waiting | RobotStatus::Teleoperated)).collect();
        if held.is_empty() {
            return;
        }
        let inputs: Vec<(usize, &[f32])> = held.iter().map(|&i| (i, self.robots[i].state().observation.as_slice())).collect();
        for (&i, check) in held.iter().zip(self.agent.check_handbacks(&inputs)) {
            if let Some(c) = check {
                self.operator.signals(i, c.task_uncertainty, c.policy_uncertainty);
            }
            self.operator.handback_check(i, check.map(|c| c.accepted));
        }
    }

    /// Every moving robot steps, the agent's or the operator's action; the workers simulate at
    /// once (every step is sent before any answer is read).
    fn step(&mut self, tick: u64, decisions: &[Option<AgentDecision>], mut driven: Vec<Option<Vec<f32>>>) -> Result<(), Error> {
        let now = tick as f64 * self.dt;
        let mut sent = vec![];
        for i in 0..self.robots.len() {
            let r = &mut self.robots[i];
            let (action, intervention) = match (r.status, &decisions[i], driven[i].take()) {
                (RobotStatus::Autonomous, Some(d), _) => match &d.action {
                    Some(a) => (a.clone(), false),
                    None => continue,
                },
                (RobotStatus::Teleoperated, _, Some(a)) => (a, true),
                _ => continue,
            };
            let gated_back = intervention && self.robot_gated && self.agent.takes_back(i, &r.state().observation, &action) == Some(true);
            // The expert's next action is needed while the operator keeps driving.
            let query = match self.noise {
                Some(noise) if intervention && !gated_back => Some(ExpertQuery { task: &r.intended, noise }),
                _ => None,
            };
            match r.worker.send_step(&action, query) {
                Ok(()) => sent.push(Sent { robot: i, action, intervention, gated_back }),
                Err(e) => self.kill(i, now, e)?,
            }
        }
        // From the tick count, not now + dt: the next tick's `now` must equal it exactly.
        let time = (tick + 1) as f64 * self.dt;
        for sent in sent {
            let i = sent.robot;
            match self.robots[i].worker.receive() {
                Ok(next) => self.stepped(sent, decisions[i].as_ref(), next, time)?,
                Err(e) => self.kill(i, time, e)?,
            }
        }
        Ok(())
    }

    /// Robot `sent.robot` reached `next` at `time`: the frame is kept, what the step showed is
    /// logged, and the episode ends if it is over.
    fn stepped(&mut self, sent: Sent, decision: Option<&AgentDecision>, next: Transition, time: f64) -> Result<(), Error> {
        let Sent { robot: i, action, intervention, gated_back } = sent;
        let all_tasks = self.all_tasks;
        let r = &mut self.robots[i];
        let mut state = r.transition.take().expect("a stepping robot has a state");
        let (task_uncertainty, policy_uncertainty) = decision.map_or((None, None), |d| (d.task_uncertainty, d.policy_uncertainty));
        let gate_reason = if intervention { r.control_reason.clone() } else { None };
        r.frames.push(Frame { intervention, task_uncertainty, policy_uncertainty, gate_reason, ..Frame::step(&mut state, action, &next) });
        let narrowed = next.consistent.len() < state.consistent.len() || (state.consistent.is_empty() && !next.consistent.is_empty() && next.consistent.len() < all_tasks);
        let entered = (next.situation != state.situation && !next.situation.is_empty()).then(|| next.situation.clone());
        r.transition = Some(next);
        let log = &mut self.books.log;
        let t = r.transition.as_ref().expect("just set");
        // Who is in control as the robot reaches what follows: the robot, or why the operator drives.
        let control = if r.status == RobotStatus::Teleoperated { r.control_reason.clone().unwrap_or_default() } else { "robot".into() };
        if let Some(situation) = entered {
            log.push(r.event(time, EventKind::Situation, i).reason(control.clone()).detail(situation));
        }
        if t.decision_point {
            if !r.decision_pending {
                log.push(r.event(time, EventKind::DecisionPoint, i).reason(control).detail(t.situation.clone()));
            }
            r.decision_pending = true;
        }
        if narrowed {
            // Who chose the branch: the robot, or the operator and why it was driving; and
            // whether D_pre branched there (a decision point) or shows one way only.
            let by = if intervention { r.control_reason.clone().unwrap_or_default() } else { "robot".into() };
            let kind = if r.decision_pending { EventKind::Commit } else { EventKind::OverrideOnlyChoice };
            r.decision_pending = false;
            log.push(r.event(time, kind, i).reason(by).detail(t.consistent.join(",")));
        }
        if !intervention && !r.wrong_logged && !t.consistent.is_empty() && !t.consistent.contains(&r.intended) {
            r.wrong_logged = true;
            log.push(r.event(time, EventKind::WrongSubtask, i).detail(t.consistent.join(",")));
        }
        if gated_back {
            r.status = RobotStatus::Autonomous;
            r.control_reason = None;
            self.agent.restart(i);
            log.push(r.event(time, EventKind::Handback, i).detail("robot"));
        }
        if let Some(other) = t.achieved.as_ref().filter(|a| **a != r.intended)
            && !r.wrong_task
        {
            // Not an end: the scene stays as the robot left it, for the operator to undo or reset.
            r.wrong_task = true;
            let event = r.event(time, EventKind::WrongTask, i).detail(other.clone());
            log.push(event);
        }
        self.end_if_over(i, time)
    }

    /// Ends robot `i`'s episode if its last step succeeded, failed or reached the session's cap.
    fn end_if_over(&mut self, i: usize, time: f64) -> Result<(), Error> {
        let r = &mut self.robots[i];
        let t = r.state();
        // The environment's own step limit (D_pre's) does not apply here: only the session's cap.
        let (success, failed, capped) = (t.success, t.failed, t.step >= self.fleet.max_episode_steps);
        if success || failed || capped {
            self.operator.episode_ended(i, &r.intended, success, r.transition.as_ref());
        }
        let end = if success && !r.wrong_task {
            r.successes += 1;
            self.demonstrations += 1;
            (EventKind::Success, None)
        } else if success {
            (EventKind::SuccessAfterWrongTask, None)
        } else if failed {
            (EventKind::Failure, Some("the task failed".to_string()))
        } else if capped {
            (EventKind::StepCap, None)
        } else {
            return Ok(());
        };
        self.end_episode(i, time, end)
    }

    /// Episodes cut off by the end of the session are kept, flagged as unsuccessful; one cut to
    /// a single frame holds no transition (and LeRobot's tools cannot compute its statistics).
    fn finish(mut self, elapsed_ticks: u64) -> Result<SessionOutcome, Error> {
        for r in &mut self.robots {
            if r.frames.len() > 1 {
                self.books.keep(&Episode { task: r.intended.clone(), seed: Some(r.seed), success: false, frames: std::mem::take(&mut r.frames) })?;
            }
        }
        Ok(SessionOutcome { log: self.books.log, seconds: elapsed_ticks as f64 * self.dt, robots: self.robots.len(), episodes: self.books.recorded })
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod scripted_tests;
