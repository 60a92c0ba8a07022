//! `pato-train bench ...`: speed figures as ratios against a reference measured in the same run;
//! the benches themselves by what they time, in `simulator`, `models` and `fleet`.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use pato_core::config::Backend;
use pato_sim_bridge::{Env, ExpertQuery, Worker, WorkerOptions, python_env};

mod fleet;
mod models;
mod retrain;
mod simulator;
mod soak;

use fleet::{fleet_bench, q_update_bench};
use models::{gate_bench, products_bench, train_bench};
use simulator::{bridge, expert_bench};
use soak::soak_bench;
use retrain::retrain_bench;
pub(crate) use soak::family_rss_mib;

/// The agent as built, with every `decide` call's wall time and batch size, and whether
/// `marker` was set then (`bench retrain`: a retraining in flight).
pub(crate) struct Timed {
    inner: Box<dyn pato_core::agent::Agent>,
    marker: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    pub calls: Vec<TimedCall>,
}

pub(crate) struct TimedCall {
    pub seconds: f64,
    pub robots: usize,
    pub marked: bool,
}

impl Timed {
    pub fn new(inner: Box<dyn pato_core::agent::Agent>, marker: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>) -> Self {
        Self { inner, marker, calls: vec![] }
    }
}

impl pato_core::agent::Agent for Timed {
    fn method(&self) -> pato_core::config::Method {
        self.inner.method()
    }
    fn restart(&mut self, robot: usize) {
        self.inner.restart(robot)
    }
    fn resume(&mut self, robot: usize, observation: &[f32]) -> bool {
        self.inner.resume(robot, observation)
    }
    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<pato_core::agent::AgentDecision> {
        let start = Instant::now();
        let out = self.inner.decide(robots);
        let marked = self.marker.as_ref().is_some_and(|m| m.load(std::sync::atomic::Ordering::Relaxed));
        self.calls.push(TimedCall { seconds: start.elapsed().as_secs_f64(), robots: robots.len(), marked });
        out
    }
    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<pato_core::agent::HandbackCheck>> {
        self.inner.check_handbacks(robots)
    }
    fn takes_back(&mut self, robot: usize, observation: &[f32], operator_action: &[f32]) -> Option<bool> {
        self.inner.takes_back(robot, observation, operator_action)
    }
    fn robot_gated_handback(&self) -> bool {
        self.inner.robot_gated_handback()
    }
    fn accepts_handback(&self) -> bool {
        self.inner.accepts_handback()
    }
    fn episode_ended(&mut self, robot: usize, episode: &pato_core::data::Episode) -> Result<(), pato_core::Error> {
        self.inner.episode_ended(robot, episode)
    }
    fn session_learning(&self) -> Option<pato_core::agent::SessionLearning> {
        self.inner.session_learning()
    }
    fn tuned_thresholds(&self) -> Option<(pato_core::assist::Gate, usize)> {
        self.inner.tuned_thresholds()
    }
}

