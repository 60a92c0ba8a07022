//! The hierarchical assistive policy as one object, loaded from a run folder: sample subgoals
//! for a state, get each ensemble member's L-step plan toward a subgoal, and the plan PATO
//! executes (z from the prior -> one subgoal -> ensemble mean). The uncertainty gate is built on
//! exactly these calls.

use std::sync::Mutex;

use burn::prelude::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::Error;
use crate::assist::SubgoalTracking;
use crate::bridge::EnvSpec;
use crate::config::ExperimentConfig;
use crate::data::{Dataset, Normalizer};
use crate::model::{FrozenDecoder, FrozenSkills, SkillEnsemble, SubgoalCvae};
use crate::train::{self, RunFolder, SKILL_ENSEMBLE, SUBGOAL_CVAE};

/// Each member's plan for one state and subgoal, in world units.
#[derive(Debug, Clone, PartialEq)]
pub struct MemberPlans {
    pub members: usize,
    pub horizon: usize,
    pub continuous_actions: usize,
    /// `[K, L, continuous]` delta end-effector positions (metres per step).
    pub continuous: Vec<f32>,
    /// `[K, L]` probability that the gripper should be closed; empty without a gripper.
    pub close_probability: Vec<f32>,
}

impl MemberPlans {
    /// The ensemble-mean plan as environment actions: `L` rows of `[continuous..., gripper]`,
    /// the gripper closed (+1) where the members' mean close probability exceeds one half (no
    /// gripper value for an action without one).
    pub fn mean_actions(&self) -> Vec<Vec<f32>> {
        let (k, l, c) = (self.members, self.horizon, self.continuous_actions);
        (0..l)
            .map(|t| {
                let mut a: Vec<f32> = (0..c).map(|j| (0..k).map(|m| self.continuous[(m * l + t) * c + j]).sum::<f32>() / k as f32).collect();
                if !self.close_probability.is_empty() {
                    let p = (0..k).map(|m| self.close_probability[m * l + t]).sum::<f32>() / k as f32;
                    a.push(if p > 0.5 { 1.0 } else { -1.0 });
                }
                a
            })
            .collect()
    }
}

/// A trained hierarchical policy, in inference mode.
pub struct AssistivePolicy {
    pub device: Device,
    pub spec: EnvSpec,
    pub norm: Normalizer,
    /// The trained burn modules (the reference implementation).
    pub cvae: SubgoalCvae,
    pub skills: SkillEnsemble,
    /// Frozen copies of the decoder and the ensemble that every inference call below runs on.
    pub decoder: FrozenDecoder,
    pub frozen_skills: FrozenSkills,
    pub members: usize,
    pub skill_horizon: usize,
    /// Control steps per decision (`model.action_repeat`): each action it proposes is that
    /// many steps' motion.
    pub action_repeat: usize,
    /// Plan steps the policy uncertainty averages over.
    pub disagreement_steps: usize,
    /// How a running skill's subgoal follows the robot between boundaries.
    pub subgoal_tracking: SubgoalTracking,
    /// Where the end-effector position sits in the observation.
    pub eef_start: usize,
    /// The policy's own random stream for prior samples, so that results are reproducible for
    /// a seed whatever else draws random numbers in the process.
    rng: Mutex<SmallRng>,
}

impl AssistivePolicy {
    /// Loads the CVAE and skill ensemble of `config`'s run folder, refusing checkpoints trained
    /// with other settings than the config has now.
    pub fn load(config: &ExperimentConfig, device: &Device) -> Result<Self, Error> {
        let dataset = Dataset::open_for(config)?;
        let run = RunFolder::new(config.run_dir());
        let manifest = run.read_manifest()?;
        for model in [train::ModelKind::SubgoalCvae, train::ModelKind::SkillEnsemble] {
            run.checked_entry(&manifest, model.name(), &train::model_settings(config, &dataset, model))?;
        }
        let spec = dataset.spec().clone();
        let norm = run.read_normalizer()?;
        let cvae = train::load(|| train::cvae_config(config, &spec).init(device), &run, SUBGOAL_CVAE)?;
        let skills = train::load(|| train::skill_config(config, &spec).init(device), &run, SKILL_ENSEMBLE)?;
        let eef_start = spec
            .slice("eef_pos")
            .map(|s| s.start)
            .ok_or_else(|| Error::MissingObservation { env: spec.name.clone(), slice: "eef_pos" })?;
        Ok(Self {
            device: device.clone(),
            members: config.model.ensemble_size,
            skill_horizon: config.model.skill_horizon,
            action_repeat: config.model.action_repeat,
            disagreement_steps: config.gate.disagreement_steps,
            subgoal_tracking: config.gate.subgoal_tracking,
            spec,
            norm,
            decoder: FrozenDecoder::new(&cvae),
            frozen_skills: FrozenSkills::new(&skills),
            cvae,
            skills,
            eef_start,
            rng: Mutex::new(SmallRng::seed_from_u64(config.gate.seed)),
        })
    }

    /// Restarts the policy's random stream.
    pub fn reseed(&self, seed: u64) {
        *self.rng.lock().unwrap() = SmallRng::seed_from_u64(seed);
    }

    /// `rows` latent vectors from the unit Gaussian prior, `[rows, latent]`.
    pub fn prior_samples(&self, rows: usize) -> Tensor<2> {
        Tensor::from_data(TensorData::new(self.prior_latents(rows), [rows, self.cvae.latent]), &self.device)
    }

