//! The worker's JSON Lines messages, defined once for the Rust side (see `PROTOCOL.md`).

use serde::{Deserialize, Serialize};

/// The protocol version this client speaks; the worker must answer `hello` with the same.
pub const PROTOCOL_VERSION: u32 = 1;

/// A request to the worker, one JSON object per line.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Request<'a> {
    Hello {
        protocol: u32,
    },
    Reset {
        seed: Option<u64>,
        task: Option<&'a str>,
        perturb: bool,
        #[serde(skip_serializing_if = "Option::is_none")]
        expert: Option<ExpertQuery<'a>>,
    },
    Step {
        action: &'a [f32],
        #[serde(skip_serializing_if = "Option::is_none")]
        expert: Option<ExpertQuery<'a>>,
    },
    ExpertAction {
        task: &'a str,
        noise: f32,
    },
    GetState,
    SetState {
        state: &'a serde_json::Value,
    },
    /// JPEG views of the named cameras (of the worker's state, or of `pose`: another worker's
    /// joint positions), for a person watching; never an observation.
    Render {
        cameras: &'a [String],
        width: u32,
        height: u32,
        #[serde(skip_serializing_if = "Option::is_none")]
        pose: Option<&'a [f64]>,
    },
    /// One camera's frames of one episode, rendered from `poses` (one per frame) and written as
    /// a LeRobot video (AV1 in MP4) at `path`.
    EncodeVideo {
        camera: &'a str,
        width: u32,
        height: u32,
        fps: f64,
        poses: &'a [&'a [f64]],
        path: &'a str,
    },
    Close,
}

/// Asks `reset`/`step` to also return the scripted expert's action in the resulting state,
/// saving a round trip per control step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ExpertQuery<'a> {
    pub task: &'a str,
    pub noise: f32,
}

impl Request<'_> {
    /// The message type as written on the wire, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Request::Hello { .. } => "hello",
            Request::Reset { .. } => "reset",
            Request::Step { .. } => "step",
            Request::ExpertAction { .. } => "expert_action",
            Request::GetState => "get_state",
            Request::SetState { .. } => "set_state",
            Request::Render { .. } => "render",
            Request::EncodeVideo { .. } => "encode_video",
            Request::Close => "close",
        }
    }
}

/// An answer from the worker.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Response {
    Hello {
        protocol: u32,
        spec: EnvSpec,
        #[serde(default)]
        views: Views,
    },
    Transition(Transition),
    Action { action: Vec<f32> },
    State { state: serde_json::Value },
    /// Base64 JPEG images in the order of the request's cameras, and the seconds they took.
    Frames { frames: Vec<String>, seconds: f64 },
    Video(Video),
    Closed,
    Error { message: String },
}

impl Response {
    pub fn kind(&self) -> &'static str {
        match self {
            Response::Hello { .. } => "hello",
            Response::Transition(_) => "transition",
            Response::Action { .. } => "action",
            Response::State { .. } => "state",
            Response::Frames { .. } => "frames",
            Response::Video(_) => "video",
            Response::Closed => "closed",
            Response::Error { .. } => "error",
        }
    }
}

/// What an `encode_video` wrote: its frames, the time they took to render and to encode, and
/// the video's statistics as LeRobot keeps them per episode.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Video {
    pub frames: usize,
    pub render_seconds: f64,
    pub encode_seconds: f64,
    pub stats: ChannelStats,
}

/// Per colour channel (red, green, blue), pixel values in [0, 1] over a sample of `count` frames.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ChannelStats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: u64,
    pub q01: Vec<f64>,
    pub q10: Vec<f64>,
    pub q50: Vec<f64>,
    pub q90: Vec<f64>,
    pub q99: Vec<f64>,
}

/// A named, contiguous part of the observation vector (e.g. `eef_pos`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationSlice {
    pub name: String,
    pub start: usize,
    pub size: usize,
}

/// What an environment is: sizes, names, bounds, rate, tasks. Returned by the handshake.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    pub name: String,
    pub observation_size: usize,
    pub observation_slices: Vec<ObservationSlice>,
    pub observation_names: Vec<String>,
    pub action_size: usize,
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    pub action_names: Vec<String>,
    pub control_hz: f64,
    pub max_episode_steps: usize,
    pub tasks: Vec<String>,
    pub subtasks: Vec<String>,
    pub default_expert_noise: f32,
    /// How many leading observation dimensions are the robot's own (end effector, its velocity,
    /// the gripper); the rest are the scene's (the objects). Datasets store the two apart, as
    /// LeRobot's `observation.state` and `observation.environment_state`. None: not stated
    /// (specs written before this key, and environments that do not say), and the whole
    /// observation is `observation.state`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_state_size: Option<usize>,
    /// Whether the action's last dimension is a gripper command (above 0: close), which the
    /// skill policy classifies; without one every dimension is continuous. Specs written before
    /// this key always had one, so an absent key reads as true (and true is not written, so
    /// their stored form is unchanged).
    #[serde(default = "stated_true", skip_serializing_if = "is_true")]
    pub gripper: bool,
}

