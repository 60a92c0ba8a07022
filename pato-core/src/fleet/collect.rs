//! `pato-train collect`: one assisted-collection session end to end, written to
//! `<collected>/<method>-r<R>-m<M>-s<S>/`: the recorded `dataset/` (LeRobot layout; successful
//! episodes of the intended task are the demonstrations, the rest are flagged by
//! `success = false` in the episode table), `events.parquet`, `metrics.json` and `session.json`.

use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{Event, EventJournal, EventKind, EventLog, Metrics, Operator, SimulatedOperator, run_session};
use crate::bridge::{Env, EnvSpec, spawn_fleet_like};
use crate::config::{ExperimentConfig, Method};
use crate::data::{DatasetKind, DatasetWriter, RecordingCost};
use super::background_writer::BackgroundWriter;
use crate::train::continuous_actions;
use crate::{Error, agent, files, progress};
use crate::seeds::{self, Stream};

/// What `session.json` records beside the metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionInfo {
    pub experiment: String,
    pub method: Method,
    pub robots: usize,
    pub minutes: f64,
    pub seed: u64,
    pub intended_tasks: Vec<String>,
    /// What the agent ran with (thresholds, ...).
    pub agent: String,
    /// The gate's thresholds in effect, for the methods with one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<crate::assist::InEffect>,
    pub wall_seconds: f64,
    /// Simulated seconds per wall-clock second.
    pub speed: f64,
    pub episodes_recorded: usize,
    /// What the agent learned during the session (ThriftyDAgger++'s Q updates: how many, how
    /// long); absent for agents that do not learn.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning: Option<agent::SessionLearning>,
    /// Auto-tuned thresholds (`[gate] auto_tune`): where the gate's stood at the session's end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuned_thresholds: Option<TunedThresholds>,
    /// The practice session before it, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub practice: Option<PracticeInfo>,
}

/// Where auto-tuned thresholds stood at a session's end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TunedThresholds {
    pub omega: f32,
    pub gamma: f32,
    /// The robot-driven skill boundaries they were tuned over.
    pub boundaries: usize,
}

/// The unscored practice session before a session (`fleet.practice_minutes`): on one robot,
/// with the same operator and method; its events are in `practice_events.parquet`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PracticeInfo {
    pub tasks: Vec<String>,
    pub minutes: f64,
    pub demonstrations: usize,
    /// The situations the operator distrusted when the practice ended (simulated operators).
    #[serde(default)]
    pub distrusted: Vec<String>,
}

/// Runs the practice session `config.fleet` asks for before a session, with `operator`, whose
/// learning carries on into the session; its event log goes to `dir`. None without practice,
/// and for unassisted sessions (no policy to learn about).
fn practise(config: &ExperimentConfig, device: &burn::prelude::Device, operator: &mut dyn Operator, dir: &std::path::Path) -> Result<Option<PracticeInfo>, Error> {
    let f = &config.fleet;
    let Some(minutes) = f.practice_minutes.filter(|_| f.method != crate::config::Method::Unassisted) else { return Ok(None) };
    let mut practice = config.clone();
    let p = &mut practice.fleet;
    p.robots = 1;
    p.minutes = minutes;
    p.seed = seeds::derive(Stream::PracticeSession { fleet_seed: f.seed });
    if !f.practice_tasks.is_empty() {
        p.intended_tasks = f.practice_tasks.clone();
        p.stop_after_demonstrations = Some(f.practice_tasks.len());
        p.retry_failed = true;
    }
    let workers = spawn_fleet_like(&config.simulator("a practice session")?.worker_options(seeds::derive(Stream::SessionWorkers { fleet_seed: p.seed })), 1)?;
    // The agent as loaded: the practice teaches the person, not the policy.
    let (mut agent, _) = agent::build(f.method, &practice, device)?;
    let outcome = run_session(&practice, workers, agent.as_mut(), operator, |_| Ok(()), |_, _| Ok(()))?;
    outcome.log.write(&dir.join("practice_events.parquet"))?;
    operator.begin_session();
    Ok(Some(PracticeInfo { tasks: practice.intended_tasks(), minutes: outcome.seconds / 60.0, demonstrations: outcome.log.count(EventKind::Success), distrusted: operator.learnt() }))
}

