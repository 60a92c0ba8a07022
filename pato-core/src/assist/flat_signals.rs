//! The "PATO w/o hierarchy" ablation's signals: the flat-policy ensemble's mean action, task
//! uncertainty as the action-distribution variance (the members' mean predicted variance) and
//! policy uncertainty as the members' disagreement (variance of their means), both over the
//! continuous actions in (m/step)^2. Calibration and the ablation's agent both read them here.

use burn::prelude::*;

use crate::Error;
use crate::bridge::EnvSpec;
use crate::config::ExperimentConfig;
use crate::data::{Dataset, Normalizer};
use crate::model::FlatEnsemble;
use crate::train::{self, FLAT_ENSEMBLE, RunFolder};

/// The trained flat ensemble with the statistics it was trained on.
pub struct FlatPolicy {
    flat: FlatEnsemble,
    pub norm: Normalizer,
    device: Device,
    pub action_size: usize,
}

/// Per state: the flat signals and the ensemble-mean action.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatSignals {
    pub action: Vec<f32>,
    pub task_uncertainty: f32,
    pub policy_uncertainty: f32,
}

impl FlatPolicy {
    /// Loads the flat ensemble of the run folder, refusing one trained with other settings.
    pub fn load(config: &ExperimentConfig, device: &Device) -> Result<Self, Error> {
        let dataset = Dataset::open_for(config)?;
        let run = RunFolder::new(config.run_dir());
        let manifest = run.read_manifest()?;
        run.checked_entry(&manifest, FLAT_ENSEMBLE, &train::model_settings(config, &dataset, train::ModelKind::FlatEnsemble))?;
        let spec: EnvSpec = dataset.spec().clone();
        let flat = train::load(|| train::flat_config(config, &spec).init(device), &run, FLAT_ENSEMBLE)?;
        Ok(Self { flat, norm: run.read_normalizer()?, device: device.clone(), action_size: spec.action_size })
    }

    /// The flat signals for raw observations, in one batch.
    pub fn signals(&self, observations: &[&[f32]]) -> Vec<FlatSignals> {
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
                FlatSignals { action, task_uncertainty: (spread / c.max(1) as f64) as f32, policy_uncertainty: (disagreement / c.max(1) as f64) as f32 }
            })
            .collect()
    }
}
