//! ThriftyDAgger's Q-learning of the success probability: twin Q-functions regressed on
//! y = r + gamma (1 - d) min_k Q_target_k(s', pi(s')), with Polyak-averaged target networks and
//! a fixed share of rewarded transitions in every batch (so that success propagates back).
//! The next actions pi(s') come with the transitions (the caller fills them with the policy's
//! own actions); this file only fits: once before the sessions ([`train_q`], part of
//! `pato-train train`) and again during a session ([`update_q`], which ThriftyDAgger's method
//! does itself: after each iteration of collection it retrains Q, from fresh networks, on the
//! data collected so far). As its code, the target networks are averaged every second step.

use std::time::Instant;

use burn::optim::GradientsParams;
use burn::prelude::*;

use super::{FitOptions, FusedAdam, LossCurve, RunFolder, Sampler, eval_indices, fit, q_config, save, tensor};
use crate::Error;
use crate::bridge::EnvSpec;
use crate::config::{ExperimentConfig, QModelConfig};
use crate::data::Transitions;
use crate::model::TwinQ;
use crate::seeds::{self, Stream};

/// The rows of several transition sets, drawn so that every batch holds ThriftyDAgger's share of
/// rewarded transitions (when there are any), each kind from its own shuffled stream.
struct QBatches<'a> {
    sets: &'a [&'a Transitions],
    positive: Vec<(usize, usize)>,
    other: Vec<(usize, usize)>,
    batch: usize,
    positives_per_batch: usize,
    positive_sampler: Sampler,
    other_sampler: Sampler,
}

impl<'a> QBatches<'a> {
    fn new(sets: &'a [&'a Transitions], q: &QModelConfig, seed: u64) -> Self {
        let rows = sets.iter().enumerate().flat_map(|(k, t)| (0..t.len).map(move |i| (k, i)));
        let (positive, other): (Vec<(usize, usize)>, Vec<(usize, usize)>) = rows.partition(|&(k, i)| sets[k].rewards[i] > 0.0);
        let batch = q.batch_size;
        let positives_per_batch = if positive.is_empty() { 0 } else { ((batch as f64 * q.positive_fraction).floor() as usize).min(batch) };
        let (positive_sampler, other_sampler) = (Sampler::new(positive.len(), seeds::derive(Stream::QPositiveBatches { train_seed: seed })), Sampler::new(other.len(), seed));
        Self { sets, positive, other, batch, positives_per_batch, positive_sampler, other_sampler }
    }

    fn next(&mut self) -> Vec<(&'a Transitions, usize)> {
        let (mut pi, mut oi) = (Vec::with_capacity(self.positives_per_batch), Vec::with_capacity(self.batch));
        self.positive_sampler.next(self.positives_per_batch, &mut pi);
        self.other_sampler.next(self.batch - self.positives_per_batch, &mut oi);
        let sets = self.sets;
        pi.iter().map(|&j| self.positive[j]).chain(oi.iter().map(|&j| self.other[j])).map(|(k, i)| (sets[k], i)).collect()
    }
}

/// The TD loss of `m` on `batch` against `target`: the sum of both heads' mean squared errors
/// to the clamped target, as ThriftyDAgger's loss_q1 + loss_q2.
fn td_loss(q: &QModelConfig, m: &TwinQ, target: &TwinQ, batch: &[(&Transitions, usize)], (d, a): (usize, usize), dev: &Device) -> Tensor<1> {
    let (mut s, mut act, mut ns, mut na, mut r, mut done) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    for &(t, i) in batch {
        s.extend_from_slice(&t.states[i * d..(i + 1) * d]);
        act.extend_from_slice(&t.actions[i * a..(i + 1) * a]);
        ns.extend_from_slice(&t.next_states[i * d..(i + 1) * d]);
        na.extend_from_slice(&t.next_actions[i * a..(i + 1) * a]);
        r.push(t.rewards[i]);
        done.push(t.dones[i]);
    }
    let n = batch.len();
    let plain = dev.clone().inner();
    let next_q = target.min_q(tensor(ns, [n, d], &plain), tensor(na, [n, a], &plain));
    let y = tensor(r, [n], &plain) + (tensor(done, [n], &plain).neg() + 1.0) * next_q * q.discount;
    let y = y.clamp(0.0, 1.0).to_device(dev).unsqueeze_dim::<2>(0);
    let pred = m.forward(tensor(s, [n, d], dev), tensor(act, [n, a], dev));
    (pred - y).powf_scalar(2.0).mean() * 2.0
}