#[derive(Subcommand)]
pub enum Bench {
    /// Control steps per second through the bridge vs. the same environment stepped in-process in
    /// Python: a built-in environment by name, or a config's `[env]` (a factory's too).
    Bridge {
        #[arg(long, default_value = "blocks", conflicts_with = "config")]
        env: String,
        /// The experiment whose `[env]` to measure (overrides `--env`).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        #[arg(long, default_value_t = 3000)]
        steps: usize,
    },
    /// Training-step times of the models (the skill ensemble at blocks and kitchen sizes) and
    /// inference times, with FLOPs and achieved GFLOP/s next to a large matrix product measured
    /// in the same run, and the peak RSS, on each backend.
    Train {
        /// `flex`, `ndarray` or `both`.
        #[arg(long, default_value = "both")]
        backend: String,
        /// Timed repetitions per figure.
        #[arg(long, default_value_t = 30)]
        reps: usize,
    },
    /// Latency of full gate decisions (N subgoals + K plans + both signals) for 1, 4, 16 and 64
    /// robots in one batch, with the trained policy of a config.
    Gate {
        #[arg(long, default_value = "experiments/blocks.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value_t = 30)]
        reps: usize,
    },
    /// A continual round's warm retraining (`[continual] warm_steps`, then the calibration)
    /// alone and while the fleet's session keeps collecting: its wall time beside the round's,
    /// and the gate's latency during it beside without.
    Retrain {
        #[arg(long, default_value = "experiments/blocks.toml")]
        config: std::path::PathBuf,
    },
    /// The scripted expert's success rate per task, noise-free and at the default noise, through
    /// the bridge (the full-count check; the test suite runs fewer seeds).
    Expert {
        #[arg(long, default_value = "kitchen")]
        env: String,
        #[arg(long, default_value_t = 100)]
        seeds: u64,
    },
    /// ThriftyDAgger++'s between-episode Q update at a config's sizes (`[model.q]`,
    /// `thriftydagger.q_update_steps`) on synthetic rows, against one Q training step, the
    /// prepared training's full schedule and the scene's reset time, measured in the same run.
    QUpdate {
        #[arg(long, default_value = "experiments/kitchen.toml")]
        config: std::path::PathBuf,
        /// The environment's observation and action sizes (kitchen: 21 and 4).
        #[arg(long, default_value_t = 21)]
        observation_size: usize,
        #[arg(long, default_value_t = 4)]
        action_size: usize,
        /// Timed updates.
        #[arg(long, default_value_t = 3)]
        reps: usize,
    },
    /// Simulated minutes per wall-clock second of collection sessions with one operator, for
    /// several fleet sizes, against real time and against the one-robot cost per robot.
    Fleet {
        #[arg(long, default_value = "experiments/blocks.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value = "pato")]
        method: pato_core::config::Method,
        /// Fleet sizes, comma-separated.
        #[arg(long, default_value = "1,4,16,64", value_delimiter = ',')]
        robots: Vec<usize>,
        /// Simulated minutes per session.
        #[arg(long, default_value_t = 4.0)]
        minutes: f64,
    },
    /// A large fleet for a long simulated time with the simulated operator: memory at the start
    /// and the end (this process and its workers), the gate's p99 decide latency, and the
    /// session's events against those its journal and Parquet log hold.
    Soak {
        #[arg(long, default_value = "experiments/blocks.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value = "pato")]
        method: pato_core::config::Method,
        /// Robots of the fleet half (0: skip it).
        #[arg(long, default_value_t = 64)]
        robots: usize,
        /// Simulated minutes.
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// Then the console: this many pages connected to a real-time session (0: skip it).
        #[arg(long, default_value_t = 4)]
        pages: usize,
        /// Wall minutes the pages stay connected.
        #[arg(long, default_value_t = 10.0)]
        console_minutes: f64,
    },
    /// The web console's latency: state messages' interval and a command's round trip to the
    /// robots' next step, as a page sees them, in a real-time unassisted session.
    Console {
        #[arg(long, default_value = "experiments/blocks.toml")]
        config: std::path::PathBuf,
        /// Fleet sizes, one session each (e.g. `1,4`).
        #[arg(long, value_delimiter = ',', default_values_t = [1, 4])]
        robots: Vec<usize>,
        /// Seconds measured after the first state arrives (a key press every 3 s).
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
    },
}

pub fn run(which: Bench) -> Result<()> {
    match which {
        Bench::Bridge { env, config, steps } => {
            let env_config = match config {
                Some(path) => crate::stages::load(&path)?.simulator("bench bridge").with_context(|| format!("reading {}", path.display()))?.clone(),
                None => pato_core::config::EnvConfig { name: env, factory: None, options: None },
            };
            bridge(&env_config, steps)
        }
        Bench::Gate { config, reps } => gate_bench(&config, reps),
        Bench::Retrain { config } => retrain_bench(&config),
        Bench::Expert { env, seeds } => expert_bench(&env, seeds),
        Bench::Fleet { config, method, robots, minutes } => fleet_bench(&config, method, &robots, minutes),
        Bench::Soak { config, method, robots, minutes, pages, console_minutes } => {
            if robots > 0 {
                soak_bench(&config, method, robots, minutes)?;
            }
            if pages > 0 {
                crate::console::latency::soak(&config, 4, pages, console_minutes * 60.0)?;
            }
            Ok(())
        }
        Bench::Console { config, robots, seconds } => crate::console::latency::bench(&config, &robots, seconds),
        Bench::QUpdate { config, observation_size, action_size, reps } => q_update_bench(&config, observation_size, action_size, reps),
        Bench::Train { backend, reps } => {
            let backends: Vec<Backend> = match backend.as_str() {
                "flex" => vec![Backend::Flex],
                "ndarray" => vec![Backend::Ndarray],
                "both" => vec![Backend::Flex, Backend::Ndarray],
                other => return Err(crate::exit_code::bad_input(format!("unknown backend `{other}` (flex, ndarray or both)"))),
            };
            products_bench(reps);
            for b in backends {
                train_bench(b, reps);
            }
            Ok(())
        }
    }
}

/// Mean seconds per call of `f` over `reps` calls after `warmup` calls.
fn time_it(warmup: usize, reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let start = Instant::now();
    for _ in 0..reps {
        f();
    }
    start.elapsed().as_secs_f64() / reps as f64
}

/// GFLOP/s of a large square matrix product on `device`: the reference rate of the run.
pub fn matmul_reference(device: &burn::prelude::Device) -> f64 {
    use burn::prelude::*;
    use burn::tensor::Distribution;
    let n = 1024;
    let a = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), device);
    let b = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), device);
    let secs = time_it(2, 8, || {
        let _: f32 = a.clone().matmul(b.clone()).slice(s![0..1, 0..1]).into_scalar();
    });
    2.0 * (n * n * n) as f64 / secs / 1e9
}

/// Peak resident memory of this process so far (Linux), in MiB.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}
