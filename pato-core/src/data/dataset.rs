//! Datasets on disk in the LeRobot v3 layout, so LeRobot users can read what PATO records:
//!
//! ```text
//! meta/info.json                          fps, feature schema with per-dimension names, totals
//! meta/tasks.parquet                      task_index -> task
//! meta/episodes/chunk-000/file-000.parquet one row per episode (length, task, frame range, file)
//! data/chunk-000/file-000.parquet         one row per frame
//! ```
//!
//! PATO adds per-frame columns `intervention`, `subtask`, `decision_point`, `unseen`,
//! `task_uncertainty`, `policy_uncertainty` and `gate_reason`. Writes are atomic per episode: each file is
//! written beside its final name and renamed, and the episode table is the commit record, so a
//! crash loses at most the episode in flight.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};

use pato_sim_bridge::EnvSpec;
use polars::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Episode, Frame};

/// Episodes per data file before a new file is started (each append rewrites the open file).
const EPISODES_PER_FILE: usize = 200;
/// Files per chunk folder, as in LeRobot.
const CHUNKS_SIZE: usize = 1000;
const CODEBASE_VERSION: &str = "v3.0";
const PATO_FORMAT_VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("no dataset at {0} (meta/info.json is missing); generate it with `pato-train generate <config>`")]
    Missing(PathBuf),
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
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
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Io { path: path.to_path_buf(), message: e.to_string() }
}

fn format_err(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Format { path: path.to_path_buf(), message: e.to_string() }
}

/// One entry of `info.json`'s feature schema.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    pub names: Option<Vec<String>>,
}

