//! `pato-train train`: fits the subgoal CVAE, the skill ensemble, the flat ensemble and the twin
//! Q-function on D_pre into the run folder, reusing checkpoints whose settings have not changed.

mod batches;
mod checkpoint;
mod families;
mod fit;
mod fused_adam;
mod q_learning;
mod run_folder;
mod schedule;
mod settings;
mod training_data;

use std::collections::BTreeMap;
use std::fmt;

use burn::prelude::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde_json::json;
use sha2::{Digest, Sha256};

use crate::config::ExperimentConfig;
use crate::data::{Dataset, Episode, Normalizer, Transitions, Windows};
use crate::model::{FlatEnsemble, FlatEnsembleConfig, SkillEnsemble, SkillEnsembleConfig, SubgoalCvae, SubgoalCvaeConfig, TwinQConfig};
use crate::report::LineChart;
use crate::{Error, bridge::EnvSpec};
use crate::seeds::{self, Stream};

pub use fit::{Diverged, FitOptions, LossCurve, fit};
pub use fused_adam::FusedAdam;
pub use q_learning::{QUpdate, polyak, train_q, update_q};
pub use run_folder::{Manifest, ModelEntry, RunError, RunFolder, differences};
pub use batches::{Sampler, gather, split_episodes};
pub(crate) use batches::{eval_indices, tensor};
pub use checkpoint::{checkpoint_parameters, load, parameters};
pub(crate) use checkpoint::{save, write_curve};
pub use families::{cvae_config, flat_config, q_config, skill_config};
pub(crate) use families::train_flat;
pub use settings::model_settings;
pub(crate) use settings::{dataset_fingerprint, fingerprint};
pub use training_data::{TrainingData, at_decision_rate};
// The files' own helpers, for one another (each file takes its parent's names).
use batches::*;
use families::*;

use crate::model::backend_rng::seeded as seeded_init;

/// A model loaded from the checkpoint a warm start continues, with the generator seeded after
/// the load, so that what its training draws (the CVAE's noise) is the same in every run.
fn warm<M>(device: &Device, seed: u64, load: impl FnOnce() -> Result<M, RunError>) -> Result<M, RunError> {
    let model = load()?;
    device.seed(seed);
    Ok(model)
}

/// Seeds the generator for a model that trains alone in its stage: its parameters are drawn on
/// first use, interleaved with what its training draws (the CVAE's noise), as they always were.
fn lazily_seeded<M>(device: &Device, seed: u64, init: impl FnOnce() -> M) -> M {
    device.seed(seed);
    init()
}

pub const SUBGOAL_CVAE: &str = ModelKind::SubgoalCvae.name();
pub const SKILL_ENSEMBLE: &str = ModelKind::SkillEnsemble.name();
pub const FLAT_ENSEMBLE: &str = ModelKind::FlatEnsemble.name();
pub const Q_FUNCTION: &str = ModelKind::QFunction.name();
/// The names of the models `train_all` fits on D_pre alone ([`ModelKind::TRAINED_ON_D_PRE`]).
pub const MODELS: [&str; 3] = [SUBGOAL_CVAE, SKILL_ENSEMBLE, FLAT_ENSEMBLE];

/// The model families. Each is handled by an exhaustive match wherever the families differ
/// (settings, training, loading), so a new family cannot be forgotten in one of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ModelKind {
    SubgoalCvae,
    SkillEnsemble,
    FlatEnsemble,
    /// ThriftyDAgger++'s twin Q-function: trained after the others, by its preparation stage
    /// (`assist::thrifty`), since its targets need the trained policy and its rollouts.
    QFunction,
}

impl ModelKind {
    /// The models `train_all` fits on D_pre alone, in training order.
    pub const TRAINED_ON_D_PRE: [ModelKind; 3] = [ModelKind::SubgoalCvae, ModelKind::SkillEnsemble, ModelKind::FlatEnsemble];

    /// The terms the model's loss sums for an environment of `spec`, as the manifest records them.
    pub fn loss_terms(self, spec: &EnvSpec) -> Vec<String> {
        let terms: &[&str] = match self {
            ModelKind::SubgoalCvae => &["subgoal_reconstruction", "kl"],
            ModelKind::SkillEnsemble if spec.gripper => &["continuous_mse", "gripper_cross_entropy"],
            ModelKind::SkillEnsemble => &["continuous_mse"],
            // The flat policy's Gaussian covers every dimension, the gripper's too.
            ModelKind::FlatEnsemble => &["gaussian_nll"],
            ModelKind::QFunction => &["td"],
        };
        terms.iter().map(|t| t.to_string()).collect()
    }

    /// The checkpoint's name in the run folder and its manifest.
    pub const fn name(self) -> &'static str {
        match self {
            ModelKind::SubgoalCvae => "subgoal_cvae",
            ModelKind::SkillEnsemble => "skill_ensemble",
            ModelKind::FlatEnsemble => "flat_ensemble",
            ModelKind::QFunction => "q_function",
        }
    }
}

/// Version of the networks' code; part of every checkpoint's settings, so checkpoints written
/// by older code are retrained (or refused at load) instead of being misread.
/// 2: the LSTM's candidate gate is 2 sigmoid(x) - 1.
pub const ARCHITECTURE_VERSION: u32 = 2;

pub use crate::data::continuous_actions;

