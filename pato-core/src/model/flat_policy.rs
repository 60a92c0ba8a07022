//! The flat-policy ensemble of the "PATO w/o hierarchy" ablation: K stochastic policies
//! pi(a | s) with Gaussian heads (mean and log standard deviation per action dimension, on
//! normalised actions; the gripper command is treated as a continuous value), trained by
//! likelihood.

use burn::prelude::*;

use super::ensemble_mlp::{EnsembleMlp, EnsembleMlpConfig};

#[derive(Config, Debug)]
pub struct FlatEnsembleConfig {
    #[config(default = "crate::config::ModelConfig::default().ensemble_size")]
    pub members: usize,
    pub state_size: usize,
    pub action_size: usize,
    #[config(default = "crate::config::FlatModelConfig::default().width")]
    pub width: usize,
    #[config(default = "crate::config::FlatModelConfig::default().depth")]
    pub depth: usize,
    #[config(default = true)]
    pub batch_norm: bool,
}

#[derive(Module, Debug)]
pub struct FlatEnsemble {
    pub mlp: EnsembleMlp,
    pub action_size: usize,
}

/// Per member Gaussian action distributions.
#[derive(Debug, Clone)]
pub struct GaussianActions {
    /// `[K, batch, action]`
    pub mean: Tensor<3>,
    /// `[K, batch, action]`
    pub log_std: Tensor<3>,
}

impl FlatEnsembleConfig {
    pub fn init(&self, device: &Device) -> FlatEnsemble {
        let mlp = EnsembleMlpConfig::new(self.members, self.state_size, 2 * self.action_size)
            .with_width(self.width)
            .with_depth(self.depth)
            .with_batch_norm(self.batch_norm)
            .init(device);
        FlatEnsemble { mlp, action_size: self.action_size }
    }
}

impl FlatEnsemble {
    /// # Shapes
    /// - state: `[K, batch, state]` or `[1, batch, state]`
    /// - output: `[K, batch, action]` means and log standard deviations
    pub fn forward(&self, state: Tensor<3>) -> GaussianActions {
        let out = self.mlp.forward(state);
        GaussianActions {
            mean: out.clone().narrow(2, 0, self.action_size),
            log_std: out.narrow(2, self.action_size, self.action_size).clamp(-5.0, 2.0),
        }
    }

    /// Gaussian negative log-likelihood per sample and dimension (without the constant), summed
    /// over members.
    ///
    /// # Shapes
    /// - dist: from `forward`
    /// - action: `[K, batch, action]`
    /// - output: `[1]`
    pub fn loss(&self, dist: GaussianActions, action: Tensor<3>) -> Tensor<1> {
        let [_, b, a] = action.dims();
        let z = (action - dist.mean) / dist.log_std.clone().exp();
        let nll = z.powf_scalar(2.0) * 0.5 + dist.log_std;
        nll.sum() / (b * a) as f64
    }
}
