//! The subgoal predictor p(s_g | s, z): a conditional VAE over the state H steps ahead, with an
//! inference network q(z | s, s_g) for training and a unit Gaussian prior for sampling. Encoder
//! and decoder are MLPs 128 wide and 5 deep with batch norm and LeakyReLU(0.2); latent 128.

use burn::prelude::*;
use burn::tensor::Distribution;

use super::ensemble_mlp::{EnsembleMlp, EnsembleMlpConfig};

#[derive(Config, Debug)]
pub struct SubgoalCvaeConfig {
    pub state_size: usize,
    #[config(default = "crate::config::SubgoalModelConfig::default().latent")]
    pub latent: usize,
    #[config(default = "crate::config::SubgoalModelConfig::default().width")]
    pub width: usize,
    #[config(default = "crate::config::SubgoalModelConfig::default().depth")]
    pub depth: usize,
    #[config(default = true)]
    pub batch_norm: bool,
}

#[derive(Module, Debug)]
pub struct SubgoalCvae {
    /// q(z | s, s_g): outputs mean and log standard deviation.
    pub encoder: EnsembleMlp,
    /// p(s_g | s, z)
    pub decoder: EnsembleMlp,
    pub latent: usize,
}

impl SubgoalCvaeConfig {
    pub fn init(&self, device: &Device) -> SubgoalCvae {
        let mlp = |d_in, d_out| {
            EnsembleMlpConfig::new(1, d_in, d_out).with_width(self.width).with_depth(self.depth).with_batch_norm(self.batch_norm).init(device)
        };
        SubgoalCvae {
            encoder: mlp(2 * self.state_size, 2 * self.latent),
            decoder: mlp(self.state_size + self.latent, self.state_size),
            latent: self.latent,
        }
    }
}

/// The terms of the negative ELBO, each averaged over the batch.
#[derive(Debug, Clone)]
pub struct CvaeLoss {
    /// Sum of squared errors of the reconstructed subgoal (normalised units).
    pub reconstruction: Tensor<1>,
    /// KL(q(z | s, s_g) || N(0, I)), summed over latent dimensions.
    pub kl: Tensor<1>,
}

impl SubgoalCvae {
    /// Decodes subgoals for states and latents.
    ///
    /// # Shapes
    /// - state: `[batch, state]`
    /// - z: `[batch, latent]`
    /// - output: `[batch, state]`
    pub fn decode(&self, state: Tensor<2>, z: Tensor<2>) -> Tensor<2> {
        let input = Tensor::cat(vec![state, z], 1).unsqueeze_dim::<3>(0);
        self.decoder.forward(input).squeeze_dim(0)
    }

    /// Samples `n` subgoals per state from the prior.
    ///
    /// # Shapes
    /// - state: `[batch, state]`
    /// - output: `[batch, n, state]`
    pub fn sample(&self, state: Tensor<2>, n: usize) -> Tensor<3> {
        let [b, _] = state.dims();
        let z = super::backend_rng::exclusive(|| Tensor::<2>::random([b * n, self.latent], Distribution::Normal(0.0, 1.0), &state.device()));
        self.sample_with(state, z)
    }

    /// Decodes given prior samples: `n = z_rows / batch` subgoals per state.
    ///
    /// # Shapes
    /// - state: `[batch, state]`
    /// - z: `[batch * n, latent]`, the first n rows for the first state, and so on
    /// - output: `[batch, n, state]`
    pub fn sample_with(&self, state: Tensor<2>, z: Tensor<2>) -> Tensor<3> {
        let [b, d] = state.dims();
        let n = z.dims()[0] / b;
        let repeated = state.unsqueeze_dim::<3>(1).expand([b, n, d]).reshape([b * n, d]);
        self.decode(repeated, z).reshape([b, n, d])
    }

    /// The ELBO terms for a batch of (state, subgoal) pairs.
    ///
    /// # Shapes
    /// - state, goal: `[batch, state]`
    pub fn loss(&self, state: Tensor<2>, goal: Tensor<2>) -> CvaeLoss {
        let [b, _] = state.dims();
        let stats = self.encoder.forward(Tensor::cat(vec![state.clone(), goal.clone()], 1).unsqueeze_dim::<3>(0)).squeeze_dim::<2>(0);
        let mean = stats.clone().narrow(1, 0, self.latent);
        // Bounded so an early outlier cannot overflow exp().
        let log_std = stats.narrow(1, self.latent, self.latent).clamp(-8.0, 4.0);
        let std = log_std.clone().exp();
        let eps = Tensor::<2>::random([b, self.latent], Distribution::Normal(0.0, 1.0), &mean.device());
        let z = mean.clone() + std.clone() * eps;
        let reconstructed = self.decode(state, z);
        let reconstruction = (reconstructed - goal).powf_scalar(2.0).sum() / b as f64;
        let kl = ((mean.powf_scalar(2.0) + std.powf_scalar(2.0) - 1.0) * 0.5 - log_std).sum() / b as f64;
        CvaeLoss { reconstruction, kl }
    }
}
