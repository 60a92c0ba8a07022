//! Assisted collection with the fleet runtime and the simulated operator, on the trained run of
//! `main.rs` and the thresholds `gate.rs` calibrates.

use std::collections::HashMap;
use std::sync::OnceLock;

use burn::prelude::*;
use pato_core::agent;
use pato_core::config::{ExperimentConfig, Method};
use pato_core::fleet::{self, CollectReport, EventKind, EventLog, Metrics, SimulatedOperator};
use pato_core::train::continuous_actions;
use pato_sim_bridge::{Env, spawn_fleet};

use super::gate::calibrated;
use super::trained;

fn session_config(method: Method, robots: usize, minutes: f64, seed: u64) -> ExperimentConfig {
    calibrated();
    let mut config = trained().clone();
    config.fleet.method = method;
    config.fleet.robots = robots;
    config.fleet.minutes = minutes;
    config.fleet.seed = seed;
    config
}

/// One session through `pato_core::fleet::collect`, as `pato-train collect` runs it.
fn collect(method: Method, robots: usize, minutes: f64) -> CollectReport {
    let report = fleet::collect(&session_config(method, robots, minutes, 0), &Device::flex()).unwrap();
    println!("{method}, {robots} robot(s), {minutes} min ({:.1} s wall):\n{}", report.info.wall_seconds, report.metrics);
    report
}

fn pato_session() -> &'static CollectReport {
    static S: OnceLock<CollectReport> = OnceLock::new();
    S.get_or_init(|| collect(Method::Pato, 4, 2.0))
}

/// (robot, episode) -> the event kinds of that episode, in order.
fn by_episode(log: &EventLog) -> HashMap<(usize, usize), Vec<&pato_core::fleet::Event>> {
    let mut out: HashMap<(usize, usize), Vec<_>> = HashMap::new();
    for e in &log.events {
        if let (Some(r), Some(k)) = (e.robot, e.episode) {
            out.entry((r, k)).or_default().push(e);
        }
    }
    out
}

#[test]
fn a_multi_robot_session_keeps_its_invariants_and_writes_its_files() {
    let report = pato_session();
    let log = &report.log;
    assert!(log.count(EventKind::Request) > 0 && log.count(EventKind::Takeover) > 0, "the session exercised the operator");

    // The operator drives at most one robot at a time: takeovers and their ends alternate.
    let mut driving: Option<usize> = None;
    for e in &log.events {
        match e.kind {
            EventKind::Takeover => {
                assert!(driving.is_none(), "takeover of robot {:?} at {:.1} s while driving robot {driving:?}", e.robot, e.time);
                driving = e.robot;
            }
            // Every way an episode ends releases the operator (a wrong task no longer ends one; an
            // undone one ends in success_after_wrong_task, a reset in reset, a long one at the step cap).
            EventKind::Handback | EventKind::Success | EventKind::SuccessAfterWrongTask | EventKind::Failure | EventKind::StepCap | EventKind::Reset | EventKind::Timeout | EventKind::Error if driving == e.robot => driving = None,
            _ => {}
        }
    }

    for ((robot, episode), events) in by_episode(log) {
        // Every request is answered (takeover) or withdrawn with its episode, or open at the end,
        // and a waiting robot does not move: it is answered at the step it asked.
        let mut open: Option<usize> = None;
        for e in &events {
            match e.kind {
                EventKind::Request => {
                    assert!(open.is_none(), "robot {robot} episode {episode}: a second request while one is open");
                    open = e.step;
                }
                EventKind::Takeover if e.reason.as_deref() != Some("override") => {
                    let asked = open.take().unwrap_or_else(|| panic!("robot {robot} episode {episode}: takeover without a request"));
                    assert_eq!(Some(asked), e.step, "robot {robot} episode {episode} moved while waiting");
                }
                EventKind::RequestClosed => {
                    assert!(open.take().is_some(), "robot {robot} episode {episode}: closed a request that was not open");
                }
                _ => {}
            }
        }
        if open.is_some() {
            let last = events.last().unwrap();
            assert_eq!(last.kind, EventKind::Request, "robot {robot} episode {episode}: an open request must be the episode's last event");
        }
    }

    // The files: the dataset holds every recorded episode, the log reads back as written, and
    // the metrics come from the log.
    let dataset = pato_core::data::Dataset::open(&report.dir.join("dataset")).unwrap();
    let episodes = dataset.load_episodes().unwrap();
    assert_eq!(episodes.len(), report.info.episodes_recorded);
    assert_eq!(episodes.iter().filter(|e| e.success).count(), report.metrics.demonstrations);
    assert!(episodes.iter().any(|e| e.frames.iter().any(|f| f.intervention && f.gate_reason.is_some())), "operator frames carry the gate's reason");
    assert!(episodes.iter().any(|e| e.frames.iter().any(|f| !f.intervention && f.task_uncertainty.is_some())), "policy frames carry the signals");
    assert_eq!(&EventLog::read(&report.dir.join("events.parquet")).unwrap(), log);
    let written: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(report.dir.join("metrics.json")).unwrap()).unwrap();
    let recomputed = Metrics::from_log(log, report.metrics.session_seconds, 4, 10.0);
    assert_eq!(written["demonstrations"], recomputed.demonstrations);
    assert_eq!(written["side_tasks"], recomputed.side_tasks);
}

