//! Datasets on disk in the LeRobot v3 layout, written so that LeRobot loads them as they are:
//!
//! ```text
//! meta/info.json                          LeRobot's keys: fps, feature schema with per-dimension names, totals
//! meta/tasks.parquet                      task text (the index) -> task_index
//! meta/stats.json                         per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
//! meta/episodes/chunk-000/file-000.parquet one row per episode (length, task, frame range, file, statistics)
//! meta/pato.json                          PATO's own: kind, environment spec, recording settings
//! data/chunk-000/file-000.parquet         one row per frame
//! ```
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
    CHUNKS_SIZE, data_file, episodes_path, format_err, info_path, io_err, new_info, new_pato_info, pato_path, read_metadata, read_parquet, write_info, write_parquet,
    write_pato_info, write_stats, write_tasks,
};
use super::stats::FeatureStats;
use super::{Episode, Frame};
use crate::config::{DatasetSource, ExperimentConfig};

/// Episodes per data file before a new file is started (each append rewrites the open file).
const EPISODES_PER_FILE: usize = 200;
/// The episode table's seed for an episode without one (no nulls).
const NO_SEED: i64 = -1;
/// `gate_reason` of a step the gate handed nothing over.
const NO_GATE_REASON: &str = "";
/// `task_uncertainty` and `policy_uncertainty` of a step no gate ran at.
const NO_UNCERTAINTY: f32 = -1.0;

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("no dataset at {0} (meta/info.json is missing); generate it with `pato-train generate <config>`")]
    Missing(PathBuf),
    #[error("the dataset at {0} was written by an older PATO (its metadata is inside meta/info.json, which LeRobot does not read); regenerate it with `pato-train generate <config> --force` (or delete it)")]
    Outdated(PathBuf),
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
type EpisodeStats = BTreeMap<String, FeatureStats>;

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

/// The data rows of one episode, with the columns of `info`'s schema.
fn episode_frame(spec: &EnvSpec, info: &DatasetInfo, ep: &Episode, episode_index: usize, from_index: usize) -> Result<DataFrame, PolarsError> {
    let n = ep.frames.len();
    let task_index = spec.task_index(&ep.task).expect("checked by the writer") as i64;
    let fr = &ep.frames;
    let idx = |off: usize| (0..n).map(|i| (i + off) as i64).collect::<Vec<_>>();
    let boolean = |name: &str, f: fn(&Frame) -> bool| Column::new(name.into(), fr.iter().map(f).collect::<Vec<_>>());
    let sentinel = |name: &str, f: fn(&Frame) -> Option<f32>| Column::new(name.into(), fr.iter().map(|x| f(x).unwrap_or(NO_UNCERTAINTY)).collect::<Vec<_>>());
    let mut cols = vec![
        Column::new("index".into(), idx(from_index)),
        Column::new("episode_index".into(), vec![episode_index as i64; n]),
        Column::new("frame_index".into(), idx(0)),
        Column::new("timestamp".into(), (0..n).map(|i| (i as f64 / spec.control_hz) as f32).collect::<Vec<_>>()),
        Column::new("task_index".into(), vec![task_index; n]),
        list_f32("observation.state", fr.iter().map(|f| f.observation.as_slice()), spec.observation_size),
        list_f32("action", fr.iter().map(|f| f.action.as_slice()), spec.action_size),
        boolean("next.done", |f| f.done),
        boolean("next.success", |f| f.success),
        Column::new("subtask".into(), fr.iter().map(|f| f.subtask.as_str()).collect::<Vec<_>>()),
        boolean("decision_point", |f| f.decision_point),
        boolean("unseen", |f| f.unseen),
        boolean("intervention", |f| f.intervention),
        sentinel("task_uncertainty", |f| f.task_uncertainty),
        sentinel("policy_uncertainty", |f| f.policy_uncertainty),
        Column::new("gate_reason".into(), fr.iter().map(|f| f.gate_reason.as_deref().unwrap_or(NO_GATE_REASON)).collect::<Vec<_>>()),
    ];
    cols.retain(|c| info.features.contains_key(c.name().as_str()));
    DataFrame::new(n, cols)
}

