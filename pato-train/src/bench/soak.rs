//! `pato-train bench soak`: a large fleet for a long simulated time with the simulated operator.
//! It checks what a short run cannot: that memory stays flat (this process and its simulator
//! workers, sampled every simulated minute), that the gate stays fast (every `decide` call timed),
//! and that no event is lost between the session, its journal and its Parquet log.

use super::*;
use pato_core::config::Method;
use pato_core::fleet::{EventJournal, EventLog};

/// Resident memory of process `pid` (Linux `/proc`), in MiB.
pub(crate) fn rss_mib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kib: f64 = status.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The resident memory of `pid` and of its direct children (the simulator workers), in MiB.
pub(crate) fn family_rss_mib(pid: u32) -> (f64, f64) {
    let children = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
    let workers = children.split_whitespace().filter_map(|c| c.parse().ok()).filter_map(rss_mib).sum();
    (rss_mib(pid).unwrap_or(f64::NAN), workers)
}

/// Quantile `p` of sorted `values`.
fn quantile(values: &[f64], p: f64) -> f64 {
    values[((values.len() - 1) as f64 * p).round() as usize]
}

pub(super) fn soak_bench(config_path: &std::path::Path, method: Method, robots: usize, minutes: f64) -> Result<()> {
    let mut config = crate::stages::load(config_path)?;
    let device = crate::stages::device(config.train.backend);
    config.fleet.method = method;
    config.fleet.robots = robots;
    config.fleet.minutes = minutes;
    println!("bench soak ({}, {method}, {robots} robots, {minutes} simulated min, the simulated operator)", config.name);
    let workers = pato_sim_bridge::spawn_fleet_like(&config.simulator("the soak bench")?.worker_options(config.fleet.seed), robots)?;
    let (agent, _) = pato_core::agent::build(method, &config, &device).context("the soak bench needs a trained and calibrated run")?;
    let mut agent = Timed::new(agent, None);
    let spec = workers[0].spec().clone();
    let mut operator = pato_core::fleet::SimulatedOperator::new(config.operator.clone(), pato_core::train::continuous_actions(&spec), config.fleet.seed);
    let dir = tempfile::tempdir()?;
    let mut journal = EventJournal::create(&dir.path().join("events.jsonl"))?;
    let me = std::process::id();
    let mut samples: Vec<(f64, f64, f64)> = vec![];
    let mut next_sample = 0.0;
    let bar = pato_core::progress::bar((minutes * 10.0).round() as u64, "simulated min/10");
    let start = Instant::now();
    let outcome = pato_core::fleet::run_session(&config, workers, &mut agent, &mut operator, |_| Ok(()), |now, events| {
        if now >= next_sample {
            let (own, workers) = family_rss_mib(me);
            samples.push((now / 60.0, own, workers));
            next_sample += 60.0;
        }
        bar.set_position((now / 6.0) as u64);
        Ok(journal.append(events)?)
    })?;
    bar.finish_and_clear();
    let wall = start.elapsed().as_secs_f64();
    // The last sample is the last simulated minute's: once the session returns, its workers
    // are gone.
    // The last tick's events, then the Parquet log, each read back.
    journal.append(&outcome.log.events)?;
    let parquet = dir.path().join("events.parquet");
    outcome.log.write(&parquet)?;
    let from_journal = EventLog::read_journal(&dir.path().join("events.jsonl"))?;
    let from_parquet = EventLog::read(&parquet)?;
    let same = |log: &EventLog| log.events.len() == outcome.log.events.len() && log.events.iter().zip(&outcome.log.events).all(|(a, b)| a.kind == b.kind && a.robot == b.robot && a.step == b.step && (a.time - b.time).abs() < 1e-9);

    println!("  {:.1} simulated min in {wall:.0} s wall ({:.1}x real time), {} episodes recorded", outcome.seconds / 60.0, outcome.seconds / wall, outcome.episodes);
    // The first sample is before any episode ran; memory is read against the first simulated
    // minute's, once the models' and workers' buffers exist.
    let warm = samples.get(1).copied().unwrap_or(samples[0]);
    let end = *samples.last().expect("sampled at the end");
    let peak = samples.iter().map(|s| s.1 + s.2).fold(0.0, f64::max);
    println!(
        "  memory [MiB]: at start {:.0} (this process) + {:.0} (its {robots} workers); after the first minute {:.0} + {:.0}; at minute {:.0} {:.0} + {:.0}: {:.3}x the first minute's in all (peak {:.0})",
        samples[0].1, samples[0].2, warm.1, warm.2, end.0, end.1, end.2, (end.1 + end.2) / (warm.1 + warm.2), peak
    );
    let mut per_robot: Vec<f64> = agent.calls.iter().filter(|c| c.robots > 0).map(|c| c.seconds * 1e3).collect();
    per_robot.sort_by(f64::total_cmp);
    if per_robot.is_empty() {
        println!("  the gate decided nothing (no robot drove itself)");
    } else {
        let mean_batch = agent.calls.iter().map(|c| c.robots).sum::<usize>() as f64 / agent.calls.len() as f64;
        println!(
            "  the gate's decide calls [ms]: median {:.2}, p99 {:.2}, max {:.2} (n = {}, {mean_batch:.1} robots a call on average)",
            quantile(&per_robot, 0.5),
            quantile(&per_robot, 0.99),
            quantile(&per_robot, 1.0),
            per_robot.len()
        );
    }
    println!(
        "  events: {} in the session, {} in its journal ({}), {} in events.parquet ({})",
        outcome.log.events.len(),
        from_journal.events.len(),
        if same(&from_journal) { "the same" } else { "DIFFERENT" },
        from_parquet.events.len(),
        if same(&from_parquet) { "the same" } else { "DIFFERENT" }
    );
    println!("  goals: memory flat within 10 % of the first minute's; no event lost");
    Ok(())
}
