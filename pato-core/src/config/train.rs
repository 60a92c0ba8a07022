//! `[train]`: what all training shares (run folder, backend, seeds, batch, optimiser).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The burn backend (CPU); chosen here, at the entry point, and nowhere else.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Flex,
    Ndarray,
}

/// The learning rate over a model's step budget.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LearningRateSchedule {
    /// `learning_rate` throughout.
    Constant,
    /// From `learning_rate` down a half cosine to 2 % of it at the last step: the late,
    /// small steps average out the batch noise that a constant rate keeps in the weights.
    Cosine,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The run folder (config, normalisation stats, checkpoints, loss curves).
    pub run_dir: PathBuf,
    pub backend: Backend,
    pub seed: u64,
    /// Training seeds: the models are trained this many times, with seeds `seed`, `seed + 1`,
    /// ..., each into its own run folder (`ExperimentConfig::for_training_seed`); the studies
    /// nest their operators in them.
    pub seeds: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// Fraction of episodes (whole episodes, per task) held out for validation.
    pub validation_fraction: f64,
    /// Validation loss is measured every this many steps.
    pub eval_every: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            run_dir: PathBuf::from("../runs/default"),
            backend: Backend::Flex,
            seed: 0,
            seeds: 1,
            batch_size: 16,
            learning_rate: 1e-3,
            validation_fraction: 0.1,
            eval_every: 100,
        }
    }
}