pub struct CollectReport {
    pub dir: PathBuf,
    /// Where the recording of a session killed before this one was kept (its `events.jsonl`
    /// and the episodes it finished), with what it held; see [`CollectOptions::keep_interrupted`].
    pub kept_interrupted: Option<(PathBuf, String)>,
    pub info: SessionInfo,
    pub metrics: Metrics,
    pub log: EventLog,
    /// What recording the cameras cost, where the session recorded them.
    pub camera_cost: Option<RecordingCost>,
}

/// The folder a session of `config.fleet` is written to.
pub fn session_dir(config: &ExperimentConfig) -> PathBuf {
    let f = &config.fleet;
    config.collected_dir().join(format!("{}-r{}-m{}-s{}", f.method, f.robots, f.minutes, f.seed))
}

/// What a caller wants from [`collect_with`] beside the metrics.
#[derive(Debug, Clone, Copy)]
pub struct CollectOptions {
    /// A progress bar over simulated time (off when many sessions run at once).
    pub progress: bool,
    /// Record the episodes as a dataset (`dataset/`); the event log is always written.
    pub dataset: bool,
    /// A session killed before this one left its partial folder: keep it beside the session
    /// (`<session>.interrupted`, then `-2`, ...) instead of discarding it. On for sessions a
    /// person ran or started (their time and their demonstrations); off for a sweep's jobs, which
    /// rerun a killed session whole.
    pub keep_interrupted: bool,
    /// The robots' workers send their poses with every transition, for camera views rendered
    /// elsewhere (the console's).
    pub poses: bool,
    /// Record the cameras of `[dataset.cameras]` with the dataset (a console session's), on a
    /// writer thread of its own so the robots never wait for the rendering.
    pub cameras: bool,
}

impl Default for CollectOptions {
    fn default() -> Self {
        Self { progress: true, dataset: true, keep_interrupted: true, poses: false, cameras: false }
    }
}

/// Runs the session `config.fleet` describes.
pub fn collect(config: &ExperimentConfig, device: &burn::prelude::Device) -> Result<CollectReport, Error> {
    collect_with(config, device, CollectOptions::default())
}

/// [`collect`] with options.
pub fn collect_with(config: &ExperimentConfig, device: &burn::prelude::Device, options: CollectOptions) -> Result<CollectReport, Error> {
    collect_into(config, device, options, session_dir(config))
}

/// [`collect_with`] into `dir` (a continual round's `session/`) instead of the config's
/// collected folder.
pub fn collect_into(config: &ExperimentConfig, device: &burn::prelude::Device, options: CollectOptions, dir: PathBuf) -> Result<CollectReport, Error> {
    let f = &config.fleet;
    let seconds = f.minutes * 60.0;
    let bar = if options.progress { progress::bar((seconds / 6.0).round() as u64, "simulated min/10") } else { indicatif::ProgressBar::hidden() };
    bar.set_prefix(f.method.to_string());
    let operator = |spec: &EnvSpec| -> Result<Box<dyn Operator>, Error> {
        let mut op = SimulatedOperator::new(config.operator.clone(), continuous_actions(spec), seeds::derive(Stream::SessionOperatorDraws { fleet_seed: f.seed }));
        if let Some(eef) = spec.slice("eef_pos") {
            op = op.with_end_effector(eef.start..eef.start + eef.size);
        }
        Ok(Box::new(op))
    };
    let report = collect_hooked(config, device, options, dir, operator, SessionHooks::none(), |t| bar.set_position((t / 6.0) as u64));
    bar.finish_and_clear();
    report
}

