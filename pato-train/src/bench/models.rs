//! The model benches: a training step of each network, and the gate's inference.

use super::*;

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

/// The price of the same numbers on every machine: PATO's products (each element one fma chain
/// over k, by whichever kernel the CPU has) beside `matrixmultiply` (its own kernels and
/// blocking, what the frozen path used before), on the shapes of a training step and of the gate.
pub(super) fn products_bench(reps: usize) {
    use pato_core::model::{MatmulKernel, matmul_with};
    let values = |len: usize, seed: usize| -> Vec<f32> { (0..len).map(|i| ((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.0 - 1.0).collect() };
    let kernels: Vec<MatmulKernel> = [MatmulKernel::Avx512, MatmulKernel::Avx2Fma].into_iter().filter(|k| k.available()).collect();
    println!("bench products: PATO's products (the same numbers on every machine) and matrixmultiply's, GFLOP/s");
    let shapes: [(&str, usize, usize, usize, bool); 4] = [
        ("LSTM recurrent product, 16 x 256 x 1024", 16, 256, 1024, false),
        ("MLP input gradient g W^T, 16 x 256 x 256", 16, 256, 256, true),
        ("the gate's CVAE layer, 1024 x 128 x 128", 1024, 128, 128, false),
        ("one robot's plan layer, 5 x 256 x 256", 5, 256, 256, false),
    ];
    for (what, m, k, n, transposed) in shapes {
        let (a, b) = (values(m * k, 1), values(k * n, 2));
        let b_strides = if transposed { (1, k) } else { (n, 1) };
        let mut c = vec![0f32; m * n];
        let flops = 2.0 * (m * k * n) as f64;
        let reps = (reps * 20).max(20);
        let mut line = format!("  {what:<44}");
        for &kernel in &kernels {
            let secs = time_it(3, reps, || matmul_with(kernel, m, k, n, &a, (k, 1), &b, b_strides, &mut c, n, false));
            line.push_str(&format!(" {}: {:>6.1}", kernel.name(), flops / secs / 1e9));
        }
        let secs = time_it(3, reps, || {
            // SAFETY: a is m x k, b k x n at b_strides, c m x n, all row-major as allocated above.
            unsafe { matrixmultiply::sgemm(m, k, n, 1.0, a.as_ptr(), k as isize, 1, b.as_ptr(), b_strides.0 as isize, b_strides.1 as isize, 0.0, c.as_mut_ptr(), n as isize, 1) }
        });
        line.push_str(&format!("; matrixmultiply: {:>6.1}", flops / secs / 1e9));
        println!("{line}");
    }
}

/// Training steps as `pato-train train` runs them (fused MLP layers, fused LSTM, fused Adam) and inference
/// times, with achieved GFLOP/s next to a large matrix product measured in the same run. A
/// training step counts 3x its forward FLOPs (forward, input and weight gradients).
pub(super) fn train_bench(backend: Backend, reps: usize) {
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
                let (mse, ce) = model.loss(plan, target.clone(), Some(grip.clone()), mask.clone());
                let loss = mse + ce.expect("the benchmark's action has a gripper");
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
    // The same networks frozen (batch norm folded, one product per layer): what the gate runs.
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

pub(super) fn gate_bench(config_path: &std::path::Path, reps: usize) -> Result<()> {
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
