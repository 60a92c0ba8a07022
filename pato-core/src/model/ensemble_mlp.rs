//! MLPs batched over ensemble members: K independent networks evaluated by one batched matrix
//! product per layer instead of K small ones. A single network is the K = 1 case.

use burn::nn::{BatchNorm, BatchNormConfig, Initializer};
use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

use super::fused_layer;

/// Slope of the LeakyReLU used throughout PATO's networks (paper, Table "PATO hyperparameters").
pub const LEAKY_SLOPE: f64 = 0.2;

/// burn's default Linear initialiser, for a `[K, rows, d_out]` parameter of a layer with `d_in` inputs.
pub(crate) fn kaiming(shape: [usize; 3], d_in: usize, d_out: usize, device: &Device) -> Param<Tensor<3>> {
    Initializer::KaimingUniform { gain: 1.0 / 3f64.sqrt(), fan_out_only: false }.init_with(shape, Some(d_in), Some(d_out), device)
}

/// K linear layers `y_k = x_k W_k + b_k`.
#[derive(Config, Debug)]
pub struct EnsembleLinearConfig {
    pub members: usize,
    pub d_input: usize,
    pub d_output: usize,
}

#[derive(Module, Debug)]
pub struct EnsembleLinear {
    /// `[K, d_input, d_output]`
    pub weight: Param<Tensor<3>>,
    /// `[K, 1, d_output]`
    pub bias: Param<Tensor<3>>,
}

impl EnsembleLinearConfig {
    pub fn init(&self, device: &Device) -> EnsembleLinear {
        let (k, i, o) = (self.members, self.d_input, self.d_output);
        // Same initialiser as burn's Linear (bias included), drawn independently per member.
        EnsembleLinear { weight: kaiming([k, i, o], i, o, device), bias: kaiming([k, 1, o], i, o, device) }
    }
}

impl EnsembleLinear {
    /// # Shapes
    /// - input: `[K, batch, d_input]`, or `[1, batch, d_input]` to feed every member the same input
    /// - output: `[K, batch, d_output]`
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        if let Some(y) = plain_flex_forward(&x, &self.weight.val(), &self.bias.val()) {
            return y;
        }
        x.matmul(self.weight.val()) + self.bias.val()
    }
}

/// `x W + b` on plain flex tensors (inference: validation losses, the Q-function's targets, BC
/// rollouts) through PATO's own products, so that these numbers too are the same on every
/// machine (`small_matmul`): burn's product picks its blocking from the CPU's cache sizes.
/// `None` on any other backend.
fn plain_flex_forward(x: &Tensor<3>, weight: &Tensor<3>, bias: &Tensor<3>) -> Option<Tensor<3>> {
    use burn::backend::Flex;
    let [members, rows, d_in] = x.dims();
    let [k, _, d_out] = weight.dims();
    let plain = |t: &Tensor<3>| t.clone().try_into_primitive::<Flex>().ok().map(super::host_ops::contiguous);
    let (xs, ws, bs) = (plain(x)?, plain(weight)?, plain(bias)?);
    let (xs, ws, bs) = (super::host_ops::slice(&xs), super::host_ops::slice(&ws), super::host_ops::slice(&bs));
    let mut out = vec![0f32; k * rows * d_out];
    for m in 0..k {
        let input = if members == 1 { &xs[..rows * d_in] } else { &xs[m * rows * d_in..(m + 1) * rows * d_in] };
        let y = &mut out[m * rows * d_out..(m + 1) * rows * d_out];
        for row in y.chunks_exact_mut(d_out) {
            row.copy_from_slice(&bs[m * d_out..(m + 1) * d_out]);
        }
        super::small_matmul::matmul(rows, d_in, d_out, input, (d_in, 1), &ws[m * d_in * d_out..(m + 1) * d_in * d_out], (d_out, 1), y, d_out, true);
    }
    Some(Tensor::from_primitive::<Flex>(super::host_ops::flex(out, [k, rows, d_out])))
}

/// Batch normalisation with separate statistics per member: `[K, B, F]` is viewed as `[B, K*F]`
/// for burn's `BatchNorm`, so train/eval behaviour and running statistics are burn's own.
#[derive(Module, Debug)]
pub struct EnsembleBatchNorm {
    pub norm: BatchNorm,
    pub members: usize,
    pub features: usize,
}

