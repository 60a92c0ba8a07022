//! `pato-train bench ...`: speed figures as ratios against a reference measured in the same run.

use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use pato_core::config::Backend;
use pato_sim_bridge::{Env, ExpertQuery, Worker, WorkerOptions, python_env};

#[derive(Subcommand)]
pub enum Bench {
    /// Control steps per second through the bridge vs. the same environment stepped in-process in Python.
    Bridge {
        #[arg(long, default_value = "blocks")]
        env: String,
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
    /// The web console's latency: state messages' interval and a command's round trip to the
    /// robots' next step, as a page sees them, in a real-time unassisted session.
    Console {
        #[arg(long, default_value = "experiments/blocks.toml")]
        config: std::path::PathBuf,
        #[arg(long, default_value_t = 4)]
        robots: usize,
        /// Seconds measured after the first state arrives.
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
    },
}

pub fn run(which: Bench) -> Result<()> {
    match which {
        Bench::Bridge { env, steps } => bridge(&env, steps),
        Bench::Gate { config, reps } => gate_bench(&config, reps),
        Bench::Expert { env, seeds } => expert_bench(&env, seeds),
        Bench::Fleet { config, method, robots, minutes } => fleet_bench(&config, method, &robots, minutes),
        Bench::Console { config, robots, seconds } => crate::console::latency::bench(&config, robots, seconds),
        Bench::QUpdate { config, observation_size, action_size, reps } => q_update_bench(&config, observation_size, action_size, reps),
        Bench::Train { backend, reps } => {
            let backends: Vec<Backend> = match backend.as_str() {
                "flex" => vec![Backend::Flex],
                "ndarray" => vec![Backend::Ndarray],
                "both" => vec![Backend::Flex, Backend::Ndarray],
                other => return Err(crate::exit_code::bad_input(format!("unknown backend `{other}` (flex, ndarray or both)"))),
            };
            for b in backends {
                train_bench(b, reps);
            }
            Ok(())
        }
    }
}

/// Steps with the expert's actions (what data generation does), resetting at episode ends.
fn bridge(env_name: &str, steps: usize) -> Result<()> {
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

/// Floating-point operations of one forward pass of a member-batched MLP per sample.
fn mlp_flops(d_in: usize, width: usize, depth: usize, d_out: usize) -> f64 {
    let mut d = d_in;
    let mut flops = 0.0;
    for i in 0..depth {
        let out = if i + 1 == depth { d_out } else { width };
        flops += 2.0 * (d * out) as f64;
        d = out;
    }
    flops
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

/// Shapes of one skill-ensemble training step.
struct SkillShapes {
    name: &'static str,
    state: usize,
    continuous: usize,
    horizon: usize,
    goal_ms: f64,
}

/// The experiments' shapes: blocks 28 observation values and L = 7; kitchen 21 and L = 15; both
/// 3 continuous actions + gripper, K = 5, batch 16.
const SKILL_SHAPES: [SkillShapes; 2] = [
    SkillShapes { name: "blocks", state: 28, continuous: 3, horizon: 7, goal_ms: 25.0 },
    SkillShapes { name: "kitchen", state: 21, continuous: 3, horizon: 15, goal_ms: 45.0 },
];

/// Forward FLOPs of the skill ensemble per sample: both input MLPs, the input projection, the
/// L - 1 recurrent products and the output MLP at every step.
fn skill_forward_flops(members: usize, state: usize, continuous: usize, horizon: usize) -> f64 {
    members as f64
        * (2.0 * mlp_flops(state, 256, 3, 256) + 2.0 * (512 * 1024) as f64 + (horizon - 1) as f64 * 2.0 * (256 * 1024) as f64 + horizon as f64 * mlp_flops(256, 256, 3, continuous + 2))
}

/// Training steps as `pato-train train` runs them (fused MLP layers, fused LSTM, fused Adam) and inference
/// times, with achieved GFLOP/s next to a large matrix product measured in the same run. A
/// training step counts 3x its forward FLOPs (forward, input and weight gradients).
fn train_bench(backend: Backend, reps: usize) {
    use burn::optim::GradientsParams;
    use burn::prelude::*;
    use burn::tensor::Distribution;
    use pato_core::model::{SkillEnsembleConfig, SubgoalCvaeConfig};
    use pato_core::train::FusedAdam;

    let (d, c, l, k, batch, n) = (28usize, 3usize, 7usize, 5usize, 16usize, 1024usize);
    let device = crate::stages::device(backend);
    device.seed(0);
    let ad = device.clone().autodiff();
    let reference = matmul_reference(&device);
    let normal = |shape: Vec<usize>, dev: &Device| Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), dev);
    println!("bench train on {backend:?}: reference 1024^3 matrix product {reference:.1} GFLOP/s");
    let row = |what: &str, secs: f64, flops: f64| {
        let gflops = flops / secs / 1e9;
        println!("  {what:<44} {:>9.3} ms  {:>6.3} GFLOP  {gflops:>7.2} GFLOP/s ({:.0} % of reference)", secs * 1e3, flops / 1e9, 100.0 * gflops / reference);
    };
    let adam = || FusedAdam::new(0.9, 0.999, 1e-8);

    // CVAE training step at batch 16: encoder + decoder forward, about 3x that with backward.
    let cvae_cfg = SubgoalCvaeConfig::new(d);
    let cvae_fwd = mlp_flops(2 * d, 128, 5, 256) + mlp_flops(d + 128, 128, 5, d);
    let mut cvae = Some(cvae_cfg.init(&ad));
    let mut optim = adam();
    let s = Tensor::<2>::random([batch, d], Distribution::Normal(0.0, 1.0), &ad);
    let g = Tensor::<2>::random([batch, d], Distribution::Normal(0.0, 1.0), &ad);
    let secs = time_it(5, reps, || {
        // Owned, as in training (see the skill ensemble's step below).
        let model = cvae.take().expect("put back after every step");
        let l = model.loss(s.clone(), g.clone());
        let loss = l.reconstruction + l.kl;
        let _: f32 = loss.clone().into_scalar();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        cvae = Some(optim.step(1e-3, model, grads));
    });
    row("CVAE training step (batch 16)", secs, 3.0 * cvae_fwd * batch as f64);

    // Mean seconds of a skill-ensemble step's forward (with the loss), backward and optimizer
    // parts; each part ends on a value read back, so that no work spills into the next. Each
    // repetition runs the training step (fused layers and LSTM, fused Adam) and then the same step composed
    // from burn ops with burn's Adam (the code before the fused ops), so that both see the same
    // load on a shared machine.
    let skill_step = |shape: &SkillShapes, reps: usize| {
        let (d, c, l) = (shape.state, shape.continuous, shape.horizon);
        let cfg = SkillEnsembleConfig::new(d, c, l).with_members(k);
        // Owned between steps, as the trainer holds them: a model still borrowed while the
        // optimizer runs makes it copy every parameter instead of updating it in place.
        let mut models = [Some(cfg.init(&ad)), Some(cfg.init(&ad))];
        let (mut fused_adam, mut burn_adam) = (adam(), burn::optim::AdamConfig::new().with_epsilon(1e-8).init());
        let st = Tensor::<3>::random([k, batch, d], Distribution::Normal(0.0, 1.0), &ad);
        let goal = Tensor::<3>::random([k, batch, d], Distribution::Normal(0.0, 1.0), &ad);
        let target = normal(vec![k, batch, l, c], &ad);
        let grip = Tensor::<4>::ones([k, batch, l, 2], &ad) * 0.5;
        let mask = Tensor::<4>::ones([k, batch, l, 1], &ad);
        let warmup = 3;
        let mut parts = [[0.0f64; 3]; 2];
        for rep in 0..reps + warmup {
            for (which, part) in parts.iter_mut().enumerate() {
                let model = models[which].take().expect("the model is put back after every step");
                let t0 = Instant::now();
                let plan = if which == 0 { model.forward(st.clone(), goal.clone()) } else { model.forward_composed(st.clone(), goal.clone()) };
                let (mse, ce) = model.loss(plan, target.clone(), grip.clone(), mask.clone());
                let loss = mse + ce;
                let _: f32 = loss.clone().into_scalar();
                let t1 = Instant::now();
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                let t2 = Instant::now();
                let model = if which == 0 { fused_adam.step(1e-3, model, grads) } else { burn_adam.step(1e-3, model, grads) };
                let _: f32 = model.lstm_bias.val().slice(s![0..1, 0..1, 0..1]).into_scalar();
                let t3 = Instant::now();
                models[which] = Some(model);
                if rep >= warmup {
                    for (p, (a, b)) in part.iter_mut().zip([(t0, t1), (t1, t2), (t2, t3)]) {
                        *p += (b - a).as_secs_f64() / reps as f64;
                    }
                }
            }
        }
        parts
    };
    for shape in &SKILL_SHAPES {
        let [parts, reference_parts] = skill_step(shape, reps);
        let flops = 3.0 * skill_forward_flops(k, shape.state, shape.continuous, shape.horizon) * batch as f64;
        let (secs, reference_secs): (f64, f64) = (parts.iter().sum(), reference_parts.iter().sum());
        row(&format!("skill ensemble step, {} (K = {k}, L = {})", shape.name, shape.horizon), secs, flops);
        let [fwd, bwd, opt] = parts.map(|s| s * 1e3);
        println!("    (forward {fwd:.1} ms, backward {bwd:.1} ms, optimizer {opt:.1} ms; goal <= {} ms)", shape.goal_ms);
        row("  the same composed from burn ops, burn's Adam", reference_secs, flops);
        let [fwd, bwd, opt] = reference_parts.map(|s| s * 1e3);
        println!("    (forward {fwd:.1} ms, backward {bwd:.1} ms, optimizer {opt:.1} ms; fused is {:.2}x faster)", reference_secs / secs);
    }
    match peak_rss_mib() {
        Some(mib) => println!("  peak RSS of the bench so far (the training steps above): {mib:.0} MiB (goal <= 2048 MiB)"),
        None => println!("  peak RSS: not available on this platform"),
    }

    // One gate's worth of inference: 1024 subgoals from the prior + the K plans for one state.
    let skill_fwd = |members: usize| skill_forward_flops(members, d, c, l);
    let cvae_eval = cvae_cfg.init(&device);
    let skills_eval = SkillEnsembleConfig::new(d, c, l).with_members(k).init(&device);
    let state = Tensor::<2>::random([1, d], Distribution::Normal(0.0, 1.0), &device);
    let secs = time_it(5, reps, || {
        let goals = cvae_eval.sample(state.clone(), n);
        let var: f32 = goals.clone().narrow(2, 0, 3).squeeze_dim::<2>(0).var(0).mean().into_scalar();
        let goal = goals.narrow(1, 0, 1).squeeze_dim::<2>(0);
        let plan = skills_eval.forward(state.clone().unsqueeze_dim(0), goal.unsqueeze_dim(0));
        let _: f32 = plan.continuous.sum().into_scalar::<f32>() + var;
    });
    let decoder_flops = n as f64 * mlp_flops(d + 128, 128, 5, d);
    let first_actions_flops = k as f64 * (2.0 * mlp_flops(d, 256, 3, 256) + 2.0 * (512 * 1024) as f64 + mlp_flops(256, 256, 3, c + 2));
    let flops = decoder_flops + skill_fwd(k);
    row(&format!("{n} subgoals + K = {k} plans, one state"), secs, flops);
    // The same networks frozen (batch norm folded, one sgemm per layer): what the gate runs.
    let (decoder, skills) = (pato_core::model::FrozenDecoder::new(&cvae_eval), pato_core::model::FrozenSkills::new(&skills_eval));
    let state_row: Vec<f32> = state.clone().into_data().convert::<f32>().try_into_vec::<f32>().expect("f32");
    let z: Vec<f32> = (0..n * 128).map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0).collect();
    let secs = time_it(5, reps, || {
        let goals = decoder.sample_with(&state_row, &z);
        let plans = skills.forward_steps(&state_row, &goals[..d], l);
        std::hint::black_box((goals, plans));
    });
    row("  frozen inference path, L steps", secs, flops);
    let secs = time_it(5, reps, || {
        let goals = decoder.sample_with(&state_row, &z);
        let plans = skills.forward_steps(&state_row, &goals[..d], 1);
        std::hint::black_box((goals, plans));
    });
    row("  frozen, first step (the gate)", secs, decoder_flops + first_actions_flops);
    let secs = time_it(5, reps, || {
        std::hint::black_box(decoder.sample_with(&state_row, &z));
    });
    row("    of which the 1024 subgoals", secs, decoder_flops);
    let secs = time_it(5, reps, || {
        std::hint::black_box(skills.forward_steps(&state_row, &state_row, 1));
    });
    row("    of which the K first actions", secs, first_actions_flops);
    println!("  goals: ensemble step <= 25 ms (blocks) / 45 ms (kitchen), CVAE step <= 1 ms, subgoals + plans <= 1.5 ms");
}

