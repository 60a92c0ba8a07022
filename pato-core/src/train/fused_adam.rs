//! Adam as one pass over each parameter, its gradient and its two moments.
//!
//! burn's Adam composes the update from tensor ops (scale, add, square, sqrt, divide, ...):
//! about ten passes over memory per parameter, each allocating its result. With 6 M
//! parameters in the skill ensemble that is most of a training step. Here the moments live in
//! one flat buffer per model and each parameter is updated in place by a single loop (split
//! over the cores); the arithmetic is burn's, operation for operation, so the trajectory is
//! the same up to float rounding. The parameters stay burn tensors in the burn module.

use std::collections::HashMap;

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use rayon::prelude::*;

/// Adam(beta_1, beta_2, epsilon) without weight decay, as `burn::optim::Adam`.
#[derive(Debug, Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// Per parameter: where its moments start in the flat buffers, its length, its step count.
    slots: HashMap<ParamId, Slot>,
    first_moment: Vec<f32>,
    second_moment: Vec<f32>,
}

#[derive(Debug, Clone, Copy)]
struct Slot {
    offset: usize,
    len: usize,
    time: i32,
}

/// Elements per task of the parallel update: large enough to amortise the hand-off.
const CHUNK: usize = 1 << 15;

impl FusedAdam {
    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> Self {
        Self { beta_1, beta_2, epsilon, slots: HashMap::new(), first_moment: vec![], second_moment: vec![] }
    }

    /// One update of every parameter of `module` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, learning_rate: f64, module: M, mut grads: GradientsParams) -> M {
        module.map(&mut Mapper { adam: self, grads: &mut grads, learning_rate: learning_rate as f32 })
    }

    fn slot(&mut self, id: ParamId, len: usize) -> Slot {
        let slot = self.slots.entry(id).or_insert_with(|| {
            let offset = self.first_moment.len();
            self.first_moment.resize(offset + len, 0.0);
            self.second_moment.resize(offset + len, 0.0);
            Slot { offset, len, time: 0 }
        });
        assert_eq!(slot.len, len, "a parameter changed size between steps");
        slot.time += 1;
        *slot
    }

    /// `param - lr * adam(grad)`, in place when `param` is an unshared flex tensor.
    fn update<const D: usize>(&mut self, id: ParamId, param: Tensor<D>, grad: Tensor<D>, lr: f32) -> Tensor<D> {
        let n = param.shape().num_elements();
        let slot = self.slot(id, n);
        let coefficients = Coefficients::new(self, slot.time, lr);
        let (m, v) = (&mut self.first_moment[slot.offset..slot.offset + n], &mut self.second_moment[slot.offset..slot.offset + n]);
        let (flex_param, flex_grad) = match (param.clone().try_into_primitive::<Flex>(), grad.clone().try_into_primitive::<Flex>()) {
            (Ok(p), Ok(g)) => (p, g),
            _ => {
                // Another backend: the same arithmetic through host memory.
                let shape = param.shape();
                let device = param.device();
                let mut p: Vec<f32> = param.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 parameters");
                let g: Vec<f32> = grad.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 gradients");
                coefficients.apply(&mut p, &g, m, v);
                return Tensor::from_data(TensorData::new(p, shape), &device);
            }
        };
        // Only the primitives hold the buffers now, so the parameter's is unshared (unless the
        // module is shared elsewhere, in which case it is copied first).
        drop((param, grad));
        let mut p = exact(flex_param);
        let g = exact(flex_grad);
        coefficients.apply(p.storage_mut::<f32>(), g.as_slice::<f32>().expect("contiguous"), m, v);
        Tensor::from_primitive::<Flex>(p)
    }
}

/// A contiguous tensor whose buffer is exactly its elements (no view offset or padding).
fn exact(t: FlexTensor) -> FlexTensor {
    let n = t.layout().num_elements();
    match t.as_slice::<f32>() {
        Some(s) if s.len() == n && t.storage::<f32>().len() == n => t,
        _ => t.to_contiguous(),
    }
}

