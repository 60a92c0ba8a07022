//! MLPs batched over ensemble members: K independent networks evaluated by one batched matrix
//! product per layer instead of K small ones. A single network is the K = 1 case.

use burn::nn::{BatchNorm, BatchNormConfig, Initializer};
use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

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
        x.matmul(self.weight.val()) + self.bias.val()
    }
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
    pub fn forward(&self, mut x: Tensor<3>) -> Tensor<3> {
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
