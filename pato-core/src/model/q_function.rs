//! ThriftyDAgger's Q-function: Q(s, a) = probability of reaching the goal from s after a, an MLP
//! 128 wide and 3 layers deep with LeakyReLU(0.2) and a sigmoid output. Twin Q (two members of
//! one batched MLP) with target networks updated by Polyak averaging.

use burn::prelude::*;
use burn::tensor::activation::sigmoid;

use super::ensemble_mlp::{EnsembleMlp, EnsembleMlpConfig};

#[derive(Config, Debug)]
pub struct TwinQConfig {
    pub state_size: usize,
    pub action_size: usize,
    #[config(default = "crate::config::QModelConfig::default().width")]
    pub width: usize,
    #[config(default = "crate::config::QModelConfig::default().depth")]
    pub depth: usize,
}

#[derive(Module, Debug)]
pub struct TwinQ {
    /// Two members: Q1 and Q2.
    pub mlp: EnsembleMlp,
}

impl TwinQConfig {
    pub fn init(&self, device: &Device) -> TwinQ {
        // No batch norm: target networks and one-sample risk queries are simpler without it.
        let mlp = EnsembleMlpConfig::new(2, self.state_size + self.action_size, 1)
            .with_width(self.width)
            .with_depth(self.depth)
            .with_batch_norm(false)
            .init(device);
        TwinQ { mlp }
    }
}

impl TwinQ {
    /// Success probability from both heads.
    ///
    /// # Shapes
    /// - state: `[batch, state]`, action: `[batch, action]` (normalised)
    /// - output: `[2, batch]`
    pub fn forward(&self, state: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let input = Tensor::cat(vec![state, action], 1).unsqueeze_dim::<3>(0);
        sigmoid(self.mlp.forward(input)).squeeze_dim(2)
    }

    /// The pessimistic estimate min(Q1, Q2).
    ///
    /// # Shapes
    /// - output: `[batch]`
    pub fn min_q(&self, state: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        self.forward(state, action).min_dim(0).squeeze_dim(0)
    }
}
