//! A LeRobot v3 dataset that PATO did not write (a lab's own demonstrations), read through the
//! experiment's feature mapping (`[dataset] source = "lerobot"` and `[dataset.features]`). The
//! state is the mapped float features side by side, the action the mapped action feature, and
//! the environment spec the models are sized by is made from `meta/info.json`'s schema. Nothing
//! here writes to the dataset.
//!
//! From LeRobot's files PATO reads `meta/info.json` (version, fps, feature schema, data path), the
//! episode table `meta/episodes/*/*.parquet` (each episode's frame range, data file and task) and
//! the mapped columns of the data files. Every episode is a successful demonstration of its
//! (first) task, and no frame is labelled a decision point or unseen: LeRobot has no such labels.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use pato_sim_bridge::{EnvSpec, ObservationSlice};
use polars::prelude::*;

use super::dataset::{Dataset, DatasetError, EpisodeMeta, episode_metas};
use super::metadata::{DatasetInfo, DatasetKind, Feature, format_err, info_path, new_pato_info, read_parquet};
use super::{Episode, Frame};
use crate::config::LabFeatures;

/// The subtask of every frame when the mapping names no subtask label.
pub const ONE_SUBTASK: &str = "episode";
const FLOATS: [&str; 2] = ["float32", "float64"];
const SUBTASK_TYPES: [&str; 3] = ["string", "int64", "int32"];

/// One mapped feature as `meta/info.json` declares it.
struct Declared {
    name: String,
    feature: Feature,
}

impl Declared {
    fn width(&self) -> usize {
        self.feature.width()
    }

    /// Per-dimension names: the schema's where it has one per value, else `name[i]`.
    fn names(&self) -> Vec<String> {
        match &self.feature.names {
            Some(names) if names.len() == self.width() => names.clone(),
            _ => (0..self.width()).map(|i| format!("{}[{i}]", self.name)).collect(),
        }
    }
}

/// `meta/info.json`'s feature entry in PATO's form. LeRobot's `names` is a list, null, or (in
/// older datasets) a table of lists; only a flat list of strings is kept.
fn feature_entry(value: &serde_json::Value) -> Option<Feature> {
    let dtype = value.get("dtype")?.as_str()?.to_string();
    let shape = value.get("shape")?.as_array()?.iter().map(|d| d.as_u64().map(|d| d as usize)).collect::<Option<Vec<_>>>()?;
    let names = value.get("names").and_then(|n| n.as_array()).and_then(|n| n.iter().map(|s| s.as_str().map(str::to_string)).collect::<Option<Vec<_>>>());
    Some(Feature { dtype, shape, names, info: value.get("info").cloned() })
}

/// `meta/info.json` as PATO keeps it, from LeRobot's (whose extra keys are left out).
fn read_info(root: &Path) -> Result<DatasetInfo, DatasetError> {
    let path = info_path(root);
    if !path.exists() {
        return Err(DatasetError::MissingLeRobot(root.to_path_buf()));
    }
    let text = crate::files::read_to_string(&path)?;
    let raw: serde_json::Value = serde_json::from_str(&text).map_err(|e| format_err(&path, e))?;
    let version = raw.get("codebase_version").and_then(|v| v.as_str()).ok_or_else(|| format_err(&path, "has no `codebase_version`: not a LeRobot dataset"))?;
    if !version.starts_with("v3.") {
        let advice = if version.starts_with("v1.") || version.starts_with("v2.") {
            "; convert it with LeRobot first (`python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=<id> --root=<folder>`)"
        } else {
            ""
        };
        return Err(DatasetError::LeRobotVersion { path, found: version.to_string(), advice: advice.into() });
    }
    let count = |key: &str| raw.get(key).and_then(|v| v.as_u64()).map(|v| v as usize);
    let text_of = |key: &str| raw.get(key).and_then(|v| v.as_str()).map(str::to_string);
    let fps = raw.get("fps").and_then(|v| v.as_f64()).filter(|f| f.is_finite() && *f > 0.0).ok_or_else(|| format_err(&path, "has no positive `fps`"))?;
    let data_path = text_of("data_path").ok_or_else(|| format_err(&path, "has no `data_path`"))?;
    let table = raw.get("features").and_then(|f| f.as_object()).ok_or_else(|| format_err(&path, "has no `features` table"))?;
    let mut features = BTreeMap::new();
    for (name, value) in table {
        let feature = feature_entry(value).ok_or_else(|| DatasetError::Feature { path: path.clone(), feature: name.clone(), problem: "has no `dtype` and `shape` LeRobot's schema gives every feature".into() })?;
        features.insert(name.clone(), feature);
    }
    Ok(DatasetInfo {
        codebase_version: version.to_string(),
        robot_type: text_of("robot_type"),
        total_episodes: count("total_episodes").unwrap_or(0),
        total_frames: count("total_frames").unwrap_or(0),
        total_tasks: count("total_tasks").unwrap_or(0),
        chunks_size: count("chunks_size").unwrap_or(0),
        data_files_size_in_mb: count("data_files_size_in_mb").unwrap_or(0),
        video_files_size_in_mb: count("video_files_size_in_mb").unwrap_or(0),
        fps,
        splits: raw.get("splits").and_then(|s| serde_json::from_value(s.clone()).ok()).unwrap_or_default(),
        data_path,
        video_path: text_of("video_path"),
        features,
    })
}