/// Fits a fresh twin Q on the union of `sets`, measuring the TD loss on `validation`, and saves
/// it as `name`.
#[allow(clippy::too_many_arguments)]
pub fn train_q(config: &ExperimentConfig, spec: &EnvSpec, sets: &[&Transitions], validation: &Transitions, device: &Device, seed: u64, run: &RunFolder, name: &str) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: TwinQ = super::seeded_init(&ad, seed, || q_config(config, spec).init(&ad));
    let mut target = model.valid();
    let sizes = (spec.observation_size, spec.action_size);
    let q = &config.model.q;
    let mut batches = QBatches::new(sets, q, seed);
    let opts = FitOptions { name, steps: q.steps, learning_rate: config.train.learning_rate, schedule: q.learning_rate_schedule, eval_every: config.train.eval_every };
    let val_idx = eval_indices(validation.len, 1024);
    let target_cell = std::cell::RefCell::new(&mut target);
    let mut averaged = 0usize;
    let (model, curve, secs) = fit(
        model,
        &opts,
        |m, _| td_loss(q, m, &target_cell.borrow(), &batches.next(), sizes, &ad),
        |m| {
            if val_idx.is_empty() {
                return None;
            }
            let batch: Vec<_> = val_idx.iter().map(|&i| (validation, i)).collect();
            Some(td_loss(q, &m.valid(), &target_cell.borrow(), &batch, sizes, device).into_scalar())
        },
        |m| {
            // ThriftyDAgger's code averages the targets every second step (`timer % 2 == 0`).
            averaged += 1;
            if averaged % 2 == 1 {
                let mut t = target_cell.borrow_mut();
                let updated = polyak(std::mem::replace(&mut **t, m.valid()), m, q.polyak);
                **t = updated;
            }
        },
    )?;
    save(&model, run, name)?;
    Ok((curve, secs))
}

/// One retraining of Q during a session: the networks after it and what it cost.
#[derive(Debug, Clone)]
pub struct QUpdate {
    pub q: TwinQ,
    pub target: TwinQ,
    pub steps: usize,
    /// Mean TD loss over the update's last tenth of steps (NaN without steps).
    pub final_loss: f32,
    /// Transitions the update drew its batches from.
    pub transitions: usize,
    pub seconds: f64,
}

