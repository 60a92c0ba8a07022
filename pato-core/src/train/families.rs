//! Each model family's network config (from the experiment's) and its trainer on D_pre.

use super::*;

pub fn cvae_config(config: &ExperimentConfig, spec: &EnvSpec) -> SubgoalCvaeConfig {
    let m = &config.model.subgoal;
    SubgoalCvaeConfig::new(spec.observation_size).with_latent(m.latent).with_width(m.width).with_depth(m.depth)
}

pub fn skill_config(config: &ExperimentConfig, spec: &EnvSpec) -> SkillEnsembleConfig {
    let m = &config.model;
    SkillEnsembleConfig::new(spec.observation_size, continuous_actions(spec), m.skill_horizon)
        .with_members(m.ensemble_size)
        .with_gripper(spec.gripper)
        .with_mlp_width(m.skill.mlp_width)
        .with_mlp_depth(m.skill.mlp_depth)
        .with_lstm_hidden(m.skill.lstm_hidden)
}

pub fn flat_config(config: &ExperimentConfig, spec: &EnvSpec) -> FlatEnsembleConfig {
    let m = &config.model;
    FlatEnsembleConfig::new(spec.observation_size, spec.action_size).with_members(m.ensemble_size).with_width(m.flat.width).with_depth(m.flat.depth)
}

pub fn q_config(config: &ExperimentConfig, spec: &EnvSpec) -> TwinQConfig {
    TwinQConfig::new(spec.observation_size, spec.action_size).with_width(config.model.q.width).with_depth(config.model.q.depth)
}

pub(super) fn train_cvae(config: &ExperimentConfig, data: &TrainingData, device: &Device, seed: u64, run: &RunFolder, warm: Option<&RunFolder>) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: SubgoalCvae = match warm {
        Some(from) => super::warm(device, seed, || load(|| cvae_config(config, &data.spec).init(&ad), from, SUBGOAL_CVAE))?,
        None => super::lazily_seeded(device, seed, || cvae_config(config, &data.spec).init(&ad)),
    };
    let (b, d, beta) = (config.train.batch_size, data.spec.observation_size, config.model.subgoal.beta);
    let w = &data.train;
    let mut sampler = Sampler::new(w.len, seed);
    let val_idx = eval_indices(data.validation.len, 1024);
    let (mut idx, mut s, mut g) = (vec![], vec![], vec![]);
    let opts = FitOptions { name: SUBGOAL_CVAE, steps: config.model.subgoal.steps, learning_rate: config.train.learning_rate, schedule: config.model.subgoal.learning_rate_schedule, eval_every: config.train.eval_every };
    let (model, curve, secs) = fit(
        model,
        &opts,
        |m, _| {
            idx.clear();
            s.clear();
            g.clear();
            sampler.next(b, &mut idx);
            gather(&w.states, d, &idx, &mut s);
            gather(&w.goals, d, &idx, &mut g);
            let l = m.loss(tensor(s.clone(), [b, d], &ad), tensor(g.clone(), [b, d], &ad));
            l.reconstruction + l.kl * beta
        },
        |m| {
            if val_idx.is_empty() {
                return None;
            }
            let v = m.valid();
            let (mut s, mut g) = (vec![], vec![]);
            gather(&data.validation.states, d, &val_idx, &mut s);
            gather(&data.validation.goals, d, &val_idx, &mut g);
            let l = v.loss(tensor(s, [val_idx.len(), d], device), tensor(g, [val_idx.len(), d], device));
            Some((l.reconstruction + l.kl * beta).into_scalar())
        },
        |_| {},
    )?;
    save(&model, run, SUBGOAL_CVAE)?;
    Ok((curve, secs))
}

