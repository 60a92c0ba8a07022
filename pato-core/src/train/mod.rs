//! `pato-train train`: fits the subgoal CVAE, the skill ensemble, the flat ensemble and the twin
//! Q-function on D_pre into the run folder, reusing checkpoints whose settings have not changed.

mod fit;
mod fused_adam;
mod q_learning;
mod run_folder;

use std::collections::BTreeMap;
use std::fmt;

use burn::prelude::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde_json::json;
use sha2::{Digest, Sha256};

pub use fit::{Diverged, FitOptions, LossCurve, fit};
pub use fused_adam::FusedAdam;
pub use q_learning::{QUpdate, polyak, train_q, update_q};
pub use run_folder::{Manifest, ModelEntry, RunError, RunFolder, differences, write_atomic};

use crate::config::ExperimentConfig;
use crate::data::{Dataset, Episode, Normalizer, Transitions, Windows};
use crate::model::{FlatEnsemble, FlatEnsembleConfig, SkillEnsemble, SkillEnsembleConfig, SubgoalCvae, SubgoalCvaeConfig, TwinQConfig};
use crate::report::LineChart;
use crate::{Error, bridge::EnvSpec};

pub const SUBGOAL_CVAE: &str = "subgoal_cvae";
pub const SKILL_ENSEMBLE: &str = "skill_ensemble";
pub const FLAT_ENSEMBLE: &str = "flat_ensemble";
pub const Q_FUNCTION: &str = "q_function";
/// The models `train_all` fits on D_pre alone. The Q-function is trained after them, by
/// ThriftyDAgger++'s preparation stage: its targets need the trained policy and its rollouts.
pub const MODELS: [&str; 3] = [SUBGOAL_CVAE, SKILL_ENSEMBLE, FLAT_ENSEMBLE];

/// Version of the networks' code; part of every checkpoint's settings, so checkpoints written
/// by older code are retrained (or refused at load) instead of being misread.
/// 2: the LSTM's candidate gate is 2 sigmoid(x) - 1.
pub const ARCHITECTURE_VERSION: u32 = 2;

pub use crate::data::continuous_actions;

pub fn cvae_config(config: &ExperimentConfig, spec: &EnvSpec) -> SubgoalCvaeConfig {
    let m = &config.model.subgoal;
    SubgoalCvaeConfig::new(spec.observation_size).with_latent(m.latent).with_width(m.width).with_depth(m.depth)
}

