//! One simulator worker process and the JSON Lines conversation with it.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::env::{Env, EnvState};
use crate::line_reader::{LineReader, ReadOutcome};
use crate::protocol::{EnvSpec, ExpertQuery, PROTOCOL_VERSION, Request, Response, Transition, Video, Views};
use crate::{BridgeError, python_env};

/// Lines of the worker's stderr kept for error messages.
const STDERR_TAIL_LINES: usize = 40;

/// How to start a worker.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Registered environment name, e.g. `blocks`; with a `factory`, only the name logs give it.
    pub env: String,
    /// `package.module:callable` that builds the environment (see `pato_sim.registry` for the
    /// interface), with its keyword arguments as a JSON object; `None` for a registered one.
    pub factory: Option<(String, String)>,
    /// Seed of the worker's own random stream (used when `reset` gets no seed).
    pub seed: u64,
    /// Longest wait for the handshake, which imports MuJoCo and compiles the model.
    pub startup_timeout: Duration,
    /// Longest wait for any other answer: [`DEFAULT_TIMEOUT`], or `$PATO_WORKER_TIMEOUT` seconds.
    /// A worker that does not answer in time is killed and the error names the request.
    pub timeout: Duration,
    /// Every transition also carries the joint positions (`Transition::pose`), so another
    /// worker can render this one's state.
    pub with_pose: bool,
    /// The worker gets an OpenGL backend for `render` (`MUJOCO_GL=egl`, unless the caller set
    /// another); without one it refuses to render. Off for simulation, which never renders.
    pub renderer: bool,
}

/// The longest wait for an answer after the handshake. One step or reset takes milliseconds; a
/// worker silent this long is hung (a deadlock, a stuck solver), not slow.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30);

/// `$PATO_WORKER_TIMEOUT` (seconds, e.g. `5` or `0.5`) when set, else [`DEFAULT_TIMEOUT`]; a value
/// that is not a positive number is reported and the default used.
fn answer_timeout() -> Duration {
    let Ok(value) = std::env::var("PATO_WORKER_TIMEOUT") else { return DEFAULT_TIMEOUT };
    match value.trim().parse::<f64>() {
        Ok(seconds) if seconds.is_finite() && seconds > 0.0 => Duration::from_secs_f64(seconds),
        _ => {
            eprintln!("warning: PATO_WORKER_TIMEOUT={value:?} is not a positive number of seconds; using {DEFAULT_TIMEOUT:?}");
            DEFAULT_TIMEOUT
        }
    }
}

impl WorkerOptions {
    pub fn new(env: impl Into<String>, seed: u64) -> Self {
        Self {
            env: env.into(),
            factory: None,
            seed,
            startup_timeout: Duration::from_secs(120),
            timeout: answer_timeout(),
            with_pose: false,
            renderer: false,
        }
    }

    /// See [`WorkerOptions::with_pose`].
    pub fn sending_poses(mut self) -> Self {
        self.with_pose = true;
        self
    }

    /// See [`WorkerOptions::renderer`].
    pub fn rendering(mut self) -> Self {
        self.renderer = true;
        self
    }

    /// The environment built by `factory` (`package.module:callable`), called with these keyword
    /// arguments (`options_json`, a JSON object) and the seed.
    pub fn with_factory(mut self, factory: impl Into<String>, options_json: impl Into<String>) -> Self {
        self.factory = Some((factory.into(), options_json.into()));
        self
    }
}

/// Camera views a worker rendered: JPEG images in base64, as they crossed the bridge (the
/// console passes them on to its pages as they are), and the worker's time for them.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    pub jpeg_base64: Vec<String>,
    pub seconds: f64,
}