/// One model's line in the closing table.
#[derive(Debug, Clone)]
pub struct ModelReport {
    pub name: String,
    pub steps: usize,
    pub train_loss: f32,
    pub validation_loss: Option<f32>,
    pub seconds: f64,
    pub reused: bool,
}

#[derive(Debug, Clone, Default)]
pub struct TrainReport {
    pub models: Vec<ModelReport>,
}

impl fmt::Display for TrainReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<16} {:>7} {:>12} {:>12} {:>9}", "model", "steps", "train loss", "val loss", "time")?;
        for m in &self.models {
            let val = m.validation_loss.map_or("-".to_string(), |v| format!("{v:.5}"));
            let time = if m.reused { "reused".to_string() } else { format!("{:.1} s", m.seconds) };
            writeln!(f, "{:<16} {:>7} {:>12.5} {:>12} {:>9}", m.name, m.steps, m.train_loss, val, time)?;
        }
        Ok(())
    }
}

/// Trains (or reuses) every model of the config into its run folder.
pub fn train_all(config: &ExperimentConfig, device: &Device, retrain: bool) -> Result<TrainReport, Error> {
    train_all_from(config, device, retrain, None)
}

/// [`train_all`], each model starting from its weights in `warm` (another run folder, e.g. the
/// previous continual round's) instead of fresh ones, for the config's step budgets. A
/// checkpoint's settings then name the one it continued.
pub fn train_all_from(config: &ExperimentConfig, device: &Device, retrain: bool, warm: Option<&RunFolder>) -> Result<TrainReport, Error> {
    let dataset = Dataset::open_for(config)?;
    // The statistics are the new training set's, as a fresh training's: kept from the
    // checkpoint's, the states the sessions add that D_pre never shows (a block turned by the
    // operator) lie tens of its standard deviations out, and their squared errors swamp the
    // losses while the batch norms' running statistics follow them (measured on a blocks round:
    // the CVAE's validation loss 24-50 against 2.7 from scratch, the policy alone 0-32 %).
    let warm_manifest = match warm {
        Some(from) => Some(from.read_manifest()?),
        None => None,
    };
    let data = TrainingData::new(config, &dataset)?;
    let run = RunFolder::new(config.run_dir());
    // Absent before the first training; damaged ones are errors (`?`), not a reason to retrain.
    let mut manifest = run.manifest_if_trained()?.unwrap_or_default();
    if manifest.train_episodes != data.train_episodes || run.normalizer_if_any()?.as_ref() != Some(&data.norm) {
        // A different split or statistics invalidate every checkpoint.
        manifest = Manifest { models: BTreeMap::new(), train_episodes: data.train_episodes.clone(), validation_episodes: data.validation_episodes.clone() };
    }
    run.write_normalizer(&data.norm)?;
    // The run folder's copy of the config says what trained it; an empty copy would say nothing.
    let config_text = crate::files::read_to_string(&config.source)?;
    crate::files::write_bytes(&run.config_path(), config_text.as_bytes())?;

    let mut report = TrainReport::default();
    for (i, kind) in ModelKind::TRAINED_ON_D_PRE.into_iter().enumerate() {
        let name = kind.name();
        let mut settings = model_settings(config, &dataset, kind);
        if let Some(from) = &warm_manifest {
            let from_run = warm.expect("read with its manifest");
            let continued = from.models.get(name).filter(|_| from_run.model_path(name).exists()).ok_or_else(|| RunError::MissingModel { run: from_run.root.clone(), model: name.into() })?;
            settings[run_folder::CONTINUED_FROM] = json!(continued.fingerprint);
        }
        let fp = fingerprint(&settings);
        if !retrain
            && let Some(entry) = manifest.models.get(name)
            && entry.fingerprint == fp
            && run.model_path(name).exists()
        {
            report.models.push(ModelReport { name: name.to_string(), steps: entry.steps, train_loss: entry.final_train_loss, validation_loss: entry.final_validation_loss, seconds: entry.seconds, reused: true });
            continue;
        }
        // Each family seeds its own initialisation with it.
        let seed = seeds::derive(Stream::ModelInit { train_seed: config.train.seed, model: i });
        let (curve, seconds) = match kind {
            ModelKind::SubgoalCvae => train_cvae(config, &data, device, seed, &run, warm)?,
            ModelKind::SkillEnsemble => train_skills(config, &data, device, seed, &run, warm)?,
            ModelKind::FlatEnsemble => train_flat(config, &data, device, seed, &run, warm)?,
            ModelKind::QFunction => unreachable!("not in TRAINED_ON_D_PRE: ThriftyDAgger++'s preparation trains it"),
        };
        write_curve(&run, name, &curve)?;
        let entry = ModelEntry { fingerprint: fp, settings, steps: curve.rows.last().map_or(0, |r| r.0), final_train_loss: curve.final_train(), final_validation_loss: curve.final_validation(), seconds, loss_terms: kind.loss_terms(&data.spec) };
        report.models.push(ModelReport { name: name.to_string(), steps: entry.steps, train_loss: entry.final_train_loss, validation_loss: entry.final_validation_loss, seconds, reused: false });
        manifest.models.insert(name.to_string(), entry);
        // Written after each model, so an interrupted run keeps what it finished.
        run.write_manifest(&manifest)?;
    }
    run.write_manifest(&manifest)?;
    Ok(report)
}
