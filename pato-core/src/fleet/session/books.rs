//! What a session keeps beside its robots: the event log, the open requests, and where each
//! finished episode goes.

use super::robot::Robot;
use crate::Error;
use crate::agent::Agent;
use crate::bridge::BridgeError;
use crate::data::Episode;
use crate::fleet::{EventKind, EventLog, OpenRequest, RobotStatus};

pub(super) struct Books<R> {
    pub(super) log: EventLog,
    pub(super) requests: Vec<OpenRequest>,
    pub(super) record: R,
    pub(super) recorded: usize,
}

impl<R: FnMut(&Episode) -> Result<(), Error>> Books<R> {
    pub(super) fn new(record: R) -> Self {
        Self { log: EventLog::default(), requests: vec![], record, recorded: 0 }
    }

    /// Ends robot `index`'s episode at `now` with `end` (its event and detail): the episode is
    /// recorded, the agent sees it, and the scene resets for `reset_seconds`.
    pub(super) fn end_episode<W>(&mut self, r: &mut Robot<W>, index: usize, now: f64, end: (EventKind, Option<String>), reset_seconds: f64, agent: &mut dyn Agent) -> Result<(), Error> {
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
            self.keep(&episode)?;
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
    pub(super) fn kill<W>(&mut self, r: &mut Robot<W>, index: usize, now: f64, error: BridgeError, agent: &mut dyn Agent) -> Result<(), Error> {
        let first_line = error.to_string().lines().next().unwrap_or_default().to_string();
        self.end_episode(r, index, now, (EventKind::Error, Some(first_line)), 0.0, agent)?;
        r.status = RobotStatus::Dead;
        Ok(())
    }

    /// Hands a finished (or cut-off) episode to the session's recorder.
    pub(super) fn keep(&mut self, episode: &Episode) -> Result<(), Error> {
        (self.record)(episode)?;
        self.recorded += 1;
        Ok(())
    }
}