/// A running `python -m pato_sim.worker`. Killed when dropped, so it never outlives its owner;
/// if the owner dies without dropping it, the worker sees its stdin close and exits.
pub struct Worker {
    env: String,
    child: Child,
    stdin: Option<ChildStdin>,
    lines: LineReader,
    stderr: Arc<Mutex<VecDeque<String>>>,
    stderr_reader: Option<JoinHandle<()>>,
    spec: EnvSpec,
    views: Views,
    timeout: Duration,
    /// Set once the worker has failed; every later call reports the same cause.
    failed: Option<String>,
    /// A request sent with `send_step` whose answer `receive` has not read yet:
    /// (kind, whether it asked for the expert's action).
    pending: Option<(&'static str, bool)>,
    /// The step count of the last transition answered: a step's answer must carry the next one,
    /// or it answers another request (a stale or crossed reply). `None` until the first.
    episode_step: Option<usize>,
}

impl Worker {
    /// Starts a worker with the project's Python and performs the handshake.
    pub fn spawn(options: &WorkerOptions) -> Result<Self, BridgeError> {
        let mut cmd = python_env::python_command()?;
        cmd.args(["-m", "pato_sim.worker", "--env", &options.env, "--seed", &options.seed.to_string()]);
        if let Some((factory, json)) = &options.factory {
            cmd.args(["--factory", factory, "--options", json]);
        }
        if options.with_pose {
            cmd.arg("--with-pose");
        }
        if options.renderer && std::env::var("MUJOCO_GL").ok().is_none_or(|gl| gl.is_empty() || gl == "disable") {
            cmd.env("MUJOCO_GL", "egl");
        }
        Self::spawn_command(cmd, options)
    }

    /// Starts `cmd` as a worker (any program that speaks the protocol) and performs the handshake.
    pub fn spawn_command(mut cmd: Command, options: &WorkerOptions) -> Result<Self, BridgeError> {
        let command = format!("{cmd:?}");
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|source| BridgeError::Spawn { command, source })?;
        let stdout = child.stdout.take().expect("stdout is piped");
        let stderr_pipe = child.stderr.take().expect("stderr is piped");

