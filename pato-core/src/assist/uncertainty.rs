//! PATO's two uncertainty signals.
//!
//! - Task uncertainty: the variance of the end-effector positions of N subgoals sampled from the
//!   prior for the current state (mean over x, y, z), in world units (m^2). Several plausible
//!   continuations spread the subgoals out; one continuation keeps them together.
//! - Policy uncertainty: the disagreement of the K skill policies on the chosen subgoal: the
//!   variance across members of each continuous action (delta end-effector position, in
//!   (m/step)^2), averaged over action dimensions and the first `gate.disagreement_steps` steps
//!   of the plan (default 1: the action about to be executed; the later, autoregressively
//!   extrapolated steps disagree even on seen states and blur the signal). The gripper is
//!   left out: its command is a class, and a variance of probabilities would not share the
//!   continuous dimensions' units (its disagreement shows up in the positions that follow it).

use burn::prelude::*;

use crate::assistive_policy::{AssistivePolicy, MemberPlans};

/// Variance of `[n, 3]` positions per axis, averaged over the axes.
pub fn position_spread(positions: &[[f32; 3]]) -> f32 {
    let n = positions.len().max(1) as f64;
    let mut total = 0.0;
    for j in 0..3 {
        let mean = positions.iter().map(|p| p[j] as f64).sum::<f64>() / n;
        total += positions.iter().map(|p| (p[j] as f64 - mean).powi(2)).sum::<f64>() / n;
    }
    (total / 3.0) as f32
}

/// Ensemble disagreement of the first `steps` steps of a set of member plans (see the module docs).
pub fn plan_disagreement(plans: &MemberPlans, steps: usize) -> f32 {
    let (k, l, c) = (plans.members, plans.horizon, plans.continuous_actions);
    let steps = steps.clamp(1, l.max(1));
    let mut total = 0.0f64;
    for t in 0..steps {
        for j in 0..c {
            let v = |m: usize| plans.continuous[(m * l + t) * c + j] as f64;
            let mean = (0..k).map(v).sum::<f64>() / k as f64;
            total += (0..k).map(|m| (v(m) - mean).powi(2)).sum::<f64>() / k as f64;
        }
    }
    (total / (steps * c).max(1) as f64) as f32
}

/// Both signals for one state, plus what the policy would execute.
#[derive(Debug, Clone)]
pub struct Signals {
    pub task_uncertainty: f32,
    pub policy_uncertainty: f32,
    /// The subgoal the plans head for, normalised, `[1, state]`.
    pub subgoal: Tensor<2>,
    /// The prior sample it was decoded from, `[latent]`: a skill keeps it to decode its subgoal
    /// again as the robot moves (`SubgoalTracking::Latent`).
    pub latent: Vec<f32>,
    pub plans: MemberPlans,
}

impl AssistivePolicy {
    /// Task uncertainty from `n` prior samples (m^2).
    pub fn task_uncertainty(&self, observation: &[f32], n: usize) -> f32 {
        position_spread(&self.subgoal_eef_positions(self.sample_subgoals(observation, n)))
    }

    /// Both signals for one state: `n` subgoals for the task uncertainty, one of them (the first
    /// prior sample, as good as any) is the subgoal the ensemble plans toward.
    pub fn signals(&self, observation: &[f32], n: usize) -> Signals {
        self.signals_batch(&[observation], n).pop().expect("one robot")
    }

    /// Both signals for R robots in one batch: `R * n` subgoals through the decoder at once,
    /// then the K plans of every robot in one ensemble pass. The plans hold only the
    /// `gate.disagreement_steps` steps the signal averages over (the first is what executes).
    pub fn signals_batch(&self, observations: &[&[f32]], n: usize) -> Vec<Signals> {
        let n = n.max(1);
        let d = self.spec.observation_size;
        let (latents, subgoals) = self.latents_and_subgoals(observations, n); // [R * n, latent], [R * n, D]
        let l = latents.len() / (observations.len() * n).max(1);
        let chosen: Vec<f32> = (0..observations.len()).flat_map(|robot| subgoals[robot * n * d..(robot * n + 1) * d].iter().copied()).collect();
        let plans = self.plans_raw(observations, &chosen, self.disagreement_steps.max(1));
        plans
            .into_iter()
            .enumerate()
            .map(|(robot, plans)| {
                let positions: Vec<[f32; 3]> = (0..n)
                    .map(|i| std::array::from_fn(|j| self.norm.denormalize_observation(self.eef_start + j, subgoals[(robot * n + i) * d + self.eef_start + j])))
                    .collect();
                Signals {
                    task_uncertainty: position_spread(&positions),
                    policy_uncertainty: plan_disagreement(&plans, self.disagreement_steps),
                    subgoal: Tensor::from_data(TensorData::new(chosen[robot * d..(robot + 1) * d].to_vec(), [1, d]), &self.device),
                    latent: latents[robot * n * l..(robot * n + 1) * l].to_vec(),
                    plans,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_the_mean_per_axis_variance() {
        let p = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!((position_spread(&p) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(position_spread(&[[1.0, 2.0, 3.0]; 4]), 0.0);
    }

    #[test]
    fn disagreement_is_zero_when_members_agree() {
        let agree = MemberPlans { members: 2, horizon: 1, continuous_actions: 2, continuous: vec![0.1, 0.2, 0.1, 0.2], close_probability: vec![0.0, 1.0] };
        assert_eq!(plan_disagreement(&agree, 1), 0.0);
        let differ = MemberPlans { continuous: vec![0.0, 0.0, 0.2, 0.0], ..agree.clone() };
        // var of {0, 0.2} = 0.01 in one of two dimensions.
        assert!((plan_disagreement(&differ, 1) - 0.005).abs() < 1e-7);
        // Two steps, members differ only in the second: counted only when asked for.
        let later = MemberPlans { horizon: 2, continuous_actions: 1, continuous: vec![0.0, 0.0, 0.0, 0.2], close_probability: vec![0.0; 4], ..agree };
        assert_eq!(plan_disagreement(&later, 1), 0.0);
        assert!((plan_disagreement(&later, 2) - 0.005).abs() < 1e-7);
    }
}