/// The values of feature `name` in `df`, row-major as f64 (booleans as 0 and 1, a missing value
/// as NaN).
fn feature_values(df: &DataFrame, name: &str, width: usize) -> Result<Vec<f64>, PolarsError> {
    let column = df.column(name)?;
    let floats = |s: &Series| -> Result<Vec<f64>, PolarsError> {
        let s = s.cast(&DataType::Float64)?;
        let ca = s.f64()?;
        Ok((0..ca.len()).map(|i| ca.get(i).unwrap_or(f64::NAN)).collect())
    };
    if let DataType::List(_) = column.dtype() {
        let list = column.list()?;
        let mut out = Vec::with_capacity(df.height() * width);
        for i in 0..df.height() {
            match list.get_as_series(i) {
                Some(s) if s.len() == width => out.extend(floats(&s)?),
                _ => out.extend(std::iter::repeat_n(f64::NAN, width)),
            }
        }
        Ok(out)
    } else {
        floats(column.as_materialized_series())
    }
}

/// The statistics of every numeric feature of `info` over the rows of `df`.
fn frame_stats(info: &DatasetInfo, df: &DataFrame) -> Result<EpisodeStats, PolarsError> {
    let mut out = BTreeMap::new();
    for (name, feature) in info.features.iter().filter(|(_, f)| f.dtype != "string") {
        out.insert(name.clone(), FeatureStats::compute(feature.width(), &feature_values(df, name, feature.width())?));
    }
    Ok(out)
}

fn episodes_frame(metas: &[EpisodeMeta], stats: &[EpisodeStats]) -> Result<DataFrame, PolarsError> {
    let n = metas.len();
    let mut tasks = ListStringChunkedBuilder::new("tasks".into(), n, n);
    for m in metas {
        tasks.append_values_iter(std::iter::once(m.task.as_str()));
    }
    let col = |name: &str, f: &dyn Fn(&EpisodeMeta) -> i64| Column::new(name.into(), metas.iter().map(f).collect::<Vec<_>>());
    let mut cols = vec![
        col("episode_index", &|m| m.episode_index as i64),
        tasks.finish().into_series().into_column(),
        col("length", &|m| m.length as i64),
        col("data/chunk_index", &|m| m.chunk_index as i64),
        col("data/file_index", &|m| m.file_index as i64),
        col("dataset_from_index", &|m| m.from_index as i64),
        col("dataset_to_index", &|m| m.to_index as i64),
        // The episode table itself is one file.
        col("meta/episodes/chunk_index", &|_| 0),
        col("meta/episodes/file_index", &|_| 0),
        Column::new("pato/success".into(), metas.iter().map(|m| m.success).collect::<Vec<_>>()),
        col("pato/seed", &|m| m.seed.map_or(NO_SEED, |s| s as i64)),
    ];
    if let Some(first) = stats.first() {
        for feature in first.keys() {
            let rows: Vec<&FeatureStats> = stats.iter().map(|s| &s[feature]).collect();
            cols.extend(FeatureStats::columns(feature, &rows));
        }
    }
    DataFrame::new(n, cols)
}

/// The episode table, if any episode was committed.
fn read_episode_table(root: &Path) -> Result<Option<DataFrame>, DatasetError> {
    let path = episodes_path(root);
    if !path.exists() {
        return Ok(None);
    }
    read_parquet(&path).map(Some)
}