/// ThriftyDAgger's retraining of Q during collection: `steps` steps of [`train_q`]'s regression
/// (same target, batches and Polyak averaging every second step, at `[model.q]`'s settings) on
/// the union of `sets`, continued from `q`, or, with `fresh`, from new networks drawn from that
/// seed (the original makes a new actor-critic every iteration but keeps its target networks).
/// A fresh Adam, as the original makes one for every retraining; the learning-rate schedule
/// runs over the update's own steps. Quiet (it runs inside a session) and deterministic given
/// `seed`, `fresh` and the device's seed.
#[allow(clippy::too_many_arguments)]
pub fn update_q(config: &ExperimentConfig, q: &TwinQ, target: &TwinQ, sets: &[&Transitions], steps: usize, seed: u64, fresh: Option<u64>, device: &Device) -> Result<QUpdate, Error> {
    let start = Instant::now();
    let transitions = sets.iter().map(|t| t.len).sum();
    let first = sets.iter().find(|t| t.len > 0);
    let (Some(first), true) = (first, steps > 0) else {
        return Ok(QUpdate { q: q.clone(), target: target.clone(), steps: 0, final_loss: f32::NAN, transitions, seconds: start.elapsed().as_secs_f64() });
    };
    let sizes = (first.states.len() / first.len, first.actions.len() / first.len);
    let qc = &config.model.q;
    let ad = device.clone().autodiff();
    let mut model = match fresh {
        Some(init) => super::seeded_init(&ad, init, || crate::model::TwinQConfig::new(sizes.0, sizes.1).with_width(qc.width).with_depth(qc.depth).init(&ad)),
        None => q.clone().to_device(&ad).train(),
    };
    let mut target = target.clone();
    let mut batches = QBatches::new(sets, qc, seed);
    let mut optim = FusedAdam::new(0.9, 0.999, 1e-8);
    let tail = (steps / 10).max(1);
    let (mut tail_sum, mut tail_n) = (0f64, 0usize);
    for step in 1..=steps {
        let loss = td_loss(qc, &model, &target, &batches.next(), sizes, &ad);
        let value: f32 = loss.clone().into_scalar();
        if !value.is_finite() {
            return Err(super::Diverged { model: "q_function (between-episode update)".into(), step, loss: value }.into());
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(qc.learning_rate_schedule.rate(config.train.learning_rate, step, steps), model, grads);
        if step % 2 == 1 {
            target = polyak(target, &model, qc.polyak);
        }
        if step + tail > steps {
            tail_sum += value as f64;
            tail_n += 1;
        }
    }
    let final_loss = (tail_sum / tail_n.max(1) as f64) as f32;
    Ok(QUpdate { q: model.valid(), target, steps, final_loss, transitions, seconds: start.elapsed().as_secs_f64() })
}

/// target <- (1 - tau) * target + tau * source, parameter by parameter (paired by module path).
pub fn polyak<M: Module>(target: M, source: &M, tau: f64) -> M {
    use burn::module::{ModuleMapper, ModuleVisitor, Param};
    use std::collections::HashMap;
    struct Collect {
        path: Vec<String>,
        out: HashMap<String, Tensor<1>>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let t = param.val().inner();
            let n = t.shape().num_elements();
            self.out.insert(self.path.join("."), t.reshape([n]));
        }
    }
    struct Mix {
        path: Vec<String>,
        src: HashMap<String, Tensor<1>>,
        tau: f64,
    }
    impl ModuleMapper for Mix {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let key = self.path.join(".");
            let src = self.src.remove(&key).unwrap_or_else(|| panic!("polyak: no source parameter for {key}"));
            let tau = self.tau;
            param.map(|t| {
                let dims = t.dims();
                let src = src.reshape(dims).to_device(&t.device());
                (t.mul_scalar(1.0 - tau) + src.mul_scalar(tau)).detach()
            })
        }
    }
    let mut c = Collect { path: vec![], out: HashMap::new() };
    source.visit(&mut c);
    target.map(&mut Mix { path: vec![], src: c.out, tau })
}

#[cfg(test)]
mod tests {
    //! A hand-made problem: states are one-hot over three places, one action dimension. From
    //! place 0 and place 1 D_pre always succeeds in one step; place 2 is a way station to place 0.

    use std::path::Path;

    use super::*;
    use crate::model::TwinQConfig;

    const D: usize = 3;

    fn place(k: usize) -> Vec<f32> {
        (0..D).map(|j| (j == k) as u8 as f32).collect()
    }

    /// Transitions `(from, to, reward, done)`, all with action 0.
    fn transitions(rows: &[(usize, usize, f32, f32)]) -> Transitions {
        let mut t = Transitions { len: 0, states: vec![], actions: vec![], rewards: vec![], next_states: vec![], next_actions: vec![], dones: vec![] };
        for &(from, to, r, d) in rows {
            t.states.extend(place(from));
            t.next_states.extend(place(to));
            t.actions.push(0.0);
            t.next_actions.push(0.0);
            t.rewards.push(r);
            t.dones.push(d);
            t.len += 1;
        }
        t
    }

    fn config() -> ExperimentConfig {
        let text = "name = \"q\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\"]\n[model.q]\nwidth = 32\ndepth = 2\nbatch_size = 16\n";
        ExperimentConfig::parse(text, Path::new("q.toml")).unwrap()
    }

    fn d_pre() -> Transitions {
        let mut rows = vec![];
        for _ in 0..20 {
            rows.extend([(0, 0, 1.0, 1.0), (1, 1, 1.0, 1.0), (2, 0, 0.0, 0.0)]);
        }
        transitions(&rows)
    }