pub fn skill_config(config: &ExperimentConfig, spec: &EnvSpec) -> SkillEnsembleConfig {
    let m = &config.model;
    SkillEnsembleConfig::new(spec.observation_size, continuous_actions(spec), m.skill_horizon)
        .with_members(m.ensemble_size)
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

/// What a model's checkpoint depends on. Two runs with equal settings produce interchangeable
/// checkpoints; the backend is left out on purpose (a checkpoint loads on either).
pub fn model_settings(config: &ExperimentConfig, dataset: &Dataset, model: &str) -> serde_json::Value {
    let m = &config.model;
    let t = &config.train;
    let specific = match model {
        SUBGOAL_CVAE => json!({ "goal_horizon": m.goal_horizon, "subgoal": m.subgoal }),
        SKILL_ENSEMBLE => json!({ "goal_horizon": m.goal_horizon, "skill_horizon": m.skill_horizon, "ensemble_size": m.ensemble_size, "skill": m.skill }),
        FLAT_ENSEMBLE => json!({ "ensemble_size": m.ensemble_size, "flat": m.flat }),
        Q_FUNCTION => json!({ "q": m.q }),
        other => panic!("unknown model {other}"),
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

fn dataset_fingerprint(dataset: &Dataset) -> serde_json::Value {
    // The frames themselves (read at open): a dataset regenerated with other labels or values is
    // another dataset.
    json!({ "episodes": dataset.episodes.len(), "frames": dataset.total_frames(), "hash": dataset.content_hash })
}

pub(crate) fn fingerprint(settings: &serde_json::Value) -> String {
    Sha256::digest(settings.to_string().as_bytes()).iter().take(12).map(|b| format!("{b:02x}")).collect()
}

/// Whole episodes held out for validation, the same fraction of each task, chosen by seed.
pub fn split_episodes(episodes: &[Episode], fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut tasks: Vec<&str> = episodes.iter().map(|e| e.task.as_str()).collect();
    tasks.sort();
    tasks.dedup();
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_5911);
    let (mut train, mut val) = (vec![], vec![]);
    for task in tasks {
        let mut idx: Vec<usize> = (0..episodes.len()).filter(|&i| episodes[i].task == task).collect();
        idx.shuffle(&mut rng);
        let n_val = ((idx.len() as f64) * fraction).round() as usize;
        let n_val = n_val.min(idx.len().saturating_sub(1));
        val.extend_from_slice(&idx[..n_val]);
        train.extend_from_slice(&idx[n_val..]);
    }
    train.sort();
    val.sort();
    (train, val)
}

/// Epoch-wise shuffled indices, one stream per ensemble member (its own batch order).
pub struct Sampler {
    rng: StdRng,
    order: Vec<usize>,
    pos: usize,
}

impl Sampler {
    pub fn new(len: usize, seed: u64) -> Self {
        // Starts at the end, so the first call shuffles.
        Self { rng: StdRng::seed_from_u64(seed), order: (0..len).collect(), pos: len }
    }

    pub fn next(&mut self, batch: usize, out: &mut Vec<usize>) {
        for _ in 0..batch {
            if self.pos == self.order.len() {
                self.order.shuffle(&mut self.rng);
                self.pos = 0;
            }
            out.push(self.order[self.pos]);
            self.pos += 1;
        }
    }
}

/// The next batch of every member, each from its own stream.
fn member_batches(samplers: &mut [Sampler], batch: usize) -> Vec<Vec<usize>> {
    samplers
        .iter_mut()
        .map(|s| {
            let mut idx = Vec::with_capacity(batch);
            s.next(batch, &mut idx);
            idx
        })
        .collect()
}

/// Gathers rows `idx` of a row-major `[n, width]` buffer.
pub fn gather(data: &[f32], width: usize, idx: &[usize], out: &mut Vec<f32>) {
    for &i in idx {
        out.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
}

/// One model's line in the closing table.
#[derive(Debug, Clone)]
pub struct ModelReport {
    pub name: String,
    pub steps: usize,
    pub train_loss: f32,
    pub validation_loss: Option<f32>,
    pub seconds: f64,
    pub reused: bool,
}

#[derive(Debug, Clone, Default)]
pub struct TrainReport {
    pub models: Vec<ModelReport>,
}

impl fmt::Display for TrainReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<16} {:>7} {:>12} {:>12} {:>9}", "model", "steps", "train loss", "val loss", "time")?;
        for m in &self.models {
            let val = m.validation_loss.map_or("-".to_string(), |v| format!("{v:.5}"));
            let time = if m.reused { "reused".to_string() } else { format!("{:.1} s", m.seconds) };
            writeln!(f, "{:<16} {:>7} {:>12.5} {:>12} {:>9}", m.name, m.steps, m.train_loss, val, time)?;
        }
        Ok(())
    }
}

/// Everything the trainers read: the split, its statistics, windows and transitions.
pub struct TrainingData {
    pub spec: EnvSpec,
    pub norm: Normalizer,
    pub train: Windows,
    pub validation: Windows,
    pub train_transitions: Transitions,
    pub validation_transitions: Transitions,
    pub train_episodes: Vec<usize>,
    pub validation_episodes: Vec<usize>,
}

impl TrainingData {
    pub fn new(config: &ExperimentConfig, dataset: &Dataset) -> Result<Self, Error> {
        Self::from_episodes(config, dataset.spec().clone(), &dataset.load_episodes()?, Some(&dataset.root))
    }

