//! The exit status of a failed command, by what went wrong, so that a script or a batch job can
//! tell a mistake in its input from a stage not yet run and from a failure of ours. The README
//! lists them.

use pato_core::config::ConfigError;
use pato_core::data::DatasetError;
use pato_core::files::FileError;
use pato_core::stored::StoredFileError;
use pato_core::study::SweepError;
use pato_core::train::RunError;
use pato_sim_bridge::BridgeError;

/// A command-line value or a request the command refuses (a flag out of range, a config with
/// nothing to run): bad input, as a malformed config is.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct InputError(pub String);

/// `InputError` as the error a stage returns.
pub fn bad_input(message: impl Into<String>) -> anyhow::Error {
    InputError(message.into()).into()
}

/// What kind of failure an error is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// Anything not below: a simulator worker that crashed, training that diverged, a file that
    /// could not be written.
    Internal,
    /// The config, a dataset or a stored file is malformed, or was made with other settings.
    BadInput,
    /// What the stage reads does not exist yet (a dataset, trained models, thresholds) or cannot
    /// be found (Python, the simulator package): run the stage it names first.
    Missing,
}

impl Failure {
    pub fn code(self) -> u8 {
        match self {
            Failure::Internal => 1,
            Failure::BadInput => 2,
            Failure::Missing => 3,
        }
    }

    /// The first error along `error`'s chain whose kind is known decides; the outermost first.
    pub fn of(error: &anyhow::Error) -> Self {
        error.chain().find_map(classify).unwrap_or(Failure::Internal)
    }
}

