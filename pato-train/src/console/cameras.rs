//! The console's camera views. One renderer worker (MuJoCo's offscreen renderer in the
//! simulator's Python) draws the robots' cameras from the poses the robots' own workers send
//! with each transition, on a thread of its own, so rendering never holds up the session's
//! clock. The cameras of each robot a page looks at go to the pages large, at up to
//! [`LARGE_HZ`]; each other robot's first camera as a thumbnail, the robots in turn, each about
//! once per [`THUMBNAIL_PERIOD`].

use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use pato_core::fleet::Poses;
use pato_core::fleet::console_protocol::ServerMessage;
use pato_sim_bridge::{Worker, WorkerOptions};

/// The selected robot's views per second, every camera each time (the paper's participants
/// watched live streams; 10 frames/s is the session's own control rate).
pub const LARGE_HZ: f64 = 10.0;
/// The paper's camera images were 224x224.
pub const LARGE_SIDE: u32 = 224;
pub const THUMBNAIL_SIDE: u32 = 112;
/// How often each other robot's thumbnail is redrawn.
pub const THUMBNAIL_PERIOD: Duration = Duration::from_secs(1);
/// A still robot's large views are sent again this often, for a page that connects later.
const REFRESH: Duration = Duration::from_secs(1);

/// The running feed; its thread ends when this is dropped.
pub struct CameraFeed {
    views: pato_sim_bridge::Views,
    poses: Sender<Poses>,
}

impl CameraFeed {
    /// Starts the renderer for `options`' environment (installing its libraries where they
    /// are missing). None when the environment has no cameras.
    pub fn start(options: &WorkerOptions, publish: impl Fn(ServerMessage) + Send + 'static) -> Result<Option<Self>> {
        let Some(renderer) = pato_sim_bridge::system_packages::spawn_renderer(options).context("starting the camera renderer")? else { return Ok(None) };
        let views = renderer.views().clone();
        let (poses, received) = channel();
        let names = views.cameras.clone();
        std::thread::Builder::new()
            .name("console-cameras".into())
            .spawn(move || {
                if let Err(e) = render_loop(renderer, &names, &received, &publish) {
                    eprintln!("console: the camera views stopped: {e:#}");
                }
            })
            .context("starting the camera thread")?;
        Ok(Some(Self { views, poses }))
    }

    pub fn cameras(&self) -> &[String] {
        &self.views.cameras
    }

    /// The cameras, and the workspace and fixtures the schematic draws.
    pub fn views(&self) -> &pato_sim_bridge::Views {
        &self.views
    }

    /// Hands the renderer a tick's poses; never blocks the session.
    pub fn update(&self, poses: Poses) {
        let _ = self.poses.send(poses);
    }
}

/// Renders the selected robot's cameras as soon as its pose changes (poses come once per
/// control step, so at most [`LARGE_HZ`] times a second; a backlog collapses to the latest),
/// so a key press shows in the view one step and one render after it; in between, one other
/// robot's thumbnail when one is due.
fn render_loop(mut renderer: Worker, cameras: &[String], received: &Receiver<Poses>, publish: &dyn Fn(ServerMessage)) -> Result<()> {
    let mut latest: Option<Poses> = None;
    let mut next_thumbnail = Instant::now();
    // Each large-view robot's pose as last drawn, and when.
    let mut drawn: std::collections::BTreeMap<usize, (Vec<f64>, Instant)> = Default::default();
    let mut turn = 0usize;
    loop {
        let wait = next_thumbnail.saturating_duration_since(Instant::now()).min(REFRESH);
        match received.recv_timeout(wait) {
            Ok(p) => latest = Some(received.try_iter().last().unwrap_or(p)),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
        let Some(p) = &latest else { continue };
        let mut render = |robot: usize, pose: &[f64], names: &[String], side: u32, thumbnail: bool| -> Result<()> {
            let frames = renderer.render(names, side, side, Some(pose)).context("rendering a camera view")?;
            for (camera, jpeg) in names.iter().zip(frames.jpeg_base64) {
                publish(ServerMessage::Frame { robot, camera: camera.clone(), thumbnail, time: p.time, render_seconds: frames.seconds, jpeg });
            }
            Ok(())
        };
        // Every robot a page looks at, large; the others as thumbnails, in turn.
        drawn.retain(|robot, _| p.selected.contains(robot));
        for &robot in &p.selected {
            let Some(Some(pose)) = p.poses.get(robot) else { continue };
            let due = drawn.get(&robot).is_none_or(|(last, at)| last != pose || at.elapsed() >= REFRESH);
            if due {
                render(robot, pose, cameras, LARGE_SIDE, false)?;
                drawn.insert(robot, (pose.clone(), Instant::now()));
            }
        }
        let others: Vec<usize> = (0..p.poses.len()).filter(|r| !p.selected.contains(r)).collect();
        if Instant::now() >= next_thumbnail {
            next_thumbnail = Instant::now() + THUMBNAIL_PERIOD / others.len().max(1) as u32;
            if !others.is_empty() {
                let robot = others[turn % others.len()];
                turn += 1;
                if let Some(Some(pose)) = p.poses.get(robot) {
                    render(robot, pose, &cameras[..1], THUMBNAIL_SIDE, true)?;
                }
            }
        }
    }
}
