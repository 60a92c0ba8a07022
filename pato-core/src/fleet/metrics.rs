//! Session metrics, computed from the event log alone.

use std::collections::{BTreeMap, HashMap, HashSet};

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
    /// Side-task items answered while each demonstration was under way (from its episode's
    /// start to its success), averaged over the demonstrations (NaN without any).
    #[serde(deserialize_with = "nan_if_null")]
    pub side_tasks_per_demonstration: f64,
    /// The time each demonstration took from its episode's start to its success, averaged
    /// over the demonstrations (the paper's teleoperation time per demonstration).
    #[serde(deserialize_with = "nan_if_null")]
    pub seconds_per_demonstration: f64,
    /// Session seconds over demonstrations: also counts failed attempts and scene resets.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub session_seconds_per_demonstration: f64,
    /// Seconds the operator drove a robot (takeover to hand-back or episode end).
    #[serde(deserialize_with = "nan_if_null")]
    pub human_input_seconds: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub human_input_seconds_per_demonstration: f64,
    /// Requests by reason.
    pub requests: BTreeMap<String, usize>,
    pub overrides: usize,
    /// Of the overrides, the operator's takeovers of a robot reaching a situation it distrusts
    /// (`override` events with detail `preempt`), and of a robot it saw stuck (`stalled`).
    #[serde(default)]
    pub preemptive_takeovers: usize,
    #[serde(default)]
    pub stall_takeovers: usize,
    /// Branch choices after a labelled decision point: every narrowing of the tasks the scene is
    /// still consistent with that follows a `decision_point` event (`commit` events).
    pub decision_commits: usize,
    /// Of those, the ones where the robot asked (any reason) between reaching the decision
    /// point and the choice.
    pub commits_after_request: usize,
    /// Of those, after a question about the task (task uncertainty above omega).
    #[serde(default)]
    pub commits_after_task_request: usize,
    /// `commits_after_task_request / decision_commits`: the paper's correct elicitation.
    #[serde(deserialize_with = "nan_if_null")]
    pub correct_elicitation: f64,
    /// `commits_after_request / decision_commits`: the robot asked there, for whatever reason.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub asked_at_decision: f64,
    /// Branch choices whose decision point the operator reached already driving (taken over
    /// earlier: a request before the decision point, an override, plain teleoperation).
    #[serde(default)]
    pub decisions_already_driven: usize,
    /// Of those, driven since a question about the task raised before the decision point.
    #[serde(default)]
    pub decisions_already_driven_after_task_request: usize,
    /// `decisions_already_driven / decision_commits`.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub already_driven_at_decision: f64,
    /// Branch choices whose decision point the robot reached in control.
    #[serde(default)]
    pub decisions_in_control: usize,
    /// Of those, the robot chose on its own a branch toward a task other than the intended one.
    #[serde(default)]
    pub wrong_branch_commits: usize,
    /// `wrong_branch_commits / decisions_in_control`: the paper's erroneous skill executions, of
    /// the decision points the robot reached in control.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub wrong_branch_rate: f64,
    /// By situation kind (the `situation` label without its layout, e.g. `veg@plate/lift`):
    /// how often the robot reached it in control, asked there, went its own way, went wrong.
    #[serde(default)]
    pub situations: BTreeMap<String, SituationCounts>,
    /// Times control returned to the robot (`handback` events: the operator's offer accepted,
    /// or the robot taking control back by its own rule).
    #[serde(default)]
    pub handbacks: usize,
    /// Branch choices away from decision points, where D_pre shows one continuation only (the
    /// `override_only_choice` events): counted apart, as no uncertainty can catch a robot
    /// taking its one seen way there when the operator wants the other.
    #[serde(default)]
    pub override_only_choices: usize,
    /// Of those, made by the robot on its own toward a task other than the intended one.
    #[serde(default)]
    pub override_only_wrong_by_robot: usize,
    /// Times a robot, on its own, pursued a subtask the operator did not want.
    pub wrong_subtask: usize,
    /// Control steps the robot moved in each demonstration, averaged over them.
    #[serde(deserialize_with = "nan_if_null")]
    pub steps_to_completion: f64,
    /// The same with the steps it stood waiting for the operator: start-to-success time at the
    /// control rate.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub steps_to_completion_with_waiting: f64,
    /// Of `steps_to_completion`, the steps the operator drove (takeover to hand-back within the
    /// demonstration's episode), averaged over the demonstrations; the rest the robot drove.
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub operator_steps_to_completion: f64,
    /// How the demonstrations in which the robot went the wrong way were finished; absent in
    /// results written before it (the report fills it in from their event logs).
    #[serde(default)]
    pub corrections: Option<Corrections>,
}

