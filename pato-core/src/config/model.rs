//! `[model]`: the hierarchical policy's horizons and every network's size and step budget.

use serde::{Deserialize, Serialize};

use super::LearningRateSchedule;

/// Smallest standard deviation used: a dimension that barely varies in the data (a quaternion
/// component, say) must not blow up under normalisation.
pub const MIN_STD: f32 = 1e-2;

fn is_one(n: &usize) -> bool {
    *n == 1
}

/// The hierarchical policy's horizons and every network's size and training budget.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// H: the subgoal is the state H steps ahead.
    pub goal_horizon: usize,
    /// L: actions per skill; a new subgoal is sampled every L steps.
    pub skill_horizon: usize,
    /// Control steps per decision of every learned policy (skills, flat ensemble, Q-function,
    /// BC): a decision's motion is spread evenly over its steps and its gripper command held,
    /// and the policies learn from D_pre at that rate (`Episode::at_decision_rate`), so H and L
    /// count decisions. With D_pre at a person's pace (`dataset.expert_speed`), about
    /// 1 / expert_speed keeps a decision's motion near one step of the script's.
    #[serde(skip_serializing_if = "is_one")]
    pub action_repeat: usize,
    /// K: ensemble members of the skill policy and of the flat policy.
    pub ensemble_size: usize,
    /// The smallest standard deviation the continuous actions are normalised by (their own
    /// where larger).
    pub action_std_floor: f32,
    pub subgoal: SubgoalModelConfig,
    pub skill: SkillModelConfig,
    pub flat: FlatModelConfig,
    pub q: QModelConfig,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            goal_horizon: 7,
            skill_horizon: 7,
            action_repeat: 1,
            ensemble_size: 5,
            action_std_floor: MIN_STD,
            subgoal: SubgoalModelConfig::default(),
            skill: SkillModelConfig::default(),
            flat: FlatModelConfig::default(),
            q: QModelConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SubgoalModelConfig {
    pub latent: usize,
    pub width: usize,
    pub depth: usize,
    /// Weight of the KL term of the ELBO.
    pub beta: f64,
    pub steps: usize,
    /// The learning rate over the steps: constant, as in the paper. Decaying it narrows the
    /// prior's branches (fewer subgoals on the less likely side of a decision).
    pub learning_rate_schedule: LearningRateSchedule,
}

impl Default for SubgoalModelConfig {
    fn default() -> Self {
        Self { latent: 128, width: 128, depth: 5, beta: 1.0, steps: 4000, learning_rate_schedule: LearningRateSchedule::Constant }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkillModelConfig {
    pub mlp_width: usize,
    pub mlp_depth: usize,
    pub lstm_hidden: usize,
    pub steps: usize,
    /// The learning rate over the steps: decayed, so that the last steps average out the batch
    /// noise a constant rate leaves in the weights (the paper's is constant).
    pub learning_rate_schedule: LearningRateSchedule,
}

impl Default for SkillModelConfig {
    fn default() -> Self {
        Self { mlp_width: 256, mlp_depth: 3, lstm_hidden: 256, steps: 3000, learning_rate_schedule: LearningRateSchedule::Cosine }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlatModelConfig {
    pub width: usize,
    pub depth: usize,
    pub steps: usize,
    /// As the skill ensemble's, so that the ablation (and BC, which trains this model) gets the
    /// same recipe.
    pub learning_rate_schedule: LearningRateSchedule,
}

impl Default for FlatModelConfig {
    fn default() -> Self {
        Self { width: 256, depth: 3, steps: 3000, learning_rate_schedule: LearningRateSchedule::Cosine }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QModelConfig {
    pub width: usize,
    pub depth: usize,
    /// Discount of the success-probability target (ThriftyDAgger: 0.9999, so that Q stays a
    /// probability of success rather than a steps-to-go measure).
    pub discount: f64,
    /// Target networks move this fraction toward the online ones per step (ThriftyDAgger's
    /// Polyak factor 0.995, i.e. tau = 0.005).
    pub polyak: f64,
    pub steps: usize,
    /// Transitions per step (ThriftyDAgger: half its policy batch of 100).
    pub batch_size: usize,
    /// Share of each batch drawn from the rewarded (successful final) transitions, so that
    /// success propagates back (ThriftyDAgger: 0.1).
    pub positive_fraction: f64,
    /// Constant, as in ThriftyDAgger (its targets move with the Polyak-averaged networks).
    pub learning_rate_schedule: LearningRateSchedule,
}

impl Default for QModelConfig {
    fn default() -> Self {
        Self { width: 128, depth: 3, discount: 0.9999, polyak: 0.005, steps: 3000, batch_size: 50, positive_fraction: 0.1, learning_rate_schedule: LearningRateSchedule::Constant }
    }
}