    /// The same from episodes already in memory (e.g. only a session's demonstrations), read
    /// from the dataset at `origin` if they were. Every value the networks would see, raw and
    /// normalised, is finite, or the error names the episode (its index in `episodes`) and frame.
    pub fn from_episodes(config: &ExperimentConfig, spec: EnvSpec, episodes: &[Episode], origin: Option<&std::path::Path>) -> Result<Self, Error> {
        let episodes = &*at_decision_rate(config, &spec, episodes);
        let (train_idx, val_idx) = split_episodes(episodes, config.train.validation_fraction, config.train.seed);
        let pick = |idx: &[usize]| idx.iter().map(|&i| &episodes[i]).collect::<Vec<_>>();
        let (train_eps, val_eps) = (pick(&train_idx), pick(&val_idx));
        let norm = Normalizer::fit(&train_eps, continuous_actions(&spec), config.model.action_std_floor);
        check_finite(episodes, &norm, &spec, origin)?;
        let (h, l) = (config.model.goal_horizon, config.model.skill_horizon);
        Ok(Self {
            train: Windows::cut(&train_eps, &norm, h, l),
            validation: Windows::cut(&val_eps, &norm, h, l),
            train_transitions: Transitions::from_episodes(&train_eps, &norm),
            validation_transitions: Transitions::from_episodes(&val_eps, &norm),
            spec,
            norm,
            train_episodes: train_idx,
            validation_episodes: val_idx,
        })
    }
}

/// `episodes` as the config's policies learn from them: at one decision per
/// `model.action_repeat` steps (borrowed as they are at one step per decision).
pub fn at_decision_rate<'a>(config: &ExperimentConfig, spec: &EnvSpec, episodes: &'a [Episode]) -> std::borrow::Cow<'a, [Episode]> {
    match config.model.action_repeat {
        1 => std::borrow::Cow::Borrowed(episodes),
        k => std::borrow::Cow::Owned(episodes.iter().map(|e| e.at_decision_rate(k, continuous_actions(spec))).collect()),
    }
}

/// The first value of `episodes` that is not finite as given or once normalised (a finite value
/// far out of the statistics' range can still overflow), as an error naming where it is. Every
/// raw value is checked before any normalised one: a NaN in the statistics' episodes makes every
/// normalised value NaN, and the error must name where it came from.
fn check_finite(episodes: &[Episode], norm: &Normalizer, spec: &EnvSpec, origin: Option<&std::path::Path>) -> Result<(), Error> {
    let name = |names: &[String], j: usize| names.get(j).map_or(format!("[{j}]"), |n| format!("`{n}`"));
    let error = |episode, frame, what: String, value| Error::NonFiniteData { origin: origin.map(std::path::Path::to_path_buf), episode, frame, what, value };
    let frames = || episodes.iter().enumerate().flat_map(|(i, e)| e.frames.iter().enumerate().map(move |(t, f)| (i, t, f)));
    for (i, t, f) in frames() {
        if let Some(j) = f.observation.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("observation {}", name(&spec.observation_names, j)), f.observation[j]));
        }
        if let Some(j) = f.action.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("action {}", name(&spec.action_names, j)), f.action[j]));
        }
    }
    let c = norm.continuous_actions();
    let mut out = Vec::new();
    for (i, t, f) in frames() {
        out.clear();
        norm.observation(&f.observation, &mut out);
        if let Some(j) = out.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("normalised observation {}", name(&spec.observation_names, j)), out[j]));
        }
        out.clear();
        norm.continuous_action(&f.action[..c.min(f.action.len())], &mut out);
        if let Some(j) = out.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("normalised action {}", name(&spec.action_names, j)), out[j]));
        }
    }
    Ok(())
}