#[test]
fn pato_asks_at_the_decision_point_and_thriftydagger_much_less() {
    let pato = &pato_session().metrics;
    let split = |m: &Metrics| format!("{} choices: asked at the decision point {} (about the task {}), reached already driven {} (after a task question {}), reached by the robot in control {} (wrong {})", m.decision_commits, m.commits_after_request, m.commits_after_task_request, m.decisions_already_driven, m.decisions_already_driven_after_task_request, m.decisions_in_control, m.wrong_branch_commits);
    println!("MEASURED pato {}", split(pato));
    assert!(pato.decision_commits >= 5, "{} branch choices", pato.decision_commits);
    // Asked between reaching the decision point and the choice (not before it, which counts
    // as reached already driving). Measured over fixture seeds 0, 1, 2: 16/22, 16/20, 20/22
    // (mean 0.81, SD 0.09); the bound is 3.5 SD below the mean.
    assert!(pato.asked_at_decision >= 0.5, "pato {}", split(pato));
    let report = collect(Method::Thriftydagger, 4, 2.0);
    let thrifty = report.metrics;
    assert!(thrifty.decision_commits >= 5, "{} branch choices", thrifty.decision_commits);
    // Its requests and hand-backs, countable from the event log: requests by reason (novelty
    // is `unseen_state`, risk is `risk`), hand-backs are the robot's own (detail `robot`).
    let log = EventLog::read(&report.dir.join("events.parquet")).unwrap();
    let count = |kind: EventKind, detail: Option<&str>| log.events.iter().filter(|e| e.kind == kind && detail.is_none_or(|d| e.detail.as_deref() == Some(d))).count();
    let (requests, takeovers, robot_handbacks) = (count(EventKind::Request, None), count(EventKind::Takeover, None), count(EventKind::Handback, Some("robot")));
    println!("ThriftyDAgger++: {requests} requests {:?}, {takeovers} takeovers, {robot_handbacks} hand-backs by the robot", thrifty.requests);
    assert!(thrifty.requests.keys().all(|r| r == "risk" || r == "unseen_state"), "{:?}", thrifty.requests);
    // It asks for real, by novelty or risk, and takes control back by its own rule.
    assert!(requests >= 1 && thrifty.requests.values().sum::<usize>() == requests, "ThriftyDAgger++ never asked: {:?}", thrifty.requests);
    assert_eq!(count(EventKind::Handback, None), robot_handbacks, "the operator never hands back to ThriftyDAgger++: the robot takes over itself");
    assert!(robot_handbacks >= 1 && robot_handbacks <= takeovers, "{robot_handbacks} hand-backs by the robot after {takeovers} takeovers");
    // Q learned after every episode that ended with steps (not after the ones the session's end
    // cut off), and session.json says how often and how long.
    let ended = log.events.iter().filter(|e| matches!(e.kind, EventKind::Success | EventKind::SuccessAfterWrongTask | EventKind::Failure | EventKind::StepCap | EventKind::Reset | EventKind::Timeout) && e.step.unwrap_or(0) > 0).count();
    let info: serde_json::Value = serde_json::from_slice(&std::fs::read(report.dir.join("session.json")).unwrap()).unwrap();
    let learning = report.info.learning.as_ref().expect("ThriftyDAgger++ reports its Q updates");
    println!("Q updates: {learning:?} after {ended} ended episodes");
    assert!(ended >= 2 && learning.q_updates == ended && learning.q_update_steps == 100, "{learning:?} after {ended} ended episodes");
    assert!(learning.session_transitions > 0 && learning.q_update_seconds > 0.0);
    assert_eq!(info["learning"]["q_updates"].as_u64(), Some(ended as u64), "{info}");
    println!("MEASURED thriftydagger {}", split(&thrifty));
    // Measured over fixture seeds 1 and 2: ThriftyDAgger++ at the decision point 1/18 and 2/19
    // (5.6 % and 10.5 %), PATO 80 % and 91 %: the bound (at most PATO's less 30 points) leaves
    // 44 and 50 points.
    assert!(
        thrifty.asked_at_decision <= pato.asked_at_decision - 0.3,
        "ThriftyDAgger++ asked before {:.0} % of branch choices, PATO before {:.0} %",
        100.0 * thrifty.asked_at_decision,
        100.0 * pato.asked_at_decision
    );
}

