//! The training loop every model shares: Adam (fused, one pass per parameter), a progress bar
//! with the current loss (or, without a terminal, a plain progress line every 30 s), validation
//! every `eval_every` steps, a loss curve, and a clear error on divergence.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;

use crate::config::LearningRateSchedule;
use super::fused_adam::FusedAdam;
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
    let mut optim = FusedAdam::new(0.9, 0.999, 1e-8);
    let bar = progress::bar(opts.steps as u64, "steps");
    bar.set_prefix(opts.name.to_string());
    let mut curve = LossCurve::default();
    let (mut interval_sum, mut interval_n) = (0f64, 0usize);
    // indicatif draws nothing without a terminal (a log file, nohup, a batch job): print lines.
    let mut plain = bar.is_hidden().then(|| PlainProgress::new(opts.name, opts.steps));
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
        if let Some(p) = plain.as_mut() {
            p.record(step, value);
        }
        if step % opts.eval_every == 0 || step == opts.steps {
            let train = (interval_sum / interval_n as f64) as f32;
            let val = validate(&model);
            curve.rows.push((step, train, val));
            if let Some(p) = plain.as_mut() {
                p.validation = val.or(p.validation);
            }
            bar.set_message(match val {
                Some(v) => format!("{}: train {train:.4}, validation {v:.4}", opts.name),
                None => format!("{}: train {train:.4}", opts.name),
            });
            (interval_sum, interval_n) = (0.0, 0);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if let Some(p) = plain.as_mut() {
        p.print(opts.steps);
    }
    Ok((model, curve, start.elapsed().as_secs_f64()))
}

/// How often the plain progress line is printed.
const PLAIN_EVERY: Duration = Duration::from_secs(15);

/// The progress line printed when no terminal shows the bar: model, step, the mean loss since
/// the last line, the last validation loss, the rate and the time left.
struct PlainProgress {
    name: String,
    steps: usize,
    start: Instant,
    last_print: Instant,
    loss_sum: f64,
    loss_n: usize,
    validation: Option<f32>,
}

impl PlainProgress {
    fn new(name: &str, steps: usize) -> Self {
        let now = Instant::now();
        Self { name: name.to_string(), steps, start: now, last_print: now, loss_sum: 0.0, loss_n: 0, validation: None }
    }

    fn record(&mut self, step: usize, loss: f32) {
        self.loss_sum += loss as f64;
        self.loss_n += 1;
        if self.last_print.elapsed() >= PLAIN_EVERY {
            self.print(step);
        }
    }

    fn print(&mut self, step: usize) {
        let elapsed = self.start.elapsed().as_secs_f64();
        let rate = step as f64 / elapsed.max(1e-9);
        let eta = (self.steps - step.min(self.steps)) as f64 / rate.max(1e-9);
        let loss = if self.loss_n > 0 { format!("{:.4}", self.loss_sum / self.loss_n as f64) } else { "-".into() };
        let val = self.validation.map_or("-".to_string(), |v| format!("{v:.4}"));
        println!("{}: step {step}/{}, loss {loss}, validation {val}, {rate:.1} steps/s, ETA {eta:.0} s", self.name, self.steps);
        (self.loss_sum, self.loss_n) = (0.0, 0);
        self.last_print = Instant::now();
    }
}
