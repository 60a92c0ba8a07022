//! Session metrics, computed from the event log alone.

use std::collections::{BTreeMap, HashMap};

use serde::{Deserialize, Serialize};

use super::event_log::{EventKind, EventLog};
use crate::agent::RequestReason;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Simulated seconds the session lasted.
    #[serde(deserialize_with = "nan_if_null")]
    pub session_seconds: f64,
    pub robots: usize,
    /// Successful episodes of the intended task.
    pub demonstrations: usize,
    /// Episodes that ended (success, success after a wrong task, failure, step cap, operator
    /// reset, timeout or error).
    pub episodes_ended: usize,
    pub failures: usize,
    /// Episodes that reached `fleet.max_episode_steps`.
    #[serde(default)]
    pub step_caps: usize,
    /// Episodes the operator ended by resetting the scene.
    #[serde(default)]
    pub resets: usize,
    /// Episodes whose scene satisfied another task than the intended one.
    #[serde(default)]
    pub wrong_tasks: usize,
    pub timeouts: usize,
    pub errors: usize,
    /// Side-task items answered (`side_task_answer` events).
    pub side_tasks: usize,
    /// Side-task items answered per demonstration (NaN without demonstrations).
    #[serde(deserialize_with = "nan_if_null")]
    pub side_tasks_per_demonstration: f64,
    /// Session seconds per demonstration.
    #[serde(deserialize_with = "nan_if_null")]
    pub seconds_per_demonstration: f64,
    /// Seconds the operator drove a robot (takeover to hand-back or episode end).
    #[serde(deserialize_with = "nan_if_null")]
    pub human_input_seconds: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub human_input_seconds_per_demonstration: f64,
    /// Requests by reason.
    pub requests: BTreeMap<String, usize>,
    pub overrides: usize,
    /// Episodes that reached a decision point and then committed to a branch.
    pub decision_commits: usize,
    /// Of those, branches chosen by the operator after the robot's policy asked (correct
    /// elicitation; not counting plain teleoperation or overrides).
    pub commits_after_request: usize,
    #[serde(deserialize_with = "nan_if_null")]
    pub correct_elicitation: f64,
    /// Times a robot, on its own, pursued a subtask the operator did not want.
    pub wrong_subtask: usize,
    /// Mean control steps of the successful episodes.
    #[serde(deserialize_with = "nan_if_null")]
    pub steps_to_completion: f64,
}

/// serde_json writes NaN as null; read it back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn ratio(a: f64, b: usize) -> f64 {
    if b == 0 { f64::NAN } else { a / b as f64 }
}

impl Metrics {
    pub fn from_log(log: &EventLog, session_seconds: f64, robots: usize) -> Self {
        let count = |k| log.count(k);
        let demonstrations = count(EventKind::Success);
        let mut requests: BTreeMap<String, usize> = BTreeMap::new();
        let mut driving: HashMap<usize, f64> = HashMap::new();
        let mut human = 0.0;
        let mut steps = vec![];
        for e in &log.events {
            let robot = e.robot.unwrap_or(usize::MAX);
            match e.kind {
                EventKind::Request => *requests.entry(e.reason.clone().unwrap_or_default()).or_default() += 1,
                EventKind::Takeover => {
                    driving.insert(robot, e.time);
                }
                EventKind::Handback | EventKind::Success | EventKind::SuccessAfterWrongTask | EventKind::Failure | EventKind::StepCap | EventKind::Reset | EventKind::Timeout | EventKind::Error => {
                    if let Some(start) = driving.remove(&robot) {
                        human += e.time - start;
                    }
                    if e.kind == EventKind::Success {
                        steps.push(e.step.unwrap_or(0) as f64);
                    }
                }
                _ => {}
            }
        }
        human += driving.values().map(|start| session_seconds - start).sum::<f64>();
        let (commits, after_request) = first_commit_per_episode(log);
        Self {
            session_seconds,
            robots,
            demonstrations,
            episodes_ended: [EventKind::Success, EventKind::SuccessAfterWrongTask, EventKind::Failure, EventKind::StepCap, EventKind::Reset, EventKind::Timeout, EventKind::Error].into_iter().map(count).sum(),
            failures: count(EventKind::Failure),
            step_caps: count(EventKind::StepCap),
            resets: count(EventKind::Reset),
            wrong_tasks: count(EventKind::WrongTask),
            timeouts: count(EventKind::Timeout),
            errors: count(EventKind::Error),
            side_tasks: count(EventKind::SideTaskAnswer),
            side_tasks_per_demonstration: ratio(count(EventKind::SideTaskAnswer) as f64, demonstrations),
            seconds_per_demonstration: ratio(session_seconds, demonstrations),
            human_input_seconds: human,
            human_input_seconds_per_demonstration: ratio(human, demonstrations),
            requests,
            overrides: count(EventKind::Override),
            decision_commits: commits,
            commits_after_request: after_request,
            correct_elicitation: ratio(after_request as f64, commits),
            wrong_subtask: count(EventKind::WrongSubtask),
            steps_to_completion: ratio(steps.iter().sum(), steps.len()),
        }
    }
}

/// (episodes with a commit after a decision point, of which the first commit, the one that
/// decides the branch, was the operator's after a request).
fn first_commit_per_episode(log: &EventLog) -> (usize, usize) {
    let mut seen: HashMap<(Option<usize>, Option<usize>), bool> = HashMap::new();
    for e in log.events.iter().filter(|e| e.kind == EventKind::Commit) {
        let asked = e.reason.as_deref().and_then(RequestReason::parse).is_some_and(|r| r != RequestReason::Teleoperation);
        seen.entry((e.robot, e.episode)).or_insert(asked);
    }
    (seen.len(), seen.values().filter(|v| **v).count())
}

impl std::fmt::Display for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "  demonstrations           {} in {:.1} simulated minutes with {} robot(s) ({} episodes ended: {} failed, {} at the step cap, {} reset, {} timed out, {} errors; {} achieved a wrong task)",
            self.demonstrations,
            self.session_seconds / 60.0,
            self.robots,
            self.episodes_ended,
            self.failures,
            self.step_caps,
            self.resets,
            self.timeouts,
            self.errors,
            self.wrong_tasks
        )?;
        writeln!(f, "  time per demonstration   {:.1} s", self.seconds_per_demonstration)?;
        writeln!(f, "  human input              {:.1} s ({:.1} s per demonstration)", self.human_input_seconds, self.human_input_seconds_per_demonstration)?;
        writeln!(f, "  side-task items answered {} ({:.2} per demonstration)", self.side_tasks, self.side_tasks_per_demonstration)?;
        let reasons: Vec<String> = self.requests.iter().map(|(k, v)| format!("{k} {v}")).collect();
        writeln!(f, "  requests                 {}", if reasons.is_empty() { "none".into() } else { reasons.join(", ") })?;
        writeln!(f, "  overrides                {}", self.overrides)?;
        writeln!(f, "  decision points          {} commits, {} chosen by the operator after the robot asked ({:.0} % correct elicitation)", self.decision_commits, self.commits_after_request, 100.0 * self.correct_elicitation)?;
        writeln!(f, "  wrong-subtask executions {}", self.wrong_subtask)?;
        write!(f, "  steps to completion      {:.1}", self.steps_to_completion)
    }
}