/// `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub codebase_version: String,
    pub robot_type: String,
    pub total_episodes: usize,
    pub total_frames: usize,
    pub total_tasks: usize,
    pub chunks_size: usize,
    pub fps: f64,
    pub splits: BTreeMap<String, String>,
    pub data_path: String,
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
    /// PATO's own metadata: the environment spec the data was recorded with.
    pub pato: PatoInfo,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatoInfo {
    pub format_version: u32,
    pub env: EnvSpec,
    /// How the episodes were recorded (the generator's settings: tasks, seed, expert noise and
    /// speed); absent in datasets recorded before it was stored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<serde_json::Value>,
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

fn info_path(root: &Path) -> PathBuf {
    root.join("meta").join("info.json")
}
fn tasks_path(root: &Path) -> PathBuf {
    root.join("meta").join("tasks.parquet")
}
fn episodes_path(root: &Path) -> PathBuf {
    root.join("meta").join("episodes").join("chunk-000").join("file-000.parquet")
}
fn data_file(root: &Path, chunk: usize, file: usize) -> PathBuf {
    root.join("data").join(format!("chunk-{chunk:03}")).join(format!("file-{file:03}.parquet"))
}

fn new_info(spec: &EnvSpec) -> DatasetInfo {
    let f = |dtype: &str, shape: usize, names: Option<Vec<String>>| Feature { dtype: dtype.into(), shape: vec![shape], names };
    let mut features = BTreeMap::new();
    features.insert("observation.state".into(), f("float32", spec.observation_size, Some(spec.observation_names.clone())));
    features.insert("action".into(), f("float32", spec.action_size, Some(spec.action_names.clone())));
    for name in ["index", "episode_index", "frame_index", "task_index"] {
        features.insert(name.into(), f("int64", 1, None));
    }
    features.insert("timestamp".into(), f("float32", 1, None));
    for name in ["next.done", "next.success", "intervention", "decision_point", "unseen"] {
        features.insert(name.into(), f("bool", 1, None));
    }
    features.insert("subtask".into(), f("string", 1, Some(spec.subtasks.clone())));
    features.insert("gate_reason".into(), f("string", 1, None));
    for name in ["task_uncertainty", "policy_uncertainty"] {
        features.insert(name.into(), f("float32", 1, None));
    }
    DatasetInfo {
        codebase_version: CODEBASE_VERSION.into(),
        robot_type: spec.name.clone(),
        total_episodes: 0,
        total_frames: 0,
        total_tasks: spec.tasks.len(),
        chunks_size: CHUNKS_SIZE,
        fps: spec.control_hz,
        splits: BTreeMap::new(),
        data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet".into(),
        video_path: None,
        features,
        pato: PatoInfo { format_version: PATO_FORMAT_VERSION, env: spec.clone(), recording: None },
    }
}

fn write_atomic(path: &Path, write: impl FnOnce(&mut File) -> Result<(), String>) -> Result<(), DatasetError> {
    crate::atomic::write_with(path, write).map_err(|e| io_err(path, e))
}

fn write_parquet(path: &Path, df: &mut DataFrame) -> Result<(), DatasetError> {
    write_atomic(path, |file| ParquetWriter::new(file).finish(df).map(|_| ()).map_err(|e| e.to_string()))
}

fn read_parquet(path: &Path) -> Result<DataFrame, DatasetError> {
    let file = File::open(path).map_err(|e| io_err(path, e))?;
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

fn write_info(root: &Path, info: &DatasetInfo) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(info).expect("info serialises");
    write_atomic(&info_path(root), |f| std::io::Write::write_all(f, text.as_bytes()).map_err(|e| e.to_string()))
}

fn read_info(root: &Path) -> Result<DatasetInfo, DatasetError> {
    let path = info_path(root);
    if !path.exists() {
        return Err(DatasetError::Missing(root.to_path_buf()));
    }
    let text = fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
    let info: DatasetInfo = serde_json::from_str(&text).map_err(|e| format_err(&path, e))?;
    // Every reader indexes by the spec's sizes and names, so a spec that contradicts itself is
    // refused here rather than panicking there.
    info.pato.env.validate().map_err(|e| format_err(&path, format!("`pato.env` is inconsistent: {e}")))?;
    Ok(info)
}

/// See [`Dataset::content_hash`]. The order and the bytes hashed are those of the checkpoints
/// already trained, so their fingerprints stay valid.
fn content_hash(root: &Path, episodes: &[EpisodeMeta], spec: &EnvSpec) -> Result<String, DatasetError> {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    for m in episodes {
        h.update(format!("{}:{}:{}:{:?};", m.task, m.length, m.from_index, m.seed));
    }
    let mut files: Vec<(usize, usize)> = episodes.iter().map(|m| (m.chunk_index, m.file_index)).collect();
    files.dedup();
    for (chunk, file) in files {
        let path = data_file(root, chunk, file);
        h.update(fs::read(&path).map_err(|e| io_err(&path, e))?);
    }
    h.update(serde_json::to_string(spec).expect("the spec serialises"));
    Ok(h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect())
}

fn list_f32(name: &str, rows: impl ExactSizeIterator<Item = impl AsRef<[f32]>>, width: usize) -> Column {
    let n = rows.len();
    let mut b = ListPrimitiveChunkedBuilder::<Float32Type>::new(name.into(), n, n * width, DataType::Float32);
    for r in rows {
        b.append_slice(r.as_ref());
    }
    b.finish().into_series().into_column()
}

/// The data rows of one episode.
fn episode_frame(spec: &EnvSpec, ep: &Episode, episode_index: usize, from_index: usize) -> Result<DataFrame, PolarsError> {
    let n = ep.frames.len();
    let task_index = spec.task_index(&ep.task).expect("checked by the writer") as i64;
    let fr = &ep.frames;
    let idx = |off: usize| (0..n).map(|i| (i + off) as i64).collect::<Vec<_>>();
    let cols = vec![
        Column::new("index".into(), idx(from_index)),
        Column::new("episode_index".into(), vec![episode_index as i64; n]),
        Column::new("frame_index".into(), idx(0)),
        Column::new("timestamp".into(), (0..n).map(|i| (i as f64 / spec.control_hz) as f32).collect::<Vec<_>>()),
        Column::new("task_index".into(), vec![task_index; n]),
        list_f32("observation.state", fr.iter().map(|f| f.observation.as_slice()), spec.observation_size),
        list_f32("action", fr.iter().map(|f| f.action.as_slice()), spec.action_size),
        Column::new("next.done".into(), fr.iter().map(|f| f.done).collect::<Vec<_>>()),
        Column::new("next.success".into(), fr.iter().map(|f| f.success).collect::<Vec<_>>()),
        Column::new("intervention".into(), fr.iter().map(|f| f.intervention).collect::<Vec<_>>()),
        Column::new("subtask".into(), fr.iter().map(|f| f.subtask.as_str()).collect::<Vec<_>>()),
        Column::new("decision_point".into(), fr.iter().map(|f| f.decision_point).collect::<Vec<_>>()),
        Column::new("unseen".into(), fr.iter().map(|f| f.unseen).collect::<Vec<_>>()),
        Column::new("task_uncertainty".into(), fr.iter().map(|f| f.task_uncertainty).collect::<Vec<_>>()),
        Column::new("policy_uncertainty".into(), fr.iter().map(|f| f.policy_uncertainty).collect::<Vec<_>>()),
        Column::new("gate_reason".into(), fr.iter().map(|f| f.gate_reason.as_deref()).collect::<Vec<_>>()),
    ];
    DataFrame::new(n, cols)
}

fn episodes_frame(metas: &[EpisodeMeta]) -> Result<DataFrame, PolarsError> {
    let n = metas.len();
    let mut tasks = ListStringChunkedBuilder::new("tasks".into(), n, n);
    for m in metas {
        tasks.append_values_iter(std::iter::once(m.task.as_str()));
    }
    let col = |name: &str, f: &dyn Fn(&EpisodeMeta) -> i64| Column::new(name.into(), metas.iter().map(f).collect::<Vec<_>>());
    let cols = vec![
        col("episode_index", &|m| m.episode_index as i64),
        tasks.finish().into_series().into_column(),
        col("length", &|m| m.length as i64),
        col("data/chunk_index", &|m| m.chunk_index as i64),
        col("data/file_index", &|m| m.file_index as i64),
        col("dataset_from_index", &|m| m.from_index as i64),
        col("dataset_to_index", &|m| m.to_index as i64),
        Column::new("pato/success".into(), metas.iter().map(|m| m.success).collect::<Vec<_>>()),
        Column::new("pato/seed".into(), metas.iter().map(|m| m.seed.map(|s| s as i64)).collect::<Vec<_>>()),
    ];
    DataFrame::new(n, cols)
}

fn read_episodes(root: &Path) -> Result<Vec<EpisodeMeta>, DatasetError> {
    let path = episodes_path(root);
    if !path.exists() {
        return Ok(vec![]);
    }
    let df = read_parquet(&path)?;
    let ferr = |e: PolarsError| format_err(&path, e);
    let int = |name: &str| -> Result<Vec<usize>, DatasetError> {
        let c = df.column(name).map_err(ferr)?.i64().map_err(ferr)?;
        (0..c.len())
            .map(|i| c.get(i))
            .map(|v| match v {
                Some(v) => usize::try_from(v).map_err(|_| format_err(&path, format!("`{name}` has a negative value ({v})"))),
                None => Err(format_err(&path, format!("`{name}` has a missing value"))),
            })
            .collect()
    };
    let (index, length, chunk, file, from, to) = (
        int("episode_index")?,
        int("length")?,
        int("data/chunk_index")?,
        int("data/file_index")?,
        int("dataset_from_index")?,
        int("dataset_to_index")?,
    );
    let tasks = df.column("tasks").map_err(ferr)?.list().map_err(ferr)?;
    let success = df.column("pato/success").map_err(ferr)?.bool().map_err(ferr)?;
    let seed = df.column("pato/seed").map_err(ferr)?.i64().map_err(ferr)?;
    let mut metas = Vec::with_capacity(df.height());
    for i in 0..df.height() {
        let task = tasks
            .get_as_series(i)
            .and_then(|s| s.str().ok().and_then(|s| s.get(0).map(str::to_string)))
            .ok_or_else(|| format_err(&path, format!("episode row {i} has no task")))?;
        metas.push(EpisodeMeta {
            episode_index: index[i],
            task,
            length: length[i],
            success: success.get(i).unwrap_or(false),
            seed: seed.get(i).map(|s| s as u64),
            chunk_index: chunk[i],
            file_index: file[i],
            from_index: from[i],
            to_index: to[i],
        });
        // Episodes follow one another without gaps, in file order: readers index by these.
        let (previous_end, previous_file) = if i == 0 { (0, (0, 0)) } else { (to[i - 1], (chunk[i - 1], file[i - 1])) };
        if index[i] != i || to[i] < from[i] || to[i] - from[i] != length[i] || length[i] == 0 || from[i] != previous_end || (chunk[i], file[i]) < previous_file {
            return Err(format_err(&path, format!("episode row {i} is inconsistent (index {}, frames {}..{}, length {}, file {}/{})", index[i], from[i], to[i], length[i], chunk[i], file[i])));
        }
    }
    Ok(metas)
}

/// Appends episodes to a dataset, one atomic commit per episode.
pub struct DatasetWriter {
    root: PathBuf,
    info: DatasetInfo,
    episodes: Vec<EpisodeMeta>,
    /// Rows of the data file currently being filled (committed episodes only).
    open_file: Option<(usize, usize, DataFrame, usize)>,
}

impl DatasetWriter {
    /// Opens the dataset at `root` for appending, creating it if absent. An existing dataset must
    /// have been recorded with the same environment spec; `force` deletes it first.
    pub fn open(root: &Path, spec: &EnvSpec, force: bool) -> Result<Self, DatasetError> {
        if force && root.exists() {
            fs::remove_dir_all(root).map_err(|e| io_err(root, e))?;
        }
        if !info_path(root).exists() {
            let info = new_info(spec);
            let mut tasks = DataFrame::new(
                spec.tasks.len(),
                vec![
                    Column::new("task_index".into(), (0..spec.tasks.len() as i64).collect::<Vec<_>>()),
                    Column::new("task".into(), spec.tasks.iter().map(String::as_str).collect::<Vec<_>>()),
                ],
            )
            .map_err(|e| format_err(root, e))?;
            write_parquet(&tasks_path(root), &mut tasks)?;
            write_info(root, &info)?;
            return Ok(Self { root: root.to_path_buf(), info, episodes: vec![], open_file: None });
        }
        let mut info = read_info(root)?;
        if info.pato.env != *spec {
            let detail = spec_difference(&info.pato.env, spec);
            return Err(DatasetError::SpecMismatch { path: root.to_path_buf(), env: spec.name.clone(), detail });
        }
        let episodes = read_episodes(root)?;
        // Rows of an episode whose commit did not finish are dropped here.
        let open_file = match episodes.last() {
            Some(last) => {
                let path = data_file(root, last.chunk_index, last.file_index);
                let count = episodes.iter().filter(|m| (m.chunk_index, m.file_index) == (last.chunk_index, last.file_index)).count();
                let first = episodes.iter().find(|m| (m.chunk_index, m.file_index) == (last.chunk_index, last.file_index)).unwrap();
                let df = read_parquet(&path)?.slice(0, last.to_index - first.from_index);
                Some((last.chunk_index, last.file_index, df, count))
            }
            None => None,
        };
        info.total_episodes = episodes.len();
        info.total_frames = episodes.last().map_or(0, |m| m.to_index);
        Ok(Self { root: root.to_path_buf(), info, episodes, open_file })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Holds the dataset to the settings it is recorded with: stored with the first episode, and
    /// an existing dataset recorded otherwise is refused (resuming it would mix two recordings).
    /// A dataset from before the settings were stored takes them as its own.
    pub fn ensure_recording(&mut self, recording: serde_json::Value) -> Result<(), DatasetError> {
        match &self.info.pato.recording {
            Some(old) if *old != recording => {
                let (old, new) = (old.as_object(), recording.as_object());
                let keys: std::collections::BTreeSet<&String> = old.into_iter().chain(new).flat_map(|o| o.keys()).collect();
                let detail = keys
                    .into_iter()
                    .filter(|k| old.and_then(|o| o.get(*k)) != new.and_then(|o| o.get(*k)))
                    .map(|k| format!("{k}: {} recorded, {} now", old.and_then(|o| o.get(k)).map_or("none".into(), |v| v.to_string()), new.and_then(|o| o.get(k)).map_or("none".into(), |v| v.to_string())))
                    .collect::<Vec<_>>()
                    .join(", ");
                Err(DatasetError::RecordingMismatch { path: self.root.clone(), detail })
            }
            Some(_) => Ok(()),
            None => {
                self.info.pato.recording = Some(recording);
                write_info(&self.root, &self.info)
            }
        }
    }

    /// Episodes committed so far.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// Validates and commits one episode.
    pub fn append(&mut self, episode: &Episode) -> Result<(), DatasetError> {
        let spec = &self.info.pato.env;
        let bad = |problem: String| DatasetError::BadEpisode { path: self.root.clone(), task: episode.task.clone(), problem };
        if spec.task_index(&episode.task).is_none() {
            return Err(bad(format!("the environment has no task `{}`", episode.task)));
        }
        if episode.frames.is_empty() {
            return Err(bad("it has no frames".into()));
        }
        for (i, f) in episode.frames.iter().enumerate() {
            if f.observation.len() != spec.observation_size || f.action.len() != spec.action_size {
                return Err(bad(format!("frame {i} has {} observation and {} action values (spec: {} and {})", f.observation.len(), f.action.len(), spec.observation_size, spec.action_size)));
            }
            if f.observation.iter().chain(&f.action).any(|v| !v.is_finite()) {
                return Err(bad(format!("frame {i} has a NaN or infinite value")));
            }
            if spec.subtask_index(&f.subtask).is_none() {
                return Err(bad(format!("frame {i} has unknown subtask `{}`", f.subtask)));
            }
        }
        let episode_index = self.episodes.len();
        let from_index = self.info.total_frames;
        let rows = episode_frame(spec, episode, episode_index, from_index).map_err(|e| format_err(&self.root, e))?;

        let (chunk, file, mut df, count) = match self.open_file.take() {
            Some((chunk, file, mut df, count)) if count < EPISODES_PER_FILE => {
                df.vstack_mut(&rows).map_err(|e| format_err(&self.root, e))?;
                (chunk, file, df, count + 1)
            }
            Some((chunk, file, ..)) => {
                let next = chunk * CHUNKS_SIZE + file + 1;
                (next / CHUNKS_SIZE, next % CHUNKS_SIZE, rows, 1)
            }
            None => (0, 0, rows, 1),
        };
        write_parquet(&data_file(&self.root, chunk, file), &mut df)?;
        self.episodes.push(EpisodeMeta {
            episode_index,
            task: episode.task.clone(),
            length: episode.frames.len(),
            success: episode.success,
            seed: episode.seed,
            chunk_index: chunk,
            file_index: file,
            from_index,
            to_index: from_index + episode.frames.len(),
        });
        let mut metas = episodes_frame(&self.episodes).map_err(|e| format_err(&self.root, e))?;
        // This rename is the commit: an episode exists once the episode table lists it.
        write_parquet(&episodes_path(&self.root), &mut metas)?;
        self.info.total_episodes = self.episodes.len();
        self.info.total_frames += episode.frames.len();
        self.info.splits = BTreeMap::from([("train".to_string(), format!("0:{}", self.episodes.len()))]);
        write_info(&self.root, &self.info)?;
        self.open_file = Some((chunk, file, df, count));
        Ok(())
    }
}

fn spec_difference(old: &EnvSpec, new: &EnvSpec) -> String {
    if old.name != new.name {
        return format!("recorded in `{}`", old.name);
    }
    if old.observation_names != new.observation_names {
        return format!("observation was {} values, now {}", old.observation_size, new.observation_size);
    }
    if old.action_names != new.action_names || old.action_low != new.action_low || old.action_high != new.action_high {
        return "actions differ".into();
    }
    if old.tasks != new.tasks || old.subtasks != new.subtasks {
        return "tasks or subtasks differ".into();
    }
    "rate, limits or expert settings differ".into()
}

/// A dataset opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub info: DatasetInfo,
    pub episodes: Vec<EpisodeMeta>,
    /// What the dataset is, byte for byte: its episode index, its data files and its spec
    /// (16 hex digits of a SHA-256). Read at open, so an unreadable data file is an error here
    /// rather than a hash of nothing.
    pub content_hash: String,
}

impl Dataset {
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let info = read_info(root)?;
        let episodes = read_episodes(root)?;
        let content_hash = content_hash(root, &episodes, &info.pato.env)?;
        Ok(Self { root: root.to_path_buf(), info, episodes, content_hash })
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.info.pato.env
    }

    pub fn total_frames(&self) -> usize {
        self.episodes.last().map_or(0, |m| m.to_index)
    }

    /// Loads every episode, checking each value (sizes, NaN, labels) and naming the first bad one.
    pub fn load_episodes(&self) -> Result<Vec<Episode>, DatasetError> {
        let mut out = Vec::with_capacity(self.episodes.len());
        let mut files: Vec<(usize, usize)> = self.episodes.iter().map(|m| (m.chunk_index, m.file_index)).collect();
        files.dedup();
        for (chunk, file) in files {
            let path = data_file(&self.root, chunk, file);
            let df = read_parquet(&path)?;
            let metas: Vec<&EpisodeMeta> = self.episodes.iter().filter(|m| (m.chunk_index, m.file_index) == (chunk, file)).collect();
            let frames = decode_frames(&path, &df, self.spec())?;
            let base = metas[0].from_index;
            for m in metas {
                let range = (m.from_index - base)..(m.to_index - base);
                if range.end > frames.len() {
                    return Err(format_err(&path, format!("episode {} needs frames up to {} but the file has {}", m.episode_index, m.to_index, base + frames.len())));
                }
                let ep_frames: Vec<Frame> = frames[range].iter().map(|(_, f)| f.clone()).collect();
                if frames[m.from_index - base].0 != m.episode_index {
                    return Err(format_err(&path, format!("rows of episode {} are out of place", m.episode_index)));
                }
                out.push(Episode { task: m.task.clone(), seed: m.seed, success: m.success, frames: ep_frames });
            }
        }
        Ok(out)
    }
}

