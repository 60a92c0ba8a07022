//! ThriftyDAgger's Q-learning of the success probability: twin Q-functions regressed on
//! y = r + gamma (1 - d) min_k Q_target_k(s', pi(s')), with Polyak-averaged target networks and
//! a fixed share of rewarded transitions in every batch (so that success propagates back).
//! The next actions pi(s') come with the transitions (the caller fills them with the policy's
//! own actions); this file only fits.

use burn::prelude::*;

use super::{FitOptions, LossCurve, RunFolder, Sampler, eval_indices, fit, q_config, save, tensor};
use crate::Error;
use crate::bridge::EnvSpec;
use crate::config::ExperimentConfig;
use crate::data::Transitions;
use crate::model::TwinQ;

/// Fits a fresh twin Q on the union of `sets`, measuring the TD loss on `validation`, and saves
/// it as `name`.
#[allow(clippy::too_many_arguments)]
pub fn train_q(config: &ExperimentConfig, spec: &EnvSpec, sets: &[&Transitions], validation: &Transitions, device: &Device, seed: u64, run: &RunFolder, name: &str) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: TwinQ = q_config(config, spec).init(&ad);
    let mut target = model.valid();
    let (d, a) = (spec.observation_size, spec.action_size);
    let q = &config.model.q;
    let rows: Vec<(usize, usize)> = sets.iter().enumerate().flat_map(|(k, t)| (0..t.len).map(move |i| (k, i))).collect();
    let (positive, other): (Vec<(usize, usize)>, Vec<(usize, usize)>) = rows.iter().partition(|&&(k, i)| sets[k].rewards[i] > 0.0);
    let b = q.batch_size;
    let b_pos = if positive.is_empty() { 0 } else { ((b as f64 * q.positive_fraction).floor() as usize).min(b) };
    let (mut pos_sampler, mut other_sampler) = (Sampler::new(positive.len(), seed ^ 0x9051), Sampler::new(other.len(), seed));
    let opts = FitOptions { name, steps: q.steps, learning_rate: config.train.learning_rate, schedule: q.learning_rate_schedule, eval_every: config.train.eval_every };
    let val_idx = eval_indices(validation.len, 1024);
    let td = |m: &TwinQ, target: &TwinQ, batch: &[(&Transitions, usize)], dev: &Device| {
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
        // Sum of both heads' mean squared errors, as ThriftyDAgger's loss_q1 + loss_q2.
        (pred - y).powf_scalar(2.0).mean() * 2.0
    };
    let (mut pi, mut oi) = (vec![], vec![]);
    let target_cell = std::cell::RefCell::new(&mut target);
    let (model, curve, secs) = fit(
        model,
        &opts,
        |m, _| {
            pi.clear();
            oi.clear();
            pos_sampler.next(b_pos, &mut pi);
            other_sampler.next(b - b_pos, &mut oi);
            let batch: Vec<(&Transitions, usize)> = pi.iter().map(|&j| positive[j]).chain(oi.iter().map(|&j| other[j])).map(|(k, i)| (sets[k], i)).collect();
            td(m, &target_cell.borrow(), &batch, &ad)
        },
        |m| {
            if val_idx.is_empty() {
                return None;
            }
            let batch: Vec<_> = val_idx.iter().map(|&i| (validation, i)).collect();
            Some(td(&m.valid(), &target_cell.borrow(), &batch, device).into_scalar())
        },
        |m| {
            let mut t = target_cell.borrow_mut();
            let updated = polyak(std::mem::replace(&mut **t, m.valid()), m, q.polyak);
            **t = updated;
        },
    )?;
    save(&model, run, name)?;
    Ok((curve, secs))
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