    fn q_at(q: &TwinQ, k: usize, device: &Device) -> f32 {
        q.min_q(tensor(place(k), [1, D], device), tensor(vec![0.0], [1, 1], device)).into_scalar()
    }

    /// A Q fitted on D_pre alone (by the update itself, from fresh networks).
    fn prepared(config: &ExperimentConfig, device: &Device) -> (TwinQ, TwinQ) {
        device.seed(3);
        let fresh = TwinQConfig::new(D, 1).with_width(32).with_depth(2).init(device);
        let pre = d_pre();
        let u = update_q(config, &fresh, &fresh, &[&pre], 600, 1, None, device).unwrap();
        (u.q, u.target)
    }

    #[test]
    fn a_between_episode_update_lowers_q_where_the_session_failed() {
        let (config, device) = (config(), Device::default());
        let (q, target) = prepared(&config, &device);
        let before: Vec<f32> = (0..D).map(|k| q_at(&q, k, &device)).collect();
        assert!(before[1] > 0.8, "D_pre says place 1 succeeds: {before:?}");
        // The session's episode: from place 1 the task failed (an operator's reset, say).
        let pre = d_pre();
        let session = transitions(&[(2, 1, 0.0, 0.0), (1, 1, 0.0, 1.0), (1, 1, 0.0, 1.0), (1, 1, 0.0, 1.0)]);
        let u = update_q(&config, &q, &target, &[&pre, &session], 400, 2, None, &device).unwrap();
        let after: Vec<f32> = (0..D).map(|k| q_at(&u.q, k, &device)).collect();
        println!("min Q at the three places: before {before:?}, after {after:?}");
        assert_eq!((u.steps, u.transitions), (400, pre.len + session.len));
        // Place 1 now also ends in failures (drawn more often than its rewarded ends, which
        // are only a tenth of every batch): Q there falls (measured 0.97 -> 0.23).
        assert!(after[1] < before[1] - 0.3, "place 1 failed in the session: {before:?} -> {after:?}");
        // Place 0 never failed: it keeps most of its value (measured 0.96 -> 0.93).
        assert!(after[0] > 0.8 && before[0] - after[0] < (before[1] - after[1]) / 4.0, "{before:?} -> {after:?}");
    }

    #[test]
    fn a_between_episode_update_is_deterministic_and_its_steps_are_its_own() {
        let (config, device) = (config(), Device::default());
        let (q, target) = prepared(&config, &device);
        let pre = d_pre();
        let session = transitions(&[(1, 1, 0.0, 1.0)]);
        let run = |seed| {
            let u = update_q(&config, &q, &target, &[&pre, &session], 50, seed, None, &device).unwrap();
            (0..D).map(|k| q_at(&u.q, k, &device)).collect::<Vec<f32>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8), "the seed draws the batches");
        let none = update_q(&config, &q, &target, &[&pre, &session], 0, 7, None, &device).unwrap();
        assert_eq!(none.steps, 0);
        assert_eq!(q_at(&none.q, 1, &device), q_at(&q, 1, &device), "no steps, no change");
    }

    #[test]
    fn a_retraining_from_fresh_networks_learns_the_session_s_failure_and_is_deterministic() {
        let (config, device) = (config(), Device::default());
        let (q, target) = prepared(&config, &device);
        let pre = d_pre();
        let session = transitions(&[(2, 1, 0.0, 0.0), (1, 1, 0.0, 1.0), (1, 1, 0.0, 1.0), (1, 1, 0.0, 1.0)]);
        let fresh = |init| update_q(&config, &q, &target, &[&pre, &session], 600, 2, Some(init), &device).unwrap();
        let u = fresh(5);
        let at = |q: &TwinQ| (0..D).map(|k| q_at(q, k, &device)).collect::<Vec<f32>>();
        let (before, after) = (at(&q), at(&u.q));
        println!("fresh retraining: before {before:?}, after {after:?}");
        assert!(after[1] < before[1] - 0.3 && after[0] > 0.8, "{before:?} -> {after:?}");
        assert_eq!(at(&fresh(5).q), after, "the same fresh seed, the same networks");
        assert_ne!(at(&fresh(6).q), after, "another fresh seed, other networks");
    }
}