/// The rows of the episode table `path` holds. `pato_columns`: PATO's own `pato/success` and
/// `pato/seed` are required (a LeRobot dataset of a lab has neither: its episodes are
/// successful demonstrations without a seed).
pub(super) fn episode_metas(path: &Path, df: Option<&DataFrame>, pato_columns: bool) -> Result<Vec<EpisodeMeta>, DatasetError> {
    let Some(df) = df else { return Ok(vec![]) };
    let path = path.to_path_buf();
    let ferr = |e: PolarsError| format_err(&path, e);
    let int = |name: &str| -> Result<Vec<i64>, DatasetError> {
        let c = df.column(name).map_err(ferr)?.i64().map_err(ferr)?;
        (0..c.len()).map(|i| c.get(i).ok_or_else(|| format_err(&path, format!("`{name}` has a missing value")))).collect()
    };
    let uint = |name: &str| -> Result<Vec<usize>, DatasetError> {
        int(name)?.into_iter().map(|v| usize::try_from(v).map_err(|_| format_err(&path, format!("`{name}` has a negative value")))).collect()
    };
    let (index, length, chunk, file, from, to) =
        (uint("episode_index")?, uint("length")?, uint("data/chunk_index")?, uint("data/file_index")?, uint("dataset_from_index")?, uint("dataset_to_index")?);
    let tasks = df.column("tasks").map_err(ferr)?.list().map_err(ferr)?;
    let success = if pato_columns { Some(df.column("pato/success").map_err(ferr)?.bool().map_err(ferr)?) } else { None };
    let seed = if pato_columns { int("pato/seed")? } else { vec![NO_SEED; df.height()] };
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
            success: success.is_none_or(|s| s.get(i).unwrap_or(false)),
            seed: u64::try_from(seed[i]).ok(),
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

fn episode_stats(root: &Path, info: &DatasetInfo, df: Option<&DataFrame>) -> Result<Vec<EpisodeStats>, DatasetError> {
    let Some(df) = df else { return Ok(vec![]) };
    let path = episodes_path(root);
    (0..df.height())
        .map(|row| {
            info.features
                .iter()
                .filter(|(_, f)| f.dtype != "string")
                .map(|(name, _)| FeatureStats::from_columns(df, name, row).map(|s| (name.clone(), s)).map_err(|e| format_err(&path, e)))
                .collect()
        })
        .collect()
}

/// The dataset's statistics from its episodes'.
fn dataset_stats(stats: &[EpisodeStats]) -> BTreeMap<String, FeatureStats> {
    let Some(first) = stats.first() else { return BTreeMap::new() };
    first.keys().filter_map(|k| FeatureStats::aggregate(stats.iter().map(|s| &s[k])).map(|agg| (k.clone(), agg))).collect()
}

/// Appends episodes to a dataset, one atomic commit per episode.
pub struct DatasetWriter {
    root: PathBuf,
    info: DatasetInfo,
    pato: PatoInfo,
    episodes: Vec<EpisodeMeta>,
    stats: Vec<EpisodeStats>,
    /// Rows of the data file currently being filled (committed episodes only).
    open_file: Option<(usize, usize, DataFrame, usize)>,
}

/// Recording settings added after datasets were first written: `step_cap` (the expert's
/// episode cap at its pace, since code 9ca694e bounded it by the sessions' cap).
const RECORDED_SINCE: [&str; 1] = ["step_cap"];

impl DatasetWriter {
    /// Opens the dataset of `kind` at `root` for appending, creating it if absent. An existing
    /// dataset must have been recorded with the same environment spec and be of the same kind;
    /// `force` deletes it first.
    pub fn open(root: &Path, spec: &EnvSpec, kind: DatasetKind, force: bool) -> Result<Self, DatasetError> {
        if force && root.exists() {
            if !written_by_pato(root) {
                return Err(DatasetError::NotOurs(root.to_path_buf()));
            }
            fs::remove_dir_all(root).map_err(|e| io_err(root, e))?;
        }
        if !info_path(root).exists() {
            let (info, pato) = (new_info(spec, kind), new_pato_info(spec, kind));
            write_tasks(root, &spec.tasks)?;
            write_pato_info(root, &pato)?;
            write_info(root, &info)?;
            return Ok(Self { root: root.to_path_buf(), info, pato, episodes: vec![], stats: vec![], open_file: None });
        }
        let (mut info, pato) = read_metadata(root)?;
        if pato.env != *spec {
            let detail = spec_difference(&pato.env, spec);
            return Err(DatasetError::SpecMismatch { path: root.to_path_buf(), env: spec.name.clone(), detail });
        }
        if pato.kind != kind {
            return Err(format_err(root, format!("is a {} dataset; {kind} episodes cannot be added to it", pato.kind)));
        }
        let table = read_episode_table(root)?;
        let episodes = episode_metas(&episodes_path(root), table.as_ref(), true)?;
        let stats = episode_stats(root, &info, table.as_ref())?;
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
        check_totals(root, &info, &episodes)?;
        if info.total_episodes != episodes.len() {
            // A crash between an episode's commit and the files derived from the table.
            info.total_episodes = episodes.len();
            info.total_frames = episodes.last().map_or(0, |m| m.to_index);
            info.splits = BTreeMap::from([("train".to_string(), format!("0:{}", episodes.len()))]);
            write_stats(root, &dataset_stats(&stats))?;
            write_info(root, &info)?;
        }
        Ok(Self { root: root.to_path_buf(), info, pato, episodes, stats, open_file })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Holds the dataset to the settings it is recorded with: stored with the first episode, and
    /// an existing dataset recorded otherwise is refused (resuming it would mix two recordings).
    /// A key of `RECORDED_SINCE` that an older dataset lacks is not held against it.
    pub fn ensure_recording(&mut self, mut recording: serde_json::Value) -> Result<(), DatasetError> {
        if let (Some(old), Some(new)) = (self.pato.recording.as_ref().and_then(|o| o.as_object()), recording.as_object_mut()) {
            new.retain(|k, _| old.contains_key(k) || !RECORDED_SINCE.contains(&k.as_str()));
        }
        match &self.pato.recording {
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
                self.pato.recording = Some(recording);
                write_pato_info(&self.root, &self.pato)
            }
        }
    }

    /// Episodes committed so far.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// Why `episode` cannot be stored as it is, if it cannot: sizes, non-finite values, labels,
    /// and values the dataset's kind has no column (or only a sentinel) for.
    fn check(&self, episode: &Episode) -> Result<(), String> {
        let spec = &self.pato.env;
        if spec.task_index(&episode.task).is_none() {
            return Err(format!("the environment has no task `{}`", episode.task));
        }
        if episode.frames.is_empty() {
            return Err("it has no frames".into());
        }
        let session = self.pato.kind == DatasetKind::Session;
        for (i, f) in episode.frames.iter().enumerate() {
            if f.observation.len() != spec.observation_size || f.action.len() != spec.action_size {
                return Err(format!("frame {i} has {} observation and {} action values (spec: {} and {})", f.observation.len(), f.action.len(), spec.observation_size, spec.action_size));
            }
            if f.observation.iter().chain(&f.action).any(|v| !v.is_finite()) {
                return Err(format!("frame {i} has a NaN or infinite value"));
            }
            if spec.subtask_index(&f.subtask).is_none() {
                return Err(format!("frame {i} has unknown subtask `{}`", f.subtask));
            }
            let signals = [("task_uncertainty", f.task_uncertainty), ("policy_uncertainty", f.policy_uncertainty)];
            if !session {
                let held = signals.iter().find(|(_, v)| v.is_some()).map(|(name, _)| *name).or(f.intervention.then_some("intervention")).or(f.gate_reason.as_ref().map(|_| "gate_reason"));
                if let Some(column) = held {
                    return Err(format!("frame {i} has a `{column}`, which a demonstrations dataset has no column for (record it as a session)"));
                }
            }
            if let Some((column, v)) = signals.iter().find_map(|(name, v)| v.filter(|v| !(v.is_finite() && *v >= 0.0)).map(|v| (name, v))) {
                return Err(format!("frame {i} has `{column}` {v}, not a variance (a step without one has None)"));
            }
            if f.gate_reason.as_deref() == Some(NO_GATE_REASON) {
                return Err(format!("frame {i} has an empty `gate_reason` (a step without one has None)"));
            }
        }
        Ok(())
    }

    /// Validates and commits one episode.
    pub fn append(&mut self, episode: &Episode) -> Result<(), DatasetError> {
        self.check(episode).map_err(|problem| DatasetError::BadEpisode { path: self.root.clone(), task: episode.task.clone(), problem })?;
        let episode_index = self.episodes.len();
        let from_index = self.info.total_frames;
        let rows = episode_frame(&self.pato.env, &self.info, episode, episode_index, from_index).map_err(|e| format_err(&self.root, e))?;
        let stats = frame_stats(&self.info, &rows).map_err(|e| format_err(&self.root, e))?;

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
        self.stats.push(stats);
        let mut metas = episodes_frame(&self.episodes, &self.stats).map_err(|e| format_err(&self.root, e))?;
        // This rename is the commit: an episode exists once the episode table lists it. The
        // files after it are derived from the table (a crash before them is repaired by the
        // next append).
        write_parquet(&episodes_path(&self.root), &mut metas)?;
        self.info.total_episodes = self.episodes.len();
        self.info.total_frames += episode.frames.len();
        self.info.splits = BTreeMap::from([("train".to_string(), format!("0:{}", self.episodes.len()))]);
        write_stats(&self.root, &dataset_stats(&self.stats))?;
        write_info(&self.root, &self.info)?;
        self.open_file = Some((chunk, file, df, count));
        Ok(())
    }
}

/// Whether the dataset folder `root` is PATO's to delete: no dataset in it yet, one PATO wrote
/// (`meta/pato.json`), or one an older PATO wrote (its metadata inside `info.json`).
fn written_by_pato(root: &Path) -> bool {
    let info = info_path(root);
    !info.exists() || pato_path(root).exists() || fs::read_to_string(&info).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()).is_some_and(|v| v.get("pato").is_some())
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
    pub pato: PatoInfo,
    pub episodes: Vec<EpisodeMeta>,
    /// What the dataset is, byte for byte: its episode index, its data files and its spec
    /// (16 hex digits of a SHA-256). Read at open, so an unreadable data file is an error here
    /// rather than a hash of nothing.
    pub content_hash: String,
    /// A lab's LeRobot dataset, decoded and checked at open through the experiment's mapping.
    lab_episodes: Option<Arc<Vec<Episode>>>,
}

