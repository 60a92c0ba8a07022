//! The run folder: everything training produced, and what it was produced from.
//!
//! ```text
//! runs/<name>/config.toml          the exact config of the last training
//! runs/<name>/normalization.json   statistics of the training split
//! runs/<name>/manifest.json        per model: fingerprint, settings, losses, time; the split
//! runs/<name>/models/<model>.bpk   burn records
//! runs/<name>/losses/<model>.csv   loss curves, and .png plots of them
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::data::Normalizer;
use crate::files::FileError;
use crate::stored::{FileKind, StoredFileError, read_json};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("no trained models in {0} (manifest.json is missing); run `pato-train train <config>` first")]
    NotTrained(PathBuf),
    #[error("model `{model}` in {run} was trained with different settings than the config has now ({differences}); retrain with `pato-train train <config> --retrain`")]
    Mismatch { run: PathBuf, model: String, differences: String },
    #[error("model `{model}` is missing from {run}; run `pato-train train <config>`")]
    MissingModel { run: PathBuf, model: String },
    #[error("{0}: no thresholds; run `pato-train calibrate <config>` first")]
    NotCalibrated(PathBuf),
    #[error("{0}: no such results folder")]
    NoResultsFolder(PathBuf),
    #[error("cannot load {path}: {message}")]
    Record { path: PathBuf, message: String },
    #[error("{0}: no normalisation statistics; run `pato-train train <config>` first")]
    MissingNormalization(PathBuf),
    #[error("{0}: ThriftyDAgger++ is not prepared; run `pato-train train <config>`")]
    NotPrepared(PathBuf),
    #[error("{0}: ThriftyDAgger++ was prepared for other models or settings (rollouts, gate, alpha); run `pato-train train <config>` to prepare it again")]
    PreparedForOtherSettings(PathBuf),
    #[error("{path} is {what}; {remedy}")]
    Damaged { path: PathBuf, what: &'static str, remedy: &'static str },
    #[error(transparent)]
    Stored(#[from] StoredFileError),
    #[error(transparent)]
    File(#[from] FileError),
}

/// The settings key naming the checkpoint (its fingerprint) a warm start trained on from.
pub const CONTINUED_FROM: &str = "continued_from";

const MANIFEST: FileKind = FileKind { name: "training manifest", remedy: "delete the run folder's manifest.json and run `pato-train train <config>` to retrain every model" };
const NORMALIZATION: FileKind = FileKind { name: "normalisation statistics file", remedy: "delete it and run `pato-train train <config>` to recompute it (the checkpoints are retrained too)" };

/// What the manifest records about one trained model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelEntry {
    /// Hash of `settings`; equal fingerprints mean the checkpoint can be reused.
    pub fingerprint: String,
    /// Everything the model depends on: its config section, the shared training settings, the
    /// dataset's identity.
    pub settings: serde_json::Value,
    pub steps: usize,
    pub final_train_loss: f32,
    pub final_validation_loss: Option<f32>,
    pub seconds: f64,
    /// The terms its loss sums (the skill ensemble's gripper cross-entropy only for an action
    /// with a gripper). Absent in manifests written before this key.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub loss_terms: Vec<String>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub models: BTreeMap<String, ModelEntry>,
    /// Episode indices of the training and validation splits.
    pub train_episodes: Vec<usize>,
    pub validation_episodes: Vec<usize>,
}

/// A run folder on disk.
#[derive(Debug, Clone)]
pub struct RunFolder {
    pub root: PathBuf,
}

impl RunFolder {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    pub fn normalizer_path(&self) -> PathBuf {
        self.root.join("normalization.json")
    }
    pub fn manifest_path(&self) -> PathBuf {
        self.root.join("manifest.json")
    }
    pub fn model_path(&self, model: &str) -> PathBuf {
        self.root.join("models").join(format!("{model}.bpk"))
    }
    pub fn loss_csv(&self, model: &str) -> PathBuf {
        self.root.join("losses").join(format!("{model}.csv"))
    }
    pub fn loss_png(&self, model: &str) -> PathBuf {
        self.root.join("losses").join(format!("{model}.png"))
    }
    /// What `pato-train evaluate` measured of the policy alone.
    pub fn evaluation_path(&self) -> PathBuf {
        self.root.join("evaluation.json")
    }

    pub fn read_manifest(&self) -> Result<Manifest, RunError> {
        self.manifest_if_trained()?.ok_or_else(|| RunError::NotTrained(self.root.clone()))
    }

    /// The manifest; `None` before the first training. A damaged one is an error, not absent:
    /// taken for absent, it would retrain every model.
    pub fn manifest_if_trained(&self) -> Result<Option<Manifest>, RunError> {
        Ok(read_json(&self.manifest_path(), MANIFEST)?)
    }

    pub fn write_manifest(&self, manifest: &Manifest) -> Result<(), RunError> {
        Ok(crate::files::write_bytes(&self.manifest_path(), serde_json::to_string_pretty(manifest).expect("manifest serialises").as_bytes())?)
    }

    pub fn read_normalizer(&self) -> Result<Normalizer, RunError> {
        let path = self.normalizer_path();
        self.normalizer_if_any()?.ok_or(RunError::MissingNormalization(path))
    }

    /// The normalisation statistics; `None` before the first training.
    pub fn normalizer_if_any(&self) -> Result<Option<Normalizer>, RunError> {
        Ok(read_json(&self.normalizer_path(), NORMALIZATION)?)
    }

    pub fn write_normalizer(&self, norm: &Normalizer) -> Result<(), RunError> {
        Ok(crate::files::write_bytes(&self.normalizer_path(), serde_json::to_string_pretty(norm).expect("stats serialise").as_bytes())?)
    }

    /// The manifest entry of `model`, checked against the settings the config implies now.
    pub fn checked_entry(&self, manifest: &Manifest, model: &str, settings: &serde_json::Value) -> Result<ModelEntry, RunError> {
        let entry = manifest.models.get(model).ok_or_else(|| RunError::MissingModel { run: self.root.clone(), model: model.into() })?;
        // Which checkpoint a warm start continued is the run's history, not the config's.
        let mut settings = settings.clone();
        if let Some(from) = entry.settings.get(CONTINUED_FROM) {
            settings[CONTINUED_FROM] = from.clone();
        }
        let settings = &settings;
        if &entry.settings != settings {
            let differences = differences("", &entry.settings, settings).join(", ");
            return Err(RunError::Mismatch { run: self.root.clone(), model: model.into(), differences });
        }
        if !self.model_path(model).exists() {
            return Err(RunError::MissingModel { run: self.root.clone(), model: model.into() });
        }
        Ok(entry.clone())
    }
}

/// Dotted keys whose values differ between two JSON trees, with both values.
pub fn differences(prefix: &str, old: &serde_json::Value, new: &serde_json::Value) -> Vec<String> {
    use serde_json::Value;
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter()
                .flat_map(|k| {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    differences(&key, a.get(k).unwrap_or(&Value::Null), b.get(k).unwrap_or(&Value::Null))
                })
                .collect()
        }
        (a, b) if a == b => vec![],
        (a, b) => vec![format!("{prefix}: trained with {a}, config has {b}")],
    }
}