/// What happened in one kind of situation, over the times the robot reached it in control. At a
/// decision point (`*/lift`): `asked`, a request between reaching it and the branch choice;
/// `own_way`, the robot chose itself; `wrong`, it chose a branch toward another task than the
/// intended one. Elsewhere: `asked`, a request while in it; `own_way`, left without one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SituationCounts {
    pub reached: usize,
    pub asked: usize,
    pub own_way: usize,
    pub wrong: usize,
}

impl SituationCounts {
    pub fn asked_rate(&self) -> f64 {
        ratio(self.asked as f64, self.reached)
    }

    pub fn own_way_rate(&self) -> f64 {
        ratio(self.own_way as f64, self.reached)
    }

    pub fn wrong_rate(&self) -> f64 {
        ratio(self.wrong as f64, self.reached)
    }
}

/// The situation label's kind: without the layout (its first part), where the label has one.
pub fn situation_kind(label: &str) -> &str {
    match label.split_once('/') {
        Some((first, rest)) if first.chars().all(|c| c.is_ascii_digit()) && !first.is_empty() => rest,
        _ => label,
    }
}

/// The demonstrations in which the robot, on its own, pursued a subtask the operator did not
/// want (a `wrong_subtask` event before the episode's `success`): how many, the control steps
/// from that event to the success, averaged over them, and in how many of them control went
/// back to the robot (a `handback`) after it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Corrections {
    pub demonstrations: usize,
    #[serde(deserialize_with = "nan_if_null")]
    pub steps_after_wrong_subtask: f64,
    pub handed_back: usize,
}

impl Corrections {
    pub fn of(log: &EventLog) -> Self {
        let mut wrong_at: HashMap<(Option<usize>, Option<usize>), usize> = HashMap::new();
        let mut handed: HashSet<(Option<usize>, Option<usize>)> = HashSet::new();
        let (mut steps, mut handed_back) = (vec![], 0);
        for e in &log.events {
            let key = (e.robot, e.episode);
            match e.kind {
                EventKind::EpisodeStart => {
                    wrong_at.remove(&key);
                    handed.remove(&key);
                }
                EventKind::WrongSubtask => {
                    wrong_at.entry(key).or_insert(e.step.unwrap_or(0));
                }
                EventKind::Handback if wrong_at.contains_key(&key) => {
                    handed.insert(key);
                }
                EventKind::Success => {
                    if let Some(at) = wrong_at.remove(&key) {
                        steps.push(e.step.unwrap_or(0).saturating_sub(at) as f64);
                        handed_back += usize::from(handed.remove(&key));
                    }
                }
                _ => {}
            }
        }
        Self { demonstrations: steps.len(), steps_after_wrong_subtask: ratio(steps.iter().sum(), steps.len()), handed_back }
    }

    /// Of the demonstrations corrected, the share handed back to the robot (NaN without any).
    pub fn handed_back_rate(&self) -> f64 {
        ratio(self.handed_back as f64, self.demonstrations)
    }
}

fn nan() -> f64 {
    f64::NAN
}

/// serde_json writes NaN as null; read it back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn ratio(a: f64, b: usize) -> f64 {
    if b == 0 { f64::NAN } else { a / b as f64 }
}