/// The mapped feature `name` (`key` is the mapping's key naming it), checked to be of one of
/// `dtypes` and one dimension.
fn declared(info: &DatasetInfo, path: &Path, name: &str, key: &str, dtypes: &[&str]) -> Result<Declared, DatasetError> {
    let problem = |problem: String| DatasetError::Feature { path: path.to_path_buf(), feature: name.to_string(), problem };
    let Some(feature) = info.features.get(name) else {
        let all: Vec<&str> = info.features.keys().map(String::as_str).collect();
        return Err(problem(format!("is not in the dataset (dataset.features.{key} names it); its features are: {}", all.join(", "))));
    };
    if !dtypes.contains(&feature.dtype.as_str()) {
        return Err(problem(format!("is `{}`; dataset.features.{key} needs one of: {}", feature.dtype, dtypes.join(", "))));
    }
    if feature.shape.len() > 1 || feature.width() == 0 {
        return Err(problem(format!("has shape {:?}; dataset.features.{key} needs a vector (one dimension, at least one value)", feature.shape)));
    }
    Ok(Declared { name: name.to_string(), feature: feature.clone() })
}

/// The episode table's files in order (`meta/episodes/chunk-*/file-*.parquet`).
fn episode_table_files(root: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let dir = root.join("meta").join("episodes");
    let sorted = |dir: &Path, prefix: &str, file: bool| -> Result<Vec<PathBuf>, DatasetError> {
        let mut out: Vec<PathBuf> = crate::files::read_dir(dir)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with(prefix) && (!file || n.ends_with(".parquet"))))
            .collect();
        out.sort();
        Ok(out)
    };
    if !dir.is_dir() {
        return Err(format_err(&dir, "is missing: a LeRobot v3 dataset lists its episodes there"));
    }
    let mut files = vec![];
    for chunk in sorted(&dir, "chunk-", false)? {
        files.extend(sorted(&chunk, "file-", true)?);
    }
    if files.is_empty() {
        return Err(format_err(&dir, "holds no episode table (chunk-*/file-*.parquet)"));
    }
    Ok(files)
}

/// The data file of `(chunk, file)` by `info.json`'s `data_path` template.
fn data_path(root: &Path, info: &DatasetInfo, chunk: usize, file: usize) -> Result<PathBuf, DatasetError> {
    let template = &info.data_path;
    let relative = template.replace("{chunk_index:03d}", &format!("{chunk:03}")).replace("{file_index:03d}", &format!("{file:03}")).replace("{chunk_index}", &chunk.to_string()).replace("{file_index}", &file.to_string());
    if relative.contains('{') {
        return Err(format_err(&info_path(root), format!("has a `data_path` PATO cannot fill in: `{template}` (it fills {{chunk_index:03d}} and {{file_index:03d}})")));
    }
    Ok(root.join(relative))
}

/// A float feature's column, whatever form its file stores it in.
enum FloatColumn {
    /// A vector feature as LeRobot writes it (a fixed-size list) ...
    Array(ArrayChunked),
    /// ... or as a variable-length list.
    List(ListChunked),
    /// A one-value feature as a plain number.
    Scalar(Float32Chunked),
}

impl FloatColumn {
    fn of(df: &DataFrame, path: &Path, name: &str, declared_by: &Path) -> Result<Self, DatasetError> {
        let problem = |problem: String| DatasetError::Feature { path: path.to_path_buf(), feature: name.to_string(), problem };
        let column = df.column(name).map_err(|_| problem(format!("has no column in this file, although {} declares it", declared_by.display())))?;
        let ferr = |e: PolarsError| problem(e.to_string());
        Ok(match column.dtype() {
            DataType::Array(..) => Self::Array(column.array().map_err(ferr)?.clone()),
            DataType::List(_) => Self::List(column.list().map_err(ferr)?.clone()),
            dtype if dtype.is_primitive_numeric() => Self::Scalar(column.cast(&DataType::Float32).map_err(ferr)?.f32().map_err(ferr)?.clone()),
            other => return Err(problem(format!("is stored as {other}, not as floats"))),
        })
    }

