//! Normalisation statistics, computed on the training split and stored beside the checkpoints.

use serde::{Deserialize, Serialize};

use super::Episode;

pub use crate::config::MIN_STD;

/// Per-dimension mean and standard deviation of observations and of the continuous actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub observation_mean: Vec<f32>,
    pub observation_std: Vec<f32>,
    /// Statistics of the continuous action dimensions (the gripper is a class, not normalised).
    pub action_mean: Vec<f32>,
    pub action_std: Vec<f32>,
    /// Whether the action ends in a gripper command after its continuous dimensions. Files
    /// written before this key all had one; an action without one is written `false`.
    #[serde(default = "with_gripper", skip_serializing_if = "Clone::clone")]
    pub gripper: bool,
}

fn with_gripper() -> bool {
    true
}

fn mean_std<'a>(rows: impl Iterator<Item = &'a [f32]>, width: usize, floor: f32) -> (Vec<f32>, Vec<f32>) {
    let mut sum = vec![0f64; width];
    let mut sq = vec![0f64; width];
    let mut n = 0usize;
    for row in rows {
        for (j, v) in row[..width].iter().enumerate() {
            sum[j] += *v as f64;
            sq[j] += (*v as f64) * (*v as f64);
        }
        n += 1;
    }
    let n = n.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq.iter().zip(&mean).map(|(q, m)| ((q / n - m * m).max(0.0).sqrt() as f32).max(floor)).collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

impl Normalizer {
    /// Statistics over every frame of `episodes`; the first `continuous_actions` action
    /// dimensions are normalised, and `gripper` says whether one more follows them.
    /// Fits both to `episodes`; the actions' standard deviations are floored at
    /// `action_std_floor` (`MIN_STD` unless an experiment's actions are smaller than that: a
    /// floor above their spread would shrink them in the loss beside the gripper's).
    pub fn fit(episodes: &[&Episode], continuous_actions: usize, gripper: bool, action_std_floor: f32) -> Self {
        let frames = || episodes.iter().flat_map(|e| e.frames.iter());
        let width = frames().next().map_or(0, |f| f.observation.len());
        let (observation_mean, observation_std) = mean_std(frames().map(|f| f.observation.as_slice()), width, MIN_STD);
        let (action_mean, action_std) = mean_std(frames().map(|f| f.action.as_slice()), continuous_actions, action_std_floor);
        Self { observation_mean, observation_std, action_mean, action_std, gripper }
    }

    pub fn observation(&self, raw: &[f32], out: &mut Vec<f32>) {
        out.extend(raw.iter().zip(&self.observation_mean).zip(&self.observation_std).map(|((v, m), s)| (v - m) / s));
    }

    pub fn observation_vec(&self, raw: &[f32]) -> Vec<f32> {
        let mut out = Vec::with_capacity(raw.len());
        self.observation(raw, &mut out);
        out
    }

    /// Back to world units for dimension `j` of the observation.
    pub fn denormalize_observation(&self, j: usize, v: f32) -> f32 {
        v * self.observation_std[j] + self.observation_mean[j]
    }

    pub fn continuous_action(&self, raw: &[f32], out: &mut Vec<f32>) {
        out.extend(raw.iter().zip(&self.action_mean).zip(&self.action_std).map(|((v, m), s)| (v - m) / s));
    }

    pub fn denormalize_action(&self, j: usize, v: f32) -> f32 {
        v * self.action_std[j] + self.action_mean[j]
    }

    pub fn continuous_actions(&self) -> usize {
        self.action_mean.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Frame;

    fn episode(actions: &[f32]) -> Episode {
        let frames = actions
            .iter()
            .map(|&a| Frame { observation: vec![0.0], action: vec![a, 1.0], subtask: "reach".into(), decision_point: false, unseen: false, intervention: false, task_uncertainty: None, policy_uncertainty: None, gate_reason: None, done: false, success: false, pose: None })
            .collect();
        Episode { task: "t".into(), seed: None, success: false, frames }
    }

    #[test]
    fn actions_below_the_floor_are_normalised_by_the_floor_and_above_it_by_their_own_spread() {
        // Actions of std 0.002: the default floor hides their spread, a lower one does not.
        let e = episode(&[-0.002, 0.002]);
        assert_eq!(Normalizer::fit(&[&e], 1, true, MIN_STD).action_std, vec![MIN_STD]);
        let own = Normalizer::fit(&[&e], 1, true, 4e-4).action_std[0];
        assert!((own - 0.002).abs() < 1e-6, "{own}");
        // The observations keep their own floor whatever the actions'.
        assert_eq!(Normalizer::fit(&[&e], 1, true, 4e-4).observation_std, vec![MIN_STD]);
    }
}