pub(super) fn train_skills(config: &ExperimentConfig, data: &TrainingData, device: &Device, seed: u64, run: &RunFolder, warm: Option<&RunFolder>) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: SkillEnsemble = match warm {
        Some(from) => super::warm(device, seed, || load(|| skill_config(config, &data.spec).init(&ad), from, SKILL_ENSEMBLE))?,
        None => super::lazily_seeded(device, seed, || skill_config(config, &data.spec).init(&ad)),
    };
    let (k, b) = (config.model.ensemble_size, config.train.batch_size);
    let w = &data.train;
    let mut samplers: Vec<Sampler> = (0..k).map(|m| Sampler::new(w.len, seeds::derive(Stream::SkillMemberBatches { model_seed: seed, member: m }))).collect();
    let val_idx = eval_indices(data.validation.len, 512);
    let opts = FitOptions { name: SKILL_ENSEMBLE, steps: config.model.skill.steps, learning_rate: config.train.learning_rate, schedule: config.model.skill.learning_rate_schedule, eval_every: config.train.eval_every };
    let (model, curve, secs) = fit(
        model,
        &opts,
        |m, _| {
            let members = member_batches(&mut samplers, b);
            let batch = skill_batch(w, &members, &ad);
            let plan = m.forward(batch.states, batch.goals);
            let (mse, ce) = m.loss(plan, batch.continuous, batch.gripper, batch.mask);
            // Reported per member, like the validation loss.
            ce.map_or(mse.clone(), |ce| mse + ce) / k as f64
        },
        |m| {
            if val_idx.is_empty() {
                return None;
            }
            let v = m.valid();
            // Every member on the same validation windows.
            let batch = skill_batch(&data.validation, &vec![val_idx.clone(); k], device);
            let plan = v.forward(batch.states, batch.goals);
            let (mse, ce) = v.loss(plan, batch.continuous, batch.gripper, batch.mask);
            Some(ce.map_or(mse.clone(), |ce| mse + ce).into_scalar::<f32>() / k as f32)
        },
        |_| {},
    )?;
    save(&model, run, SKILL_ENSEMBLE)?;
    Ok((curve, secs))
}

pub(crate) fn train_flat(config: &ExperimentConfig, data: &TrainingData, device: &Device, seed: u64, run: &RunFolder, warm: Option<&RunFolder>) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: FlatEnsemble = match warm {
        Some(from) => super::warm(device, seed, || load(|| flat_config(config, &data.spec).init(&ad), from, FLAT_ENSEMBLE))?,
        // Nothing after the initialisation draws.
        None => super::seeded_init(device, seed, || flat_config(config, &data.spec).init(&ad)),
    };
    let (k, b, d, a) = (config.model.ensemble_size, config.train.batch_size, data.spec.observation_size, data.spec.action_size);
    let w = &data.train;
    let mut samplers: Vec<Sampler> = (0..k).map(|m| Sampler::new(w.len, seeds::derive(Stream::FlatMemberBatches { model_seed: seed, member: m }))).collect();
    let val_idx = eval_indices(data.validation.len, 1024);
    let opts = FitOptions { name: FLAT_ENSEMBLE, steps: config.model.flat.steps, learning_rate: config.train.learning_rate, schedule: config.model.flat.learning_rate_schedule, eval_every: config.train.eval_every };
    let batch = |w: &Windows, members: &[Vec<usize>], dev: &Device| {
        let (mut s, mut act) = (vec![], vec![]);
        for idx in members {
            gather(&w.states, d, idx, &mut s);
            gather(&w.first_action, a, idx, &mut act);
        }
        let n = members[0].len();
        (tensor(s, [members.len(), n, d], dev), tensor(act, [members.len(), n, a], dev))
    };
    let (model, curve, secs) = fit(
        model,
        &opts,
        |m, _| {
            let members = member_batches(&mut samplers, b);
            let (s, act) = batch(w, &members, &ad);
            m.loss(m.forward(s), act) / k as f64
        },
        |m| {
            if val_idx.is_empty() {
                return None;
            }
            let v = m.valid();
            let (s, act) = batch(&data.validation, &vec![val_idx.clone(); k], device);
            Some(v.loss(v.forward(s), act).into_scalar::<f32>() / k as f32)
        },
        |_| {},
    )?;
    save(&model, run, FLAT_ENSEMBLE)?;
    Ok((curve, secs))
}