    /// Row `i`'s values; `None` for a missing one.
    fn row(&self, i: usize) -> Result<Option<Vec<f32>>, PolarsError> {
        let floats = |s: Series| -> Result<Vec<f32>, PolarsError> {
            let s = s.cast(&DataType::Float32)?;
            Ok(s.f32()?.iter().map(|v| v.unwrap_or(f32::NAN)).collect())
        };
        Ok(match self {
            Self::Array(a) => a.get_as_series(i).map(floats).transpose()?,
            Self::List(l) => l.get_as_series(i).map(floats).transpose()?,
            Self::Scalar(s) => s.get(i).map(|v| vec![v]),
        })
    }
}

/// A subtask label column: text, or an integer written as text.
fn subtask_labels(df: &DataFrame, path: &Path, name: &str, declared_by: &Path) -> Result<Vec<Option<String>>, DatasetError> {
    let problem = |problem: String| DatasetError::Feature { path: path.to_path_buf(), feature: name.to_string(), problem };
    let column = df.column(name).map_err(|_| problem(format!("has no column in this file, although {} declares it", declared_by.display())))?;
    if matches!(column.dtype(), DataType::List(_) | DataType::Array(..)) {
        return Err(problem(format!("is stored as {}; a subtask label is one value per frame", column.dtype())));
    }
    let text = column.cast(&DataType::String).map_err(|e| problem(e.to_string()))?;
    Ok(text.str().map_err(|e| problem(e.to_string()))?.iter().map(|v| v.map(str::to_string)).collect())
}

/// Opens the LeRobot dataset at `root` through `mapping`, reading and checking every mapped value.
pub(super) fn open(root: &Path, mapping: &LabFeatures) -> Result<Dataset, DatasetError> {
    let info = read_info(root)?;
    let info_file = info_path(root);
    let state: Vec<Declared> = mapping.state.iter().map(|name| declared(&info, &info_file, name, "state", &FLOATS)).collect::<Result<_, _>>()?;
    let action = declared(&info, &info_file, &mapping.action, "action", &FLOATS)?;
    let gripper = gripper_of(&info_file, &action, mapping)?;
    let eef = state.iter().find(|d| d.name == mapping.eef_pos).expect("config validation: eef_pos is a state feature");
    let eef_start = match mapping.eef_pos_start {
        Some(start) => start,
        None if eef.width() == 3 => 0,
        None => {
            let problem = format!("has {} values, so which 3 are the end-effector position is not clear: add dataset.features.eef_pos_start (the index of its x among {})", eef.width(), eef.names().join(", "));
            return Err(DatasetError::Feature { path: info_file, feature: eef.name.clone(), problem });
        }
    };
    if eef_start + 3 > eef.width() {
        return Err(DatasetError::Feature {
            path: info_file,
            feature: eef.name.clone(),
            problem: format!("has {} values; the end-effector position (dataset.features.eef_pos_start = {eef_start}) needs 3 from there", eef.width()),
        });
    }
    let subtask = mapping.subtask.as_deref().map(|name| declared(&info, &info_file, name, "subtask", &SUBTASK_TYPES)).transpose()?;
    if let Some(s) = subtask.as_ref().filter(|s| s.width() != 1) {
        return Err(DatasetError::Feature { path: info_file, feature: s.name.clone(), problem: format!("has {} values per frame; a subtask label is one", s.width()) });
    }

    // The episode table (one file or several, in order).
    let table_files = episode_table_files(root)?;
    let mut table = read_parquet(&table_files[0])?;
    for f in &table_files[1..] {
        table.vstack_mut(&read_parquet(f)?).map_err(|e| format_err(f, e))?;
    }
    let table_path = if table_files.len() == 1 { table_files[0].clone() } else { root.join("meta").join("episodes") };
    let metas = episode_metas(&table_path, Some(&table), false)?;
    if metas.is_empty() {
        return Err(format_err(&table_path, "lists no episode"));
    }

    let mut files: Vec<(usize, usize)> = metas.iter().map(|m| (m.chunk_index, m.file_index)).collect();
    files.dedup();
    let mut episodes = Vec::with_capacity(metas.len());
    let mut hashed = Vec::new();
    for (chunk, file) in files {
        let path = data_path(root, &info, chunk, file)?;
        hashed.push(path.clone());
        let df = read_parquet(&path)?;
        let in_file: Vec<&EpisodeMeta> = metas.iter().filter(|m| (m.chunk_index, m.file_index) == (chunk, file)).collect();
        episodes.extend(decode_file(&path, &info_file, &df, &in_file, &state, &action, subtask.as_ref())?);
    }

    let spec = spec_of(root, &info, &state, &action, (&mapping.eef_pos, eef_start), gripper, &episodes);
    spec.validate().map_err(|e| format_err(&info_file, format!("maps to an inconsistent environment spec: {e}")))?;
    let content_hash = content_hash(&metas, &hashed, &spec, mapping)?;
    Ok(Dataset::from_lab(root, info, new_pato_info(&spec, DatasetKind::Demonstrations), metas, content_hash, Arc::new(episodes)))
}

