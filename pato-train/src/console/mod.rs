//! `pato-train console`: a person operates the fleet from a browser. The session is the one
//! `pato-train collect` runs (the same runtime, recording, event log and metrics), with the
//! simulated operator replaced by [`ConsoleOperator`], which the page drives over a WebSocket.

pub mod cameras;
mod continual;
pub mod latency;
mod server;
pub mod tune;

use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use pato_core::config::{ExperimentConfig, Method};
use pato_core::fleet::console_protocol::{Hello, ServerMessage, ThresholdLines};
use pato_core::fleet::{CollectOptions, CollectReport, ConsoleOperator, ConsoleSettings, Operator, SessionHooks, collect_hooked};

use crate::stages;

/// The console's command-line settings.
#[derive(Debug, Clone)]
pub struct ConsoleArgs {
    pub config: PathBuf,
    pub session: stages::SessionFlags,
    pub port: u16,
    pub bind: IpAddr,
    pub teleop_scale: f32,
    /// Retrain in the background as the session goes (`--continual`).
    pub continual: bool,
}

/// Set by Ctrl-C during a console session: the session ends and is written.
static STOP: AtomicBool = AtomicBool::new(false);

/// The first free `console-<method>-r<R>-<n>` folder: a person's sessions are never overwritten.
pub fn console_dir(config: &ExperimentConfig) -> PathBuf {
    let f = &config.fleet;
    let root = config.collected_dir();
    (0..).map(|n| root.join(format!("console-{}-r{}-{n}", f.method, f.robots))).find(|d| !d.exists() && !d.with_extension("partial").exists()).expect("a free folder name")
}

/// The thresholds the method's gate runs with, if it has the two of PATO.
fn thresholds(config: &ExperimentConfig, method: Method) -> Option<ThresholdLines> {
    let th = match method {
        Method::Pato => pato_core::assist::Thresholds::load(config).ok()?,
        Method::PatoFlat => pato_core::assist::Thresholds::load_method(config, Method::PatoFlat).ok()?,
        _ => return None,
    };
    Some(ThresholdLines { omega: th.omega, gamma: th.gamma })
}

