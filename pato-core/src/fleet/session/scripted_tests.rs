//! The session's bookkeeping on a scripted stand-in for the simulator: a point on a line that
//! the `right` task wants at x >= 1 and the `left` task at x <= -1, moved a quarter per unit of
//! action. No MuJoCo, so each test states exactly which step everything happens at.

use std::path::Path;

use super::*;
use crate::bridge::{EnvSpec, ObservationSlice};
use crate::config::Method;
use crate::fleet::{Event, Metrics, SimulatedOperator};

const STEP_SIZE: f32 = 0.25;

struct Track {
    spec: EnvSpec,
    x: f32,
    step: usize,
    task: String,
    answer: Option<Result<Transition, BridgeError>>,
    /// The answer to this step of the first episode is an error: the worker died.
    dies_at_step: Option<usize>,
    episodes: usize,
}

impl Track {
    fn new(dies_at_step: Option<usize>) -> Self {
        let spec = EnvSpec {
            name: "track".into(),
            observation_size: 1,
            observation_slices: vec![ObservationSlice { name: "eef_pos".into(), start: 0, size: 1 }],
            observation_names: vec!["x".into()],
            action_size: 1,
            action_low: vec![-1.0],
            action_high: vec![1.0],
            action_names: vec!["dx".into()],
            control_hz: 10.0,
            max_episode_steps: 100,
            tasks: vec!["left".into(), "right".into()],
            subtasks: vec!["move".into()],
            default_expert_noise: 0.0,
            robot_state_size: None,
            gripper: true,
        };
        Self { spec, x: 0.0, step: 0, task: String::new(), answer: None, dies_at_step, episodes: 0 }
    }

    fn transition(&self, expert: bool) -> Transition {
        let achieved = if self.x >= 1.0 { Some("right".to_string()) } else if self.x <= -1.0 { Some("left".to_string()) } else { None };
        let consistent = if self.x > 0.3 { vec!["right".into()] } else if self.x < -0.3 { vec!["left".into()] } else { vec!["left".into(), "right".into()] };
        let success = achieved.as_deref() == Some(self.task.as_str());
        Transition {
            observation: vec![self.x],
            subtask: "move".into(),
            decision_point: self.step == 0,
            unseen: false,
            achieved,
            success,
            done: success,
            step: self.step,
            consistent,
            failed: false,
            situation: String::new(),
            expert_action: expert.then(|| self.toward(&self.task)),
            pose: None,
        }
    }

    fn toward(&self, task: &str) -> Vec<f32> {
        vec![if task == "left" { -1.0 } else { 1.0 }]
    }
}

impl PipelinedEnv for Track {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn send_step(&mut self, action: &[f32], expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
        self.step += 1;
        self.x += STEP_SIZE * action[0];
        self.answer = Some(if self.episodes == 1 && self.dies_at_step == Some(self.step) {
            Err(BridgeError::WorkerExited { env: "track".into(), request: "step".into(), status: "signal 9".into(), stderr: String::new() })
        } else {
            Ok(self.transition(expert.is_some()))
        });
        Ok(())
    }

    fn send_reset(&mut self, _seed: Option<u64>, task: Option<&str>, _perturb: bool, expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
        (self.x, self.step, self.task) = (0.0, 0, task.unwrap_or("right").to_string());
        self.episodes += 1;
        self.answer = Some(Ok(self.transition(expert.is_some())));
        Ok(())
    }

    fn receive(&mut self) -> Result<Transition, BridgeError> {
        self.answer.take().expect("receive follows a send")
    }

    fn expert_action(&mut self, task: &str, _noise: f32) -> Result<Vec<f32>, BridgeError> {
        Ok(self.toward(task))
    }
}

/// Drives every robot right at full speed and never asks.
struct GoesRight;

impl Agent for GoesRight {
    fn method(&self) -> Method {
        Method::PatoNoUncertainty
    }
    fn restart(&mut self, _robot: usize) {}
    fn resume(&mut self, _robot: usize, _observation: &[f32]) -> bool {
        false
    }
    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        robots.iter().map(|_| AgentDecision::act(vec![1.0], None, None)).collect()
    }
}

fn config(robots: usize, intended: &str) -> ExperimentConfig {
    let text = format!(
        "name = \"scripted-session\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"left\", \"right\"]\n\
         [fleet]\nrobots = {robots}\nminutes = 0.2\nintended_tasks = [\"{intended}\"]\nreset_seconds = 1.0\n\
         [operator]\nreaction_spread = 0.0\nside_task_spread = 0.0\n"
    );
    ExperimentConfig::parse(&text, Path::new("scripted-session.toml")).unwrap()
}

fn run(config: &ExperimentConfig, envs: Vec<Track>) -> (SessionOutcome, Vec<Episode>) {
    let mut operator = SimulatedOperator::new(config.operator.clone(), 1, 0);
    let mut episodes = vec![];
    let outcome = run_session(config, envs, &mut GoesRight, &mut operator, |e| {
        episodes.push(e.clone());
        Ok(())
    }, |_, _| Ok(()))
    .unwrap();
    (outcome, episodes)
}

fn of(outcome: &SessionOutcome, robot: usize, kind: EventKind) -> Vec<&Event> {
    outcome.log.events.iter().filter(|e| e.robot == Some(robot) && e.kind == kind).collect()
}