/// The scalars of one step, as burn's Adam computes them.
#[derive(Debug, Clone, Copy)]
struct Coefficients {
    beta_1: f32,
    beta_2: f32,
    /// sqrt(1 - beta_2^t) / (1 - beta_1^t)
    combined: f32,
    /// epsilon * sqrt(1 - beta_2^t)
    epsilon: f32,
    lr: f32,
}

impl Coefficients {
    fn new(adam: &FusedAdam, time: i32, lr: f32) -> Self {
        let correction_2 = (1.0 - adam.beta_2.powi(time)).sqrt();
        Self { beta_1: adam.beta_1, beta_2: adam.beta_2, combined: correction_2 / (1.0 - adam.beta_1.powi(time)), epsilon: adam.epsilon * correction_2, lr }
    }

    fn apply(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        assert!(p.len() == g.len() && p.len() == m.len() && p.len() == v.len(), "parameter, gradient and moments differ in size");
        let one = |p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]| {
            let (b1, b2) = (self.beta_1, self.beta_2);
            let (f1, f2) = (1.0 - b1, 1.0 - b2);
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = *m * b1 + *g * f1;
                *v = *v * b2 + (*g * *g) * f2;
                let update = (*m * self.combined) / (v.sqrt() + self.epsilon);
                *p -= update * self.lr;
            }
        };
        if p.len() <= CHUNK {
            return one(p, g, m, v);
        }
        p.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .for_each(|(((p, g), m), v)| one(p, g, m, v));
    }
}

struct Mapper<'a> {
    adam: &'a mut FusedAdam,
    grads: &'a mut GradientsParams,
    learning_rate: f32,
}

impl ModuleMapper for Mapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let (require_grad, checkpointing) = (tensor.is_require_grad(), tensor.gradient_checkpointing_strategy());
        let updated = self.adam.update(id, tensor.inner(), grad, self.learning_rate);
        let mut tensor = Tensor::from_inner(updated);
        if let Some(strategy) = checkpointing {
            tensor = tensor.with_gradient_checkpointing_strategy(strategy);
        }
        if require_grad {
            tensor = tensor.require_grad();
        }
        Param::from_mapped_value(id, tensor, mapper)
    }
}

#[cfg(test)]
mod tests {
    use burn::optim::AdamConfig;
    use burn::tensor::Distribution;

    use super::*;
    use crate::model::{EnsembleMlp, EnsembleMlpConfig};

    fn flat(m: &EnsembleMlp) -> Vec<f32> {
        m.layers.iter().flat_map(|l| [l.weight.val().into_data(), l.bias.val().into_data()]).flat_map(|d| d.convert::<f32>().try_into_vec::<f32>().expect("f32")).collect()
    }

    #[test]
    fn the_fused_step_follows_burns_adam() {
        let device = Device::default().autodiff();
        let start: EnsembleMlp = EnsembleMlpConfig::new(2, 5, 3).with_width(16).with_depth(2).with_batch_norm(false).init(&device);
        let x = Tensor::<3>::random([2, 8, 5], Distribution::Normal(0.0, 1.0), &device);
        let loss = |m: &EnsembleMlp| m.forward(x.clone()).powf_scalar(2.0).mean();
        let initial = flat(&start);
        let (mut ours, mut burns) = (start.clone(), start);
        let mut fused = FusedAdam::new(0.9, 0.999, 1e-8);
        let mut reference = AdamConfig::new().with_epsilon(1e-8).init();
        for step in 0..20 {
            let lr = 1e-2 / (1.0 + step as f64);
            ours = fused.step(lr, ours.clone(), GradientsParams::from_grads(loss(&ours).backward(), &ours));
            burns = reference.step(lr, burns.clone(), GradientsParams::from_grads(loss(&burns).backward(), &burns));
        }
        let (a, b) = (flat(&ours), flat(&burns));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-5, "fused and burn Adam differ by up to {worst:e} after 20 steps");
        let moved = a.iter().zip(&initial).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(moved > 1e-3, "the parameters barely moved ({moved:e})");
    }
}
