//! Writing a dataset episode by episode, each write atomic; resuming a dataset recorded with
//! the same settings.

use super::*;

/// Appends episodes to a dataset, one atomic commit per episode.
pub struct DatasetWriter {
    root: PathBuf,
    info: DatasetInfo,
    pato: PatoInfo,
    episodes: Vec<EpisodeMeta>,
    stats: Vec<EpisodeStats>,
    /// Rows of the data file currently being filled (committed episodes only).
    open_file: Option<(usize, usize, DataFrame, usize)>,
    /// The cameras recorded with each episode, where the dataset has any.
    cameras: Option<CameraWriter>,
}

/// Recording settings added after datasets were first written: `step_cap` (the expert's
/// episode cap at its pace, since code 9ca694e bounded it by the sessions' cap).
pub(super) const RECORDED_SINCE: [&str; 1] = ["step_cap"];

impl DatasetWriter {
    /// Opens the dataset of `kind` at `root` for appending, creating it if absent. An existing
    /// dataset must have been recorded with the same environment spec and be of the same kind;
    /// `force` deletes it first.
    pub fn open(root: &Path, spec: &EnvSpec, kind: DatasetKind, force: bool) -> Result<Self, DatasetError> {
        if force && root.exists() {
            if !written_by_pato(root) {
                return Err(DatasetError::NotOurs(root.to_path_buf()));
            }
            crate::files::remove_dir_all(root)?;
        }
        if !info_path(root).exists() {
            let (info, pato) = (new_info(spec, kind), new_pato_info(spec, kind));
            write_tasks(root, &spec.tasks)?;
            write_pato_info(root, &pato)?;
            write_info(root, &info)?;
            write_readme(root, &info, &pato)?;
            return Ok(Self { root: root.to_path_buf(), info, pato, episodes: vec![], stats: vec![], open_file: None, cameras: None });
        }
        let (mut info, pato) = read_metadata(root)?;
        // A dataset written before specs said where the robot's state ends keeps its layout
        // (the whole observation as `observation.state`) and takes more episodes in it.
        let same_layout = EnvSpec { robot_state_size: pato.env.robot_state_size, ..spec.clone() };
        if pato.env != same_layout || (pato.env.robot_state_size.is_some() && pato.env.robot_state_size != spec.robot_state_size) {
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
            write_stats(root, &info, &dataset_stats(&stats))?;
            write_info(root, &info)?;
        }
        Ok(Self { root: root.to_path_buf(), info, pato, episodes, stats, open_file, cameras: None })
    }

    /// Records `cameras` at `(width, height)` with every episode from now on, as LeRobot video
    /// features (`observation.images.<camera>`), encoded by `encoder`. A dataset without
    /// episodes takes them on; one with episodes must already hold the same cameras (adding
    /// frames to some episodes only would leave the others without).
    pub fn record_cameras(&mut self, cameras: &[String], size: (u32, u32), encoder: Box<dyn VideoEncoder>) -> Result<(), DatasetError> {
        let mut wanted = self.info.clone();
        wanted.features.retain(|_, f| f.dtype != VIDEO);
        add_cameras(&mut wanted, cameras, size);
        if wanted.features != self.info.features {
            if !self.episodes.is_empty() {
                let had = camera_keys(&self.info);
                let detail = format!("cameras: {} recorded, {} at {}x{} now", if had.is_empty() { "none".into() } else { had.join(", ") }, cameras.join(", "), size.0, size.1);
                return Err(DatasetError::RecordingMismatch { path: self.root.clone(), detail });
            }
            self.info = wanted;
            write_info(&self.root, &self.info)?;
            write_readme(&self.root, &self.info, &self.pato)?;
        }
        self.cameras = Some(CameraWriter { names: cameras.to_vec(), size, encoder, cost: RecordingCost::default() });
        Ok(())
    }

    /// What recording the cameras has cost so far (none without cameras).
    pub fn camera_cost(&self) -> Option<RecordingCost> {
        self.cameras.as_ref().map(|c| c.cost)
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
        let mut stats = frame_stats(&self.info, &rows).map_err(|e| format_err(&self.root, e))?;
        // The episode's videos, before the commit below that makes them part of the dataset.
        match &mut self.cameras {
            Some(cameras) => {
                let videos = cameras.record(&self.root, self.info.fps, episode_index, episode).map_err(|problem| DatasetError::BadEpisode { path: self.root.clone(), task: episode.task.clone(), problem })?;
                stats.extend(videos);
            }
            None if !camera_keys(&self.info).is_empty() => {
                let problem = format!("the dataset records cameras ({}), and this writer was given none to render them with", camera_keys(&self.info).join(", "));
                return Err(DatasetError::BadEpisode { path: self.root.clone(), task: episode.task.clone(), problem });
            }
            None => {}
        }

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
        let mut metas = episodes_frame(&self.info, &self.episodes, &self.stats).map_err(|e| format_err(&self.root, e))?;
        // This rename is the commit: an episode exists once the episode table lists it. The
        // files after it are derived from the table (a crash before them is repaired by the
        // next append).
        write_parquet(&episodes_path(&self.root), &mut metas)?;
        self.info.total_episodes = self.episodes.len();
        self.info.total_frames += episode.frames.len();
        self.info.splits = BTreeMap::from([("train".to_string(), format!("0:{}", self.episodes.len()))]);
        write_stats(&self.root, &self.info, &dataset_stats(&self.stats))?;
        write_info(&self.root, &self.info)?;
        self.open_file = Some((chunk, file, df, count));
        Ok(())
    }
}

/// `README.md` beside the dataset's files (see `readme`).
fn write_readme(root: &Path, info: &DatasetInfo, pato: &PatoInfo) -> Result<(), DatasetError> {
    Ok(crate::files::write_bytes(&root.join("README.md"), super::readme::text(info, pato).as_bytes())?)
}

/// Whether the dataset folder `root` is PATO's to delete: no dataset in it yet, one PATO wrote
/// (`meta/pato.json`), or one an older PATO wrote (its metadata inside `info.json`).
pub(super) fn written_by_pato(root: &Path) -> bool {
    let info = info_path(root);
    !info.exists() || pato_path(root).exists() || fs::read_to_string(&info).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok()).is_some_and(|v| v.get("pato").is_some())
}

pub(super) fn spec_difference(old: &EnvSpec, new: &EnvSpec) -> String {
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
    if old.gripper != new.gripper {
        return format!("the action's last dimension was {}a gripper command, now {}", if old.gripper { "" } else { "not " }, if new.gripper { "it is" } else { "it is not" });
    }
    if old.robot_state_size != new.robot_state_size {
        return format!("the robot's state was the first {:?} observation values, now {:?}", old.robot_state_size, new.robot_state_size);
    }
    "rate, limits or expert settings differ".into()
}