impl EnsembleBatchNorm {
    pub fn new(members: usize, features: usize, device: &Device) -> Self {
        Self { norm: BatchNormConfig::new(members * features).init(device), members, features }
    }

    /// # Shapes
    /// - input: `[K, batch, F]`
    /// - output: `[K, batch, F]`
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [k, b, f] = x.dims();
        let flat = x.swap_dims(0, 1).reshape([b, k * f]);
        self.norm.forward(flat).reshape([b, k, f]).swap_dims(0, 1)
    }

    /// Whether the next forward pass uses the batch's statistics (training), as burn's `BatchNorm` decides.
    fn uses_batch_statistics(&self) -> bool {
        self.norm.training.is_enabled()
    }

    /// Folds a batch's statistics (`[K * F]` each, biased variance) into the running ones, as
    /// burn's `BatchNorm` does in training.
    fn update_running(&self, mean: Vec<f32>, var: Vec<f32>, device: &Device) {
        let momentum = self.norm.momentum;
        let fold = |running: Tensor<1>, batch: Vec<f32>| {
            let batch = Tensor::<1>::from_data(TensorData::new(batch, [self.members * self.features]), device);
            running.to_device(device).mul_scalar(1.0 - momentum).add(batch.mul_scalar(momentum)).detach()
        };
        self.norm.running_mean.update(fold(self.norm.running_mean.value_sync(), mean));
        self.norm.running_var.update(fold(self.norm.running_var.value_sync(), var));
    }
}

/// `depth` linear layers of `width` units (the last one outputs `d_output`), with batch norm
/// (optional) and LeakyReLU(0.2) between them.
#[derive(Config, Debug)]
pub struct EnsembleMlpConfig {
    pub members: usize,
    pub d_input: usize,
    pub d_output: usize,
    #[config(default = 128)]
    pub width: usize,
    #[config(default = 3)]
    pub depth: usize,
    #[config(default = true)]
    pub batch_norm: bool,
}

#[derive(Module, Debug)]
pub struct EnsembleMlp {
    pub layers: Vec<EnsembleLinear>,
    pub norms: Vec<EnsembleBatchNorm>,
}

impl EnsembleMlpConfig {
    pub fn init(&self, device: &Device) -> EnsembleMlp {
        assert!(self.depth >= 1, "an MLP needs at least one layer");
        let mut layers = Vec::with_capacity(self.depth);
        let mut norms = Vec::new();
        let mut d = self.d_input;
        for i in 0..self.depth {
            let out = if i + 1 == self.depth { self.d_output } else { self.width };
            layers.push(EnsembleLinearConfig::new(self.members, d, out).init(device));
            if self.batch_norm && i + 1 < self.depth {
                norms.push(EnsembleBatchNorm::new(self.members, out, device));
            }
            d = out;
        }
        EnsembleMlp { layers, norms }
    }
}

impl EnsembleMlp {
    /// # Shapes
    /// - input: `[K, batch, d_input]` (or `[1, batch, d_input]`, shared by all members)
    /// - output: `[K, batch, d_output]`
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        if fused_layer::applies(&x) && self.norms.iter().all(EnsembleBatchNorm::uses_batch_statistics) {
            return self.forward_fused(x);
        }
        self.forward_composed(x)
    }

    /// Training on flex: each layer one fused op (`fused_layer`).
    fn forward_fused(&self, mut x: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            let norm = if i < last { self.norms.get(i) } else { None };
            let affine = norm.map(|n| fused_layer::Norm { gamma: n.norm.gamma.val(), beta: n.norm.beta.val(), epsilon: n.norm.epsilon });
            let slope = (i < last).then_some(LEAKY_SLOPE as f32);
            let device = x.device();
            let out = fused_layer::forward(x, layer.weight.val(), layer.bias.val(), affine, slope);
            if let (Some(n), Some((mean, var))) = (norm, out.batch_stats) {
                n.update_running(mean, var, &device);
            }
            x = out.output;
        }
        x
    }

    /// The same MLP composed from burn ops: every backend, inference, and the reference the
    /// fused layers are tested against.
    ///
    /// # Shapes
    /// As in `forward`.
    pub fn forward_composed(&self, mut x: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                if let Some(norm) = self.norms.get(i) {
                    x = norm.forward(x);
                }
                x = leaky_relu(x, LEAKY_SLOPE);
            }
        }
        x
    }
}