pub(crate) fn tensor<const D: usize>(data: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

/// Skill-policy batch tensors for member-specific indices.
struct SkillBatch {
    states: Tensor<3>,
    goals: Tensor<3>,
    continuous: Tensor<4>,
    gripper: Tensor<4>,
    mask: Tensor<4>,
}

fn skill_batch(w: &Windows, members: &[Vec<usize>], device: &Device) -> SkillBatch {
    let (k, b, d, l, c) = (members.len(), members[0].len(), w.state_size, w.skill_horizon, w.continuous_actions);
    let (mut s, mut g, mut a, mut grip, mut m) = (vec![], vec![], vec![], Vec::with_capacity(k * b * l * 2), vec![]);
    for idx in members {
        gather(&w.states, d, idx, &mut s);
        gather(&w.goals, d, idx, &mut g);
        gather(&w.actions, l * c, idx, &mut a);
        gather(&w.mask, l, idx, &mut m);
        let mut close = vec![];
        gather(&w.gripper_close, l, idx, &mut close);
        for v in close {
            grip.extend_from_slice(&[1.0 - v, v]);
        }
    }
    SkillBatch {
        states: tensor(s, [k, b, d], device),
        goals: tensor(g, [k, b, d], device),
        continuous: tensor(a, [k, b, l, c], device),
        gripper: tensor(grip, [k, b, l, 2], device),
        mask: tensor(m, [k, b, l, 1], device),
    }
}

pub(crate) fn eval_indices(len: usize, cap: usize) -> Vec<usize> {
    // Evenly spread, so validation cost stays bounded on big datasets.
    let n = len.min(cap);
    (0..n).map(|i| i * len / n.max(1)).collect()
}

/// Trains (or reuses) every model of the config into its run folder.
pub fn train_all(config: &ExperimentConfig, device: &Device, retrain: bool) -> Result<TrainReport, Error> {
    let dataset = Dataset::open_for(config)?;
    let data = TrainingData::new(config, &dataset)?;
    let run = RunFolder::new(config.run_dir());
    // Absent before the first training; damaged ones are errors (`?`), not a reason to retrain.
    let mut manifest = run.manifest_if_trained()?.unwrap_or_default();
    if manifest.train_episodes != data.train_episodes || run.normalizer_if_any()?.as_ref() != Some(&data.norm) {
        // A different split or statistics invalidate every checkpoint.
        manifest = Manifest { models: BTreeMap::new(), train_episodes: data.train_episodes.clone(), validation_episodes: data.validation_episodes.clone() };
    }
    run.write_normalizer(&data.norm)?;
    // The run folder's copy of the config says what trained it; an empty copy would say nothing.
    let config_text = std::fs::read_to_string(&config.source).map_err(|e| RunError::Io { path: config.source.clone(), message: format!("cannot read the config to copy it into the run folder: {e}") })?;
    write_atomic(&run.config_path(), config_text.as_bytes())?;

    let mut report = TrainReport::default();
    for (i, name) in MODELS.iter().enumerate() {
        let settings = model_settings(config, &dataset, name);
        let fp = fingerprint(&settings);
        if !retrain
            && let Some(entry) = manifest.models.get(*name)
            && entry.fingerprint == fp
            && run.model_path(name).exists()
        {
            report.models.push(ModelReport { name: name.to_string(), steps: entry.steps, train_loss: entry.final_train_loss, validation_loss: entry.final_validation_loss, seconds: entry.seconds, reused: true });
            continue;
        }
        let seed = config.train.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
        device.seed(seed);
        let (curve, seconds) = match *name {
            SUBGOAL_CVAE => train_cvae(config, &data, device, seed, &run)?,
            SKILL_ENSEMBLE => train_skills(config, &data, device, seed, &run)?,
            FLAT_ENSEMBLE => train_flat(config, &data, device, seed, &run)?,
            _ => unreachable!(),
        };
        write_curve(&run, name, &curve)?;
        let entry = ModelEntry { fingerprint: fp, settings, steps: curve.rows.last().map_or(0, |r| r.0), final_train_loss: curve.final_train(), final_validation_loss: curve.final_validation(), seconds };
        report.models.push(ModelReport { name: name.to_string(), steps: entry.steps, train_loss: entry.final_train_loss, validation_loss: entry.final_validation_loss, seconds, reused: false });
        manifest.models.insert(name.to_string(), entry);
        // Written after each model, so an interrupted run keeps what it finished.
        run.write_manifest(&manifest)?;
    }
    run.write_manifest(&manifest)?;
    Ok(report)
}

pub(crate) fn write_curve(run: &RunFolder, name: &str, curve: &LossCurve) -> Result<(), Error> {
    write_atomic(&run.loss_csv(name), curve.to_csv().as_bytes())?;
    let positive = curve.rows.iter().all(|r| r.1 > 0.0 && r.2.is_none_or(|v| v > 0.0));
    let mut chart = LineChart::new(format!("{name}: training loss"), "training step", "loss")
        .series("train (mean since last point)", curve.rows.iter().map(|r| (r.0 as f64, r.1 as f64)).collect());
    if curve.rows.iter().any(|r| r.2.is_some()) {
        chart = chart.series("validation", curve.rows.iter().filter_map(|r| r.2.map(|v| (r.0 as f64, v as f64))).collect());
    }
    chart.log_y = positive;
    chart.draw(&run.loss_png(name))?;
    Ok(())
}

pub(crate) fn save<M: Module>(model: &M, run: &RunFolder, name: &str) -> Result<(), Error> {
    let path = run.model_path(name);
    // valid() first: it syncs batch-norm running statistics into what is recorded.
    let bytes = model.valid().into_record().into_bytes().map_err(|e| RunError::Record { path: path.clone(), message: e.to_string() })?;
    // Atomically: a kill mid-write must not leave half a checkpoint under the manifest's name.
    write_atomic(&path, &bytes)?;
    Ok(())
}

/// Loads a checkpoint into a freshly initialised module on `device`.
pub fn load<M: Module>(fresh: M, run: &RunFolder, name: &str) -> Result<M, RunError> {
    let path = run.model_path(name);
    fresh.try_load_file(&path).map_err(|e| RunError::Record { path, message: e.to_string() })
}

/// Every float parameter of a module, flattened, by its module path: what a checkpoint holds
/// beside burn's parameter ids, which are random per process (so two checkpoints of the same
/// weights differ as files). For comparing trained weights.
pub fn parameters<M: Module>(model: &M) -> BTreeMap<String, Vec<f32>> {
    use burn::module::{ModuleVisitor, Param};
    struct Collect {
        path: Vec<String>,
        out: BTreeMap<String, Vec<f32>>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let values = param.val().into_data().try_to_vec::<f32>().expect("float parameters are f32");
            self.out.insert(self.path.join("."), values);
        }
    }
    let mut visitor = Collect { path: vec![], out: BTreeMap::new() };
    model.visit(&mut visitor);
    visitor.out
}