#[test]
fn without_uncertainty_the_policy_never_asks() {
    let m = collect(Method::PatoNoUncertainty, 2, 1.0).metrics;
    assert!(m.requests.is_empty(), "{:?}", m.requests);
    println!("MEASURED no-uncertainty: {} branch choices, {} episodes ended, {} demonstrations", m.decision_commits, m.episodes_ended, m.demonstrations);
    // That the robots drove to a decision point and chose a branch without asking. Episodes
    // ending is no proof: a wrong branch no longer ends one, and undoing it at the operator's
    // pace can fill the minute (0 ended, 4 choices on one machine where another had 4, 4, 8
    // ended over fixture seeds 0, 1, 2). Branch choices over fixture seeds 0, 1, 2 on the
    // machine with 0 ended: 4, 13, 19 (mean 12, SD 7.5); at least one is the only bound below
    // them all, and it still fails a session whose robots never reach a decision point.
    assert!(m.decision_commits >= 1, "{m}");
}

#[test]
fn unassisted_collects_about_as_much_with_two_robots_as_with_one() {
    let one = collect(Method::Unassisted, 1, 2.0).metrics;
    let two = collect(Method::Unassisted, 2, 2.0).metrics;
    // Unassisted sessions do not depend on the fixture: 13 and 13 on every fixture seed.
    assert!(one.demonstrations >= 4, "{one}");
    let (a, b) = (one.demonstrations as f64, two.demonstrations as f64);
    println!("MEASURED unassisted demonstrations: 1 robot {a}, 2 robots {b}");
    // The second robot idles while the operator drives the first; only its reset overlaps.
    assert!(b <= 1.3 * a && b >= 0.7 * a, "1 robot: {a} demonstrations, 2 robots: {b}");
    assert_eq!(one.requests.keys().collect::<Vec<_>>(), vec!["teleoperation"]);
}

/// A session straight through `run_session`, without files.
fn run(config: &ExperimentConfig, kill_robot_at: Option<(usize, f64)>) -> EventLog {
    let workers = spawn_fleet(config.env_name(), config.fleet.seed, config.fleet.robots).unwrap();
    let (mut agent, _) = agent::build(config.fleet.method, config, &Device::flex()).unwrap();
    let pids: Vec<u32> = workers.iter().map(|w| w.pid()).collect();
    let spec = workers[0].spec().clone();
    let mut operator = SimulatedOperator::new(config.operator.clone(), continuous_actions(&spec), config.fleet.seed);
    let mut killed = false;
    let outcome = fleet::run_session(config, workers, agent.as_mut(), &mut operator, |_| Ok(()), |t, _| {
        if let Some((robot, at)) = kill_robot_at
            && t >= at
            && !killed
        {
            killed = true;
            std::process::Command::new("kill").args(["-9", &pids[robot].to_string()]).status().unwrap();
        }
        Ok(())
    })
    .unwrap();
    outcome.log
}