impl Metrics {
    /// The session's metrics from its event log; `control_hz` converts time to control steps.
    pub fn from_log(log: &EventLog, session_seconds: f64, robots: usize, control_hz: f64) -> Self {
        let count = |k| log.count(k);
        let overrides_for = |why: &str| log.events.iter().filter(|e| e.kind == EventKind::Override && e.detail.as_deref() == Some(why)).count();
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
        let windows = demonstration_windows(log);
        let durations: Vec<f64> = windows.iter().map(|(a, b)| b - a).collect();
        let answers: Vec<f64> = log.events.iter().filter(|e| e.kind == EventKind::SideTaskAnswer).map(|e| e.time).collect();
        let side_per_demo: Vec<f64> = windows.iter().map(|(a, b)| answers.iter().filter(|&&t| t > *a && t <= *b).count() as f64).collect();
        let d = decisions(log);
        let single = branch_choices(log, EventKind::OverrideOnlyChoice);
        let mean = |v: &[f64]| ratio(v.iter().sum(), v.len());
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
            side_tasks: answers.len(),
            side_tasks_per_demonstration: mean(&side_per_demo),
            seconds_per_demonstration: mean(&durations),
            session_seconds_per_demonstration: ratio(session_seconds, demonstrations),
            human_input_seconds: human,
            human_input_seconds_per_demonstration: ratio(human, demonstrations),
            requests,
            overrides: count(EventKind::Override),
            preemptive_takeovers: overrides_for("preempt"),
            stall_takeovers: overrides_for("stalled"),
            decision_commits: d.choices,
            commits_after_request: d.asked,
            commits_after_task_request: d.asked_task,
            correct_elicitation: ratio(d.asked_task as f64, d.choices),
            asked_at_decision: ratio(d.asked as f64, d.choices),
            decisions_already_driven: d.already_driven,
            decisions_already_driven_after_task_request: d.already_driven_task,
            already_driven_at_decision: ratio(d.already_driven as f64, d.choices),
            decisions_in_control: d.in_control,
            wrong_branch_commits: d.wrong_by_robot,
            wrong_branch_rate: ratio(d.wrong_by_robot as f64, d.in_control),
            situations: d.situations,
            handbacks: count(EventKind::Handback),
            override_only_choices: single.choices,
            override_only_wrong_by_robot: single.wrong_by_robot,
            wrong_subtask: count(EventKind::WrongSubtask),
            steps_to_completion: mean(&steps),
            steps_to_completion_with_waiting: mean(&durations) * control_hz,
            operator_steps_to_completion: Self::operator_steps_to_completion_of(log),
            corrections: Some(Corrections::of(log)),
        }
    }

    /// `operator_steps_to_completion` from a session's log; also fills it in for results
    /// written before the field.
    pub fn operator_steps_to_completion_of(log: &EventLog) -> f64 {
        let mut driving_since: HashMap<(Option<usize>, Option<usize>), usize> = HashMap::new();
        let mut driven: HashMap<(Option<usize>, Option<usize>), usize> = HashMap::new();
        let mut per_demonstration = vec![];
        for e in &log.events {
            let key = (e.robot, e.episode);
            let step = e.step.unwrap_or(0);
            match e.kind {
                EventKind::Takeover => {
                    driving_since.entry(key).or_insert(step);
                }
                EventKind::Handback | EventKind::Success => {
                    if let Some(start) = driving_since.remove(&key) {
                        *driven.entry(key).or_default() += step.saturating_sub(start);
                    }
                    if e.kind == EventKind::Success {
                        per_demonstration.push(driven.remove(&key).unwrap_or(0) as f64);
                    }
                }
                EventKind::EpisodeStart => {
                    driving_since.remove(&key);
                    driven.remove(&key);
                }
                _ => {}
            }
        }
        ratio(per_demonstration.iter().sum(), per_demonstration.len())
    }
}