        let lines = LineReader::new(stdout);
        let stderr = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_TAIL_LINES)));
        let tail = Arc::clone(&stderr);
        let echo = std::env::var_os("PATO_WORKER_STDERR").is_some();
        let stderr_reader = std::thread::spawn(move || {
            for line in BufReader::new(stderr_pipe).lines().map_while(Result::ok) {
                if echo {
                    eprintln!("[worker] {line}");
                }
                let mut tail = tail.lock().unwrap();
                if tail.len() == STDERR_TAIL_LINES {
                    tail.pop_front();
                }
                tail.push_back(line);
            }
        });

        let mut worker = Worker {
            env: options.env.clone(),
            child,
            stdin: None,
            lines,
            stderr,
            stderr_reader: Some(stderr_reader),
            spec: placeholder_spec(),
            views: Default::default(),
            timeout: options.startup_timeout,
            failed: None,
            pending: None,
            episode_step: None,
        };
        worker.stdin = worker.child.stdin.take();
        match worker.request(&Request::Hello { protocol: PROTOCOL_VERSION })? {
            Response::Hello { protocol, spec, views } => {
                if protocol != PROTOCOL_VERSION {
                    return Err(worker.protocol_error("hello", format!("worker speaks protocol {protocol}, this client {PROTOCOL_VERSION}"), String::new()));
                }
                if let Err(detail) = spec.validate() {
                    return Err(worker.protocol_error("hello", format!("invalid spec: {detail}"), String::new()));
                }
                worker.spec = spec;
                worker.views = views;
            }
            other => return Err(worker.unexpected("hello", &other)),
        }
        worker.timeout = options.timeout;
        Ok(worker)
    }

    /// Sets the longest wait for an answer from now on.
    pub fn set_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// Its cameras and pose size.
    pub fn views(&self) -> &Views {
        &self.views
    }

    /// The worker's process id (for tests that kill it).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Sends one request and waits for its answer. An `error` answer becomes `Refused`; the
    /// worker stays usable. Any other failure marks the worker dead.
    pub fn request(&mut self, request: &Request<'_>) -> Result<Response, BridgeError> {
        self.send(request)?;
        self.receive_response(request.kind())
    }

    /// Sends a `step` without waiting, so that several workers simulate at once; `receive`
    /// reads its answer. One request may be in flight per worker.
    pub fn send_step(&mut self, action: &[f32], expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
        self.check_action(action)?;
        self.send(&Request::Step { action, expert })?;
        self.pending = Some(("step", expert.is_some()));
        Ok(())
    }

    /// Sends a `reset` without waiting (see `send_step`).
    pub fn send_reset(&mut self, seed: Option<u64>, task: Option<&str>, perturb: bool, expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
        self.send(&Request::Reset { seed, task, perturb, expert })?;
        self.pending = Some(("reset", expert.is_some()));
        Ok(())
    }

    /// JPEG images of `cameras` (base64, in order), of this worker's state or of `pose`.
    pub fn render(&mut self, cameras: &[String], width: u32, height: u32, pose: Option<&[f64]>) -> Result<Frames, BridgeError> {
        match self.request(&Request::Render { cameras, width, height, pose })? {
            Response::Frames { frames, seconds } if frames.len() == cameras.len() => Ok(Frames { jpeg_base64: frames, seconds }),
            Response::Frames { frames, .. } => Err(self.protocol_error("render", format!("{} frames for {} cameras", frames.len(), cameras.len()), String::new())),
            other => Err(self.unexpected("render", &other)),
        }
    }

    /// Renders `camera` at each of `poses` and writes the frames as a video at `path` (an
    /// absolute `.mp4` path): see `Request::EncodeVideo`. The wait for the answer grows with the
    /// frames (a frame takes tens of milliseconds with a software renderer), never below the
    /// worker's timeout.
    pub fn encode_video(&mut self, camera: &str, (width, height): (u32, u32), fps: f64, poses: &[&[f64]], path: &Path) -> Result<Video, BridgeError> {
        let path = path.to_str().ok_or_else(|| self.protocol_error("encode_video", format!("the path {} is not UTF-8", path.display()), String::new()))?;
        let before = self.timeout;
        self.timeout = before.max(Duration::from_millis(250) * poses.len() as u32);
        let answer = self.request(&Request::EncodeVideo { camera, width, height, fps, poses, path });
        self.timeout = before;
        match answer? {
            Response::Video(video) if video.frames == poses.len() => Ok(video),
            Response::Video(video) => Err(self.protocol_error("encode_video", format!("{} frames written for {} poses", video.frames, poses.len()), String::new())),
            other => Err(self.unexpected("encode_video", &other)),
        }
    }

    /// The transition answering the request sent last with `send_step` or `send_reset`.
    pub fn receive(&mut self) -> Result<Transition, BridgeError> {
        let (kind, expert) = self.pending.take().expect("receive follows send_step or send_reset");
        let response = self.receive_response(kind)?;
        self.transition(kind, response, expert)
    }

    fn send(&mut self, request: &Request<'_>) -> Result<(), BridgeError> {
        assert!(self.pending.is_none(), "a request is already in flight on this worker");
        let kind = request.kind();
        if let Some(cause) = &self.failed {
            return Err(BridgeError::WorkerExited {
                env: self.env.clone(),
                request: kind.into(),
                status: format!("already failed: {cause}"),
                stderr: self.stderr_tail(),
            });
        }
        let mut line = serde_json::to_string(request).expect("requests serialise");
        line.push('\n');
        let written = match self.stdin.as_mut() {
            Some(stdin) => stdin.write_all(line.as_bytes()).and_then(|()| stdin.flush()),
            None => Err(std::io::Error::new(std::io::ErrorKind::BrokenPipe, "stdin closed")),
        };
        if written.is_err() {
            return Err(self.exited(kind));
        }
        Ok(())
    }

    fn receive_response(&mut self, kind: &'static str) -> Result<Response, BridgeError> {
        let answer = match self.lines.read_line(self.timeout) {
            Ok(ReadOutcome::Line(answer)) => answer,
            Ok(ReadOutcome::Eof { unfinished: 0 }) => return Err(self.exited(kind)),
            Ok(ReadOutcome::Eof { unfinished }) => {
                let mut err = self.exited(kind);
                if let BridgeError::WorkerExited { status, .. } = &mut err {
                    status.push_str(&format!(", partway through its answer ({unfinished} bytes of it, no end of line)"));
                }
                return Err(err);
            }
            Ok(ReadOutcome::TimedOut) => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                self.failed = Some(format!("no answer within {:?}", self.timeout));
                return Err(BridgeError::Timeout {
                    env: self.env.clone(),
                    request: kind.into(),
                    timeout: self.timeout,
                    stderr: self.stderr_tail_after_exit(),
                });
            }
            Err(e) => {
                self.failed = Some(e.to_string());
                return Err(BridgeError::Io { env: self.env.clone(), source: e });
            }
        };
        match serde_json::from_str::<Response>(&answer) {
            Ok(Response::Error { message }) => Err(BridgeError::Refused { env: self.env.clone(), request: kind.into(), message }),
            Ok(response) => Ok(response),
            Err(e) => Err(self.protocol_error(kind, e.to_string(), answer)),
        }
    }

    fn exited(&mut self, kind: &str) -> BridgeError {
        let status = match self.child.wait() {
            Ok(status) => status.to_string(),
            Err(e) => format!("unknown status: {e}"),
        };
        self.failed = Some(format!("exited ({status})"));
        BridgeError::WorkerExited {
            env: self.env.clone(),
            request: kind.into(),
            status,
            stderr: self.stderr_tail_after_exit(),
        }
    }

    fn protocol_error(&mut self, kind: &str, detail: String, mut line: String) -> BridgeError {
        // After a protocol violation nothing the worker says can be trusted: stop it.
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.failed = Some(format!("protocol violation: {detail}"));
        if line.len() > 300 {
            line.truncate(300);
            line.push_str("...");
        }
        BridgeError::Protocol { env: self.env.clone(), request: kind.into(), detail, line }
    }

    fn unexpected(&mut self, kind: &str, got: &Response) -> BridgeError {
        self.protocol_error(kind, format!("expected an answer to `{kind}`, got `{}`", got.kind()), String::new())
    }

    fn stderr_tail(&self) -> String {
        self.stderr.lock().unwrap().iter().cloned().collect::<Vec<_>>().join("\n")
    }

    /// The stderr tail once the process is gone, after the reader has drained the pipe.
    fn stderr_tail_after_exit(&mut self) -> String {
        if let Some(reader) = self.stderr_reader.take() {
            let _ = reader.join();
        }
        self.stderr_tail()
    }

    fn transition(&mut self, kind: &str, response: Response, expert: bool) -> Result<Transition, BridgeError> {
        match response {
            Response::Transition(t) => {
                let wrong_expert = match (&t.expert_action, expert) {
                    (Some(a), true) if a.len() == self.spec.action_size => None,
                    (None, false) => None,
                    (Some(a), true) => Some(format!("the expert's action has {} values, the spec says {}", a.len(), self.spec.action_size)),
                    (Some(a), false) => Some(format!("an expert action {a:?} nobody asked for")),
                    (None, true) => Some("no expert action, though the request asked for one".to_string()),
                };
                if let Some(detail) = wrong_expert {
                    return Err(self.protocol_error(kind, detail, String::new()));
                }
                if let Some(pose) = &t.pose
                    && (pose.len() != self.views.pose_size || pose.iter().any(|v| !v.is_finite()))
                {
                    let detail = format!("a pose of {} values (finite: {}), the worker said {}", pose.len(), pose.iter().all(|v| v.is_finite()), self.views.pose_size);
                    return Err(self.protocol_error(kind, detail, String::new()));
                }
                if t.observation.len() != self.spec.observation_size {
                    let detail = format!("observation has {} values, the spec says {}", t.observation.len(), self.spec.observation_size);
                    return Err(self.protocol_error(kind, detail, String::new()));
                }
                if let Some((i, v)) = t.observation.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                    let detail = format!("observation[{i}] (`{}`) is {v}", self.spec.observation_names[i]);
                    return Err(BridgeError::NonFinite { env: self.env.clone(), request: kind.into(), step: Some(t.step), detail });
                }
                if let Some((i, v)) = t.expert_action.iter().flatten().enumerate().find(|(_, v)| !v.is_finite()) {
                    let detail = format!("the expert's action[{i}] (`{}`) is {v}", self.spec.action_names[i]);
                    return Err(BridgeError::NonFinite { env: self.env.clone(), request: kind.into(), step: Some(t.step), detail });
                }
                if self.spec.subtask_index(&t.subtask).is_none() {
                    let detail = format!("unknown subtask `{}` (the spec's: {})", t.subtask, self.spec.subtasks.join(", "));
                    return Err(self.protocol_error(kind, detail, String::new()));
                }
                if let (Some(last), "step") = (self.episode_step, kind)
                    && t.step != last + 1
                {
                    let detail = format!("the answer is for step {} of the episode, the request was for step {}: an answer to another request", t.step, last + 1);
                    return Err(self.protocol_error(kind, detail, String::new()));
                }
                self.episode_step = Some(t.step);
                Ok(t)
            }
            other => Err(self.unexpected(kind, &other)),
        }
    }

    fn check_action(&self, action: &[f32]) -> Result<(), BridgeError> {
        let invalid = |reason: String| BridgeError::InvalidAction { env: self.env.clone(), reason };
        if action.len() != self.spec.action_size {
            return Err(invalid(format!("{} values, the environment takes {}", action.len(), self.spec.action_size)));
        }
        if let Some((i, v)) = action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(invalid(format!("{} (`{}`) is {v}", i, self.spec.action_names[i])));
        }
        Ok(())
    }
}