#[test]
fn the_same_seed_gives_the_same_event_log() {
    let config = session_config(Method::Pato, 2, 0.5, 11);
    let (a, b) = (run(&config, None), run(&config, None));
    assert!(a.events.len() > 10);
    assert_eq!(a, b);
    let other = run(&session_config(Method::Pato, 2, 0.5, 12), None);
    assert_ne!(a, other, "another seed gives another session");
}

#[test]
fn a_dead_worker_ends_its_episode_and_the_session_goes_on() {
    let mut config = session_config(Method::PatoNoUncertainty, 2, 1.0, 5);
    // Robot 0's episodes must keep turning over for its events to show the session went on:
    // with the session's own 1000-step cap a policy that stalls on course (it never asks) can
    // hold one episode, silent, past the session's end; the environment's 120 steps did not.
    config.fleet.max_episode_steps = 120;
    let log = run(&config, Some((1, 10.0)));
    let errors: Vec<_> = log.events.iter().filter(|e| e.kind == EventKind::Error).collect();
    assert_eq!(errors.len(), 1, "one error event");
    let error = errors[0];
    assert_eq!(error.robot, Some(1));
    assert!(error.time >= 10.0 && error.detail.as_deref().is_some_and(|d| d.contains("exited")), "{error:?}");
    assert!(!log.events.iter().any(|e| e.robot == Some(1) && e.time > error.time), "the dead robot is out of the session");
    let later = log.events.iter().filter(|e| e.robot == Some(0) && e.time > error.time + 5.0).count();
    let robot0: Vec<String> = log.events.iter().filter(|e| e.robot == Some(0)).map(|e| format!("{:.1} {}", e.time, e.kind.as_str())).collect();
    assert!(later > 0, "robot 0 went on after robot 1 died: {robot0:?}");
}

#[test]
fn what_the_operator_learns_in_practice_carries_into_the_session() {
    // A robot that never asks goes its own way at the choice, about half the time the wrong way:
    // in a practice session the operator sees it and learns to distrust the choice.
    let learnt = |practice: Option<f64>| {
        let mut config = session_config(Method::PatoNoUncertainty, 1, 1.0, 3);
        config.operator.side_task = false;
        config.operator.preempt_probability = 1.0;
        config.fleet.practice_minutes = practice;
        config.fleet.output_dir = Some(config.collected_dir().join(if practice.is_some() { "practised" } else { "cold" }));
        let report = fleet::collect(&config, &Device::flex()).unwrap();
        let first_decision = report.log.events.iter().find(|e| e.kind == EventKind::DecisionPoint).cloned();
        (report, first_decision)
    };
    let (practised, decision) = learnt(Some(2.0));
    let p = practised.info.practice.as_ref().expect("session.json says what the practice did");
    println!("practice: {p:?}; first decision point of the session: {decision:?}");
    assert!(p.distrusted.iter().any(|d| d == "middle/lift"), "the operator saw a wrong choice in practice: {p:?}");
    assert!(practised.dir.join("practice_events.parquet").exists());
    // The session's first choice: the operator takes the robot over as it reaches it, before it
    // commits, so the commit is the operator's.
    let first_commit = |r: &CollectReport| r.log.events.iter().find(|e| e.kind == EventKind::Commit).cloned().expect("a branch choice");
    let commit = first_commit(&practised);
    println!("first commit with practice: {commit:?}");
    assert!(decision.is_some());
    assert_eq!(commit.reason.as_deref(), Some("override"), "taken over ahead of the choice it distrusts: {commit:?}");
    assert!(practised.log.events.iter().any(|e| e.kind == EventKind::Override && e.detail.as_deref() == Some("preempt") && e.time <= commit.time));
    // Without practice, the same operator lets the robot make its first choice.
    let (cold, _) = learnt(None);
    assert!(cold.info.practice.is_none());
    let commit = first_commit(&cold);
    println!("first commit without practice: {commit:?}");
    assert_eq!(commit.reason.as_deref(), Some("robot"));
}