fn stated_true() -> bool {
    true
}

fn is_true(v: &bool) -> bool {
    *v
}

/// What a person can watch of an environment, beside its spec (which is the simulation's
/// contract, stored with every dataset): none in older workers and a lab's own environments.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Views {
    /// Cameras `render` can show.
    #[serde(default)]
    pub cameras: Vec<String>,
    /// The length of a transition's `pose` (the joint positions), 0 where there is none.
    #[serde(default)]
    pub pose_size: usize,
    /// The corners (low, high) of where the gripper can go, in metres.
    #[serde(default)]
    pub workspace: Option<[[f32; 3]; 2]>,
    /// The fixed things a schematic draws (destinations such as an oven or a plate).
    #[serde(default)]
    pub fixtures: Vec<Fixture>,
}

/// A fixed box of the scene: its name, centre and half sizes (m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fixture {
    pub name: String,
    pub centre: [f32; 3],
    pub half: [f32; 3],
}

impl EnvSpec {
    /// The slice called `name`, if the observation has one.
    pub fn slice(&self, name: &str) -> Option<&ObservationSlice> {
        self.observation_slices.iter().find(|s| s.name == name)
    }

    pub fn task_index(&self, task: &str) -> Option<usize> {
        self.tasks.iter().position(|t| t == task)
    }

    pub fn subtask_index(&self, subtask: &str) -> Option<usize> {
        self.subtasks.iter().position(|t| t == subtask)
    }

    /// Checks that the spec is self-consistent, so later code can index without checks.
    pub fn validate(&self) -> Result<(), String> {
        if self.observation_names.len() != self.observation_size {
            return Err(format!(
                "observation_names has {} entries for observation_size {}",
                self.observation_names.len(),
                self.observation_size
            ));
        }
        let mut next = 0;
        for s in &self.observation_slices {
            if s.start != next {
                return Err(format!("observation slice `{}` starts at {} instead of {next}", s.name, s.start));
            }
            next = next.checked_add(s.size).ok_or_else(|| format!("observation slice `{}` has size {}, beyond any observation", s.name, s.size))?;
        }
        if next != self.observation_size {
            return Err(format!("observation slices cover {next} of {} dimensions", self.observation_size));
        }
        for (what, len) in [
            ("action_low", self.action_low.len()),
            ("action_high", self.action_high.len()),
            ("action_names", self.action_names.len()),
        ] {
            if len != self.action_size {
                return Err(format!("{what} has {len} entries for action_size {}", self.action_size));
            }
        }
        if !(self.control_hz > 0.0) {
            return Err(format!("control_hz must be positive, got {}", self.control_hz));
        }
        if self.tasks.is_empty() || self.subtasks.is_empty() {
            return Err("an environment needs at least one task and one subtask".into());
        }
        if let Some(n) = self.robot_state_size {
            let boundaries: Vec<usize> = self.observation_slices.iter().map(|s| s.start + s.size).collect();
            if n == 0 || !boundaries.contains(&n) {
                return Err(format!("robot_state_size {n} must end a slice of the observation (slice ends: {boundaries:?})"));
            }
        }
        if self.gripper && self.action_size < 2 {
            return Err(format!("an action with a gripper needs a continuous dimension before it; action_size is {}", self.action_size));
        }
        Ok(())
    }
}

/// The outcome of `reset`, `step` or `set_state`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    pub observation: Vec<f32>,
    pub subtask: String,
    pub decision_point: bool,
    pub unseen: bool,
    pub achieved: Option<String>,
    pub success: bool,
    pub done: bool,
    pub step: usize,
    /// The episode's tasks this state is still consistent with: all of them until the robot
    /// commits to a branch.
    #[serde(default)]
    pub consistent: Vec<String>,
    /// The task failed (an object off the table, ...); unlike `done`, the step limit does not
    /// set it, so a client with its own cap can tell the two apart. Older workers omit it.
    #[serde(default)]
    pub failed: bool,
    /// What the state asks of D_pre, the task's own key (the kitchen's
    /// `{layout}/{food}[@{where the meat lies}]/{phase}`); empty where a task has none.
    #[serde(default)]
    pub situation: String,
    /// The expert's action in this state, when the request asked for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert_action: Option<Vec<f32>>,
    /// The joint positions, from a worker started to send them (`WorkerOptions::with_pose`),
    /// for rendering this state in another worker.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Vec<f64>>,
}