/// The episode table is the commit record and `info.json`'s totals are derived from it after
/// each commit, so they may lag behind it (a crash between the two; the table is read and the
/// writer rewrites `info.json` when it next opens the dataset) but never run ahead of it. Totals
/// beyond the table mean files were lost or replaced.
fn check_totals(root: &Path, info: &DatasetInfo, episodes: &[EpisodeMeta]) -> Result<(), DatasetError> {
    let frames = episodes.last().map_or(0, |m| m.to_index);
    if info.total_episodes > episodes.len() || info.total_frames > frames {
        return Err(format_err(
            &info_path(root),
            format!(
                "says {} episodes and {} frames, but the episode table ({}) holds {} episodes and {frames} frames: files of the dataset are missing or were replaced (generate it again with --force)",
                info.total_episodes,
                info.total_frames,
                episodes_path(root).display(),
                episodes.len()
            ),
        ));
    }
    Ok(())
}

impl Dataset {
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let (info, pato) = read_metadata(root)?;
        let episodes = episode_metas(&episodes_path(root), read_episode_table(root)?.as_ref(), true)?;
        check_totals(root, &info, &episodes)?;
        let content_hash = content_hash(root, &episodes, &pato.env)?;
        Ok(Self { root: root.to_path_buf(), info, pato, episodes, content_hash, lab_episodes: None })
    }

    /// The experiment's D_pre: PATO's own dataset at `dataset.path`, or with `dataset.source =
    /// "lerobot"` a lab's LeRobot dataset read through `[dataset.features]`.
    pub fn open_for(config: &ExperimentConfig) -> Result<Self, DatasetError> {
        let root = config.dataset_dir();
        match (config.dataset.source, &config.dataset.features) {
            (DatasetSource::Lerobot, Some(features)) => super::lab_dataset::open(&root, features),
            _ => Self::open(&root),
        }
    }

    pub(super) fn from_lab(root: &Path, info: DatasetInfo, pato: PatoInfo, episodes: Vec<EpisodeMeta>, content_hash: String, decoded: Arc<Vec<Episode>>) -> Self {
        Self { root: root.to_path_buf(), info, pato, episodes, content_hash, lab_episodes: Some(decoded) }
    }

    /// Whether this is a lab's LeRobot dataset (PATO reads it, never writes it).
    pub fn is_lab(&self) -> bool {
        self.lab_episodes.is_some()
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.pato.env
    }

    pub fn kind(&self) -> DatasetKind {
        self.pato.kind
    }

    pub fn total_frames(&self) -> usize {
        self.episodes.last().map_or(0, |m| m.to_index)
    }

    /// Loads every episode, checking each value (sizes, NaN, labels) and naming the first bad one.
    pub fn load_episodes(&self) -> Result<Vec<Episode>, DatasetError> {
        if let Some(decoded) = &self.lab_episodes {
            return Ok(decoded.as_ref().clone());
        }
        let mut out = Vec::with_capacity(self.episodes.len());
        let mut files: Vec<(usize, usize)> = self.episodes.iter().map(|m| (m.chunk_index, m.file_index)).collect();
        files.dedup();
        for (chunk, file) in files {
            let path = data_file(&self.root, chunk, file);
            let df = read_parquet(&path)?;
            let metas: Vec<&EpisodeMeta> = self.episodes.iter().filter(|m| (m.chunk_index, m.file_index) == (chunk, file)).collect();
            let frames = decode_frames(&path, &df, &self.info, self.spec())?;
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

/// Decodes every row of a data file into `(episode_index, frame)`. A column the schema does not
/// declare takes its "none" value (no intervention, no uncertainty, no gate reason).
fn decode_frames(path: &Path, df: &DataFrame, info: &DatasetInfo, spec: &EnvSpec) -> Result<Vec<(usize, Frame)>, DatasetError> {
    let ferr = |e: PolarsError| format_err(path, e);
    let declared = |name: &str| info.features.contains_key(name);
    let episode = df.column("episode_index").map_err(ferr)?.i64().map_err(ferr)?;
    let frame_index = df.column("frame_index").map_err(ferr)?.i64().map_err(ferr)?;
    let obs = df.column("observation.state").map_err(ferr)?.list().map_err(ferr)?;
    let act = df.column("action").map_err(ferr)?.list().map_err(ferr)?;
    let boolean = |name: &str| df.column(name).map_err(ferr)?.bool().map_err(ferr).cloned();
    let optional_bool = |name: &str| if declared(name) { boolean(name).map(Some) } else { Ok(None) };
    let (done, success, decision, unseen) = (boolean("next.done")?, boolean("next.success")?, boolean("decision_point")?, boolean("unseen")?);
    let intervention = optional_bool("intervention")?;
    let subtask = df.column("subtask").map_err(ferr)?.str().map_err(ferr)?;
    let optional_f32 = |name: &str| if declared(name) { df.column(name).map_err(ferr)?.f32().map_err(ferr).cloned().map(Some) } else { Ok(None) };
    let (task_u, policy_u) = (optional_f32("task_uncertainty")?, optional_f32("policy_uncertainty")?);
    let gate_reason = if declared("gate_reason") { Some(df.column("gate_reason").map_err(ferr)?.str().map_err(ferr)?.clone()) } else { None };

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
        // The sentinel is "no value"; any other negative or non-finite value is damage.
        let uncertainty = |ca: &Option<Float32Chunked>, column: &str| -> Result<Option<f32>, DatasetError> {
            match ca.as_ref().map(|c| c.get(i)) {
                None => Ok(None),
                Some(None) => Err(bad(column, format!("is null (a step without a value holds {NO_UNCERTAINTY})"))),
                Some(Some(v)) if v == NO_UNCERTAINTY => Ok(None),
                Some(Some(v)) if !(v.is_finite() && v >= 0.0) => Err(bad(column, format!("is {v}, not a variance"))),
                Some(Some(v)) => Ok(Some(v)),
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
                intervention: intervention.as_ref().and_then(|c| c.get(i)).unwrap_or(false),
                task_uncertainty: uncertainty(&task_u, "task_uncertainty")?,
                policy_uncertainty: uncertainty(&policy_u, "policy_uncertainty")?,
                gate_reason: gate_reason.as_ref().and_then(|c| c.get(i)).filter(|r| *r != NO_GATE_REASON).map(str::to_string),
                done: done.get(i).unwrap_or(false),
                success: success.get(i).unwrap_or(false),
            },
        ));
    }
    Ok(out)
}
