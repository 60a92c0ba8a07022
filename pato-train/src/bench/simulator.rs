//! The simulator benches: the bridge's step rate, and the scripted expert's success per task.

use super::*;

/// Steps with the expert's actions (what data generation does), resetting at episode ends; an
/// environment without a scripted expert (a factory's, such as a Gymnasium id) steps with
/// seeded uniform actions within its bounds instead, on both sides.
pub(super) fn bridge(env_config: &pato_core::config::EnvConfig, steps: usize) -> Result<()> {
    let env_name = &env_config.name;
    let options = env_config.worker_options(0);
    let mut env = Worker::spawn(&options).with_context(|| format!("starting the `{env_name}` simulator"))?;
    let spec = env.spec().clone();
    let task = spec.tasks[0].clone();
    let noise = spec.default_expert_noise;
    // Does it have an expert? A refusal says no, and the worker stays usable.
    let with_expert = match env.expert_action(&task, noise) {
        Ok(_) => true,
        Err(pato_sim_bridge::BridgeError::Refused { .. }) => false,
        Err(e) => return Err(e).context("asking for the expert's action"),
    };
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(0);
    let mut uniform = move || -> Vec<f32> { spec.action_low.iter().zip(&spec.action_high).map(|(&lo, &hi)| rand::Rng::random_range(&mut rng, lo..=hi)).collect() };
    // One round trip per control step: with an expert, the step also returns its next action.
    let mut drive = |n: usize, env: &mut Worker| -> Result<()> {
        let query = with_expert.then_some(ExpertQuery { task: &task, noise });
        let mut seed = 0;
        let mut t = env.reset_with(Some(seed), Some(&task), false, query)?;
        for _ in 0..n {
            let action = if with_expert { t.expert_action.take().expect("asked for the expert's action") } else { uniform() };
            t = env.step_with(&action, query)?;
            if t.done {
                seed += 1;
                t = env.reset_with(Some(seed), Some(&task), false, query)?;
            }
        }
        Ok(())
    };
    drive(steps / 10, &mut env)?; // warm-up
    let start = Instant::now();
    drive(steps, &mut env)?;
    let bridge_rate = steps as f64 / start.elapsed().as_secs_f64();

    let mut command = python_env::python_command()?;
    command.args(["-m", "pato_sim.bench", "--env", env_name, "--steps", &steps.to_string(), "--seed", "0"]);
    if let Some((factory, json)) = &options.factory {
        command.args(["--factory", factory, "--options", json]);
    }
    let out = command.output().context("running the in-process Python benchmark")?;
    if !out.status.success() {
        bail!("pato_sim.bench failed:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).context("reading pato_sim.bench's JSON line")?;
    let python_rate = report["steps_per_second"].as_f64().context("pato_sim.bench printed no steps_per_second")?;
    let what = if with_expert { "each returning the expert's next action" } else { "uniform random actions: it has no scripted expert" };
    println!("bench bridge ({env_name}, {steps} control steps, {what})");
    println!("  through the bridge : {bridge_rate:9.0} steps/s");
    println!("  in-process Python  : {python_rate:9.0} steps/s");
    println!("  ratio              : {:9.2}  (goal >= 0.80)", bridge_rate / python_rate);
    Ok(())
}

pub(super) fn expert_bench(env_name: &str, seeds: u64) -> Result<()> {
    let mut env = Worker::spawn(&WorkerOptions::new(env_name, 0))?;
    let spec = env.spec().clone();
    println!("bench expert ({env_name}, {seeds} seeds per task and noise level, through the bridge)");
    let start = Instant::now();
    let mut steps = 0usize;
    for task in &spec.tasks {
        let mut rates = vec![];
        for noise in [0.0, spec.default_expert_noise] {
            let mut ok = 0;
            for seed in 0..seeds {
                let episode = pato_core::data::record_expert_episode(&mut env, task, 100_000 + seed, pato_core::data::ExpertPace { noise, ..pato_core::data::ExpertPace::default_for(&spec) })?;
                steps += episode.len();
                ok += episode.success as u64;
            }
            rates.push(format!("{:>5.1} % at noise {noise}", 100.0 * ok as f64 / seeds as f64));
        }
        println!("  {task:<28} {}", rates.join(", "));
    }
    let secs = start.elapsed().as_secs_f64();
    println!("  {steps} control steps in {secs:.1} s ({:.0} steps/s); goal: >= 95 % noise-free and >= 85 % at the default noise for every task", steps as f64 / secs);
    Ok(())
}
