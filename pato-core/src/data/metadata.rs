//! A dataset's metadata files: LeRobot v3's own (`meta/info.json`, `meta/tasks.parquet`,
//! `meta/stats.json`), holding LeRobot's keys only so that LeRobot reads them without warnings,
//! and PATO's (`meta/pato.json`: the environment spec, the kind of dataset and how it was
//! recorded).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use pato_sim_bridge::EnvSpec;
use polars::prelude::*;
use serde::{Deserialize, Serialize};

use super::dataset::DatasetError;
use super::stats::FeatureStats;

/// Files per chunk folder, as in LeRobot.
pub(super) const CHUNKS_SIZE: usize = 1000;
/// LeRobot's size limits for the files it writes; recorded because LeRobot's info has them
/// (PATO starts a new data file by episode count, see `EPISODES_PER_FILE`).
const DATA_FILES_SIZE_IN_MB: usize = 100;
const VIDEO_FILES_SIZE_IN_MB: usize = 200;
const CODEBASE_VERSION: &str = "v3.0";
/// The version of `meta/pato.json` and of the columns PATO adds. 2: PATO's metadata moved out
/// of `info.json`, statistics, no nulls.
const PATO_FORMAT_VERSION: u32 = 2;

pub(super) fn format_err(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Format { path: path.to_path_buf(), message: e.to_string() }
}

/// What a dataset holds, which decides its per-frame columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    /// Demonstrations only (D_pre): every action is the demonstrator's, so there is no
    /// `intervention` column (as in LeRobot's own teleoperated recordings) and no gate ran
    /// (no `task_uncertainty`, `policy_uncertainty` or `gate_reason`).
    Demonstrations,
    /// An assisted session: policy and operator alternate. `intervention` is true where the
    /// operator acted (LeRobot's convention for human corrections in its rollout recordings); a
    /// step where no gate ran has the uncertainties' sentinel -1 (they are variances), and a step
    /// the gate handed nothing over has the `gate_reason` sentinel "".
    Session,
}

impl std::fmt::Display for DatasetKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Demonstrations => "demonstrations",
            Self::Session => "session",
        })
    }
}

/// One entry of `info.json`'s feature schema.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    pub names: Option<Vec<String>>,
    /// A video feature's encoding (LeRobot's `video.codec`, `video.fps`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// Values per frame.
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }
}

/// `meta/info.json`: LeRobot v3's keys, nothing else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub codebase_version: String,
    pub robot_type: Option<String>,
    pub total_episodes: usize,
    pub total_frames: usize,
    pub total_tasks: usize,
    pub chunks_size: usize,
    pub data_files_size_in_mb: usize,
    pub video_files_size_in_mb: usize,
    /// LeRobot declares an integer rate; a whole rate is written as one.
    #[serde(serialize_with = "whole_as_integer")]
    pub fps: f64,
    pub splits: BTreeMap<String, String>,
    pub data_path: String,
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
}

fn whole_as_integer<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.fract() == 0.0 && v.abs() < 1e15 { s.serialize_i64(*v as i64) } else { s.serialize_f64(*v) }
}

/// `meta/pato.json`: what PATO needs beyond LeRobot's metadata.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatoInfo {
    pub format_version: u32,
    pub kind: DatasetKind,
    /// The environment spec the data was recorded with.
    pub env: EnvSpec,
    /// How the episodes were recorded (the generator's settings: tasks, seed, expert noise and
    /// speed), stored with the first episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<serde_json::Value>,
}

pub(super) fn info_path(root: &Path) -> PathBuf {
    root.join("meta").join("info.json")
}
pub(super) fn pato_path(root: &Path) -> PathBuf {
    root.join("meta").join("pato.json")
}
fn tasks_path(root: &Path) -> PathBuf {
    root.join("meta").join("tasks.parquet")
}
fn stats_path(root: &Path) -> PathBuf {
    root.join("meta").join("stats.json")
}
pub(super) fn episodes_path(root: &Path) -> PathBuf {
    root.join("meta").join("episodes").join("chunk-000").join("file-000.parquet")
}
pub(super) fn data_file(root: &Path, chunk: usize, file: usize) -> PathBuf {
    root.join("data").join(format!("chunk-{chunk:03}")).join(format!("file-{file:03}.parquet"))
}

