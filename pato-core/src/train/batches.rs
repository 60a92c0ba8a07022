//! The validation split, the batch samplers and the batches they gather.

use super::*;

/// Whole episodes held out for validation, the same fraction of each task, chosen by seed.
pub fn split_episodes(episodes: &[Episode], fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut tasks: Vec<&str> = episodes.iter().map(|e| e.task.as_str()).collect();
    tasks.sort();
    tasks.dedup();
    let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::ValidationSplit { train_seed: seed }));
    let (mut train, mut val) = (vec![], vec![]);
    for task in tasks {
        let mut idx: Vec<usize> = (0..episodes.len()).filter(|&i| episodes[i].task == task).collect();
        idx.shuffle(&mut rng);
        let n_val = ((idx.len() as f64) * fraction).round() as usize;
        let n_val = n_val.min(idx.len().saturating_sub(1));
        val.extend_from_slice(&idx[..n_val]);
        train.extend_from_slice(&idx[n_val..]);
    }
    train.sort();
    val.sort();
    (train, val)
}

/// Epoch-wise shuffled indices, one stream per ensemble member (its own batch order).
pub struct Sampler {
    rng: StdRng,
    order: Vec<usize>,
    pos: usize,
}

impl Sampler {
    pub fn new(len: usize, seed: u64) -> Self {
        // Starts at the end, so the first call shuffles.
        Self { rng: StdRng::seed_from_u64(seed), order: (0..len).collect(), pos: len }
    }

    pub fn next(&mut self, batch: usize, out: &mut Vec<usize>) {
        for _ in 0..batch {
            if self.pos == self.order.len() {
                self.order.shuffle(&mut self.rng);
                self.pos = 0;
            }
            out.push(self.order[self.pos]);
            self.pos += 1;
        }
    }
}

/// The next batch of every member, each from its own stream.
pub(super) fn member_batches(samplers: &mut [Sampler], batch: usize) -> Vec<Vec<usize>> {
    samplers
        .iter_mut()
        .map(|s| {
            let mut idx = Vec::with_capacity(batch);
            s.next(batch, &mut idx);
            idx
        })
        .collect()
}

/// Gathers rows `idx` of a row-major `[n, width]` buffer.
pub fn gather(data: &[f32], width: usize, idx: &[usize], out: &mut Vec<f32>) {
    for &i in idx {
        out.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
}

pub(crate) fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Skill-policy batch tensors for member-specific indices.
pub(super) struct SkillBatch {
    pub(super) states: Tensor<3>,
    pub(super) goals: Tensor<3>,
    pub(super) continuous: Tensor<4>,
    /// None for an action without a gripper.
    pub(super) gripper: Option<Tensor<4>>,
    pub(super) mask: Tensor<4>,
}

pub(super) fn skill_batch(w: &Windows, members: &[Vec<usize>], device: &Device) -> SkillBatch {
    let (k, b, d, l, c) = (members.len(), members[0].len(), w.state_size, w.skill_horizon, w.continuous_actions);
    let (mut s, mut g, mut a, mut grip, mut m) = (vec![], vec![], vec![], Vec::with_capacity(k * b * l * 2), vec![]);
    for idx in members {
        gather(&w.states, d, idx, &mut s);
        gather(&w.goals, d, idx, &mut g);
        gather(&w.actions, l * c, idx, &mut a);
        gather(&w.mask, l, idx, &mut m);
        let mut close = vec![];
        if !w.gripper_close.is_empty() {
            gather(&w.gripper_close, l, idx, &mut close);
        }
        for v in close {
            grip.extend_from_slice(&[1.0 - v, v]);
        }
    }
    SkillBatch {
        states: tensor(s, [k, b, d], device),
        goals: tensor(g, [k, b, d], device),
        continuous: tensor(a, [k, b, l, c], device),
        gripper: (!w.gripper_close.is_empty()).then(|| tensor(grip, [k, b, l, 2], device)),
        mask: tensor(m, [k, b, l, 1], device),
    }
}

pub(crate) fn eval_indices(len: usize, cap: usize) -> Vec<usize> {
    // Evenly spread, so validation cost stays bounded on big datasets.
    let n = len.min(cap);
    (0..n).map(|i| i * len / n.max(1)).collect()
}
