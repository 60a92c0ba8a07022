//! `[thriftydagger]`: the ThriftyDAgger++ baseline's own settings.

use serde::{Deserialize, Serialize};

/// ThriftyDAgger++ (the paper's baseline), with ThriftyDAgger's own definitions: asks on
/// novelty (ensemble disagreement) above the (1 - alpha) quantile, or on risk (1 - min Q)
/// above its (1 - alpha) quantile, both over the states the robot has driven in the session
/// so far and recomputed after every episode; control returns to the robot when the
/// operator's and the policy's actions differ by less than the mean training discrepancy and
/// the risk is below its median.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThriftyConfig {
    /// alpha: the target rate of switches to the operator.
    pub target_rate: f64,
    /// Risk above which the robot asks before the session has seen `min_states` states
    /// (ThriftyDAgger's a-priori 1 - 0.48).
    pub initial_risk: f32,
    /// Risk below which control may return before then (ThriftyDAgger's 1 - 0.495).
    pub initial_handback_risk: f32,
    /// The thresholds are recomputed only from more states than this (ThriftyDAgger: 25).
    pub min_states: usize,
    /// ThriftyDAgger's iteration: once the session's finished episodes hold this many more
    /// environment (control) steps, Q is retrained at the next episode's end (its code: 2000
    /// environment steps per iteration, `obs_per_iter`).
    pub retrain_every_steps: usize,
    /// Gradient steps of each retraining of Q, from fresh networks (its code: 5 epochs of 5 x 500
    /// = 12500), on D_pre, the prepared rollouts and the session's finished episodes.
    pub q_update_steps: usize,
}

impl Default for ThriftyConfig {
    fn default() -> Self {
        Self { target_rate: 0.01, initial_risk: 0.52, initial_handback_risk: 0.505, min_states: 25, retrain_every_steps: 2000, q_update_steps: 12500 }
    }
}
