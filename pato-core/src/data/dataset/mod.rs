//! Datasets on disk in the LeRobot v3 layout, written so that LeRobot loads them as they are:
//!
//! ```text
//! meta/info.json                          LeRobot's keys: fps, feature schema with per-dimension names, totals
//! meta/tasks.parquet                      task text (the index) -> task_index
//! meta/stats.json                         per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
//! meta/episodes/chunk-000/file-000.parquet one row per episode (length, task, frame range, file, statistics)
//! meta/pato.json                          PATO's own: kind, environment spec, recording settings
//! data/chunk-000/file-000.parquet         one row per frame
//! README.md                               what the columns mean, for whoever opens the folder
//! ```
//!
//! A frame's observation is stored as LeRobot's policies read it: the robot's own state
//! (`observation.state`: end effector, its velocity, the gripper) apart from the scene's
//! (`observation.environment_state`: the objects), split where the environment spec's
//! `robot_state_size` says. Datasets written before the split hold the whole observation in
//! `observation.state`; they are read as they are, and `pato-train migrate` writes their new
//! layout to another folder.
//!
//! PATO adds per-frame columns `subtask`, `decision_point` and `unseen`, and in session datasets
//! `intervention`, `task_uncertainty`, `policy_uncertainty` and `gate_reason` (see
//! [`DatasetKind`]). No value is null: a step without one holds its column's sentinel (-1 for
//! the uncertainties, which are variances and never negative; "" for `gate_reason`), which reads
//! back as `None`. Not NaN: LeRobot's loader would take it, but dataset checkers (lerobot-doctor)
//! fail a column with NaN. The episode table's `pato/success` and `pato/seed` (-1: no seed) are
//! PATO's too.
//!
//! Writes are atomic per episode: each file is written beside its final name and renamed, and
//! the episode table is the commit record, so a crash loses at most the episode in flight.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use pato_sim_bridge::EnvSpec;
use polars::prelude::*;

pub use super::metadata::{DatasetInfo, DatasetKind, Feature, PatoInfo};
use super::metadata::{
    CHUNKS_SIZE, ENVIRONMENT_STATE, VIDEO, add_cameras, camera_key, camera_keys, data_file, state_split, video_file, episodes_path, format_err, info_path, new_info, new_pato_info, pato_path, read_metadata, read_parquet, write_info, write_parquet,
    write_pato_info, write_stats, write_tasks,
};
use super::stats::FeatureStats;
use super::{Episode, Frame};
use cameras::CameraWriter;
use crate::config::{DatasetSource, ExperimentConfig};

mod cameras;
mod reader;
mod readme;
mod tables;
mod writer;

pub use cameras::{RecordingCost, VideoEncoder};
pub use reader::*;
pub(in crate::data) use tables::*;
pub use writer::*;

/// Episodes per data file before a new file is started (each append rewrites the open file).
pub(super) const EPISODES_PER_FILE: usize = 200;
/// The episode table's seed for an episode without one (no nulls).
pub(super) const NO_SEED: i64 = -1;
/// `gate_reason` of a step the gate handed nothing over.
pub(super) const NO_GATE_REASON: &str = "";
/// `task_uncertainty` and `policy_uncertainty` of a step no gate ran at.
pub(super) const NO_UNCERTAINTY: f32 = -1.0;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("no dataset at {0} (meta/info.json is missing); generate it with `pato-train generate <config>`")]
    Missing(PathBuf),
    #[error("the dataset at {0} was written by an older PATO (its metadata is inside meta/info.json, which LeRobot does not read); regenerate it with `pato-train generate <config> --force` (or delete it)")]
    Outdated(PathBuf),
    #[error(transparent)]
    File(#[from] crate::files::FileError),
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: episode {episode}, frame {frame}: `{column}` {problem}")]
    BadValue { path: PathBuf, episode: usize, frame: usize, column: String, problem: String },
    #[error("dataset {path} was recorded with a different environment spec than `{env}` has now ({detail}); regenerate it with --force or point the config elsewhere")]
    SpecMismatch { path: PathBuf, env: String, detail: String },
    #[error("the dataset at {path} was recorded with other settings ({detail}); delete it (or generate with --force) to record it again with the config's")]
    RecordingMismatch { path: PathBuf, detail: String },
    #[error("episode for task `{task}` cannot be written to {path}: {problem}")]
    BadEpisode { path: PathBuf, task: String, problem: String },
    #[error("no LeRobot dataset at {0} (meta/info.json is missing); dataset.path must name the folder that holds the dataset's meta/ and data/")]
    MissingLeRobot(PathBuf),
    #[error("{path}: codebase_version is `{found}`; PATO reads LeRobot v3 datasets{advice}")]
    LeRobotVersion { path: PathBuf, found: String, advice: String },
    /// A feature of a LeRobot dataset that the experiment's `[dataset.features]` cannot use.
    #[error("{path}: feature `{feature}` {problem}")]
    Feature { path: PathBuf, feature: String, problem: String },
    #[error("refusing to delete {0}: it holds a dataset PATO did not write (meta/pato.json is missing); to train on it, set dataset.source = \"lerobot\" and map its features")]
    NotOurs(PathBuf),
}

/// One row of the episode table.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    pub episode_index: usize,
    pub task: String,
    pub length: usize,
    pub success: bool,
    pub seed: Option<u64>,
    pub chunk_index: usize,
    pub file_index: usize,
    /// Global frame index range `[from, to)`.
    pub from_index: usize,
    pub to_index: usize,
}

/// Per feature (numeric ones only, as LeRobot), the statistics of one episode.
pub(super) type EpisodeStats = BTreeMap<String, FeatureStats>;
