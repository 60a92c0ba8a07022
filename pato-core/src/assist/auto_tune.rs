//! Auto-tuned thresholds (`[gate] auto_tune`): the gate holds the ask rate its calibrated
//! thresholds have, as ThriftyDAgger holds its alpha, by moving each threshold to the quantile
//! of its signal over the skill boundaries the robots drove in the session so far.

use super::calibrate::{CalibrationTrajectory, TrajectoryKind};
use super::thrifty::upper_quantile;
use super::Gate;

/// Boundaries before the thresholds move (ThriftyDAgger's `min_states`, 25): fewer make a
/// quantile of a handful of values.
pub const MIN_BOUNDARIES: usize = 25;

/// The signals seen so far and the rates to hold.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoTune {
    /// The share of the held-out calibration steps each calibrated threshold asks at.
    pub gamma_rate: f64,
    pub omega_rate: f64,
    policy_values: Vec<f32>,
    task_values: Vec<f32>,
}

impl AutoTune {
    /// The rates `gate` asks at over a calibration's rollouts of the policy alone: what the
    /// robots drive in a session (the held-out demonstrations where the calibration has no
    /// rollouts). None without such steps.
    pub fn from_calibration(gate: Gate, trajectories: &[CalibrationTrajectory]) -> Option<Self> {
        let of = |kind| trajectories.iter().filter(|t| t.kind == kind).flat_map(|t| &t.steps).collect::<Vec<_>>();
        let rollouts = of(TrajectoryKind::Rollout);
        let steps = if rollouts.is_empty() { of(TrajectoryKind::HeldOut) } else { rollouts };
        if steps.is_empty() {
            return None;
        }
        let share = |above: usize| above as f64 / steps.len() as f64;
        let gamma_rate = share(steps.iter().filter(|s| !(s.policy_uncertainty <= gate.gamma)).count());
        let omega_rate = share(steps.iter().filter(|s| !(s.task_uncertainty <= gate.omega)).count());
        Some(Self { gamma_rate, omega_rate, policy_values: vec![], task_values: vec![] })
    }

    /// A skill boundary the robot drove.
    pub fn record(&mut self, policy_uncertainty: f32, task_uncertainty: f32) {
        if policy_uncertainty.is_finite() && task_uncertainty.is_finite() {
            self.policy_values.push(policy_uncertainty);
            self.task_values.push(task_uncertainty);
        }
    }

    pub fn boundaries(&self) -> usize {
        self.policy_values.len()
    }

    /// `calibrated` with each threshold moved to ask at its held rate over the boundaries so
    /// far; None before [`MIN_BOUNDARIES`] (the calibrated ones stay). A threshold whose rate is
    /// 0 (it never asked on the policy's own states) stays as calibrated: a quantile that asks
    /// at none of the states seen would never ask at a new one either.
    pub fn thresholds(&self, calibrated: Gate) -> Option<Gate> {
        if self.boundaries() < MIN_BOUNDARIES {
            return None;
        }
        let tuned = |values: &[f32], rate: f64, own: f32| if rate > 0.0 { upper_quantile(values, rate).unwrap_or(own) } else { own };
        Some(Gate { gamma: tuned(&self.policy_values, self.gamma_rate, calibrated.gamma), omega: tuned(&self.task_values, self.omega_rate, calibrated.omega) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assist::StepSignals;

    fn trajectory(kind: TrajectoryKind, values: &[(f32, f32)]) -> CalibrationTrajectory {
        let steps = values.iter().enumerate().map(|(step, &(p, t))| StepSignals { step, task_uncertainty: t, policy_uncertainty: p, decision_point: false, unseen: false, subtask: None }).collect();
        CalibrationTrajectory { name: "t".into(), kind, success: true, steps }
    }

    #[test]
    fn the_gate_holds_the_rate_its_calibrated_thresholds_ask_at_on_the_policys_rollouts() {
        // 2 of 10 rollout steps above gamma, 1 above omega; the other kinds do not count.
        let rollout: Vec<(f32, f32)> = (0..10).map(|i| (i as f32, if i == 9 { 5.0 } else { 0.0 })).collect();
        let calibrated = Gate { gamma: 7.5, omega: 1.0 };
        let cal = [trajectory(TrajectoryKind::Rollout, &rollout), trajectory(TrajectoryKind::Perturbed, &[(100.0, 100.0); 10]), trajectory(TrajectoryKind::HeldOut, &[(0.0, 0.0); 10])];
        let mut tune = AutoTune::from_calibration(calibrated, &cal).unwrap();
        assert_eq!((tune.gamma_rate, tune.omega_rate), (0.2, 0.1));
        for i in 0..MIN_BOUNDARIES - 1 {
            tune.record(i as f32, 0.0);
        }
        assert_eq!(tune.thresholds(calibrated), None, "the calibrated thresholds stay until enough boundaries");
        // Now 100 boundaries of policy uncertainty 0..99 and task uncertainty 0..99.
        let mut tune = AutoTune { policy_values: vec![], task_values: vec![], ..tune };
        for i in 0..100 {
            tune.record(i as f32, i as f32);
        }
        let g = tune.thresholds(calibrated).unwrap();
        assert_eq!((g.gamma, g.omega), (80.0, 90.0), "ThriftyDAgger's quantiles at 20 % and 10 %");
        tune.record(f32::NAN, 1.0);
        assert_eq!(tune.boundaries(), 100, "a non-finite signal is not a value to hold a rate over");
        // Without rollouts, the held-out steps; a rate of 0 keeps its threshold.
        let tune = AutoTune::from_calibration(calibrated, &cal[2..]).unwrap();
        assert_eq!((tune.gamma_rate, tune.omega_rate), (0.0, 0.0));
        let mut tune = AutoTune { omega_rate: 0.5, ..tune };
        for i in 0..100 {
            tune.record(i as f32, i as f32);
        }
        assert_eq!(tune.thresholds(calibrated), Some(Gate { gamma: 7.5, omega: 50.0 }));
    }
}