fn classify(e: &(dyn std::error::Error + 'static)) -> Option<Failure> {
    use Failure::{BadInput, Internal};
    if let Some(e) = e.downcast_ref::<pato_core::Error>() {
        return match e {
            pato_core::Error::Config(e) => Some(config(e)),
            pato_core::Error::Dataset(e) => Some(dataset(e)),
            pato_core::Error::Bridge(e) => Some(bridge(e)),
            pato_core::Error::Run(e) => run(e),
            pato_core::Error::Stored(e) => Some(stored(e)),
            pato_core::Error::File(e) => Some(file(e)),
            pato_core::Error::Sweep(e) => Some(sweep(e)),
            pato_core::Error::NonFiniteData { .. }
            | pato_core::Error::MissingObservation { .. }
            | pato_core::Error::DirtyCode { .. }
            | pato_core::Error::GenerateLabDataset(_)
            | pato_core::Error::Cameras { .. }
            | pato_core::Error::NoHeldOutEpisode { .. }
            | pato_core::Error::Continual(_) => Some(BadInput),
            // What failed in the episode decides.
            pato_core::Error::InEpisode { source, .. } => classify(source.as_ref()),
            pato_core::Error::Diverged(_) | pato_core::Error::ExpertFailed { .. } | pato_core::Error::NoRobots | pato_core::Error::WriterStopped(_) => Some(Internal),
        };
    }
    if e.downcast_ref::<InputError>().is_some() {
        return Some(BadInput);
    }
    if let Some(e) = e.downcast_ref::<ConfigError>() {
        return Some(config(e));
    }
    if let Some(e) = e.downcast_ref::<DatasetError>() {
        return Some(dataset(e));
    }
    if let Some(e) = e.downcast_ref::<RunError>() {
        return run(e);
    }
    if let Some(e) = e.downcast_ref::<StoredFileError>() {
        return Some(stored(e));
    }
    if let Some(e) = e.downcast_ref::<FileError>() {
        return Some(file(e));
    }
    e.downcast_ref::<BridgeError>().map(bridge)
}

fn config(e: &ConfigError) -> Failure {
    match e {
        ConfigError::Read { source, .. } if source.kind() == std::io::ErrorKind::NotFound => Failure::Missing,
        _ => Failure::BadInput,
    }
}

fn dataset(e: &DatasetError) -> Failure {
    match e {
        DatasetError::Missing(_) | DatasetError::MissingLeRobot(_) => Failure::Missing,
        DatasetError::File(e) => file(e),
        _ => Failure::BadInput,
    }
}

fn run(e: &RunError) -> Option<Failure> {
    match e {
        RunError::NotTrained(_) | RunError::MissingModel { .. } | RunError::NotCalibrated(_) | RunError::NoResultsFolder(_) | RunError::MissingNormalization(_) | RunError::NotPrepared(_) => {
            Some(Failure::Missing)
        }
        RunError::Mismatch { .. } | RunError::Record { .. } | RunError::PreparedForOtherSettings(_) | RunError::Damaged { .. } => Some(Failure::BadInput),
        RunError::Stored(e) => Some(stored(e)),
        RunError::File(e) => Some(file(e)),
    }
}

fn stored(e: &StoredFileError) -> Failure {
    match e {
        StoredFileError::Read(e) => file(e),
        _ => Failure::BadInput,
    }
}

/// A file we could not read is missing if it is not there; any other I/O failure is ours.
fn file(e: &FileError) -> Failure {
    match e {
        FileError::Read { source, .. } if source.kind() == std::io::ErrorKind::NotFound => Failure::Missing,
        _ => Failure::Internal,
    }
}

fn sweep(e: &SweepError) -> Failure {
    match e {
        SweepError::UnknownJob { .. } | SweepError::SlurmArgument { .. } => Failure::BadInput,
        SweepError::CountMatchedToMissing { .. } | SweepError::SessionMissing { .. } => Failure::Missing,
    }
}

fn bridge(e: &BridgeError) -> Failure {
    match e {
        BridgeError::PythonNotFound(_) | BridgeError::PackageNotFound(_) => Failure::Missing,
        _ => Failure::Internal,
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use anyhow::Context;

    use super::*;

    fn failure(e: impl Into<anyhow::Error>) -> Failure {
        Failure::of(&Err::<(), _>(e.into()).context("pato-train failed").unwrap_err())
    }

    #[test]
    fn each_kind_of_failure_has_its_own_status_through_the_context_the_binary_adds() {
        let invalid = ConfigError::Invalid { path: "b.toml".into(), key: "model.goal_horizon".into(), line: Some(3), problem: "must be at least 1".into() };
        assert_eq!(failure(invalid), Failure::BadInput);
        assert_eq!(failure(pato_core::Error::Run(RunError::NotTrained(PathBuf::from("runs/b")))), Failure::Missing);
        assert_eq!(failure(pato_core::Error::from(DatasetError::Missing("datasets/b".into()))), Failure::Missing);
        let exited = BridgeError::WorkerExited { env: "blocks".into(), request: "step".into(), status: "signal 9".into(), stderr: String::new() };
        assert_eq!(failure(pato_core::Error::Bridge(exited)), Failure::Internal);
        // An episode's failure is classified by what failed in it.
        let in_episode = pato_core::Error::InEpisode { episode: "episode 3".into(), source: Box::new(pato_core::Error::Run(RunError::NotCalibrated("runs/b/thresholds.toml".into()))) };
        assert_eq!(failure(in_episode), Failure::Missing);
        assert_eq!(failure(anyhow::anyhow!("something of ours")), Failure::Internal);
        assert_eq!(failure(bad_input("--robots must be at least 1")), Failure::BadInput);
        // I/O: a file that is not there is a stage not yet run; any other failure is ours.
        let absent = FileError::Read { path: "runs/b/q_transitions.bin".into(), source: std::io::ErrorKind::NotFound.into() };
        assert_eq!(failure(pato_core::Error::Dataset(DatasetError::File(absent))), Failure::Missing);
        let full = FileError::Write { path: "results/b/x.json".into(), source: std::io::Error::other("no space left on device") };
        assert_eq!(failure(pato_core::Error::File(full)), Failure::Internal);
        assert_eq!(failure(pato_core::Error::Run(RunError::NotPrepared("runs/b/thriftydagger.toml".into()))), Failure::Missing);
        assert_eq!(failure(pato_core::Error::Run(RunError::PreparedForOtherSettings("runs/b/thriftydagger.toml".into()))), Failure::BadInput);
        let unknown = SweepError::UnknownJob { job: "bc/x".into(), config: "b.toml".into() };
        assert_eq!(failure(pato_core::Error::Sweep(unknown)), Failure::BadInput);
        let before = SweepError::SessionMissing { job: "bc/x".into(), session: "bc/s".into(), results: "results/b".into() };
        assert_eq!(failure(pato_core::Error::Sweep(before)), Failure::Missing);
        assert_eq!([Failure::Internal, Failure::BadInput, Failure::Missing].map(Failure::code), [1, 2, 3]);
    }
}
