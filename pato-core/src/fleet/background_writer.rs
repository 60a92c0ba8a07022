//! A session's dataset writer on a thread of its own, for sessions that record cameras: an
//! episode's frames take seconds to render and encode, and the robots must not wait for them.
//! Episodes are written in the order they ended; the session's end waits for the last.

use std::sync::mpsc::{Sender, channel};
use std::thread::JoinHandle;

use crate::Error;
use crate::data::{DatasetError, DatasetWriter, Episode};

pub(crate) struct BackgroundWriter {
    sender: Option<Sender<Episode>>,
    thread: Option<JoinHandle<Result<DatasetWriter, DatasetError>>>,
}

impl BackgroundWriter {
    pub(crate) fn start(mut writer: DatasetWriter) -> Self {
        let (sender, episodes) = channel::<Episode>();
        let thread = std::thread::Builder::new()
            .name("dataset writer".into())
            .spawn(move || {
                for episode in episodes {
                    writer.append(&episode)?;
                }
                Ok(writer)
            })
            .expect("a thread starts");
        Self { sender: Some(sender), thread: Some(thread) }
    }

    /// Queues `episode`. An earlier episode's failure is returned here (the writer stopped at
    /// it), so the session ends on it as it would writing inline.
    pub(crate) fn append(&mut self, episode: &Episode) -> Result<(), Error> {
        let sent = self.sender.as_ref().is_some_and(|s| s.send(episode.clone()).is_ok());
        if sent { Ok(()) } else { self.join().map(|_| ()) }
    }

    /// Waits for every queued episode to be written.
    pub(crate) fn finish(mut self) -> Result<DatasetWriter, Error> {
        self.join()
    }

    fn join(&mut self) -> Result<DatasetWriter, Error> {
        self.sender = None;
        let thread = self.thread.take().ok_or_else(|| Error::WriterStopped("it had already stopped"))?;
        match thread.join() {
            Ok(written) => Ok(written?),
            Err(_) => Err(Error::WriterStopped("its thread panicked")),
        }
    }
}