/// The scene's part of the observation (the objects), beside the robot's `observation.state`.
pub(super) const ENVIRONMENT_STATE: &str = "observation.environment_state";

/// How many leading observation values a new dataset stores as `observation.state`: the
/// robot's own, where the spec says, else all of them.
fn robot_state_width(spec: &EnvSpec) -> usize {
    spec.robot_state_size.unwrap_or(spec.observation_size)
}

/// How a dataset's observation is stored: `observation.state` holds its first `robot` values,
/// `observation.environment_state` (where the schema has it) the rest. Datasets written before
/// the split hold the whole observation in `observation.state`, and are read as they are.
pub(super) fn state_split(info: &DatasetInfo) -> (usize, Option<usize>) {
    let width = |name: &str| info.features.get(name).map(Feature::width);
    (width("observation.state").unwrap_or(0), width(ENVIRONMENT_STATE))
}

/// The columns a dataset of `kind` has, with their schema.
pub(super) fn new_info(spec: &EnvSpec, kind: DatasetKind) -> DatasetInfo {
    let f = |dtype: &str, shape: usize, names: Option<Vec<String>>| Feature { dtype: dtype.into(), shape: vec![shape], names, info: None };
    let mut features = BTreeMap::new();
    // The robot's own state apart from the scene's, as LeRobot's policies read them.
    let robot = robot_state_width(spec);
    features.insert("observation.state".into(), f("float32", robot, Some(spec.observation_names[..robot].to_vec())));
    if robot < spec.observation_size {
        features.insert(ENVIRONMENT_STATE.into(), f("float32", spec.observation_size - robot, Some(spec.observation_names[robot..].to_vec())));
    }
    features.insert("action".into(), f("float32", spec.action_size, Some(spec.action_names.clone())));
    for name in ["index", "episode_index", "frame_index", "task_index"] {
        features.insert(name.into(), f("int64", 1, None));
    }
    features.insert("timestamp".into(), f("float32", 1, None));
    for name in ["next.done", "next.success", "decision_point", "unseen"] {
        features.insert(name.into(), f("bool", 1, None));
    }
    features.insert("subtask".into(), f("string", 1, Some(spec.subtasks.clone())));
    if kind == DatasetKind::Session {
        features.insert("intervention".into(), f("bool", 1, None));
        features.insert("gate_reason".into(), f("string", 1, None));
        for name in ["task_uncertainty", "policy_uncertainty"] {
            features.insert(name.into(), f("float32", 1, None));
        }
    }
    DatasetInfo {
        codebase_version: CODEBASE_VERSION.into(),
        robot_type: Some(spec.name.clone()),
        total_episodes: 0,
        total_frames: 0,
        total_tasks: spec.tasks.len(),
        chunks_size: CHUNKS_SIZE,
        data_files_size_in_mb: DATA_FILES_SIZE_IN_MB,
        video_files_size_in_mb: VIDEO_FILES_SIZE_IN_MB,
        fps: spec.control_hz,
        splits: BTreeMap::new(),
        data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet".into(),
        video_path: None,
        features,
    }
}

pub(super) fn new_pato_info(spec: &EnvSpec, kind: DatasetKind) -> PatoInfo {
    PatoInfo { format_version: PATO_FORMAT_VERSION, kind, env: spec.clone(), recording: None }
}

fn write_atomic(path: &Path, write: impl FnOnce(&mut File) -> Result<(), String>) -> Result<(), DatasetError> {
    Ok(crate::files::write_with(path, write)?)
}

pub(super) fn write_parquet(path: &Path, df: &mut DataFrame) -> Result<(), DatasetError> {
    write_parquet_with(path, df, vec![])
}

/// Writes `df` with `metadata` added to its schema. The Arrow schema stored in the file (which
/// readers take the column types and the schema's metadata from) is that of Arrow's long-standing
/// types: the data is the same, but with the newest ones (string views) pandas cannot convert a
/// list of strings, and LeRobot's tools read the episode table with pandas.
fn write_parquet_with(path: &Path, df: &mut DataFrame, metadata: Vec<(String, String)>) -> Result<(), DatasetError> {
    let mut arrow = df.schema().to_arrow(CompatLevel::oldest());
    for (k, v) in &metadata {
        arrow.metadata_mut().insert(k.as_str().into(), v.as_str().into());
    }
    let stored = polars_parquet::write::schema_to_metadata_key(&arrow);
    let pairs = std::iter::once((stored.key, stored.value.unwrap_or_default())).chain(metadata).collect();
    let metadata = KeyValueMetadata::from_static(pairs);
    write_atomic(path, |file| ParquetWriter::new(file).with_key_value_metadata(Some(metadata)).finish(df).map(|_| ()).map_err(|e| e.to_string()))
}