/// Decodes every row of a data file into `(episode_index, frame)`.
fn decode_frames(path: &Path, df: &DataFrame, spec: &EnvSpec) -> Result<Vec<(usize, Frame)>, DatasetError> {
    let ferr = |e: PolarsError| format_err(path, e);
    let episode = df.column("episode_index").map_err(ferr)?.i64().map_err(ferr)?;
    let frame_index = df.column("frame_index").map_err(ferr)?.i64().map_err(ferr)?;
    let obs = df.column("observation.state").map_err(ferr)?.list().map_err(ferr)?;
    let act = df.column("action").map_err(ferr)?.list().map_err(ferr)?;
    let boolean = |name: &str| df.column(name).map_err(ferr)?.bool().map_err(ferr).cloned();
    let (done, success, intervention, decision, unseen) =
        (boolean("next.done")?, boolean("next.success")?, boolean("intervention")?, boolean("decision_point")?, boolean("unseen")?);
    let subtask = df.column("subtask").map_err(ferr)?.str().map_err(ferr)?;
    let task_u = df.column("task_uncertainty").map_err(ferr)?.f32().map_err(ferr)?;
    let policy_u = df.column("policy_uncertainty").map_err(ferr)?.f32().map_err(ferr)?;
    // Optional: files written before the column existed have no gate decisions.
    let gate_reason = match df.column("gate_reason") {
        Ok(c) => Some(c.str().map_err(ferr)?.clone()),
        Err(_) => None,
    };

    let mut out = Vec::with_capacity(df.height());
    for i in 0..df.height() {
        let ep = episode.get(i).unwrap_or(0) as usize;
        let fi = frame_index.get(i).unwrap_or(0) as usize;
        let bad = |column: &str, problem: String| DatasetError::BadValue { path: path.to_path_buf(), episode: ep, frame: fi, column: column.into(), problem };
        let vector = |list: &ListChunked, column: &str, width: usize| -> Result<Vec<f32>, DatasetError> {
            let s = list.get_as_series(i).ok_or_else(|| bad(column, "is missing".into()))?;
            let ca = s.f32().map_err(ferr)?;
            let values: Vec<f32> = (0..ca.len()).map(|j| ca.get(j).unwrap_or(f32::NAN)).collect();
            if values.len() != width {
                return Err(bad(column, format!("has {} values, the environment has {width}", values.len())));
            }
            if let Some(j) = values.iter().position(|v| !v.is_finite()) {
                return Err(bad(column, format!("dimension {j} is {} (NaN, infinite or missing)", values[j])));
            }
            Ok(values)
        };
        let observation = vector(obs, "observation.state", spec.observation_size)?;
        let action = vector(act, "action", spec.action_size)?;
        let st = subtask.get(i).ok_or_else(|| bad("subtask", "is missing".into()))?;
        if spec.subtask_index(st).is_none() {
            return Err(bad("subtask", format!("is `{st}`, not one of {}", spec.subtasks.join(", "))));
        }
        let uncertainty = |ca: &Float32Chunked, column: &str| -> Result<Option<f32>, DatasetError> {
            match ca.get(i) {
                Some(v) if !v.is_finite() => Err(bad(column, format!("is {v}"))),
                v => Ok(v),
            }
        };
        out.push((
            ep,
            Frame {
                observation,
                action,
                subtask: st.to_string(),
                decision_point: decision.get(i).unwrap_or(false),
                unseen: unseen.get(i).unwrap_or(false),
                intervention: intervention.get(i).unwrap_or(false),
                task_uncertainty: uncertainty(task_u, "task_uncertainty")?,
                policy_uncertainty: uncertainty(policy_u, "policy_uncertainty")?,
                gate_reason: gate_reason.as_ref().and_then(|c| c.get(i)).map(str::to_string),
                done: done.get(i).unwrap_or(false),
                success: success.get(i).unwrap_or(false),
            },
        ));
    }
    Ok(out)
}