fn gate_bench(config_path: &std::path::Path, reps: usize) -> Result<()> {
    let config = crate::stages::load(config_path)?;
    let device = crate::stages::device(config.train.backend);
    let policy = pato_core::AssistivePolicy::load(&config, &device).context("the gate bench needs a trained run: run `pato-train train <config>` first")?;
    let reference = matmul_reference(&device);
    let n = config.gate.subgoal_samples;
    let obs = pato_core::data::Dataset::open_for(&config)?.load_episodes()?[0].frames[10].observation.clone();
    println!("bench gate ({}, N = {n}, K = {}): reference 1024^3 matrix product {reference:.1} GFLOP/s", config.name, policy.members);
    let mut single = 0.0;
    for robots in [1usize, 4, 16, 64] {
        let batch: Vec<&[f32]> = (0..robots).map(|_| obs.as_slice()).collect();
        let secs = time_it(3, reps.max(3) / robots.min(8).max(1) + 2, || {
            let gate = pato_core::assist::Gate { gamma: 1.0, omega: 1.0 };
            for s in policy.signals_batch(&batch, n) {
                std::hint::black_box(gate.decide(s.policy_uncertainty, s.task_uncertainty, false));
            }
        });
        if robots == 1 {
            single = secs;
        }
        println!(
            "  {robots:>3} robots: {:>8.3} ms per batch, {:>7.3} ms per robot ({:.2}x the single-robot cost per robot)",
            secs * 1e3,
            secs * 1e3 / robots as f64,
            secs / robots as f64 / single
        );
    }
    let secs = time_it(3, reps, || {
        std::hint::black_box(policy.prior_latents(n));
    });
    println!("  of which drawing the {n} latents z for one robot: {:.3} ms", secs * 1e3);
    println!("  goal: <= 1.5 ms for one robot; cost per robot falling as the batch grows");
    Ok(())
}

fn fleet_bench(config_path: &std::path::Path, method: pato_core::config::Method, fleet_sizes: &[usize], minutes: f64) -> Result<()> {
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
        let outcome = pato_core::fleet::run_session(&config, workers, agent.as_mut(), &mut operator, |_| Ok(()), |_| {})?;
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

fn q_update_bench(config_path: &std::path::Path, d: usize, a: usize, reps: usize) -> Result<()> {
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
    let update = |n: usize| pato_core::train::update_q(&config, &twin, &twin, &sets, n, 7, &device).map(|u| u.seconds);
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

fn expert_bench(env_name: &str, seeds: u64) -> Result<()> {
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