#[test]
fn a_robot_succeeds_on_the_step_its_task_is_reached_and_resets_for_the_configured_time() {
    let config = config(1, "right");
    let (outcome, episodes) = run(&config, vec![Track::new(None)]);
    let successes = of(&outcome, 0, EventKind::Success);
    let starts = of(&outcome, 0, EventKind::EpisodeStart);
    // 1 / 0.25 = 4 steps to x = 1, then 1 s of reset: 5 ticks of 0.1 s an episode at most.
    assert!(successes.iter().all(|e| e.step == Some(4)), "{successes:#?}");
    for (end, next) in successes.iter().zip(starts.iter().skip(1)) {
        assert!((next.time - end.time - config.fleet.reset_seconds).abs() < 0.11, "{end:?} then {next:?}");
    }
    let metrics = Metrics::from_log(&outcome.log, outcome.seconds, 1, 10.0);
    assert_eq!(metrics.demonstrations, successes.len());
    assert!(metrics.demonstrations >= 7, "12 s at 1.4 s an episode: 8 expected, {}", metrics.demonstrations);
    // Every finished episode is recorded with its frames; none of them teleoperated.
    let recorded: Vec<&Episode> = episodes.iter().filter(|e| e.success).collect();
    assert_eq!(recorded.len(), successes.len());
    assert!(recorded.iter().all(|e| e.frames.len() == 4 && e.frames.iter().all(|f| !f.intervention)));
    assert_eq!(outcome.episodes, episodes.len());
}

#[test]
fn a_simulator_that_dies_ends_its_robots_episode_with_an_error_and_the_others_go_on() {
    let config = config(2, "right");
    let (outcome, episodes) = run(&config, vec![Track::new(Some(2)), Track::new(None)]);
    let errors = of(&outcome, 0, EventKind::Error);
    assert_eq!(errors.len(), 1, "{:#?}", outcome.log.events);
    let error = errors[0];
    assert_eq!((error.episode, error.step), (Some(0), Some(1)), "the error ends the episode at the last step it answered");
    assert!(error.detail.as_deref().is_some_and(|d| d.contains("signal 9")), "{error:?}");
    // Nothing more from robot 0; robot 1 goes on collecting.
    assert!(outcome.log.events.iter().filter(|e| e.robot == Some(0)).all(|e| e.time <= error.time), "{:#?}", outcome.log.events);
    let later = of(&outcome, 1, EventKind::Success).into_iter().filter(|e| e.time > error.time).count();
    assert!(later >= 5, "robot 1 after robot 0 died: {later} demonstrations");
    // The broken episode is kept, as a failure, with the one step it had.
    let broken: Vec<&Episode> = episodes.iter().filter(|e| !e.success && e.frames.len() == 1).collect();
    assert_eq!(broken.len(), 1, "{:?}", episodes.iter().map(|e| (e.success, e.frames.len())).collect::<Vec<_>>());
    assert_eq!(outcome.episodes, episodes.len());
}

#[test]
fn a_wrong_task_reached_is_logged_once_and_does_not_end_the_episode() {
    // The operator wants `left`; the robot drives right past x = 1 and on.
    let mut config = config(1, "left");
    config.fleet.max_episode_steps = 30;
    let (outcome, episodes) = run(&config, vec![Track::new(None)]);
    let wrong = of(&outcome, 0, EventKind::WrongTask);
    let first = wrong.first().expect("a wrong task");
    assert_eq!((first.episode, first.step, first.detail.as_deref()), (Some(0), Some(4), Some("right")));
    assert_eq!(wrong.iter().filter(|e| e.episode == Some(0)).count(), 1, "logged once an episode");
    assert!(of(&outcome, 0, EventKind::Success).is_empty(), "the intended task was never reached by the robot alone");
    assert!(episodes.first().is_some_and(|e| !e.success && e.frames.len() > 4), "the episode went on past the wrong task");
}

/// Drives right until x = 0.5, then holds still there for ever: stuck.
struct StopsHalfway;

impl Agent for StopsHalfway {
    fn method(&self) -> Method {
        Method::PatoNoUncertainty
    }
    fn restart(&mut self, _robot: usize) {}
    fn resume(&mut self, _robot: usize, _observation: &[f32]) -> bool {
        true
    }
    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        robots.iter().map(|(_, obs)| AgentDecision::act(vec![if obs[0] < 0.5 { 1.0 } else { 0.0 }], None, None)).collect()
    }
}

#[test]
fn a_stuck_robot_is_taken_over_after_the_stall_time_instead_of_running_to_the_step_cap() {
    let mut config = config(1, "right");
    config.fleet.max_episode_steps = 1000;
    config.operator.side_task = false;
    config.operator.stall_seconds = 2.0;
    let mut operator = SimulatedOperator::new(config.operator.clone(), 1, 0).with_end_effector(0..1);
    let outcome = run_session(&config, vec![Track::new(None)], &mut StopsHalfway, &mut operator, |_| Ok(()), |_, _| Ok(())).unwrap();
    let stalled: Vec<&Event> = outcome.log.events.iter().filter(|e| e.kind == EventKind::Override && e.detail.as_deref() == Some("stalled")).collect();
    let first = stalled.first().expect("the stuck robot was taken over");
    // x = 0.5 after 2 steps (0.2 s); then 2 s without progress.
    assert!((first.time - 2.2).abs() < 0.15, "taken over at {:.1} s", first.time);
    let success = of(&outcome, 0, EventKind::Success);
    assert!(success.first().is_some_and(|s| s.episode == Some(0) && s.time > first.time), "the operator drove it on to success: {success:?}");
    assert!(of(&outcome, 0, EventKind::StepCap).is_empty());
    // Without stall detection (no end effector to follow), the same robot runs to the cap.
    let mut blind = SimulatedOperator::new(config.operator.clone(), 1, 0);
    config.fleet.max_episode_steps = 60;
    let outcome = run_session(&config, vec![Track::new(None)], &mut StopsHalfway, &mut blind, |_| Ok(()), |_, _| Ok(())).unwrap();
    assert!(!of(&outcome, 0, EventKind::StepCap).is_empty());
}