/// What a caller adds to a session besides its operator (`console --continual`'s background
/// retraining: the agent whose models change, fed every recorded episode).
pub struct SessionHooks<'a> {
    /// Wraps the method's agent once it is loaded.
    pub agent: Box<dyn FnOnce(Box<dyn agent::Agent>) -> Box<dyn agent::Agent> + 'a>,
    /// Sees every episode as it is recorded.
    pub on_episode: Box<dyn FnMut(&crate::data::Episode) + 'a>,
}

impl SessionHooks<'_> {
    /// The method's agent as it is, no one told of the episodes.
    pub fn none() -> Self {
        Self { agent: Box::new(|a| a), on_episode: Box::new(|_| {}) }
    }
}

/// One session with any operator (the simulated one, or a person at the console) into `dir`:
/// `operator` is made once the simulators are up and the agent is loaded (it sees their spec);
/// `hooks` add what the caller needs beyond it; `on_tick` sees the simulated time at every
/// tick. The session loop, the recording and the metrics are the same whoever operates.
pub fn collect_hooked<'a>(
    config: &ExperimentConfig,
    device: &burn::prelude::Device,
    options: CollectOptions,
    dir: PathBuf,
    operator: impl FnOnce(&EnvSpec) -> Result<Box<dyn Operator + 'a>, Error>,
    hooks: SessionHooks<'a>,
    on_tick: impl FnMut(f64),
) -> Result<CollectReport, Error> {
    let SessionHooks { agent: wrap_agent, mut on_episode } = hooks;
    let f = &config.fleet;
    let mut worker_options = config.simulator("a collection session")?.worker_options(seeds::derive(Stream::SessionWorkers { fleet_seed: f.seed }));
    let record_cameras = options.cameras && options.dataset;
    worker_options.with_pose = options.poses || record_cameras;
    let workers = spawn_fleet_like(&worker_options, f.robots)?;
    let spec = workers[0].spec().clone();
    config.check_tasks(&spec.tasks)?;
    config.check_subtasks(&spec.subtasks)?;
    let (agent, description) = agent::build(f.method, config, device)?;
    let mut agent = wrap_agent(agent);

    // Written beside the final folder and moved in place at the end, so an earlier session's
    // results stay whole until this one is complete.
    let partial = dir.with_extension("partial");
    let mut kept_interrupted = None;
    if partial.exists() {
        match options.keep_interrupted.then(|| interrupted_recording(&partial)).flatten() {
            Some(held) => {
                let kept = free_name(&dir, "interrupted");
                files::rename(&partial, &kept)?;
                kept_interrupted = Some((kept, held));
            }
            None => files::remove_dir_all(&partial)?,
        }
    }
    files::create_dir_all(&partial)?;
    let mut journal = EventJournal::create(&partial.join(JOURNAL))?;
    let mut writer = if options.dataset { Some(DatasetWriter::open(&partial.join("dataset"), &spec, DatasetKind::Session, true)?) } else { None };
    let mut background = None;
    if record_cameras && let Some(mut w) = writer.take() {
        if has_cameras(&workers) {
            record_cameras_with(&mut w, config, &worker_options, &spec)?;
            background = Some(BackgroundWriter::start(w));
        } else {
            // A lab's environment may have none to show (Gymnasium's have no named cameras).
            println!("`{}` has no cameras: the session's dataset records the state alone", spec.name);
            writer = Some(w);
        }
    }
    let mut operator = operator(&spec)?;

    let start = Instant::now();
    let practice = practise(config, device, operator.as_mut(), &partial)?;
    let mut on_tick = on_tick;
    let tick = |now: f64, events: &[Event]| -> Result<(), Error> {
        on_tick(now);
        Ok(journal.append(events)?)
    };
    let record = |episode: &crate::data::Episode| {
        on_episode(episode);
        match (&mut writer, &mut background) {
            (Some(w), _) => w.append(episode).map_err(Error::from),
            (None, Some(b)) => b.append(episode),
            (None, None) => Ok(()),
        }
    };
    let outcome = run_session(config, workers, agent.as_mut(), operator.as_mut(), record, tick)?;
    let camera_cost = match background {
        Some(b) => b.finish()?.camera_cost(),
        None => None,
    };
    let wall_seconds = start.elapsed().as_secs_f64();
    let metrics = Metrics::from_log(&outcome.log, outcome.seconds, outcome.robots, spec.control_hz);
    outcome.log.write(&partial.join("events.parquet"))?;
    journal.finish()?;
    let info = SessionInfo {
        experiment: config.name.clone(),
        method: f.method,
        robots: f.robots,
        minutes: outcome.seconds / 60.0,
        seed: f.seed,
        intended_tasks: config.intended_tasks(),
        agent: description.text,
        thresholds: description.thresholds,
        wall_seconds,
        speed: outcome.seconds / wall_seconds.max(1e-9),
        episodes_recorded: outcome.episodes,
        learning: agent.session_learning(),
        tuned_thresholds: agent.tuned_thresholds().map(|(g, boundaries)| TunedThresholds { omega: g.omega, gamma: g.gamma, boundaries }),
        practice,
    };
    files::write_bytes(&partial.join("metrics.json"), pretty(&metrics).as_bytes())?;
    files::write_bytes(&partial.join("session.json"), pretty(&info).as_bytes())?;
    if dir.exists() {
        files::remove_dir_all(&dir)?;
    }
    files::rename(&partial, &dir)?;
    Ok(CollectReport { dir, kept_interrupted, info, metrics, log: outcome.log, camera_cost })
}