    /// The same draws as `prior_samples`, as a row-major `[rows, latent]` vector.
    pub fn prior_latents(&self, rows: usize) -> Vec<f32> {
        let mut rng = self.rng.lock().unwrap();
        (0..rows * self.cvae.latent).map(|_| rng.sample(StandardNormal)).collect()
    }

    /// The normalised state as a `[1, state]` tensor.
    pub fn state(&self, observation: &[f32]) -> Tensor<2> {
        self.states(&[observation])
    }

    /// Normalised states of several robots as one `[R, state]` tensor.
    pub fn states(&self, observations: &[&[f32]]) -> Tensor<2> {
        Tensor::from_data(TensorData::new(self.normalized(observations), [observations.len(), self.spec.observation_size]), &self.device)
    }

    /// Normalised states, row-major `[R, state]`.
    pub fn normalized(&self, observations: &[&[f32]]) -> Vec<f32> {
        let mut data = Vec::with_capacity(observations.len() * self.spec.observation_size);
        for o in observations {
            self.norm.observation(o, &mut data);
        }
        data
    }

    /// `n` subgoals sampled from the prior for one state, normalised: `[n, state]`.
    pub fn sample_subgoals(&self, observation: &[f32], n: usize) -> Tensor<2> {
        self.sample_subgoals_batch(&[observation], n).squeeze_dim(0)
    }

    /// `n` subgoals for each of R states: `[R, n, state]`.
    pub fn sample_subgoals_batch(&self, observations: &[&[f32]], n: usize) -> Tensor<3> {
        let data = self.subgoals_raw(observations, n);
        Tensor::from_data(TensorData::new(data, [observations.len(), n, self.spec.observation_size]), &self.device)
    }

    /// `n` normalised subgoals for each of R states, row-major `[R * n, state]`.
    pub fn subgoals_raw(&self, observations: &[&[f32]], n: usize) -> Vec<f32> {
        self.latents_and_subgoals(observations, n).1
    }

    /// `n` prior latents for each of R states and the normalised subgoals they decode to,
    /// row-major: `([R * n, latent], [R * n, state])`.
    pub fn latents_and_subgoals(&self, observations: &[&[f32]], n: usize) -> (Vec<f32>, Vec<f32>) {
        let z = self.prior_latents(observations.len() * n);
        let subgoals = self.decoder.sample_with(&self.normalized(observations), &z);
        (z, subgoals)
    }

    /// The normalised subgoal each of R states decodes to with its own latent (`[R, latent]`),
    /// row-major `[R, state]`.
    pub fn subgoals_from_latents(&self, observations: &[&[f32]], latents: &[f32]) -> Vec<f32> {
        self.decoder.sample_with(&self.normalized(observations), latents)
    }

    /// End-effector positions of normalised subgoals `[n, state]`, in world units (`n` rows of x, y, z).
    pub fn subgoal_eef_positions(&self, subgoals: Tensor<2>) -> Vec<[f32; 3]> {
        let [n, _] = subgoals.dims();
        let eef: Vec<f32> = subgoals.narrow(1, self.eef_start, 3).into_data().try_into_vec::<f32>().expect("f32 tensor");
        (0..n)
            .map(|i| std::array::from_fn(|j| self.norm.denormalize_observation(self.eef_start + j, eef[i * 3 + j])))
            .collect()
    }

    /// Every member's plan toward a normalised subgoal `[1, state]`.
    pub fn member_plans(&self, observation: &[f32], subgoal: Tensor<2>) -> MemberPlans {
        self.member_plans_batch(&[observation], subgoal).pop().expect("one robot")
    }

    /// Every member's plan for each of R robots, toward their normalised subgoals `[R, state]`,
    /// in one batched forward pass.
    pub fn member_plans_batch(&self, observations: &[&[f32]], subgoals: Tensor<2>) -> Vec<MemberPlans> {
        self.plans_batch(observations, subgoals, self.skill_horizon)
    }

    fn plans_batch(&self, observations: &[&[f32]], subgoals: Tensor<2>, steps: usize) -> Vec<MemberPlans> {
        let goals: Vec<f32> = subgoals.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 tensor");
        self.plans_raw(observations, &goals, steps)
    }

    /// Every member's first `steps` actions toward normalised subgoals, row-major `[R, state]`.
    pub fn plans_raw(&self, observations: &[&[f32]], goals: &[f32], steps: usize) -> Vec<MemberPlans> {
        let plan = self.frozen_skills.forward_steps(&self.normalized(observations), goals, steps);
        let (k, r, l, c) = (self.frozen_skills.members.len(), observations.len(), steps, self.frozen_skills.continuous_actions);
        let (raw, close) = (plan.continuous, plan.close_probability);
        (0..r)
            .map(|robot| {
                let mut continuous = Vec::with_capacity(k * l * c);
                let mut close_probability = Vec::with_capacity(k * l);
                for m in 0..k {
                    let base = (m * r + robot) * l;
                    for t in 0..l {
                        for j in 0..c {
                            continuous.push(self.norm.denormalize_action(j, raw[(base + t) * c + j]));
                        }
                        if !close.is_empty() {
                            close_probability.push(close[base + t]);
                        }
                    }
                }
                MemberPlans { members: k, horizon: l, continuous_actions: c, continuous, close_probability }
            })
            .collect()
    }

    /// What PATO executes: one subgoal from the prior, the ensemble-mean plan toward it.
    pub fn executed_plan(&self, observation: &[f32]) -> (Tensor<2>, MemberPlans) {
        let subgoal = self.sample_subgoals(observation, 1);
        let plans = self.member_plans(observation, subgoal.clone());
        (subgoal, plans)
    }
}
