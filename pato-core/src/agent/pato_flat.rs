//! The "PATO w/o hierarchy" ablation: the flat-policy ensemble acts every step (ensemble-mean
//! action); task uncertainty is the action-distribution variance (the members' mean predicted
//! variance), policy uncertainty the members' disagreement (variance of their means), both over
//! the continuous actions in (m/step)^2. Its thresholds are calibrated like PATO's, by the
//! max-margin rule on the same held-out and perturbed trajectories.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Agent, AgentDecision, RequestReason};
use crate::Error;
use crate::assist::{CalibrationTrajectory, Gate, StepSignals, ThresholdChoice, labelled_frames, labelled_values, max_margin};
use crate::bridge::{Env, EnvSpec};
use crate::config::{ExperimentConfig, Method};
use crate::data::{Dataset, Normalizer};
use crate::model::FlatEnsemble;
use crate::train::{self, FLAT_ENSEMBLE, RunFolder};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlatThresholds {
    pub omega: ThresholdChoice,
    pub gamma: ThresholdChoice,
}

pub struct PatoFlat {
    flat: FlatEnsemble,
    norm: Normalizer,
    device: Device,
    action_size: usize,
    pub thresholds: FlatThresholds,
}

/// Per state: (ensemble-mean action, task uncertainty, policy uncertainty).
type FlatSignals = (Vec<f32>, f32, f32);

impl PatoFlat {
    /// Loads the flat ensemble of the run folder and calibrates its thresholds on `env`.
    pub fn load(config: &ExperimentConfig, env: &mut dyn Env, device: &Device) -> Result<Self, Error> {
        let dataset = Dataset::open(&config.dataset_dir())?;
        let run = RunFolder::new(config.run_dir());
        let manifest = run.read_manifest()?;
        run.checked_entry(&manifest, FLAT_ENSEMBLE, &train::model_settings(config, &dataset, FLAT_ENSEMBLE))?;
        let spec: EnvSpec = dataset.spec().clone();
        let flat = train::load(train::flat_config(config, &spec).init(device), &run, FLAT_ENSEMBLE)?;
        let norm = run.read_normalizer()?;
        let mut agent = Self {
            flat,
            norm,
            device: device.clone(),
            action_size: spec.action_size,
            thresholds: FlatThresholds { omega: max_margin(&[], &[]), gamma: max_margin(&[], &[]) },
        };
        let this = &agent;
        let mut actor = |obs: &[f32], _restart: bool| this.signals(&[obs]).swap_remove(0).0;
        let frames = labelled_frames(config, env, &mut actor)?;
        let trajectories: Vec<CalibrationTrajectory> = frames
            .into_iter()
            .map(|t| {
                let obs: Vec<&[f32]> = t.frames.iter().map(|f| f.0.as_slice()).collect();
                let signals = this.signals(&obs);
                let steps = t
                    .frames
                    .iter()
                    .zip(signals)
                    .enumerate()
                    .map(|(step, (f, (_, tu, pu)))| StepSignals { step, task_uncertainty: tu, policy_uncertainty: pu, decision_point: f.1, unseen: f.2 })
                    .collect();
                CalibrationTrajectory { name: t.name, kind: t.kind, success: t.success, steps }
            })
            .collect();
        let ((tp, tn), (pp, pn)) = labelled_values(&trajectories, config.gate.unseen_per_segment);
        agent.thresholds = FlatThresholds { omega: max_margin(&tp, &tn), gamma: max_margin(&pp, &pn) };
        Ok(agent)
    }

    fn gate(&self) -> Gate {
        Gate { gamma: self.thresholds.gamma.value, omega: self.thresholds.omega.value }
    }

    /// The flat signals for raw observations, in one batch.
    fn signals(&self, observations: &[&[f32]]) -> Vec<FlatSignals> {
        let r = observations.len();
        let d = self.norm.observation_mean.len();
        let mut data = Vec::with_capacity(r * d);
        for o in observations {
            self.norm.observation(o, &mut data);
        }
        let states = Tensor::<3>::from_data(TensorData::new(data, [1, r, d]), &self.device);
        let dist = self.flat.forward(states);
        let [k, _, a] = dist.mean.dims();
        let mean: Vec<f32> = dist.mean.into_data().try_into_vec::<f32>().expect("f32 tensor");
        let log_std: Vec<f32> = dist.log_std.into_data().try_into_vec::<f32>().expect("f32 tensor");
        let c = self.norm.continuous_actions();
        (0..r)
            .map(|robot| {
                let at = |m: usize, j: usize| (m * r + robot) * a + j;
                let mut action = Vec::with_capacity(a);
                let (mut spread, mut disagreement) = (0.0f64, 0.0f64);
                for j in 0..a {
                    let scale = if j < c { self.norm.action_std[j] as f64 } else { 1.0 };
                    let means: Vec<f64> = (0..k).map(|m| mean[at(m, j)] as f64).collect();
                    let mu = means.iter().sum::<f64>() / k as f64;
                    if j < c {
                        action.push(self.norm.denormalize_action(j, mu as f32));
                        spread += (0..k).map(|m| (2.0 * log_std[at(m, j)] as f64).exp()).sum::<f64>() / k as f64 * scale * scale;
                        disagreement += means.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / k as f64 * scale * scale;
                    } else {
                        action.push(if mu > 0.0 { 1.0 } else { -1.0 });
                    }
                }
                (action, (spread / c.max(1) as f64) as f32, (disagreement / c.max(1) as f64) as f32)
            })
            .collect()
    }
}

impl Agent for PatoFlat {
    fn method(&self) -> Method {
        Method::PatoFlat
    }

    fn restart(&mut self, _robot: usize) {}

    fn resume(&mut self, _robot: usize, observation: &[f32]) -> bool {
        let (_, tu, pu) = self.signals(&[observation]).swap_remove(0);
        self.gate().decide(pu, tu, false).assist
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        debug_assert!(robots.iter().all(|r| r.1.len() == self.norm.observation_mean.len()));
        let obs: Vec<&[f32]> = robots.iter().map(|r| r.1).collect();
        let gate = self.gate();
        self.signals(&obs)
            .into_iter()
            .map(|(action, tu, pu)| {
                debug_assert_eq!(action.len(), self.action_size);
                let d = gate.decide(pu, tu, false);
                match (d.unseen_state, d.uncertain_task) {
                    (true, _) => AgentDecision::ask(RequestReason::UnseenState, Some(tu), Some(pu)),
                    (false, true) => AgentDecision::ask(RequestReason::UncertainTask, Some(tu), Some(pu)),
                    _ => AgentDecision::act(action, Some(tu), Some(pu)),
                }
            })
            .collect()
    }
}