fn has_cameras(workers: &[pato_sim_bridge::Worker]) -> bool {
    workers.first().is_some_and(|w| !w.views().cameras.is_empty())
}

/// Gives `writer` the cameras of `[dataset.cameras]`, rendered by a simulator worker of its
/// own with a renderer (installing Mesa's EGL where it is missing, saying so).
pub fn record_cameras_with(writer: &mut DatasetWriter, config: &ExperimentConfig, worker_options: &pato_sim_bridge::WorkerOptions, spec: &EnvSpec) -> Result<(), Error> {
    let cameras = &config.dataset.cameras;
    let problem = |problem: String| Error::Cameras { env: spec.name.clone(), problem };
    let renderer = pato_sim_bridge::system_packages::spawn_renderer(&pato_sim_bridge::WorkerOptions { with_pose: false, ..worker_options.clone() })?
        .ok_or_else(|| problem("the environment has no cameras; set dataset.cameras.console = false (and d_pre) to record none".into()))?;
    let available = &renderer.views().cameras;
    if let Some(missing) = cameras.names.iter().find(|c| !available.contains(c)) {
        return Err(problem(format!("dataset.cameras.names has `{missing}`; the environment's cameras are {}", available.join(", "))));
    }
    if renderer.views().pose_size == 0 {
        return Err(problem("its simulator sends no poses to render frames from".into()));
    }
    writer.record_cameras(&cameras.names, (cameras.width, cameras.height), Box::new(renderer))?;
    Ok(())
}

/// The journal of the session in progress, in its partial folder.
const JOURNAL: &str = "events.jsonl";

/// What a killed session's partial folder holds worth keeping, in words; `None` when it holds
/// nothing recorded (killed before its first tick) or its journal cannot be read.
fn interrupted_recording(partial: &std::path::Path) -> Option<String> {
    let log = EventLog::read_journal(&partial.join(JOURNAL)).ok()?;
    let last = log.events.last()?;
    let episodes = crate::data::Dataset::open(&partial.join("dataset")).map_or(0, |d| d.episodes.len());
    Some(format!("{} events up to {:.0} simulated s, {episodes} finished episodes", log.events.len(), last.time))
}

/// `<dir>.<what>`, or `<dir>.<what>-2`, ... : the first that does not exist.
fn free_name(dir: &std::path::Path, what: &str) -> PathBuf {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    (1..).map(|k| dir.with_file_name(if k == 1 { format!("{name}.{what}") } else { format!("{name}.{what}-{k}") })).find(|p| !p.exists()).expect("a free name")
}

fn pretty(value: &impl Serialize) -> String {
    // NaN (e.g. a ratio without demonstrations) is written as null.
    serde_json::to_string_pretty(value).expect("serialises")
}