impl crate::PipelinedEnv for Worker {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn send_step(&mut self, action: &[f32], expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
        Worker::send_step(self, action, expert)
    }

    fn send_reset(&mut self, seed: Option<u64>, task: Option<&str>, perturb: bool, expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError> {
        Worker::send_reset(self, seed, task, perturb, expert)
    }

    fn receive(&mut self) -> Result<Transition, BridgeError> {
        Worker::receive(self)
    }

    fn expert_action(&mut self, task: &str, noise: f32) -> Result<Vec<f32>, BridgeError> {
        Env::expert_action(self, task, noise)
    }
}

impl Env for Worker {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset_with(&mut self, seed: Option<u64>, task: Option<&str>, perturb: bool, expert: Option<ExpertQuery<'_>>) -> Result<Transition, BridgeError> {
        let response = self.request(&Request::Reset { seed, task, perturb, expert })?;
        self.transition("reset", response, expert.is_some())
    }

    fn step_with(&mut self, action: &[f32], expert: Option<ExpertQuery<'_>>) -> Result<Transition, BridgeError> {
        self.check_action(action)?;
        let response = self.request(&Request::Step { action, expert })?;
        self.transition("step", response, expert.is_some())
    }

    fn expert_action(&mut self, task: &str, noise: f32) -> Result<Vec<f32>, BridgeError> {
        match self.request(&Request::ExpertAction { task, noise })? {
            Response::Action { action } if action.len() == self.spec.action_size => match action.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                // `action` answers carry no step.
                Some((i, v)) => Err(BridgeError::NonFinite { env: self.env.clone(), request: "expert_action".into(), step: None, detail: format!("action[{i}] (`{}`) is {v}", self.spec.action_names[i]) }),
                None => Ok(action),
            },
            Response::Action { action } => {
                let detail = format!("expert action has {} values, the spec says {}", action.len(), self.spec.action_size);
                Err(self.protocol_error("expert_action", detail, String::new()))
            }
            other => Err(self.unexpected("expert_action", &other)),
        }
    }

    fn get_state(&mut self) -> Result<EnvState, BridgeError> {
        match self.request(&Request::GetState)? {
            Response::State { state } => Ok(EnvState(state)),
            other => Err(self.unexpected("get_state", &other)),
        }
    }

    fn set_state(&mut self, state: &EnvState) -> Result<Transition, BridgeError> {
        let response = self.request(&Request::SetState { state: &state.0 })?;
        self.transition("set_state", response, false)
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        if self.failed.is_none() {
            if let Some(mut stdin) = self.stdin.take() {
                let _ = stdin.write_all(b"{\"type\":\"close\"}\n");
            }
            // Give a polite close a moment before making sure.
            for _ in 0..20 {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn placeholder_spec() -> EnvSpec {
    EnvSpec {
        name: String::new(),
        observation_size: 0,
        observation_slices: vec![],
        observation_names: vec![],
        action_size: 0,
        action_low: vec![],
        action_high: vec![],
        action_names: vec![],
        control_hz: 0.0,
        max_episode_steps: 0,
        tasks: vec![],
        subtasks: vec![],
        default_expert_noise: 0.0,
        robot_state_size: None,
        gripper: true,
    }
}