/// The weights of every checkpoint in the config's run folder that exists ([`MODELS`] and
/// [`Q_FUNCTION`]), by model name, then parameter path.
pub fn checkpoint_parameters(config: &ExperimentConfig, device: &Device) -> Result<BTreeMap<String, BTreeMap<String, Vec<f32>>>, Error> {
    let spec = Dataset::open_for(config)?.spec().clone();
    let run = RunFolder::new(config.run_dir());
    let mut out = BTreeMap::new();
    for name in MODELS.into_iter().chain([Q_FUNCTION]) {
        if !run.model_path(name).exists() {
            continue;
        }
        let weights = match name {
            SUBGOAL_CVAE => parameters(&load(cvae_config(config, &spec).init(device), &run, name)?),
            SKILL_ENSEMBLE => parameters(&load(skill_config(config, &spec).init(device), &run, name)?),
            FLAT_ENSEMBLE => parameters(&load(flat_config(config, &spec).init(device), &run, name)?),
            _ => parameters(&load(q_config(config, &spec).init(device), &run, name)?),
        };
        out.insert(name.to_string(), weights);
    }
    Ok(out)
}

fn train_cvae(config: &ExperimentConfig, data: &TrainingData, device: &Device, seed: u64, run: &RunFolder) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: SubgoalCvae = cvae_config(config, &data.spec).init(&ad);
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

fn train_skills(config: &ExperimentConfig, data: &TrainingData, device: &Device, seed: u64, run: &RunFolder) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: SkillEnsemble = skill_config(config, &data.spec).init(&ad);
    let (k, b) = (config.model.ensemble_size, config.train.batch_size);
    let w = &data.train;
    let mut samplers: Vec<Sampler> = (0..k).map(|m| Sampler::new(w.len, seed.wrapping_add(7919 * (m as u64 + 1)))).collect();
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
            (mse + ce) / k as f64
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
            Some((mse + ce).into_scalar::<f32>() / k as f32)
        },
        |_| {},
    )?;
    save(&model, run, SKILL_ENSEMBLE)?;
    Ok((curve, secs))
}

pub(crate) fn train_flat(config: &ExperimentConfig, data: &TrainingData, device: &Device, seed: u64, run: &RunFolder) -> Result<(LossCurve, f64), Error> {
    let ad = device.clone().autodiff();
    let model: FlatEnsemble = flat_config(config, &data.spec).init(&ad);
    let (k, b, d, a) = (config.model.ensemble_size, config.train.batch_size, data.spec.observation_size, data.spec.action_size);
    let w = &data.train;
    let mut samplers: Vec<Sampler> = (0..k).map(|m| Sampler::new(w.len, seed.wrapping_add(104_729 * (m as u64 + 1)))).collect();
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
