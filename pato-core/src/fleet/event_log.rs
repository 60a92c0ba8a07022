//! The session's event log: everything that happens, in time order, as one Parquet table
//! (`events.parquet`). Every metric is computed from it. While the session runs, the same events
//! go to a journal (`events.jsonl`), so a session killed mid-way leaves what it recorded readable.

use std::io::Write;
use std::path::{Path, PathBuf};

use polars::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::DatasetError;

/// What happened. The names are the `kind` column's values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A robot's scene is reset and its episode starts (detail: the intended task).
    EpisodeStart,
    /// A robot asks for help and holds still (reason: why; detail: the subtask it is in).
    Request,
    /// The operator arrives at a robot (after reaction and switch time).
    Arrival,
    /// The operator takes control (reason: the request's reason, or `override`).
    Takeover,
    /// Control returns to the robot (detail: `operator` or `robot`, who decided).
    Handback,
    /// The operator offered control back, but the robot's gate would ask again at once.
    HandbackRefused,
    /// A watching operator stops a robot pursuing the wrong subtask.
    Override,
    /// A robot reaches a decision point, once per branch choice ahead of it (reason: who is in
    /// control, `robot` or why the operator drives; detail: the situation).
    DecisionPoint,
    /// The robot's state enters another situation of the task's (detail: its label, e.g.
    /// `1/veg@plate/transition`; reason: who is in control, as for `decision_point`).
    Situation,
    /// The episode commits to a branch (reason: `robot`, or why the operator was driving: a
    /// request reason or `override`; detail: the tasks still consistent).
    Commit,
    /// The episode commits to a branch away from a decision point (reason and detail as
    /// `commit`): where D_pre shows one continuation only, so a robot's own choice there goes
    /// its one seen way, and a wrong one can be caught only by the operator's override.
    OverrideOnlyChoice,
    /// The robot, on its own, pursues a subtask the operator does not want (detail: its task).
    WrongSubtask,
    /// The scene satisfies a task other than the intended one (detail: that task). The episode
    /// goes on, the scene as the robot left it; logged once per episode.
    WrongTask,
    /// The operator answered one side-task item (one string of the odd-character game).
    SideTaskAnswer,
    /// The operator's screen switched view (detail: `robots` or `side_task`), after the
    /// switch time.
    ViewSwitch,
    /// The operator reset the robot's scene after its own reset time; the episode ends, not a
    /// demonstration, and the scene settles for `fleet.reset_seconds`.
    Reset,
    /// The intended task was achieved: a demonstration (step: steps the episode took).
    Success,
    /// The intended task was achieved after the scene had satisfied another task (undone by
    /// the operator): the episode ends but is not a demonstration (recorded with
    /// `success = false`; its frames hold the wrong task and its undoing).
    SuccessAfterWrongTask,
    /// The episode failed (detail: why).
    Failure,
    /// The episode reached the session's step cap (`fleet.max_episode_steps`).
    StepCap,
    /// The episode ran out of time (`fleet.episode_seconds`).
    Timeout,
    /// An open request was withdrawn because its episode ended.
    RequestClosed,
    /// A robot's simulator failed; its episode ends and the robot leaves the session.
    Error,
}

impl EventKind {
    pub const ALL: [EventKind; 23] = [
        EventKind::EpisodeStart,
        EventKind::Request,
        EventKind::Arrival,
        EventKind::Takeover,
        EventKind::Handback,
        EventKind::HandbackRefused,
        EventKind::Override,
        EventKind::DecisionPoint,
        EventKind::Situation,
        EventKind::Commit,
        EventKind::OverrideOnlyChoice,
        EventKind::WrongSubtask,
        EventKind::WrongTask,
        EventKind::SideTaskAnswer,
        EventKind::ViewSwitch,
        EventKind::Reset,
        EventKind::Success,
        EventKind::SuccessAfterWrongTask,
        EventKind::Failure,
        EventKind::StepCap,
        EventKind::Timeout,
        EventKind::RequestClosed,
        EventKind::Error,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::EpisodeStart => "episode_start",
            EventKind::Request => "request",
            EventKind::Arrival => "arrival",
            EventKind::Takeover => "takeover",
            EventKind::Handback => "handback",
            EventKind::HandbackRefused => "handback_refused",
            EventKind::Override => "override",
            EventKind::DecisionPoint => "decision_point",
            EventKind::Situation => "situation",
            EventKind::Commit => "commit",
            EventKind::OverrideOnlyChoice => "override_only_choice",
            EventKind::WrongSubtask => "wrong_subtask",
            EventKind::WrongTask => "wrong_task",
            EventKind::SideTaskAnswer => "side_task_answer",
            EventKind::ViewSwitch => "view_switch",
            EventKind::Reset => "reset",
            EventKind::Success => "success",
            EventKind::SuccessAfterWrongTask => "success_after_wrong_task",
            EventKind::Failure => "failure",
            EventKind::StepCap => "step_cap",
            EventKind::Timeout => "timeout",
            EventKind::RequestClosed => "request_closed",
            EventKind::Error => "error",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == s)
    }
}

