//! `pato-train bench retrain`: what a lab pays between continual rounds while its fleet keeps
//! collecting on the same machine. A warm retraining (training and calibration) alone, the
//! fleet's session alone, then both at once: the retraining's wall time beside the round's
//! length, and the gate's decide latency while it runs beside its latency without.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::*;
use pato_core::config::Method;

fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() { f64::NAN } else { sorted[((sorted.len() - 1) as f64 * p).round() as usize] }
}

fn latency(calls: &[TimedCall], during: bool) -> String {
    let mut ms: Vec<f64> = calls.iter().filter(|c| c.robots > 0 && c.marked == during).map(|c| c.seconds * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    format!("median {:.2} ms, p99 {:.2} ms (n = {})", quantile(&ms, 0.5), quantile(&ms, 0.99), ms.len())
}

/// One session of `[fleet]` with `[continual]`'s minutes; the agent's calls recorded.
fn session(config: &pato_core::config::ExperimentConfig, agent: &mut Timed) -> Result<f64> {
    let workers = pato_sim_bridge::spawn_fleet_like(&config.simulator("the retrain bench")?.worker_options(config.fleet.seed), config.fleet.robots)?;
    let spec = workers[0].spec().clone();
    let mut operator = pato_core::fleet::SimulatedOperator::new(config.operator.clone(), pato_core::train::continuous_actions(&spec), config.fleet.seed);
    let start = Instant::now();
    pato_core::fleet::run_session(config, workers, agent, &mut operator, |_| Ok(()), |_, _| Ok(()))?;
    Ok(start.elapsed().as_secs_f64())
}

pub(super) fn retrain_bench(config_path: &std::path::Path) -> Result<()> {
    let mut config = crate::stages::load(config_path)?;
    config = config.for_training_seed(config.train.seed);
    let continual = config.continual.clone().unwrap_or_default();
    config.fleet.method = Method::Pato;
    config.fleet.minutes = continual.minutes;
    let device = crate::stages::device(config.train.backend);
    println!(
        "bench retrain ({}): a warm retraining ({} steps per model on D_pre, then the gate's calibration) against a session of {} robots for {} simulated min (the round), on this machine's {} cores",
        config.name,
        continual.warm_steps,
        config.fleet.robots,
        continual.minutes,
        std::thread::available_parallelism().map_or(1, usize::from)
    );
    let retraining = Arc::new(AtomicBool::new(false));
    let (agent, _) = pato_core::agent::build(Method::Pato, &config, &device).context("the retrain bench needs the config's models trained and calibrated (`pato-train <config>`)")?;
    let mut agent = Timed::new(agent, Some(Arc::clone(&retraining)));

    let alone = session(&config, &mut agent)?;
    println!("  the session alone: {alone:.1} s wall; the gate's decide calls {}", latency(&agent.calls, false));
    let dir = tempfile::tempdir()?;
    let (train, calibrate) = pato_core::study::continual::warm_retraining(&config, &device, &dir.path().join("alone")).context("the warm retraining")?;
    println!("  the retraining alone: {train:.1} s training + {calibrate:.1} s calibration = {:.1} s", train + calibrate);

    // Both at once: the retraining on a thread of its own, sessions until it is done. The
    // session alone's calls stay: they are the latency without.
    retraining.store(true, Ordering::Relaxed);
    let (c, d, out, flag) = (config.clone(), device.clone(), dir.path().join("beside"), Arc::clone(&retraining));
    let worker = std::thread::spawn(move || {
        let result = pato_core::study::continual::warm_retraining(&c, &d, &out);
        flag.store(false, Ordering::Relaxed);
        result
    });
    let mut sessions = 0;
    while retraining.load(Ordering::Relaxed) {
        session(&config, &mut agent)?;
        sessions += 1;
    }
    let (train_beside, calibrate_beside) = worker.join().map_err(|_| anyhow::anyhow!("the retraining thread panicked"))?.context("the warm retraining beside the fleet")?;
    let beside = train_beside + calibrate_beside;
    println!("  the retraining while the fleet collects ({sessions} sessions beside it): {train_beside:.1} s training + {calibrate_beside:.1} s calibration = {beside:.1} s, {:.2}x alone", beside / (train + calibrate));
    println!("  the gate's decide calls (a skill boundary's full decision, or a step toward its subgoal) during the retraining: {}; without (the session alone, and after the retraining): {}", latency(&agent.calls, true), latency(&agent.calls, false));
    println!("  the round is {:.0} s of a person's time: the retraining beside the fleet takes {:.2} of it (goal: blocks <= 60 s, kitchen <= 240 s)", continual.minutes * 60.0, beside / (continual.minutes * 60.0));
    Ok(())
}
