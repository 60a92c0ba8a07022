//! Camera frames recorded with a dataset: each episode's frames of each camera rendered from the
//! episode's poses and encoded as one video file (LeRobot's video feature) by a simulator worker
//! with a renderer, before the episode is committed.

use std::time::Duration;

use pato_sim_bridge::{BridgeError, Video, Worker};

use super::*;

/// Renders a camera at each of an episode's poses and writes the frames as a video.
pub trait VideoEncoder: Send {
    fn encode(&mut self, camera: &str, size: (u32, u32), fps: f64, poses: &[&[f64]], path: &Path) -> Result<Video, BridgeError>;
}

impl VideoEncoder for Worker {
    fn encode(&mut self, camera: &str, size: (u32, u32), fps: f64, poses: &[&[f64]], path: &Path) -> Result<Video, BridgeError> {
        self.encode_video(camera, size, fps, poses, path)
    }
}

/// What recording the cameras has cost so far.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RecordingCost {
    /// Camera frames written (one per camera and dataset frame).
    pub frames: usize,
    pub render_seconds: f64,
    pub encode_seconds: f64,
    /// Wall time of the whole recording (rendering, encoding and the round trips).
    pub wall: Duration,
}

impl RecordingCost {
    /// Milliseconds per camera frame: rendering, encoding, and both with everything around them.
    pub fn per_frame_ms(&self) -> (f64, f64, f64) {
        let n = self.frames.max(1) as f64;
        (1e3 * self.render_seconds / n, 1e3 * self.encode_seconds / n, 1e3 * self.wall.as_secs_f64() / n)
    }
}

pub(super) struct CameraWriter {
    pub(super) names: Vec<String>,
    pub(super) size: (u32, u32),
    pub(super) encoder: Box<dyn VideoEncoder>,
    pub(super) cost: RecordingCost,
}

impl CameraWriter {
    /// Writes each camera's video of `episode` (episode `index` of the dataset at `root`), each
    /// beside its final name and then renamed, and returns each camera's statistics.
    pub(super) fn record(&mut self, root: &Path, fps: f64, index: usize, episode: &Episode) -> Result<Vec<(String, FeatureStats)>, String> {
        let poses: Vec<&[f64]> = episode
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| f.pose.as_deref().ok_or_else(|| format!("frame {i} has no pose to render its cameras from (its simulator was started without poses)")))
            .collect::<Result<_, _>>()?;
        let mut out = vec![];
        for name in &self.names {
            let key = camera_key(name);
            let (_, _, path) = video_file(root, &key, index);
            // The worker runs in a folder of its own: it gets the path whole.
            let partial = std::path::absolute(path.with_extension("partial.mp4")).map_err(|e| format!("{}: {e}", path.display()))?;
            if let Some(dir) = path.parent() {
                fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
            }
            let start = std::time::Instant::now();
            let video = self.encoder.encode(name, self.size, fps, &poses, &partial).map_err(|e| format!("recording camera `{name}`: {e}"))?;
            fs::rename(&partial, &path).map_err(|e| format!("{}: {e}", path.display()))?;
            self.cost.frames += video.frames;
            self.cost.render_seconds += video.render_seconds;
            self.cost.encode_seconds += video.encode_seconds;
            self.cost.wall += start.elapsed();
            let s = video.stats;
            out.push((key, FeatureStats { min: s.min, max: s.max, mean: s.mean, std: s.std, count: s.count, quantiles: vec![s.q01, s.q10, s.q50, s.q90, s.q99] }));
        }
        Ok(out)
    }
}