pub fn run(args: &ConsoleArgs) -> Result<CollectReport> {
    let mut config = stages::load(&args.config)?;
    stages::SessionOverrides { session: args.session, seed: None }.apply(&mut config)?;
    // A person practises on their own; the config's practice is the simulated operator's.
    config.fleet.practice_minutes = None;
    config.fleet.practice_tasks.clear();
    if !(args.teleop_scale.is_finite() && args.teleop_scale > 0.0 && args.teleop_scale <= 1.0) {
        return Err(crate::exit_code::bad_input(format!("--teleop-scale must be in (0, 1], got {}", args.teleop_scale)));
    }
    let device = stages::device(config.train.backend);
    let dir = console_dir(&config);
    let retrainer = if args.continual { Some(continual::Retrainer::start(&config, &dir)?) } else { None };

    let (inputs, received) = std::sync::mpsc::channel();
    let server = server::Server::start(SocketAddr::new(args.bind, args.port), inputs)?;
    let host = if args.bind.is_unspecified() { "127.0.0.1".to_string() } else { args.bind.to_string() };
    println!("console: {} (the session starts when the page connects; Ctrl-C or the page's End button ends it)", server.access.url(&host));
    if !args.bind.is_loopback() {
        println!("console: served on {} to every machine that can reach it; the token in the address above is its password", server.address);
    }
    crate::interrupt::stop_instead(&STOP);

    // The camera views: a renderer of its own, fed the robots' poses.
    let env_config = config.simulator("the console's camera views")?;
    let pages = server.hub.clone();
    let mut feed = cameras::CameraFeed::start(&env_config.worker_options(config.fleet.seed), move |m| pages.publish(Arc::from(m.to_json())))?;
    let has_views = feed.is_some();
    match &feed {
        Some(f) => println!("console: camera views {} ({}x{} at up to {} frames/s for the selected robot)", f.cameras().join(", "), cameras::LARGE_SIDE, cameras::LARGE_SIDE, cameras::LARGE_HZ),
        None => println!("console: the `{}` environment has no cameras; the page shows the schematic only", env_config.name),
    }

    let f = &config.fleet;
    let (method, robots, minutes) = (f.method, f.robots, f.minutes);
    let hello = Hello {
        experiment: config.name.clone(),
        environment: config.env_name().to_string(),
        method: method.to_string(),
        robots,
        control_hz: 0.0,
        accepts_handback: method != Method::Unassisted,
        thresholds: thresholds(&config, method),
        objects: vec![],
        subtasks: vec![],
        max_step: [0.0; 3],
        cameras: feed.as_ref().map_or_else(Vec::new, |f| f.cameras().to_vec()),
        workspace: feed.as_ref().and_then(|f| f.views().workspace),
        fixtures: feed.as_ref().map_or_else(Vec::new, |f| f.views().fixtures.clone()),
        session_seconds: minutes * 60.0,
    };
    let settings = ConsoleSettings { teleop_scale: args.teleop_scale, real_time: true, wait_for_page: true, seed: f.seed, stop: Some(&STOP) };
    let hub = server.hub.clone();
    let operator = move |spec: &pato_core::bridge::EnvSpec| -> Result<Box<dyn Operator>, pato_core::Error> {
        let hello = Hello { control_hz: spec.control_hz, ..hello };
        let pages = hub.clone();
        let mut op = ConsoleOperator::new(spec, hello, settings, received, move |m: ServerMessage| pages.publish(Arc::from(m.to_json())));
        if let Some(feed) = feed.take() {
            op = op.on_poses(move |p| feed.update(p));
        }
        hub.set_hello(Arc::from(ServerMessage::Hello(op.hello().clone()).to_json()));
        println!("console: {robots} robot(s) ready under {method}; waiting for the page");
        Ok(Box::new(op))
    };
    // A person's demonstrations cannot be recorded again: their camera frames go with them.
    let cameras = config.dataset.cameras.console;
    if cameras && has_views {
        let c = &config.dataset.cameras;
        println!("console: recording cameras {} at {}x{} with the session's dataset (dataset.cameras.console = false records none)", c.names.join(", "), c.width, c.height);
    }
    let options = CollectOptions { progress: false, dataset: true, keep_interrupted: true, poses: true, cameras };
    let (hooks, mut on_tick) = match &retrainer {
        Some(r) => r.hooks(),
        None => (SessionHooks::none(), Box::new(|_| {}) as Box<dyn FnMut(f64)>),
    };
    let report = collect_hooked(&config, &device, options, dir, operator, hooks, |t| on_tick(t)).with_context(|| format!("the console session with `{method}`, {robots} robot(s)"));
    drop(on_tick);
    let summary = match &report {
        Ok(r) => format!("{} demonstrations, {} side-task items; written to {}", r.metrics.demonstrations, r.metrics.side_tasks, r.dir.display()),
        Err(e) => format!("the session failed: {e:#}"),
    };
    server.hub.publish(Arc::from(ServerMessage::Ended { summary }.to_json()));
    // The pages get the last word before the process ends.
    std::thread::sleep(std::time::Duration::from_millis(300));
    // After the pages heard the end: they close once the session's inputs are gone.
    if let Some(r) = retrainer {
        r.finish();
    }
    let report = report?;
    let i = &report.info;
    if let Some((kept, held)) = &report.kept_interrupted {
        println!("console: the session killed before this one is kept in {} ({held})", kept.display());
    }
    println!("console: {} with {} robot(s), {:.1} min -> {}", i.method, i.robots, i.minutes, report.dir.display());
    if let Some(cost) = report.camera_cost {
        let (render, encode, all) = cost.per_frame_ms();
        println!("console: recorded {} camera frames: {render:.1} ms to render and {encode:.1} ms to encode each, {all:.1} ms with everything around them", cost.frames);
    }
    println!("{}", report.metrics);
    Ok(report)
}
