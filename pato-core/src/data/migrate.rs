//! `pato-train migrate`: a dataset written before the robot's state was stored apart from the
//! scene's, written again in the new layout to another folder. The original is only read: a
//! console session or a collected dataset cannot be recorded again.

use std::path::{Path, PathBuf};

use pato_sim_bridge::EnvSpec;

use super::dataset::{Dataset, DatasetError, DatasetWriter};
use super::metadata::{ENVIRONMENT_STATE, format_err};

/// What a migration wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Migrated {
    pub to: PathBuf,
    pub episodes: usize,
    pub frames: usize,
    /// Values of `observation.state` and of `observation.environment_state` per frame.
    pub robot: usize,
    pub scene: usize,
}

/// Whether the dataset at `root` still holds its whole observation in `observation.state`,
/// with its spec (read once, for the caller to find where the robot's state ends).
pub fn needs_migration(root: &Path) -> Result<(bool, EnvSpec), DatasetError> {
    let dataset = Dataset::open(root)?;
    let split = dataset.info.features.contains_key(ENVIRONMENT_STATE) || dataset.spec().robot_state_size.is_some();
    Ok((!split, dataset.spec().clone()))
}

/// Writes the dataset at `from` to `to` with its first `robot_state_size` observation values as
/// `observation.state` and the rest as `observation.environment_state`. Every episode, label,
/// operator column and recording setting is carried over; only the layout changes. `to` must
/// not exist; the new dataset is built in `<to>.partial` and renamed once complete, so an
/// interrupted migration leaves no half dataset under the new name (and the next one starts
/// the partial folder again).
pub fn migrate(from: &Path, to: &Path, robot_state_size: usize) -> Result<Migrated, DatasetError> {
    let source = Dataset::open(from)?;
    if source.info.features.contains_key(ENVIRONMENT_STATE) {
        return Err(format_err(from, format!("already stores the robot's state apart from the scene's ({ENVIRONMENT_STATE}); it needs no migration")));
    }
    if to.exists() {
        return Err(format_err(to, "exists; migrate writes a new folder and never replaces one (choose another with --to, or delete it)"));
    }
    let spec = EnvSpec { robot_state_size: Some(robot_state_size), ..source.spec().clone() };
    spec.validate().map_err(|e| format_err(from, format!("cannot be split after {robot_state_size} observation values: {e}")))?;
    let episodes = source.load_episodes()?;
    let partial = PathBuf::from(format!("{}.partial", to.display()));
    if partial.exists() {
        crate::files::remove_dir_all(&partial)?;
    }
    let mut writer = DatasetWriter::open(&partial, &spec, source.kind(), false)?;
    if let Some(recording) = source.pato.recording.clone() {
        writer.ensure_recording(recording)?;
    }
    for episode in &episodes {
        writer.append(episode)?;
    }
    crate::files::rename(&partial, to)?;
    let frames = episodes.iter().map(|e| e.frames.len()).sum();
    Ok(Migrated { to: to.to_path_buf(), episodes: episodes.len(), frames, robot: robot_state_size, scene: spec.observation_size - robot_state_size })
}