/// (start, success) times of every demonstration: its episode's `episode_start` to its `success`.
fn demonstration_windows(log: &EventLog) -> Vec<(f64, f64)> {
    let mut starts: HashMap<(Option<usize>, Option<usize>), f64> = HashMap::new();
    let mut out = vec![];
    for e in &log.events {
        match e.kind {
            EventKind::EpisodeStart => {
                starts.insert((e.robot, e.episode), e.time);
            }
            EventKind::Success => {
                if let Some(&start) = starts.get(&(e.robot, e.episode)) {
                    out.push((start, e.time));
                }
            }
            _ => {}
        }
    }
    out
}

/// How a session's branch choices after decision points were made (`decisions`).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct Decisions {
    choices: usize,
    asked: usize,
    asked_task: usize,
    already_driven: usize,
    already_driven_task: usize,
    in_control: usize,
    wrong_by_robot: usize,
    situations: BTreeMap<String, SituationCounts>,
}

/// Follows each episode through its situations and decisions. A decision opens at its
/// `decision_point` event (with who was in control) and closes at the next `commit`; requests
/// in between count as asked there. Other situations open at their `situation` event and close
/// at the next one.
fn decisions(log: &EventLog) -> Decisions {
    type Key = (Option<usize>, Option<usize>);
    struct Open {
        kind: String,
        in_control: bool,
        asked: bool,
        asked_task: bool,
        /// Why the operator drives, when it does.
        driven_by: String,
    }
    let mut intended: HashMap<Key, String> = HashMap::new();
    let mut decision: HashMap<Key, Open> = HashMap::new();
    let mut situation: HashMap<Key, Open> = HashMap::new();
    // The reason of the takeover in effect, per episode.
    let mut control: HashMap<Key, String> = HashMap::new();
    let mut d = Decisions::default();
    let close_situation = |open: Open, d: &mut Decisions| {
        if open.in_control && !open.kind.ends_with("/lift") {
            let c = d.situations.entry(open.kind).or_default();
            c.reached += 1;
            c.asked += usize::from(open.asked);
            c.own_way += usize::from(!open.asked);
        }
    };
    for e in &log.events {
        let key = (e.robot, e.episode);
        let reason = e.reason.as_deref().unwrap_or_default();
        match e.kind {
            EventKind::EpisodeStart => {
                intended.insert(key, e.detail.clone().unwrap_or_default());
                decision.remove(&key);
                control.remove(&key);
                if let Some(open) = situation.remove(&key) {
                    close_situation(open, &mut d);
                }
            }
            EventKind::Takeover => {
                control.insert(key, reason.to_string());
            }
            EventKind::Handback => {
                control.remove(&key);
            }
            EventKind::Situation => {
                if let Some(open) = situation.remove(&key) {
                    close_situation(open, &mut d);
                }
                let label = e.detail.clone().unwrap_or_default();
                situation.insert(key, Open { kind: situation_kind(&label).to_string(), in_control: reason == "robot", asked: false, asked_task: false, driven_by: String::new() });
            }
            EventKind::DecisionPoint => {
                let label = e.detail.clone().unwrap_or_default();
                // Logs written before the event said who was in control: the robot.
                let in_control = e.reason.is_none() || reason == "robot";
                decision.insert(key, Open { kind: situation_kind(&label).to_string(), in_control, asked: false, asked_task: false, driven_by: control.get(&key).cloned().unwrap_or_default() });
            }
            EventKind::Request => {
                let task = RequestReason::parse(reason) == Some(RequestReason::UncertainTask);
                for open in [decision.get_mut(&key), situation.get_mut(&key)].into_iter().flatten() {
                    open.asked = true;
                    open.asked_task |= task;
                }
            }
            EventKind::Commit => {
                let Some(open) = decision.remove(&key) else { continue };
                d.choices += 1;
                d.asked += usize::from(open.asked);
                d.asked_task += usize::from(open.asked_task);
                let consistent = e.detail.as_deref().unwrap_or_default();
                let wrong = reason == "robot" && intended.get(&key).is_some_and(|t| !consistent.split(',').any(|c| c == t));
                if open.in_control {
                    d.in_control += 1;
                    d.wrong_by_robot += usize::from(wrong);
                } else {
                    d.already_driven += 1;
                    d.already_driven_task += usize::from(RequestReason::parse(&open.driven_by) == Some(RequestReason::UncertainTask));
                }
                if open.in_control && !open.kind.is_empty() {
                    let c = d.situations.entry(open.kind).or_default();
                    c.reached += 1;
                    c.asked += usize::from(open.asked);
                    c.own_way += usize::from(reason == "robot");
                    c.wrong += usize::from(wrong);
                }
            }
            _ => {}
        }
    }
    for (_, open) in situation.drain() {
        close_situation(open, &mut d);
    }
    d
}