pub(crate) fn read_parquet(path: &Path) -> Result<DataFrame, DatasetError> {
    let file = crate::files::open(path)?;
    // The Parquet decoder trusts a damaged file's counts and offsets in places and panics on
    // them (found by `tests/fuzz_readers.rs`); that is the same damage as any other.
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| ParquetReader::new(file).finish())) {
        // Readers index every column by row up to the frame's height.
        Ok(Ok(df)) if df.columns().iter().any(|c| c.len() != df.height()) => Err(format_err(path, "is damaged: its columns differ in length")),
        Ok(read) => read.map_err(|e| format_err(path, e)),
        Err(panic) => {
            let why = panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            Err(format_err(path, format!("is damaged: the Parquet decoder failed ({why})")))
        }
    }
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(value).expect("metadata serialises");
    write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()).map_err(|e| e.to_string()))
}

pub(super) fn write_info(root: &Path, info: &DatasetInfo) -> Result<(), DatasetError> {
    write_json(&info_path(root), info)
}

pub(super) fn write_pato_info(root: &Path, pato: &PatoInfo) -> Result<(), DatasetError> {
    write_json(&pato_path(root), pato)
}

/// Reads `info.json` and `pato.json`. A dataset of an older PATO (its metadata inside
/// `info.json`) is refused with what to do: reading it would give LeRobot users the nulls and
/// the task index this layout exists to avoid.
pub(super) fn read_metadata(root: &Path) -> Result<(DatasetInfo, PatoInfo), DatasetError> {
    let path = info_path(root);
    if !path.exists() {
        return Err(DatasetError::Missing(root.to_path_buf()));
    }
    let text = crate::files::read_to_string(&path)?;
    let raw: serde_json::Value = serde_json::from_str(&text).map_err(|e| format_err(&path, e))?;
    if raw.get("pato").is_some() {
        return Err(DatasetError::Outdated(root.to_path_buf()));
    }
    let info: DatasetInfo = serde_json::from_value(raw).map_err(|e| format_err(&path, e))?;
    let pato_file = pato_path(root);
    if !pato_file.exists() {
        return Err(format_err(&pato_file, "is missing: PATO did not write this dataset (it has no environment spec); to train on a LeRobot dataset of your own, set dataset.source = \"lerobot\" and map its features in [dataset.features]"));
    }
    let text = crate::files::read_to_string(&pato_file)?;
    let pato: PatoInfo = serde_json::from_str(&text).map_err(|e| format_err(&pato_file, e))?;
    if pato.format_version != PATO_FORMAT_VERSION {
        return Err(format_err(&pato_file, format!("has format version {}, this PATO reads {PATO_FORMAT_VERSION}; regenerate the dataset", pato.format_version)));
    }
    // Every reader indexes by the spec's sizes and names, so a spec that contradicts itself is
    // refused here rather than panicking there.
    pato.env.validate().map_err(|e| format_err(&pato_file, format!("`env` is inconsistent: {e}")))?;
    let (robot, scene) = state_split(&info);
    if robot + scene.unwrap_or(0) != pato.env.observation_size {
        let scene = scene.map_or(String::new(), |n| format!(" and {n} of {ENVIRONMENT_STATE}"));
        return Err(format_err(&path, format!("declares {robot} values of observation.state{scene}; the environment's observation ({}) has {}", pato_file.display(), pato.env.observation_size)));
    }
    Ok((info, pato))
}

