//! What a checkpoint depends on, and its fingerprint: equal settings, interchangeable checkpoints.

use super::*;

/// What a model's checkpoint depends on. Two runs with equal settings produce interchangeable
/// checkpoints; the backend is left out on purpose (a checkpoint loads on either).
pub fn model_settings(config: &ExperimentConfig, dataset: &Dataset, model: ModelKind) -> serde_json::Value {
    let m = &config.model;
    let t = &config.train;
    let specific = match model {
        ModelKind::SubgoalCvae => json!({ "goal_horizon": m.goal_horizon, "subgoal": m.subgoal }),
        ModelKind::SkillEnsemble => json!({ "goal_horizon": m.goal_horizon, "skill_horizon": m.skill_horizon, "ensemble_size": m.ensemble_size, "skill": m.skill }),
        ModelKind::FlatEnsemble => json!({ "ensemble_size": m.ensemble_size, "flat": m.flat }),
        ModelKind::QFunction => json!({ "q": m.q }),
    };
    let mut settings = json!({
        // Bumped whenever a network's code changes what its checkpoint means.
        "architecture": ARCHITECTURE_VERSION,
        "model": specific,
        "train": { "seed": t.seed, "batch_size": t.batch_size, "learning_rate": t.learning_rate, "validation_fraction": t.validation_fraction, "eval_every": t.eval_every },
        "dataset": dataset_fingerprint(dataset),
    });
    // Every model is trained on the normalised data. Named only when it is not the default,
    // so that checkpoints trained before the key existed keep their fingerprints.
    if m.action_std_floor != crate::data::MIN_STD {
        settings["action_std_floor"] = json!(m.action_std_floor);
    }
    if m.action_repeat != 1 {
        settings["action_repeat"] = json!(m.action_repeat);
    }
    settings
}

pub(crate) fn dataset_fingerprint(dataset: &Dataset) -> serde_json::Value {
    // The frames themselves (read at open): a dataset regenerated with other labels or values is
    // another dataset.
    json!({ "episodes": dataset.episodes.len(), "frames": dataset.total_frames(), "hash": dataset.content_hash })
}

pub(crate) fn fingerprint(settings: &serde_json::Value) -> String {
    Sha256::digest(settings.to_string().as_bytes()).iter().take(12).map(|b| format!("{b:02x}")).collect()
}
