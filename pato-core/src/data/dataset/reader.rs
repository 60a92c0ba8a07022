//! Opening a dataset (PATO's, or a lab's through its feature mapping) and reading its episodes.

use super::*;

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
pub(super) fn check_totals(root: &Path, info: &DatasetInfo, episodes: &[EpisodeMeta]) -> Result<(), DatasetError> {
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
            (DatasetSource::Lerobot, Some(features)) => super::super::lab_dataset::open(&root, features),
            _ => Self::open(&root),
        }
    }

    pub(in crate::data) fn from_lab(root: &Path, info: DatasetInfo, pato: PatoInfo, episodes: Vec<EpisodeMeta>, content_hash: String, decoded: Arc<Vec<Episode>>) -> Self {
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

    /// The episodes that are demonstrations, as D_pre: every one of a demonstrations dataset;
    /// of a session's (a person's unassisted console session, D_pre for an environment without
    /// a scripted expert), the successful ones, in order.
    pub fn demonstrations(&self) -> Result<Vec<Episode>, DatasetError> {
        let mut episodes = self.load_episodes()?;
        if self.kind() == DatasetKind::Session {
            episodes.retain(|e| e.success);
        }
        Ok(episodes)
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
pub(super) fn decode_frames(path: &Path, df: &DataFrame, info: &DatasetInfo, spec: &EnvSpec) -> Result<Vec<(usize, Frame)>, DatasetError> {
    let ferr = |e: PolarsError| format_err(path, e);
    let declared = |name: &str| info.features.contains_key(name);
    let episode = df.column("episode_index").map_err(ferr)?.i64().map_err(ferr)?;
    let frame_index = df.column("frame_index").map_err(ferr)?.i64().map_err(ferr)?;
    let obs = df.column("observation.state").map_err(ferr)?.list().map_err(ferr)?;
    // `read_metadata` checked that the two add up to the spec's observation.
    let (robot, scene) = state_split(info);
    let scene_column = match scene {
        Some(_) => Some(df.column(ENVIRONMENT_STATE).map_err(ferr)?.list().map_err(ferr)?),
        None => None,
    };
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
                return Err(bad(column, format!("has {} values, the dataset's schema declares {width}", values.len())));
            }
            if let Some(j) = values.iter().position(|v| !v.is_finite()) {
                return Err(bad(column, format!("dimension {j} is {} (NaN, infinite or missing)", values[j])));
            }
            Ok(values)
        };
        let mut observation = vector(obs, "observation.state", robot)?;
        if let (Some(column), Some(width)) = (scene_column, scene) {
            observation.extend(vector(column, ENVIRONMENT_STATE, width)?);
        }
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
                pose: None,
            },
        ));
    }
    Ok(out)
}
