//! PATO: the assistive policy, its uncertainty gate, and the data and fleet machinery around it.

pub mod agent;
pub mod assist;
pub mod assistive_policy;
mod atomic;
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
    Diverged(#[from] train::Diverged),
    #[error(transparent)]
    Plot(#[from] report::PlotError),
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
    #[error("generating the dataset failed: {0}")]
    Generate(String),
    #[error("the environment does not fit PATO: {0}")]
    Environment(String),
    #[error("calibrating the gate: {0}")]
    Calibration(String),
    #[error("{report} would be written from uncommitted code ({versions}); commit first, or pass --allow-dirty for a report that will not be committed")]
    DirtyCode { report: std::path::PathBuf, versions: String },
}

pub use assistive_policy::{AssistivePolicy, MemberPlans};