/// The episodes of one data file, every mapped value checked.
fn decode_file(path: &Path, info_file: &Path, df: &DataFrame, metas: &[&EpisodeMeta], state: &[Declared], action: &Declared, subtask: Option<&Declared>) -> Result<Vec<Episode>, DatasetError> {
    let ferr = |e: PolarsError| format_err(path, e);
    let int = |name: &str| -> Result<Int64Chunked, DatasetError> {
        let c = df.column(name).map_err(|_| format_err(path, format!("has no `{name}` column")))?;
        Ok(c.cast(&DataType::Int64).map_err(ferr)?.i64().map_err(ferr)?.clone())
    };
    let (episode_index, frame_index) = (int("episode_index")?, int("frame_index")?);
    let state_columns: Vec<FloatColumn> = state.iter().map(|d| FloatColumn::of(df, path, &d.name, info_file)).collect::<Result<_, _>>()?;
    let action_column = FloatColumn::of(df, path, &action.name, info_file)?;
    let labels = subtask.map(|d| subtask_labels(df, path, &d.name, info_file)).transpose()?;
    let base = metas[0].from_index;
    let mut out = Vec::with_capacity(metas.len());
    for m in metas {
        let rows = (m.from_index - base)..(m.to_index - base);
        if rows.end > df.height() {
            return Err(format_err(path, format!("episode {} needs rows up to {} but the file has {}", m.episode_index, rows.end, df.height())));
        }
        let mut frames = Vec::with_capacity(m.length);
        for (k, i) in rows.enumerate() {
            let (ep, fi) = (episode_index.get(i), frame_index.get(i));
            if ep != Some(m.episode_index as i64) || fi != Some(k as i64) {
                return Err(format_err(path, format!("row {i} should be frame {k} of episode {} (the episode table's range), but is {ep:?}/{fi:?}", m.episode_index)));
            }
            let bad = |column: &str, problem: String| DatasetError::BadValue { path: path.to_path_buf(), episode: m.episode_index, frame: k, column: column.into(), problem };
            let values = |column: &FloatColumn, d: &Declared, out: &mut Vec<f32>| -> Result<(), DatasetError> {
                let row = column.row(i).map_err(ferr)?.ok_or_else(|| bad(&d.name, "is missing".into()))?;
                if row.len() != d.width() {
                    return Err(bad(&d.name, format!("has {} values; {} declares shape {:?}", row.len(), info_file.display(), d.feature.shape)));
                }
                if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                    return Err(bad(&d.name, format!("dimension {j} is {} (NaN, infinite or missing)", row[j])));
                }
                out.extend(row);
                Ok(())
            };
            let mut observation = Vec::new();
            for (column, d) in state_columns.iter().zip(state) {
                values(column, d, &mut observation)?;
            }
            let mut act = Vec::with_capacity(action.width());
            values(&action_column, action, &mut act)?;
            let label = match (&labels, subtask) {
                (Some(labels), Some(d)) => labels[i].clone().ok_or_else(|| bad(&d.name, "is missing".into()))?,
                _ => ONE_SUBTASK.to_string(),
            };
            let last = k + 1 == m.length;
            frames.push(Frame::demonstration(observation, act, label, last));
        }
        out.push(Episode { task: m.task.clone(), seed: None, success: true, frames });
    }
    Ok(out)
}

