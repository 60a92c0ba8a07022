//! Episodes and datasets on disk (LeRobot v3 layout with PATO's own columns).

mod dataset;
mod episode;
mod generate;
mod lab_dataset;
mod metadata;
mod migrate;
mod normalize;
mod stats;
mod windows;

pub use dataset::{Dataset, DatasetError, DatasetInfo, DatasetKind, DatasetWriter, EpisodeMeta, Feature, PatoInfo, RecordingCost, VideoEncoder};
pub use episode::{Episode, Frame};
pub use generate::{ExpertPace, GenerateSummary, generate_dataset, generate_dataset_with, record_expert_episode};
pub use migrate::{Migrated, migrate, needs_migration};
pub use normalize::{MIN_STD, Normalizer};
pub use stats::{FeatureStats, QUANTILES};
pub use windows::{Transitions, Windows, gripper_closes};
pub(crate) use metadata::read_parquet;

/// The action dimensions before the gripper command (all of them for an action without one).
pub fn continuous_actions(spec: &pato_sim_bridge::EnvSpec) -> usize {
    spec.action_size - spec.gripper as usize
}