/// How a session's branch choices away from decision points were made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct BranchChoices {
    choices: usize,
    after_request: usize,
    after_task_request: usize,
    wrong_by_robot: usize,
}

/// Counts the `kind` events (`commit` or `override_only_choice`): who chose (the `reason`:
/// `robot`, a request reason, `override` or `teleoperation`) and whether the tasks still consistent (`detail`) include the episode's
/// intended task (its `episode_start` detail).
fn branch_choices(log: &EventLog, kind: EventKind) -> BranchChoices {
    let mut intended: HashMap<(Option<usize>, Option<usize>), String> = HashMap::new();
    let mut b = BranchChoices::default();
    for e in &log.events {
        match e.kind {
            EventKind::EpisodeStart => {
                intended.insert((e.robot, e.episode), e.detail.clone().unwrap_or_default());
            }
            k if k == kind => {
                b.choices += 1;
                let reason = e.reason.as_deref().unwrap_or_default();
                match RequestReason::parse(reason) {
                    Some(RequestReason::Teleoperation) | None => {}
                    Some(r) => {
                        b.after_request += 1;
                        b.after_task_request += usize::from(r == RequestReason::UncertainTask);
                    }
                }
                let task = intended.get(&(e.robot, e.episode));
                let consistent = e.detail.as_deref().unwrap_or_default();
                if reason == "robot" && task.is_some_and(|t| !consistent.split(',').any(|c| c == t)) {
                    b.wrong_by_robot += 1;
                }
            }
            _ => {}
        }
    }
    b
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
        // A ratio over nothing (no demonstrations, no decision points) is undefined: "n/a", not NaN.
        let num = |v: f64, digits: usize, unit: &str| if v.is_finite() { format!("{v:.digits$}{unit}") } else { "n/a".to_string() };
        writeln!(f, "  time per demonstration   {} from each one's start to its success ({} of session per demonstration)", num(self.seconds_per_demonstration, 1, " s"), num(self.session_seconds_per_demonstration, 1, " s"))?;
        writeln!(f, "  human input              {:.1} s ({} per demonstration)", self.human_input_seconds, num(self.human_input_seconds_per_demonstration, 1, " s"))?;
        writeln!(f, "  side-task items answered {} ({} per demonstration)", self.side_tasks, num(self.side_tasks_per_demonstration, 2, ""))?;
        let reasons: Vec<String> = self.requests.iter().map(|(k, v)| format!("{k} {v}")).collect();
        writeln!(f, "  requests                 {}", if reasons.is_empty() { "none".into() } else { reasons.join(", ") })?;
        writeln!(f, "  overrides                {} ({} ahead of a distrusted situation, {} of a stuck robot)", self.overrides, self.preemptive_takeovers, self.stall_takeovers)?;
        writeln!(
            f,
            "  branch choices           {} after decision points: asked there about the task {} ({} correct elicitation), for any reason {}; reached already driven {}; reached by the robot in control {}, of them wrong by the robot {} ({})",
            self.decision_commits,
            self.commits_after_task_request,
            num(100.0 * self.correct_elicitation, 0, " %"),
            self.commits_after_request,
            self.decisions_already_driven,
            self.decisions_in_control,
            self.wrong_branch_commits,
            num(100.0 * self.wrong_branch_rate, 0, " %")
        )?;
        for (kind, c) in &self.situations {
            writeln!(f, "  situation {kind:<22} reached by the robot {}: asked {}, its own way {}, wrong {}", c.reached, c.asked, c.own_way, c.wrong)?;
        }
        writeln!(f, "  override-only choices    {} where D_pre shows one way only, {} wrong by the robot", self.override_only_choices, self.override_only_wrong_by_robot)?;
        writeln!(f, "  wrong-subtask executions {}", self.wrong_subtask)?;
        write!(f, "  steps to completion      {} moving, {} with waiting", num(self.steps_to_completion, 1, ""), num(self.steps_to_completion_with_waiting, 1, ""))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::Event;

    fn at(time: f64, kind: EventKind, robot: usize, episode: usize) -> Event {
        Event::new(time, kind).robot(robot, episode, (time * 10.0) as usize)
    }

    /// One robot, two episodes: the first asks about the task at its decision point and the
    /// operator chooses (a demonstration from 0 s to 30 s, 3 side-task items meanwhile, one
    /// after it); the second chooses the wrong branch itself, is undone and reset.
    fn log() -> EventLog {
        let mut log = EventLog::default();
        let e = &mut log.events;
        e.push(at(0.0, EventKind::EpisodeStart, 0, 0).detail("stack_left"));
        e.push(Event::new(2.0, EventKind::SideTaskAnswer));
        e.push(at(5.0, EventKind::DecisionPoint, 0, 0));
        e.push(at(5.0, EventKind::Request, 0, 0).reason("uncertain_task"));
        e.push(Event::new(6.0, EventKind::SideTaskAnswer));
        e.push(at(7.0, EventKind::Takeover, 0, 0).reason("uncertain_task"));
        e.push(at(8.0, EventKind::Commit, 0, 0).reason("uncertain_task").detail("stack_left"));
        e.push(at(9.0, EventKind::Handback, 0, 0).detail("operator"));
        e.push(Event::new(20.0, EventKind::SideTaskAnswer));
        e.push(at(30.0, EventKind::Success, 0, 0));
        e.push(Event::new(31.0, EventKind::SideTaskAnswer));
        e.push(at(32.0, EventKind::EpisodeStart, 0, 1).detail("stack_left"));
        e.push(at(37.0, EventKind::DecisionPoint, 0, 1));
        e.push(at(38.0, EventKind::Commit, 0, 1).reason("robot").detail("stack_right"));
        e.push(at(40.0, EventKind::Reset, 0, 1));
        log
    }

    #[test]
    fn a_session_without_demonstrations_prints_no_nan() {
        let m = Metrics::from_log(&EventLog::default(), 60.0, 1, 10.0);
        let text = m.to_string();
        assert!(!text.contains("NaN") && text.contains("n/a from each one's start"), "{text}");
    }

    #[test]
    fn time_per_demonstration_runs_from_its_start_to_its_success() {
        let m = Metrics::from_log(&log(), 60.0, 1, 10.0);
        assert_eq!(m.demonstrations, 1);
        assert_eq!(m.seconds_per_demonstration, 30.0);
        assert_eq!(m.session_seconds_per_demonstration, 60.0, "the session's time includes the reset episode");
        // 30 s at 10 Hz, whether the robot moved or waited.
        assert_eq!(m.steps_to_completion_with_waiting, 300.0);
    }

    #[test]
    fn the_operator_s_steps_of_a_demonstration_run_from_each_takeover_to_its_hand_back() {
        let m = Metrics::from_log(&log(), 60.0, 1, 10.0);
        // Takeover at step 70, hand-back at 90; the reset episode is no demonstration.
        assert_eq!(m.operator_steps_to_completion, 20.0);
        let mut log = log();
        let e = &mut log.events;
        e.push(at(41.0, EventKind::EpisodeStart, 0, 2).detail("stack_left"));
        e.push(at(42.0, EventKind::Takeover, 0, 2).reason("unseen_state"));
        e.push(at(45.0, EventKind::Handback, 0, 2).detail("operator"));
        e.push(at(50.0, EventKind::Takeover, 0, 2).reason("unseen_state"));
        // Still driving at the success: counted to it.
        e.push(at(56.0, EventKind::Success, 0, 2));
        assert_eq!(Metrics::from_log(&log, 60.0, 1, 10.0).operator_steps_to_completion, (20.0 + 30.0 + 60.0) / 2.0);
    }

    #[test]
    fn corrections_run_from_the_first_wrong_subtask_to_the_success_and_count_hand_backs_after_it() {
        let mut log = log();
        assert_eq!(Corrections::of(&log).demonstrations, 0, "no wrong subtask in a demonstration yet");
        let e = &mut log.events;
        // Wrong at step 450, overridden, handed back at 500 (a hand-back before it would not
        // count), a success at 700: 250 steps.
        e.push(at(41.0, EventKind::EpisodeStart, 0, 2).detail("stack_left"));
        e.push(at(42.0, EventKind::Handback, 0, 2).detail("operator"));
        e.push(at(45.0, EventKind::WrongSubtask, 0, 2).detail("stack_right"));
        e.push(at(46.0, EventKind::WrongSubtask, 0, 2).detail("stack_right"));
        e.push(at(48.0, EventKind::Takeover, 0, 2).reason("override"));
        e.push(at(50.0, EventKind::Handback, 0, 2).detail("robot"));
        e.push(at(70.0, EventKind::Success, 0, 2));
        // Wrong at 800, driven by the operator to the success at 950: 150 steps.
        e.push(at(75.0, EventKind::EpisodeStart, 0, 3).detail("stack_left"));
        e.push(at(80.0, EventKind::WrongSubtask, 0, 3).detail("stack_right"));
        e.push(at(82.0, EventKind::Takeover, 0, 3).reason("override"));
        e.push(at(95.0, EventKind::Success, 0, 3));
        // Wrong and reset: no demonstration.
        e.push(at(96.0, EventKind::EpisodeStart, 0, 4).detail("stack_left"));
        e.push(at(97.0, EventKind::WrongSubtask, 0, 4).detail("stack_right"));
        e.push(at(99.0, EventKind::Reset, 0, 4));
        let c = Metrics::from_log(&log, 120.0, 1, 10.0).corrections.expect("computed with the metrics");
        assert_eq!(c, Corrections { demonstrations: 2, steps_after_wrong_subtask: 200.0, handed_back: 1 });
        assert_eq!(c.handed_back_rate(), 0.5);
    }

    #[test]
    fn side_tasks_count_within_each_demonstration_s_window() {
        let m = Metrics::from_log(&log(), 60.0, 1, 10.0);
        assert_eq!(m.side_tasks, 4, "every item answered in the session");
        assert_eq!(m.side_tasks_per_demonstration, 3.0, "the one after the success belongs to no demonstration");
    }

    #[test]
    fn elicitation_and_wrong_branches_count_branch_choices_after_decision_points() {
        let m = Metrics::from_log(&log(), 60.0, 1, 10.0);
        assert_eq!(m.decision_commits, 2);
        assert_eq!((m.commits_after_task_request, m.commits_after_request), (1, 1));
        assert_eq!(m.correct_elicitation, 0.5);
        assert_eq!(m.wrong_branch_commits, 1, "the robot chose stack_right on its own");
        assert_eq!(m.wrong_branch_rate, 0.5);
        assert_eq!(m.resets, 1);
        assert_eq!(m.handbacks, 1);
    }

    #[test]
    fn a_choice_the_operator_reached_already_driving_is_not_asked_there_and_situations_count_the_robots_own() {
        let mut log = EventLog::default();
        let e = &mut log.events;
        let task = "meat_plate_veg_oven_1";
        e.push(at(0.0, EventKind::EpisodeStart, 0, 0).detail(task));
        // A novelty ask early on: the operator drives through the meat's decision point.
        e.push(at(1.0, EventKind::Request, 0, 0).reason("unseen_state"));
        e.push(at(2.0, EventKind::Takeover, 0, 0).reason("unseen_state"));
        e.push(at(3.0, EventKind::DecisionPoint, 0, 0).reason("unseen_state").detail("1/meat/lift"));
        e.push(at(4.0, EventKind::Commit, 0, 0).reason("unseen_state").detail("meat_plate_veg_oven_1,meat_plate_veg_plate_1"));
        e.push(at(5.0, EventKind::Handback, 0, 0).detail("operator"));
        // The transition: the robot asks there.
        e.push(at(6.0, EventKind::Situation, 0, 0).reason("robot").detail("1/veg@plate/transition"));
        e.push(at(7.0, EventKind::Request, 0, 0).reason("unseen_state"));
        e.push(at(8.0, EventKind::Takeover, 0, 0).reason("unseen_state"));
        e.push(at(9.0, EventKind::Handback, 0, 0).detail("operator"));
        // The vegetable's decision point in control: the robot goes its own way, wrongly.
        e.push(at(10.0, EventKind::Situation, 0, 0).reason("robot").detail("1/veg@plate/lift"));
        e.push(at(10.0, EventKind::DecisionPoint, 0, 0).reason("robot").detail("1/veg@plate/lift"));
        e.push(at(11.0, EventKind::Commit, 0, 0).reason("robot").detail("meat_plate_veg_plate_1"));
        e.push(at(12.0, EventKind::Situation, 0, 0).reason("robot").detail("1/veg@plate/carry"));
        // A second episode: the transition passed without a question.
        e.push(at(20.0, EventKind::EpisodeStart, 0, 1).detail(task));
        e.push(at(21.0, EventKind::Situation, 0, 1).reason("robot").detail("1/veg@plate/transition"));
        e.push(at(22.0, EventKind::Situation, 0, 1).reason("robot").detail("1/veg@plate/lift"));
        let m = Metrics::from_log(&log, 30.0, 1, 10.0);
        assert_eq!(m.decision_commits, 2);
        assert_eq!((m.commits_after_request, m.asked_at_decision), (0, 0.0), "the early ask is not an ask at the decision point");
        assert_eq!((m.decisions_already_driven, m.already_driven_at_decision, m.decisions_already_driven_after_task_request), (1, 0.5, 0));
        assert_eq!((m.decisions_in_control, m.wrong_branch_commits, m.wrong_branch_rate), (1, 1, 1.0), "of the decision points reached in control");
        assert_eq!(m.situations["veg@plate/transition"], SituationCounts { reached: 2, asked: 1, own_way: 1, wrong: 0 });
        assert_eq!(m.situations["veg@plate/lift"], SituationCounts { reached: 1, asked: 0, own_way: 1, wrong: 1 });
        assert!(!m.situations.contains_key("meat/lift"), "reached already driven: not the robot's");
        assert_eq!(situation_kind("2/veg@oven/lift"), "veg@oven/lift");
        assert_eq!(situation_kind("middle/lift"), "middle/lift");
    }

    #[test]
    fn override_only_choices_count_apart_from_decision_points() {
        let mut log = log();
        let e = &mut log.events;
        e.push(at(41.0, EventKind::EpisodeStart, 0, 2).detail("meat_oven_veg_plate_1"));
        e.push(at(45.0, EventKind::DecisionPoint, 0, 2));
        e.push(at(46.0, EventKind::Commit, 0, 2).reason("uncertain_task").detail("meat_oven_veg_oven_1,meat_oven_veg_plate_1"));
        // The vegetable's lift: D_pre shows one way only, and the robot takes it.
        e.push(at(60.0, EventKind::OverrideOnlyChoice, 0, 2).reason("robot").detail("meat_oven_veg_oven_1"));
        e.push(at(70.0, EventKind::EpisodeStart, 0, 3).detail("meat_oven_veg_plate_1"));
        e.push(at(90.0, EventKind::OverrideOnlyChoice, 0, 3).reason("override").detail("meat_oven_veg_plate_1"));
        let m = Metrics::from_log(&log, 120.0, 1, 10.0);
        assert_eq!((m.override_only_choices, m.override_only_wrong_by_robot), (2, 1));
        assert_eq!(m.decision_commits, 3, "choices away from decision points are not branch choices");
        assert_eq!(m.wrong_branch_commits, 1);
    }
}