/// The environment spec the models are sized by: the state's slices one per feature (the
/// end-effector position its own slice `eef_pos`, as the gate reads it), per-dimension names
/// from the schema, the action's observed range as its bounds, the tasks and subtask labels in
/// order of first appearance.
fn spec_of(root: &Path, info: &DatasetInfo, state: &[Declared], action: &Declared, eef: (&str, usize), gripper: bool, episodes: &[Episode]) -> EnvSpec {
    let mut slices = vec![];
    let mut start = 0;
    let mut slice = |name: String, size: usize, slices: &mut Vec<ObservationSlice>| {
        if size > 0 {
            slices.push(ObservationSlice { name, start, size });
            start += size;
        }
    };
    for d in state {
        if d.name == eef.0 {
            let s = eef.1;
            slice(format!("{}[..{s}]", d.name), s, &mut slices);
            slice("eef_pos".into(), 3, &mut slices);
            slice(format!("{}[{}..]", d.name, s + 3), d.width() - s - 3, &mut slices);
        } else {
            slice(d.name.clone(), d.width(), &mut slices);
        }
    }
    let frames = || episodes.iter().flat_map(|e| &e.frames);
    let bound = |pick: fn(f32, f32) -> f32, start: f32| (0..action.width()).map(|j| frames().map(|f| f.action[j]).fold(start, pick)).collect::<Vec<f32>>();
    let first_seen = |items: &mut dyn Iterator<Item = String>| {
        let mut out: Vec<String> = vec![];
        for item in items {
            if !out.contains(&item) {
                out.push(item);
            }
        }
        out
    };
    let name = info.robot_type.clone().filter(|r| !r.trim().is_empty()).unwrap_or_else(|| root.file_name().map_or("lerobot".into(), |n| n.to_string_lossy().into_owned()));
    EnvSpec {
        name,
        observation_size: state.iter().map(Declared::width).sum(),
        observation_slices: slices,
        observation_names: state.iter().flat_map(Declared::names).collect(),
        action_size: action.width(),
        action_low: bound(f32::min, f32::INFINITY),
        action_high: bound(f32::max, f32::NEG_INFINITY),
        action_names: action.names(),
        control_hz: info.fps,
        max_episode_steps: episodes.iter().map(Episode::len).max().unwrap_or(0),
        tasks: first_seen(&mut episodes.iter().map(|e| e.task.clone())),
        subtasks: first_seen(&mut frames().map(|f| f.subtask.clone())),
        default_expert_noise: 0.0,
        // PATO reads a lab's dataset, never writes it: its layout is the lab's own.
        robot_state_size: None,
        gripper,
    }
}

/// Whether the mapped action ends in a gripper command: `dataset.features.gripper` names its
/// last dimension, or says there is none.
fn gripper_of(info_file: &Path, action: &Declared, mapping: &LabFeatures) -> Result<bool, DatasetError> {
    let named = mapping.gripper.as_deref().expect("config validation: dataset.features.gripper is set");
    let problem = |problem: String| DatasetError::Feature { path: info_file.to_path_buf(), feature: action.name.clone(), problem };
    if named == crate::config::NO_GRIPPER {
        return Ok(false);
    }
    let names = action.names();
    match names.iter().position(|n| n == named) {
        Some(j) if j + 1 == names.len() && names.len() >= 2 => Ok(true),
        Some(_) if names.len() < 2 => Err(problem(format!("has 1 value, the gripper `{named}`; PATO's skill policy needs a continuous dimension beside it (or dataset.features.gripper = \"none\")"))),
        Some(j) => Err(problem(format!(
            "has its gripper `{named}` at dimension {j} of {}; PATO's skill policy reads the gripper as the action's last dimension: reorder the action, or set dataset.features.gripper = \"none\" to treat every dimension as continuous",
            names.len()
        ))),
        None => Err(problem(format!("has no dimension `{named}` (dataset.features.gripper names it); its dimensions are: {}, or set \"none\"", names.join(", ")))),
    }
}

/// What the dataset is to PATO (16 hex digits of a SHA-256): its episode index, the bytes of
/// its data files, the spec and the mapping. Another mapping of the same files is other data.
fn content_hash(metas: &[EpisodeMeta], files: &[PathBuf], spec: &EnvSpec, mapping: &LabFeatures) -> Result<String, DatasetError> {
    use sha2::{Digest, Sha256};
    let mut h = Sha256::new();
    h.update(b"lerobot;");
    for m in metas {
        h.update(format!("{}:{}:{};", m.task, m.length, m.from_index));
    }
    for path in files {
        h.update(crate::files::read(path)?);
    }
    h.update(serde_json::to_string(spec).expect("the spec serialises"));
    h.update(serde_json::to_string(mapping).expect("the mapping serialises"));
    Ok(h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect())
}
