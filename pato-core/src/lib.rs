//! PATO: the assistive policy, its uncertainty gate, and the data and fleet machinery around it.

pub mod agent;
pub mod assist;
pub mod assistive_policy;
pub mod files;
pub mod config;
pub mod data;
pub mod evaluate;
pub mod fleet;
pub mod model;
pub mod progress;
pub mod report;
pub mod seeds;
pub mod stored;
pub mod study;
pub mod train;

pub use pato_sim_bridge as bridge;

/// Errors of the PATO library; the binary adds context.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Dataset(#[from] data::DatasetError),
    #[error(transparent)]
    Bridge(#[from] pato_sim_bridge::BridgeError),
    #[error(transparent)]
    Run(#[from] train::RunError),
    #[error(transparent)]
    Stored(#[from] stored::StoredFileError),
    #[error(transparent)]
    File(#[from] files::FileError),
    #[error(transparent)]
    Sweep(#[from] study::SweepError),
    #[error(transparent)]
    Diverged(#[from] train::Diverged),
    #[error(transparent)]
    Continual(#[from] study::continual::ContinualError),
    /// A failure inside one episode of a stage (a simulator error, a non-finite value), with the
    /// episode it happened in; the source names the step.
    #[error("{episode}: {source}")]
    InEpisode {
        episode: String,
        #[source]
        source: Box<Error>,
    },
    /// Training data a network cannot learn from, named by the episode and frame it came from
    /// (and the file, where the episodes were read from one).
    #[error("{}episode {episode}, frame {frame}: {what} is {value}; training stops here rather than learn from it", origin.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default())]
    NonFiniteData { origin: Option<std::path::PathBuf>, episode: usize, frame: usize, what: String, value: f32 },
    #[error("{0} is a LeRobot dataset (dataset.source = \"lerobot\"): it is D_pre as it is, never generated or written")]
    GenerateLabDataset(std::path::PathBuf),
    #[error("generating the dataset failed: the scripted expert failed {attempts} times in a row on `{task}` (episode {episode}); lower dataset.expert_noise or raise dataset.max_attempts")]
    ExpertFailed { task: String, episode: usize, attempts: u64 },
    #[error("the environment does not fit PATO: `{env}` has no `{slice}` observation slice")]
    MissingObservation { env: String, slice: &'static str },
    #[error("a session needs at least one robot")]
    NoRobots,
    /// Cameras the config asks to record that the environment cannot render.
    #[error("recording cameras in `{env}`: {problem}")]
    Cameras { env: String, problem: String },
    #[error("the session's dataset writer stopped: {0}")]
    WriterStopped(&'static str),
    #[error("calibrating the gate: no held-out episode of {} to calibrate on: train.validation_fraction = {validation_fraction} of its {episodes} episodes leaves none out of training; raise it (each task keeps at least one training episode) and train again", dataset.display())]
    NoHeldOutEpisode { dataset: std::path::PathBuf, validation_fraction: f64, episodes: usize },
    #[error("{report} would be written from uncommitted code ({versions}); commit first, or pass --allow-dirty for a report that will not be committed")]
    DirtyCode { report: std::path::PathBuf, versions: String },
}

pub use assistive_policy::{AssistivePolicy, MemberPlans};