/// One row of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Simulated seconds since the session started.
    pub time: f64,
    pub kind: EventKind,
    pub robot: Option<usize>,
    /// The robot's episode number (0, 1, ...).
    pub episode: Option<usize>,
    /// Control steps since the episode's reset.
    pub step: Option<usize>,
    pub reason: Option<String>,
    pub detail: Option<String>,
}

impl Event {
    pub fn new(time: f64, kind: EventKind) -> Self {
        Self { time, kind, robot: None, episode: None, step: None, reason: None, detail: None }
    }

    pub fn robot(mut self, robot: usize, episode: usize, step: usize) -> Self {
        (self.robot, self.episode, self.step) = (Some(robot), Some(episode), Some(step));
        self
    }

    pub fn reason(mut self, reason: impl Into<String>) -> Self {
        self.reason = Some(reason.into());
        self
    }

    pub fn detail(mut self, detail: impl Into<String>) -> Self {
        self.detail = Some(detail.into());
        self
    }
}

/// Appends events in time order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EventLog {
    pub events: Vec<Event>,
}

impl EventLog {
    pub fn push(&mut self, event: Event) {
        debug_assert!(self.events.last().is_none_or(|e| e.time <= event.time), "events arrive in time order");
        self.events.push(event);
    }

    pub fn count(&self, kind: EventKind) -> usize {
        self.events.iter().filter(|e| e.kind == kind).count()
    }

    fn frame(&self) -> PolarsResult<DataFrame> {
        let e = &self.events;
        let opt = |f: fn(&Event) -> Option<usize>| e.iter().map(|x| f(x).map(|v| v as i64)).collect::<Vec<_>>();
        DataFrame::new(
            e.len(),
            vec![
                Column::new("time".into(), e.iter().map(|x| x.time).collect::<Vec<_>>()),
                Column::new("kind".into(), e.iter().map(|x| x.kind.as_str()).collect::<Vec<_>>()),
                Column::new("robot".into(), opt(|x| x.robot)),
                Column::new("episode".into(), opt(|x| x.episode)),
                Column::new("step".into(), opt(|x| x.step)),
                Column::new("reason".into(), e.iter().map(|x| x.reason.as_deref()).collect::<Vec<_>>()),
                Column::new("detail".into(), e.iter().map(|x| x.detail.as_deref()).collect::<Vec<_>>()),
            ],
        )
    }

    /// Writes the log as Parquet.
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        let encode = |e: PolarsError| crate::files::FileError::Encode { path: path.to_path_buf(), message: e.to_string() };
        let mut df = self.frame().map_err(encode)?;
        let mut bytes = vec![];
        ParquetWriter::new(&mut bytes).finish(&mut df).map_err(encode)?;
        Ok(crate::files::write_bytes(path, &bytes)?)
    }

    /// Reads a log written by `write`.
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        let bad = |m: String| DatasetError::Format { path: path.to_path_buf(), message: m };
        // Guarded: the Parquet decoder panics on some damaged files.
        let df = crate::data::read_parquet(path)?;
        let col = |name: &str| df.column(name).map_err(|e| bad(e.to_string()));
        let time = col("time")?.f64().map_err(|e| bad(e.to_string()))?.clone();
        let kind = col("kind")?.str().map_err(|e| bad(e.to_string()))?.clone();
        let ints = |name: &str| -> Result<Int64Chunked, DatasetError> { Ok(col(name)?.i64().map_err(|e| bad(e.to_string()))?.clone()) };
        let (robot, episode, step) = (ints("robot")?, ints("episode")?, ints("step")?);
        let reason = col("reason")?.str().map_err(|e| bad(e.to_string()))?.clone();
        let detail = col("detail")?.str().map_err(|e| bad(e.to_string()))?.clone();
        let mut events = Vec::with_capacity(df.height());
        for i in 0..df.height() {
            let k = kind.get(i).unwrap_or("");
            let kind = EventKind::parse(k).ok_or_else(|| bad(format!("row {i}: unknown event kind `{k}`")))?;
            let time = time.get(i).ok_or_else(|| bad(format!("row {i}: `time` is missing")))?;
            if !(time.is_finite() && time >= 0.0) {
                return Err(bad(format!("row {i}: `time` is {time}, not a time in the session")));
            }
            // A count stored as i64: a negative one is damage, not a huge index.
            let count = |name: &str, column: &Int64Chunked| -> Result<Option<usize>, DatasetError> {
                column.get(i).map(|v| usize::try_from(v).map_err(|_| bad(format!("row {i}: `{name}` is {v}")))).transpose()
            };
            events.push(Event {
                time,
                kind,
                robot: count("robot", &robot)?,
                episode: count("episode", &episode)?,
                step: count("step", &step)?,
                reason: reason.get(i).map(str::to_string),
                detail: detail.get(i).map(str::to_string),
            });
        }
        Ok(Self { events })
    }
}

