//! The bridge between PATO and the MuJoCo simulator: a Python worker per robot, spoken to over
//! JSON Lines (see `PROTOCOL.md`), behind the [`Env`] trait.

mod env;
mod error;
mod line_reader;
pub mod protocol;
pub mod python_env;
pub mod system_packages;
mod worker;

pub use env::{Env, EnvState, PipelinedEnv};
pub use error::BridgeError;
pub use protocol::{ChannelStats, EnvSpec, ExpertQuery, Fixture, ObservationSlice, Transition, Video, Views};
pub use worker::{DEFAULT_TIMEOUT, Frames, Worker, WorkerOptions};

/// Starts `count` workers of one environment in parallel (start-up is dominated by Python
/// imports), with seeds `seed, seed + 1, ...`.
pub fn spawn_fleet(env: &str, seed: u64, count: usize) -> Result<Vec<Worker>, BridgeError> {
    spawn_fleet_like(&WorkerOptions::new(env, seed), count)
}

/// Starts `count` workers as `first` says, with seeds `first.seed, first.seed + 1, ...`.
pub fn spawn_fleet_like(first: &WorkerOptions, count: usize) -> Result<Vec<Worker>, BridgeError> {
    // Resolve the interpreter once before the threads race to create the venv.
    python_env::python()?;
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..count)
            .map(|i| {
                let options = WorkerOptions { seed: first.seed + i as u64, ..first.clone() };
                scope.spawn(move || Worker::spawn(&options))
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("worker start-up thread panicked")).collect()
    })
}
