//! Sessions in the real blocks simulator with scripted stand-ins for the policy: one that
//! stacks the middle block on the right (the wrong task), one that asks at a given step.

use std::path::Path;

use super::*;
use crate::agent::RequestReason;
use crate::bridge::spawn_fleet;
use crate::config::Method;
use crate::fleet::{Event, SimulatedOperator};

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
    }, |_, _| Ok(()))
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

/// Asks at once; counts how often the gate is asked about a robot the operator holds.
struct AsksAndCounts {
    checks: std::rc::Rc<std::cell::Cell<usize>>,
}

impl Agent for AsksAndCounts {
    fn method(&self) -> Method {
        Method::Pato
    }
    fn restart(&mut self, _robot: usize) {}
    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        robots.iter().map(|_| AgentDecision::ask(RequestReason::UncertainTask, Some(5e-3), Some(1e-4))).collect()
    }
    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<crate::agent::HandbackCheck>> {
        self.checks.set(self.checks.get() + robots.len());
        robots.iter().map(|_| Some(crate::agent::HandbackCheck { task_uncertainty: Some(4e-3), policy_uncertainty: Some(2e-4), accepted: false })).collect()
    }
}

#[test]
fn the_gate_keeps_running_on_a_held_robot_for_a_person_and_not_for_a_simulated_operator() {
    let config = config("");
    let checks = std::rc::Rc::new(std::cell::Cell::new(0));
    let mut agent = AsksAndCounts { checks: checks.clone() };
    run(&config, &mut agent);
    assert_eq!(checks.get(), 0, "a simulated operator's session draws nothing extra from the policy");

    let workers = spawn_fleet("blocks", 0, 1).unwrap();
    let spec = workers[0].spec().clone();
    let (_inputs, received) = std::sync::mpsc::channel();
    let states = std::rc::Rc::new(std::cell::RefCell::new(vec![]));
    let sink = states.clone();
    use crate::fleet::console_operator::tests::{hello, settings};
    let mut operator = crate::fleet::ConsoleOperator::new(&spec, hello(1), settings(), received, move |m| {
        if let crate::fleet::console_protocol::ServerMessage::State(s) = m {
            sink.borrow_mut().push(s);
        }
    });
    run_session(&config, workers, &mut agent, &mut operator, |_| Ok(()), |_, _| Ok(())).unwrap();
    let ticks = states.borrow().len();
    // It asks on the first tick and waits for the rest of the minute: checked at every tick after.
    assert!(checks.get() + 5 >= ticks && checks.get() > 0, "{} checks in {ticks} ticks", checks.get());
    let last = states.borrow().last().unwrap().robots[0].clone();
    assert_eq!((last.status.as_str(), last.handback_accepted, last.task_uncertainty), ("waiting", Some(false), Some(4e-3)));
}
