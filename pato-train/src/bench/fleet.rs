//! The fleet benches: a session's cost per robot-step by fleet size, and ThriftyDAgger++'s Q update.

use super::*;

pub(super) fn fleet_bench(config_path: &std::path::Path, method: pato_core::config::Method, fleet_sizes: &[usize], minutes: f64) -> Result<()> {
    let mut config = crate::stages::load(config_path)?;
    let device = crate::stages::device(config.train.backend);
    config.fleet.method = method;
    config.fleet.minutes = minutes;
    println!("bench fleet ({}, {method}, {minutes} simulated min per session, one operator)", config.name);
    let mut single = None;
    for &robots in fleet_sizes {
        config.fleet.robots = robots;
        let workers = pato_sim_bridge::spawn_fleet_like(&config.simulator("the fleet bench")?.worker_options(config.fleet.seed), robots)?;
        let (mut agent, _) = pato_core::agent::build(method, &config, &device).context("the fleet bench needs a trained and calibrated run")?;
        let spec = workers[0].spec().clone();
        let mut operator = pato_core::fleet::SimulatedOperator::new(config.operator.clone(), pato_core::train::continuous_actions(&spec), config.fleet.seed);
        let start = Instant::now();
        let outcome = pato_core::fleet::run_session(&config, workers, agent.as_mut(), &mut operator, |_| Ok(()), |_, _| Ok(()))?;
        let wall = start.elapsed().as_secs_f64();
        let speed = outcome.seconds / wall;
        let per_robot_step = wall / (outcome.seconds * spec.control_hz * robots as f64);
        let reference = *single.get_or_insert(per_robot_step);
        println!(
            "  {robots:>3} robots: {wall:>7.1} s wall, {:>6.2} simulated min per s ({speed:>6.1}x real time), {:>6.3} ms per robot-step ({:.2}x the one-robot cost)",
            outcome.seconds / 60.0 / wall,
            per_robot_step * 1e3,
            per_robot_step / reference
        );
    }
    println!("  goal: a 4-minute, 4-robot session at least 20x faster than real time; cost per robot roughly constant");
    Ok(())
}

/// Rows of the sizes a session's Q update sees, with random values and rewards at every
/// `episode`-th row (a success ending each episode).
fn synthetic_transitions(rows: usize, d: usize, a: usize, episode: usize, seed: u64) -> pato_core::data::Transitions {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    };
    let mut column = |n: usize| (0..n).map(|_| next()).collect::<Vec<f32>>();
    let ends: Vec<f32> = (0..rows).map(|i| ((i + 1) % episode == 0) as u8 as f32).collect();
    pato_core::data::Transitions { len: rows, states: column(rows * d), actions: column(rows * a), rewards: ends.clone(), next_states: column(rows * d), next_actions: column(rows * a), dones: ends }
}

pub(super) fn q_update_bench(config_path: &std::path::Path, d: usize, a: usize, reps: usize) -> Result<()> {
    let config = crate::stages::load(config_path)?;
    let device = crate::stages::device(config.train.backend);
    let (q, steps) = (&config.model.q, config.thriftydagger.q_update_steps);
    // D_pre at the env's 300-step cap per demonstration and the rollouts, then three session
    // episodes of ~1100 steps (the paper's unassisted kitchen demonstration): the rows of a
    // user-study session's third update.
    let prepared = synthetic_transitions(config.dataset.episodes * 300 + config.fleet.q_rollouts * 300, d, a, 300, 1);
    let session = synthetic_transitions(3 * 1100, d, a, 1100, 2);
    device.seed(0);
    let twin = pato_core::model::TwinQConfig::new(d, a).with_width(q.width).with_depth(q.depth).init(&device);
    let sets = [&prepared, &session];
    let update = |n: usize| pato_core::train::update_q(&config, &twin, &twin, &sets, n, 7, Some(11), &device).map(|u| u.seconds);
    println!("bench q-update ({}, Q {}x{} on obs {d} + action {a}, batch {}, {} + {} rows, {steps} steps per update)", config.name, q.width, q.depth, q.batch_size, prepared.len, session.len);
    update(50)?;
    let reference_steps = 500;
    let step = update(reference_steps)? / reference_steps as f64;
    let mut times = vec![];
    for _ in 0..reps.max(1) {
        times.push(update(steps)?);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!("  reference: one Q training step {:.3} ms (mean of {reference_steps})", step * 1e3);
    println!("  one update: {median:.2} s (median of {}), {:.0}x the reference step ({:.2}x per step: the update's own overhead)", times.len(), median / step, median / step / steps as f64);
    println!("  against the prepared training's {} steps ({:.1} s at the reference): {:.2}x", q.steps, step * q.steps as f64, median / (step * q.steps as f64));
    let reset = config.operator.reset_seconds + config.fleet.reset_seconds;
    println!("  against a failed episode's reset, which a real study's update could run behind (operator.reset_seconds + fleet.reset_seconds = {reset} s): {:.2}x", median / reset);
    println!("  not included: pi(s') for the episode's rows and re-scoring the risk of the states seen (the trained policy's cost)");
    Ok(())
}