/// The log as it grows, one JSON line per event, flushed at every tick that added any: a session
/// killed mid-way (a person's, at the console) leaves every event up to its last tick readable
/// by [`EventLog::read_journal`]. Flushed to the operating system, not synced: it survives the
/// process being killed, not the machine losing power. The finished session's `events.parquet`
/// replaces it.
pub struct EventJournal {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
    written: usize,
}

impl EventJournal {
    pub fn create(path: &Path) -> Result<Self, crate::files::FileError> {
        let file = std::fs::File::create(path).map_err(|source| crate::files::FileError::Write { path: path.to_path_buf(), source })?;
        Ok(Self { path: path.to_path_buf(), file: std::io::BufWriter::new(file), written: 0 })
    }

    /// Appends the events of `log` not written yet (the log only grows).
    pub fn append(&mut self, events: &[Event]) -> Result<(), crate::files::FileError> {
        if events.len() <= self.written {
            return Ok(());
        }
        let write = |file: &mut std::io::BufWriter<std::fs::File>| -> std::io::Result<()> {
            for e in &events[self.written..] {
                serde_json::to_writer(&mut *file, e)?;
                file.write_all(b"\n")?;
            }
            file.flush()
        };
        write(&mut self.file).map_err(|source| crate::files::FileError::Write { path: self.path.clone(), source })?;
        self.written = events.len();
        Ok(())
    }

    /// The session finished and its Parquet log is written: the journal goes.
    pub fn finish(self) -> Result<(), crate::files::FileError> {
        drop(self.file);
        std::fs::remove_file(&self.path).map_err(|source| crate::files::FileError::Remove { path: self.path.clone(), source })
    }
}

impl EventLog {
    /// Reads a journal a killed session left. Its last line may be cut short by the kill and is
    /// then left out; any other line that is not an event is damage, refused with its number.
    pub fn read_journal(path: &Path) -> Result<Self, DatasetError> {
        let text = crate::files::read_to_string(path)?;
        let complete = match text.rfind('\n') {
            Some(end) => &text[..end],
            None => "",
        };
        let mut events = vec![];
        for (i, line) in complete.lines().enumerate() {
            let event: Event = serde_json::from_str(line).map_err(|e| DatasetError::Format { path: path.to_path_buf(), message: format!("line {}: not an event ({e})", i + 1) })?;
            events.push(event);
        }
        Ok(Self { events })
    }
}

#[cfg(test)]
mod journal_tests {
    use super::*;

    #[test]
    fn a_journal_cut_by_a_kill_reads_up_to_its_last_whole_line_and_damage_before_it_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let events: Vec<Event> = (0..3).map(|i| Event::new(i as f64 * 0.1, EventKind::Request).robot(1, 0, i).reason("uncertain_task")).collect();
        let mut journal = EventJournal::create(&path).unwrap();
        journal.append(&events[..2]).unwrap();
        journal.append(&events[..2]).unwrap(); // nothing new: nothing written twice
        journal.append(&events).unwrap();
        assert_eq!(EventLog::read_journal(&path).unwrap().events, events);
        // Killed partway through a line: the whole lines before it are the log.
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, &text[..text.len() - 10]).unwrap();
        assert_eq!(EventLog::read_journal(&path).unwrap().events, events[..2]);
        // A damaged line that is not the last is refused with its number.
        std::fs::write(&path, text.replacen("request", "requ", 1)).unwrap();
        let err = EventLog::read_journal(&path).unwrap_err().to_string();
        assert!(err.contains("events.jsonl") && err.contains("line 1"), "{err}");
        journal.finish().unwrap();
        assert!(!path.exists());
    }
}
