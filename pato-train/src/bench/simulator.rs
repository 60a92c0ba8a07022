//! The simulator benches: the bridge's step rate, and the scripted expert's success per task.

use super::*;

/// Steps with the expert's actions (what data generation does), resetting at episode ends.
pub(super) fn bridge(env_name: &str, steps: usize) -> Result<()> {
    let mut env = Worker::spawn(&WorkerOptions::new(env_name, 0))?;
    let task = env.spec().tasks[0].clone();
    let noise = env.spec().default_expert_noise;
    // One round trip per control step: the step also returns the expert's next action.
    let drive = |n: usize, env: &mut Worker| -> Result<()> {
        let query = Some(ExpertQuery { task: &task, noise });
        let mut seed = 0;
        let mut t = env.reset_with(Some(seed), Some(&task), false, query)?;
        for _ in 0..n {
            let action = t.expert_action.take().expect("asked for the expert's action");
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

    let out = python_env::python_command()?
        .args(["-m", "pato_sim.bench", "--env", env_name, "--steps", &steps.to_string(), "--seed", "0"])
        .output()
        .context("running the in-process Python benchmark")?;
    if !out.status.success() {
        bail!("pato_sim.bench failed:\n{}", String::from_utf8_lossy(&out.stderr));
    }
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).context("reading pato_sim.bench's JSON line")?;
    let python_rate = report["steps_per_second"].as_f64().context("pato_sim.bench printed no steps_per_second")?;
    println!("bench bridge ({env_name}, {steps} control steps, each returning the expert's next action)");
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
