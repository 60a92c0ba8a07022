//! The training loop every model shares: Adam, a progress bar with the current loss, validation
//! every `eval_every` steps, a loss curve, and a clear error on divergence.

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;

use crate::config::LearningRateSchedule;
use crate::progress;

/// Loss values over training: (step, mean train loss since the last row, validation loss).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LossCurve {
    pub rows: Vec<(usize, f32, Option<f32>)>,
}

impl LossCurve {
    pub fn final_train(&self) -> f32 {
        self.rows.last().map_or(f32::NAN, |r| r.1)
    }
    pub fn final_validation(&self) -> Option<f32> {
        self.rows.last().and_then(|r| r.2)
    }

    pub fn to_csv(&self) -> String {
        let mut s = String::from("step,train_loss,validation_loss\n");
        for (step, train, val) in &self.rows {
            s.push_str(&format!("{step},{train},{}\n", val.map(|v| v.to_string()).unwrap_or_default()));
        }
        s
    }
}

#[derive(Debug, thiserror::Error)]
#[error("training `{model}` diverged at step {step}: the loss is {loss}; lower train.learning_rate or check the dataset")]
pub struct Diverged {
    pub model: String,
    pub step: usize,
    pub loss: f32,
}

pub struct FitOptions<'a> {
    pub name: &'a str,
    pub steps: usize,
    pub learning_rate: f64,
    pub schedule: LearningRateSchedule,
    pub eval_every: usize,
}

/// Trains `model` for `opts.steps` Adam(0.9, 0.999) steps at the schedule's rate. `loss` builds the step's loss,
/// `validate` measures the validation loss of an inference copy, `after_step` sees the
/// updated model (target networks hook in there).
pub fn fit<M: Module>(
    mut model: M,
    opts: &FitOptions<'_>,
    mut loss: impl FnMut(&M, usize) -> Tensor<1>,
    mut validate: impl FnMut(&M) -> Option<f32>,
    mut after_step: impl FnMut(&M),
) -> Result<(M, LossCurve, f64), Diverged> {
    let start = Instant::now();
    // PyTorch's epsilon, as in the paper's setup (burn's default is 1e-5).
    let mut optim = AdamConfig::new().with_beta_1(0.9).with_beta_2(0.999).with_epsilon(1e-8).init();
    let bar = progress::bar(opts.steps as u64, "steps");
    bar.set_prefix(opts.name.to_string());
    let mut curve = LossCurve::default();
    let (mut interval_sum, mut interval_n) = (0f64, 0usize);
    for step in 1..=opts.steps {
        let l = loss(&model, step);
        let value: f32 = l.clone().into_scalar();
        if !value.is_finite() {
            bar.abandon();
            return Err(Diverged { model: opts.name.into(), step, loss: value });
        }
        let grads = GradientsParams::from_grads(l.backward(), &model);
        model = optim.step(opts.schedule.rate(opts.learning_rate, step, opts.steps), model, grads);
        after_step(&model);
        interval_sum += value as f64;
        interval_n += 1;
        if step % opts.eval_every == 0 || step == opts.steps {
            let train = (interval_sum / interval_n as f64) as f32;
            let val = validate(&model);
            curve.rows.push((step, train, val));
            bar.set_message(match val {
                Some(v) => format!("{}: train {train:.4}, validation {v:.4}", opts.name),
                None => format!("{}: train {train:.4}", opts.name),
            });
            (interval_sum, interval_n) = (0.0, 0);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok((model, curve, start.elapsed().as_secs_f64()))
}