/// `meta/tasks.parquet` as LeRobot writes it with pandas: one row per task in task-index order,
/// the task text as the frame's index (a `task` column named as the index in the file's
/// pandas metadata) and a `task_index` column. LeRobot finds a frame's task text as the index
/// label of row `task_index`.
pub(super) fn write_tasks(root: &Path, tasks: &[String]) -> Result<(), DatasetError> {
    let path = tasks_path(root);
    let mut df = DataFrame::new(
        tasks.len(),
        vec![
            Column::new("task_index".into(), (0..tasks.len() as i64).collect::<Vec<_>>()),
            Column::new("task".into(), tasks.iter().map(String::as_str).collect::<Vec<_>>()),
        ],
    )
    .map_err(|e| format_err(&path, e))?;
    let column = |name: &str, pandas_type: &str, numpy_type: &str| {
        serde_json::json!({ "name": name, "field_name": name, "pandas_type": pandas_type, "numpy_type": numpy_type, "metadata": null })
    };
    let pandas = serde_json::json!({
        "index_columns": ["task"],
        "column_indexes": [{ "name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": { "encoding": "UTF-8" } }],
        "columns": [column("task_index", "int64", "int64"), column("task", "unicode", "object")],
        "creator": { "library": "pato", "version": env!("CARGO_PKG_VERSION") },
    });
    write_parquet_with(&path, &mut df, vec![("pandas".into(), pandas.to_string())])
}

/// `meta/stats.json`: per feature the statistics over every frame with a value. A feature no
/// frame has a value for is left out. A camera's are per colour channel, shaped `[3, 1, 1]` as
/// LeRobot's are, so that they broadcast over a `[3, height, width]` image.
pub(super) fn write_stats(root: &Path, info: &DatasetInfo, stats: &BTreeMap<String, FeatureStats>) -> Result<(), DatasetError> {
    let per_channel = |v: &serde_json::Value| match v.as_array() {
        Some(values) => serde_json::Value::Array(values.iter().map(|x| serde_json::json!([[x]])).collect()),
        None => v.clone(),
    };
    let map: serde_json::Map<String, serde_json::Value> = stats
        .iter()
        .map(|(k, s)| {
            let mut json = s.to_json();
            if info.features.get(k).is_some_and(|f| f.dtype == VIDEO)
                && let Some(entries) = json.as_object_mut()
            {
                for (_, value) in entries.iter_mut().filter(|(name, _)| name.as_str() != "count") {
                    *value = per_channel(value);
                }
            }
            (k.clone(), json)
        })
        .collect();
    write_json(&stats_path(root), &map)
}

/// The dtype of a camera feature stored as video files.
pub(super) const VIDEO: &str = "video";
/// Where a camera's video of an episode is, as LeRobot's `video_path` template.
const VIDEO_PATH: &str = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// LeRobot v3's video encoding (its writer's `encode_video_frames`): what `info.json` declares.
const VIDEO_CODEC: &str = "av1";
const VIDEO_PIX_FMT: &str = "yuv420p";

/// The feature name of camera `name`.
pub(super) fn camera_key(name: &str) -> String {
    format!("observation.images.{name}")
}

/// The camera features of a dataset, in name order.
pub(super) fn camera_keys(info: &DatasetInfo) -> Vec<String> {
    info.features.iter().filter(|(_, f)| f.dtype == VIDEO).map(|(k, _)| k.clone()).collect()
}

/// Adds the video features of `cameras` at `(width, height)` to `info`, as LeRobot declares them.
pub(super) fn add_cameras(info: &mut DatasetInfo, cameras: &[String], (width, height): (u32, u32)) {
    for name in cameras {
        let feature = Feature {
            dtype: VIDEO.into(),
            shape: vec![height as usize, width as usize, 3],
            names: Some(vec!["height".into(), "width".into(), "channels".into()]),
            info: Some(serde_json::json!({
                "video.height": height,
                "video.width": width,
                "video.codec": VIDEO_CODEC,
                "video.pix_fmt": VIDEO_PIX_FMT,
                "video.is_depth_map": false,
                "video.fps": info.fps,
                "video.channels": 3,
                "has_audio": false,
            })),
        };
        info.features.insert(camera_key(name), feature);
    }
    info.video_path = Some(VIDEO_PATH.into());
}

/// Where episode `episode`'s video of feature `key` is: one file per episode, in LeRobot's
/// chunked layout, so that each episode's video is written (and committed) with it.
pub(super) fn video_file(root: &Path, key: &str, episode: usize) -> (usize, usize, PathBuf) {
    let (chunk, file) = (episode / CHUNKS_SIZE, episode % CHUNKS_SIZE);
    (chunk, file, root.join("videos").join(key).join(format!("chunk-{chunk:03}")).join(format!("file-{file:03}.mp4")))
}
