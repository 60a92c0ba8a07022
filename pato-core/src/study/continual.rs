//! `pato-train continual`: collection in rounds, the assistant retrained between them on D_pre
//! plus every demonstration collected so far, and its gate recalibrated by the same rule.
//!
//! Each round is a folder, `round-NN/`: the round's `session/` (as `collect` writes one, run
//! with the models in use), then, where it brought demonstrations, the training set after it
//! (`dataset/`, LeRobot layout, operator- and robot-driven frames with their `intervention`
//! column) and the models retrained on it with their thresholds (`run/`), which the next round
//! runs. `round.json`, written last, commits the round: a rerun skips committed rounds, and a
//! killed round resumes from the stages it finished (a whole session, a dataset, each model,
//! the calibration), so at most the stage in flight is lost.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::assist::{InEffect, Thresholds};
use crate::config::{ExperimentConfig, Method, RetrainStart};
use crate::data::{Dataset, DatasetKind, DatasetWriter, Episode};
use crate::fleet::{CollectOptions, EventLog, Metrics, SessionInfo};
use crate::seeds::{self, Stream};
use crate::train::RunFolder;
use crate::{Error, files};

/// Why a continual collection cannot run as configured.
#[derive(Debug, thiserror::Error)]
pub enum ContinualError {
    #[error("{0} has no [continual] section: set its rounds, their minutes and what each retraining starts from (README, \"Continual PATO\")")]
    NotConfigured(PathBuf),
    #[error("{config}: continual collection retrains PATO's assistant between rounds, so `fleet.method` must be \"pato\", not \"{method}\"")]
    Method { config: PathBuf, method: Method },
}

/// Which models a round's session ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ModelsInUse {
    /// None yet (a collection from nothing before its first retraining): unassisted.
    None,
    /// The experiment's own, trained on D_pre.
    DPre,
    /// Retrained after round `round`; `warm`: from the models before it.
    Round { round: usize, warm: bool },
}

impl ModelsInUse {
    pub fn describe(self) -> String {
        match self {
            Self::None => "none (unassisted)".into(),
            Self::DPre => "D_pre's".into(),
            Self::Round { round, warm: true } => format!("round {round}'s (warm)"),
            Self::Round { round, warm: false } => format!("round {round}'s (from scratch)"),
        }
    }
}

/// What happened after a round's session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "outcome")]
pub enum Retraining {
    /// The models were retrained and the gate recalibrated; the next round runs them.
    Retrained {
        warm: bool,
        /// The training set: its tasks (in the order they first appear), episodes (D_pre's
        /// and every successful collected one) and frames.
        #[serde(default)]
        tasks: Vec<String>,
        episodes: usize,
        frames: usize,
        train_seconds: f64,
        calibrate_seconds: f64,
        /// PATO's thresholds in effect for the next round, with their sources.
        thresholds: InEffect,
        /// What the recalibration chose, where a person's value stays in effect instead.
        calibrated_omega: f32,
        calibrated_gamma: f32,
        /// The first calibration of a collection from nothing: on the held-out collected
        /// episodes, by the quantile rule (no labelled states to separate).
        on_held_out_episodes: bool,
    },
    /// Nothing to learn from: the models in use stay.
    Skipped { reason: String },
    /// The retraining failed (a diverged loss, too few episodes to hold one out): the models
    /// in use stay, and nothing collected is lost.
    Failed { reason: String },
    /// The last round: nothing runs after it.
    Last,
}

/// One operator's session of a round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorSession {
    /// The studies' operator index (its own constants around `[operator]`'s medians).
    pub operator: usize,
    pub fleet_seed: u64,
    /// The thresholds the session's gate began with, and where auto-tuned ones ended.
    pub thresholds: Option<InEffect>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tuned_thresholds: Option<crate::fleet::TunedThresholds>,
    pub demonstrations: usize,
    pub episodes: usize,
    /// Requests for the operator, of every reason.
    pub asks: usize,
    /// Of the session's recorded steps, those the operator drove (`intervention`).
    pub operator_steps: usize,
    pub steps: usize,
    /// The tasks it collected (each until it succeeded, with `tasks_per_operator`; else the
    /// fleet's intended tasks in turn). Rounds recorded before these three were kept read
    /// without them.
    #[serde(default)]
    pub tasks: Vec<String>,
    /// From an episode's start to its success, averaged over the demonstrations (none without).
    #[serde(default)]
    pub seconds_per_demonstration: Option<f64>,
    /// Per situation (the kitchen's `veg@plate/lift`, `veg@plate/transition`): reached, asked
    /// there, left without an ask, a wrong choice.
    #[serde(default)]
    pub situations: std::collections::BTreeMap<String, crate::fleet::SituationCounts>,
    pub wall_seconds: f64,
}

/// One committed round: `round-NN/round.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundRecord {
    pub round: usize,
    pub models: ModelsInUse,
    /// Each model the sessions ran, by the fingerprint of what trained it (its manifest entry's:
    /// training is deterministic, so equal fingerprints are equal weights); empty unassisted.
    pub model_fingerprints: std::collections::BTreeMap<String, String>,
    pub method: Method,
    pub robots: usize,
    pub minutes: f64,
    /// Every operator's session, in operator order.
    pub sessions: Vec<OperatorSession>,
    pub retraining: Retraining,
}

impl RoundRecord {
    fn total(&self, f: impl Fn(&OperatorSession) -> usize) -> usize {
        self.sessions.iter().map(f).sum()
    }
    pub fn demonstrations(&self) -> usize {
        self.total(|s| s.demonstrations)
    }
    pub fn asks_per_demonstration(&self) -> Option<f64> {
        let demos = self.demonstrations();
        (demos > 0).then(|| self.total(|s| s.asks) as f64 / demos as f64)
    }
    pub fn operator_share(&self) -> Option<f64> {
        let steps = self.total(|s| s.steps);
        (steps > 0).then(|| self.total(|s| s.operator_steps) as f64 / steps as f64)
    }
    /// Demonstrations per simulated minute and operator.
    pub fn throughput(&self) -> f64 {
        self.demonstrations() as f64 / (self.minutes * self.sessions.len().max(1) as f64)
    }
    /// The models the round after this one runs.
    pub fn next_models(&self) -> ModelsInUse {
        match self.retraining {
            Retraining::Retrained { warm, .. } => ModelsInUse::Round { round: self.round, warm },
            _ => self.models,
        }
    }
}

/// The continual collection of one continual study job, writing its rounds into `dir`: the
/// job's operators and rounds, and its arm's gate, method and retraining.
pub fn arm_config(config: &ExperimentConfig, job: &super::job::ContinualJob, dir: &Path) -> ExperimentConfig {
    use crate::config::ContinualArm;
    let mut c = config.clone();
    let k = c.continual.get_or_insert_with(Default::default);
    k.operators = job.operators;
    k.first_operator = job.first_operator;
    k.rounds = job.rounds;
    k.output_dir = Some(dir.to_path_buf());
    k.retrain = job.arm.retrains();
    k.d_pre = job.arm != ContinualArm::FromNothing;
    c.fleet.method = if job.arm == ContinualArm::Unassisted { Method::Unassisted } else { Method::Pato };
    c.gate.hysteresis = job.hysteresis;
    c.gate.auto_tune = job.arm == ContinualArm::AutoTune;
    if let Some(k) = c.continual.as_mut() {
        k.practice_tasks = job.practice_tasks;
    }
    if job.practice_minutes.is_some() {
        c.fleet.practice_minutes = job.practice_minutes;
        c.fleet.practice_tasks.clear();
    }
    c
}

/// The folder of round `round` (from 1).
pub fn round_dir(config: &ExperimentConfig, round: usize) -> PathBuf {
    let dir = config.continual_dir().join(format!("round-{round:02}"));
    // Absolute, since a round's config names its folders in it (and resolves a relative path
    // against the config's folder again).
    std::path::absolute(&dir).unwrap_or(dir)
}

fn record_path(dir: &Path) -> PathBuf {
    dir.join("round.json")
}

const ROUND_FILE: crate::stored::FileKind = crate::stored::FileKind { name: "continual round record", remedy: "delete it to run that round's retraining again (its session is kept)" };

/// The committed rounds so far, in order (a gap ends the list).
pub fn read_rounds(config: &ExperimentConfig) -> Result<Vec<RoundRecord>, Error> {
    let mut out = vec![];
    let rounds = config.continual.as_ref().map_or(0, |c| c.rounds);
    for round in 1..=rounds {
        match crate::stored::read_json::<RoundRecord>(&record_path(&round_dir(config, round)), ROUND_FILE)? {
            Some(r) => out.push(r),
            None => break,
        }
    }
    Ok(out)
}

/// `config` with the models of `models` (their run folder, the training set and step budgets
/// they were trained with) and its calibration plots in that run folder. `tasks` are those of
/// a retrained model's training set: the simulator labels what they show as seen.
pub fn models_config(config: &ExperimentConfig, models: ModelsInUse, tasks: &[String]) -> ExperimentConfig {
    let ModelsInUse::Round { round, warm } = models else { return config.clone() };
    models_config_in(config, &round_dir(config, round), warm, tasks)
}

/// `config` with the models retrained in `dir` (its `dataset/` and `run/`).
fn models_config_in(config: &ExperimentConfig, dir: &Path, warm: bool, tasks: &[String]) -> ExperimentConfig {
    let mut c = config.clone();
    c.dataset.tasks = tasks.to_vec();
    // A built-in environment's labels (decision points, unseen situations) from the training
    // set's tasks rather than D_pre's (a lab's factory labels as it does).
    if let Some(env) = c.env.as_mut()
        && env.factory.is_none()
    {
        env.factory = Some(format!("pato_sim.registry:{}", env.name));
        let seen = toml::Value::Array(tasks.iter().map(|t| toml::Value::String(t.clone())).collect());
        env.options = Some(toml::Table::from_iter([("seen_tasks".to_string(), seen)]));
    }
    c.dataset.path = dir.join("dataset");
    c.train.run_dir = dir.join("run");
    c.reports_dir = Some(dir.join("run").join("reports"));
    if warm {
        warm_budget(&mut c);
    }
    c
}

/// A warm retraining's budget: `continual.warm_steps` per model from `warm_learning_rate`.
fn warm_budget(c: &mut ExperimentConfig) {
    let k = c.continual.clone().unwrap_or_default();
    (c.model.subgoal.steps, c.model.skill.steps, c.model.flat.steps) = (k.warm_steps, k.warm_steps, k.warm_steps);
    c.train.learning_rate = k.warm_learning_rate.unwrap_or(c.train.learning_rate);
}

/// Operator `operator`'s session of round `round` with `models`: `[continual]`'s minutes, the
/// operator's own constants and scenes of its own.
fn session_config(config: &ExperimentConfig, models: ModelsInUse, tasks: &[String], round: usize, operator: usize) -> ExperimentConfig {
    let mut c = models_config(config, models, tasks);
    let minutes = config.continual.as_ref().map_or(config.fleet.minutes, |k| k.minutes);
    c.fleet.minutes = minutes;
    c.fleet.seed = seeds::derive(Stream::ContinualRound { fleet_seed: super::operator_seed(operator), round });
    c.operator = super::operator_config(&config.operator, operator, super::OperatorSpread::of(config), None);
    if let Some(k) = config.continual.as_ref()
        && let Some(n) = k.tasks_per_operator
    {
        // The operator's own tasks every round, as the user study draws them, and its practice.
        let (scored, practice) = super::job::user_study_draw(&config.intended_tasks(), n, k.practice_tasks, operator);
        c.fleet.intended_tasks = scored;
        c.fleet.stop_after_demonstrations = Some(n);
        c.fleet.retry_failed = true;
        if !practice.is_empty() {
            c.fleet.practice_minutes = Some(minutes);
            c.fleet.practice_tasks = practice;
        }
    }
    if models == ModelsInUse::None {
        c.fleet.method = Method::Unassisted;
    }
    c
}

/// The tasks of the training set `models` were retrained on (none for D_pre's own: its
/// labels are the environment's default).
fn tasks_of(records: &[RoundRecord], models: ModelsInUse) -> Vec<String> {
    match models {
        ModelsInUse::Round { round, .. } => match records.get(round - 1).map(|r| &r.retraining) {
            Some(Retraining::Retrained { tasks, .. }) => tasks.clone(),
            _ => vec![],
        },
        _ => vec![],
    }
}

/// Operator `operator`'s session folder in round `round`.
pub fn session_dir(config: &ExperimentConfig, round: usize, operator: usize) -> PathBuf {
    round_dir(config, round).join(format!("operator-{operator:02}"))
}

/// What the caller shows as a continual collection goes.
pub enum ContinualEvent<'a> {
    /// A committed round read back.
    Reused(&'a RoundRecord),
    /// Round `round` starts with `models`.
    Started { round: usize, models: ModelsInUse },
    /// An operator's session is over (or was found complete).
    Collected { round: usize, operator: usize, demonstrations: usize, reused: bool },
    /// Retraining on `episodes` episodes, warm or not.
    Retraining { round: usize, episodes: usize, warm: bool },
    Committed(&'a RoundRecord),
}

/// Runs (or resumes) the continual collection of `config`'s `[continual]`, on the config's own
/// training seed. Returns every round's record.
pub fn run_continual(config: &ExperimentConfig, device: &burn::prelude::Device, mut on: impl FnMut(ContinualEvent<'_>)) -> Result<Vec<RoundRecord>, Error> {
    let c = config.continual.clone().ok_or_else(|| ContinualError::NotConfigured(config.source.clone()))?;
    let allowed = config.fleet.method == Method::Pato || (config.fleet.method == Method::Unassisted && !c.retrain);
    if !allowed {
        return Err(ContinualError::Method { config: config.source.clone(), method: config.fleet.method }.into());
    }
    let mut records = read_rounds(config)?;
    for r in &records {
        on(ContinualEvent::Reused(r));
    }
    let first = match (c.d_pre, config.fleet.method) {
        (true, Method::Pato) => ModelsInUse::DPre,
        _ => ModelsInUse::None,
    };
    let mut models = records.last().map_or(first, RoundRecord::next_models);
    for round in records.len() + 1..=c.rounds {
        on(ContinualEvent::Started { round, models });
        let dir = round_dir(config, round);
        files::create_dir_all(&dir)?;
        let mut sessions = vec![];
        for operator in c.first_operator..c.first_operator + c.operators {
            let session = session_config(config, models, &tasks_of(&records, models), round, operator);
            let folder = session_dir(config, round, operator);
            let (info, metrics, reused) = run_or_reuse_session(&session, device, &folder)?;
            let (steps, operator_steps) = driven_steps(&folder.join("dataset"))?;
            on(ContinualEvent::Collected { round, operator, demonstrations: metrics.demonstrations, reused });
            sessions.push(OperatorSession {
                operator,
                fleet_seed: info.seed,
                thresholds: info.thresholds,
                tuned_thresholds: info.tuned_thresholds,
                demonstrations: metrics.demonstrations,
                episodes: info.episodes_recorded,
                asks: metrics.requests.values().sum(),
                operator_steps,
                steps,
                tasks: info.intended_tasks.clone(),
                seconds_per_demonstration: Some(metrics.seconds_per_demonstration).filter(|s| s.is_finite()),
                situations: metrics.situations.clone(),
                wall_seconds: info.wall_seconds,
            });
        }
        let demonstrations = sessions.iter().map(|s| s.demonstrations).sum();
        let retraining = if round == c.rounds {
            Retraining::Last
        } else if !c.retrain {
            Retraining::Skipped { reason: "continual.retrain = false: the same models every round".into() }
        } else {
            retrain(config, device, &records, round, models, demonstrations, &mut on)?
        };
        let run = RunFolder::new(models_config(config, models, &[]).run_dir());
        let record = RoundRecord {
            round,
            models,
            model_fingerprints: match models {
                ModelsInUse::None => Default::default(),
                _ => run.read_manifest()?.models.into_iter().map(|(name, entry)| (name, entry.fingerprint)).collect(),
            },
            method: if models == ModelsInUse::None { Method::Unassisted } else { config.fleet.method },
            robots: config.fleet.robots,
            minutes: c.minutes,
            sessions,
            retraining,
        };
        files::write_bytes(&record_path(&dir), serde_json::to_string_pretty(&record).expect("round serialises").as_bytes())?;
        on(ContinualEvent::Committed(&record));
        models = record.next_models();
        records.push(record);
    }
    Ok(records)
}

/// The round's session: a complete one found in `dir` (a round killed after it) is kept.
fn run_or_reuse_session(config: &ExperimentConfig, device: &burn::prelude::Device, dir: &Path) -> Result<(SessionInfo, Metrics, bool), Error> {
    let info_path = dir.join("session.json");
    if info_path.exists() && dir.join("events.parquet").exists() {
        let info: SessionInfo = crate::stored::read_json(&info_path, SESSION_FILE)?.expect("checked above");
        let log = EventLog::read(&dir.join("events.parquet"))?;
        let hz = Dataset::open(&dir.join("dataset"))?.spec().control_hz;
        let metrics = Metrics::from_log(&log, info.minutes * 60.0, info.robots, hz);
        return Ok((info, metrics, true));
    }
    // A round's session is the simulated operator's, so a killed one is run again whole.
    let options = CollectOptions { keep_interrupted: false, ..CollectOptions::default() };
    let report = crate::fleet::collect_into(config, device, options, dir.to_path_buf())?;
    Ok((report.info, report.metrics, false))
}

const SESSION_FILE: crate::stored::FileKind = crate::stored::FileKind { name: "session record", remedy: "delete the round's folder to run its session again" };

/// The recorded steps of a session's dataset, and those the operator drove.
fn driven_steps(dataset: &Path) -> Result<(usize, usize), Error> {
    let episodes = Dataset::open(dataset)?.load_episodes()?;
    let frames = episodes.iter().flat_map(|e| &e.frames);
    Ok(frames.fold((0, 0), |(all, driven), f| (all + 1, driven + usize::from(f.intervention))))
}

/// After round `round`'s session (`demonstrations` new ones): the training set, the models
/// retrained on it and the gate recalibrated, or why not.
fn retrain(config: &ExperimentConfig, device: &burn::prelude::Device, before: &[RoundRecord], round: usize, models: ModelsInUse, demonstrations: usize, on: &mut impl FnMut(ContinualEvent<'_>)) -> Result<Retraining, Error> {
    let c = config.continual.as_ref().expect("checked by run_continual");
    if demonstrations == 0 {
        return Ok(Retraining::Skipped { reason: format!("round {round} collected no demonstration, so there is nothing new to learn from: the models in use stay") });
    }
    let dir = round_dir(config, round);
    let (episodes, frames, tasks) = write_training_set(config, before, round, &dir.join("dataset"))?;
    let warm = c.start == RetrainStart::Previous && models != ModelsInUse::None;
    let mut next = models_config(config, ModelsInUse::Round { round, warm }, &tasks);
    next.dataset.episodes = episodes;
    on(ContinualEvent::Retraining { round, episodes, warm });
    let previous = models_config(config, models, &tasks_of(before, models));
    let on_held_out = models == ModelsInUse::None;
    retrain_into(&previous, &next, warm, tasks, frames, on_held_out, device)
}

/// Trains `next`'s models on its training set (warm: from `previous`'s checkpoints), keeps a
/// person's thresholds of `previous`, calibrates the gate and marks its values `continual`. A
/// diverged loss or a training set without a held-out episode is `Failed`: the models in use
/// stay, and `next`'s run folder is kept for a look.
fn retrain_into(previous: &ExperimentConfig, next: &ExperimentConfig, warm: bool, tasks: Vec<String>, frames: usize, on_held_out: bool, device: &burn::prelude::Device) -> Result<Retraining, Error> {
    let from = warm.then(|| RunFolder::new(previous.run_dir()));
    // The models' own training times, as their manifest keeps them: a round resumed after a
    // kill reuses the models trained before it, and its wall time would say they cost nothing.
    let train_seconds = match crate::train::train_all_from(next, device, false, from.as_ref()) {
        Ok(report) => report.models.iter().map(|m| m.seconds).sum(),
        Err(Error::Diverged(d)) => return Ok(Retraining::Failed { reason: format!("{d}: the models in use stay ({} kept for a look)", next.run_dir().display()) }),
        Err(e) => return Err(e),
    };
    carry_persons_thresholds(previous, next)?;
    let start = Instant::now();
    match calibrate(next, device, on_held_out) {
        Ok(()) => {}
        Err(e @ Error::NoHeldOutEpisode { .. }) => return Ok(Retraining::Failed { reason: format!("{e}: the models in use stay") }),
        Err(e) => return Err(e),
    }
    let th = crate::assist::mark_continual(next)?;
    Ok(Retraining::Retrained {
        warm,
        tasks,
        episodes: next.dataset.episodes,
        frames,
        train_seconds,
        calibrate_seconds: start.elapsed().as_secs_f64(),
        thresholds: InEffect { omega: th.omega, gamma: th.gamma, omega_source: th.omega_source, gamma_source: th.gamma_source },
        calibrated_omega: th.calibrated_omega.value,
        calibrated_gamma: th.calibrated_gamma.value,
        on_held_out_episodes: on_held_out,
    })
}

/// Writes the training set after round `round` into `dir` (whole, or kept where a killed round
/// finished it): D_pre's demonstrations (unless the collection began from nothing), then each
/// round's successful episodes in order. Returns its episodes, frames and tasks (in the order
/// they first appear), from its episode table.
fn write_training_set(config: &ExperimentConfig, before: &[RoundRecord], round: usize, dir: &Path) -> Result<(usize, usize, Vec<String>), Error> {
    if !dir.join("meta").join("info.json").exists() || dir.with_extension("partial").exists() {
        let mut sources = vec![];
        if config.continual.as_ref().is_some_and(|c| c.d_pre) {
            sources.push(Dataset::open_for(config)?);
        }
        let operators = config.continual.as_ref().map_or(0..1, |c| c.first_operator..c.first_operator + c.operators);
        for r in before.iter().map(|r| r.round).chain([round]) {
            for operator in operators.clone() {
                sources.push(Dataset::open(&session_dir(config, r, operator).join("dataset"))?);
            }
        }
        let spec = sources.last().expect("this round's session").spec().clone();
        // One source's episodes in memory at a time.
        write_demonstrations(dir, &spec, sources.iter().map(|s| s.demonstrations().map(Cow::Owned).map_err(Error::from)))?;
    }
    let dataset = Dataset::open(dir)?;
    Ok((dataset.episodes.len(), dataset.total_frames(), tasks_in(&dataset)))
}

/// Writes `parts`' episodes, in order, as the LeRobot dataset `dir`: into `dir.partial`,
/// renamed into place once whole, so a kill leaves at most a partial folder that the next
/// write replaces.
fn write_demonstrations<'a>(dir: &Path, spec: &crate::bridge::EnvSpec, parts: impl IntoIterator<Item = Result<Cow<'a, [Episode]>, Error>>) -> Result<(), Error> {
    let partial = dir.with_extension("partial");
    if partial.exists() {
        files::remove_dir_all(&partial)?;
    }
    let mut writer = DatasetWriter::open(&partial, spec, DatasetKind::Session, true)?;
    for part in parts {
        for episode in part?.iter() {
            writer.append(episode)?;
        }
    }
    drop(writer);
    if dir.exists() {
        files::remove_dir_all(dir)?;
    }
    files::rename(&partial, dir)?;
    Ok(())
}

/// A dataset's tasks, in the order they first appear in its episode table.
fn tasks_in(dataset: &Dataset) -> Vec<String> {
    let mut tasks: Vec<String> = vec![];
    for m in &dataset.episodes {
        if !tasks.contains(&m.task) {
            tasks.push(m.task.clone());
        }
    }
    tasks
}

/// A person's thresholds (by hand, on the tune page, edited) in the models before stay in
/// effect after the retraining: the new run folder starts with their files, which calibration
/// keeps a person's values from.
fn carry_persons_thresholds(previous: &ExperimentConfig, next: &ExperimentConfig) -> Result<(), Error> {
    let (from, to) = (RunFolder::new(previous.run_dir()), RunFolder::new(next.run_dir()));
    for method in [Method::Pato, Method::PatoFlat] {
        let (source, target) = (Thresholds::path_for(&from, method), Thresholds::path_for(&to, method));
        if target.exists() {
            continue;
        }
        if let Some(th) = Thresholds::read(&source, method)?
            && (th.own.omega_source.is_a_persons() || th.own.gamma_source.is_a_persons())
        {
            files::write_bytes(&target, &files::read(&source)?)?;
        }
    }
    Ok(())
}

/// Calibrates the gate of `config`'s models (reused where a killed round finished it): in the
/// simulator as `pato-train calibrate` does, PATO's gate alone, or, for the first models of a
/// collection from nothing (or a D_pre a person recorded), on the held-out episodes.
fn calibrate(config: &ExperimentConfig, device: &burn::prelude::Device, on_held_out: bool) -> Result<(), Error> {
    let done = if on_held_out { crate::assist::reuse(config, false)?.is_some() } else { crate::assist::gate_calibrated(config)? };
    if done {
        return Ok(());
    }
    let policy = std::sync::Arc::new(crate::AssistivePolicy::load(config, device)?);
    if on_held_out {
        crate::assist::calibrate_on_dataset(config, &policy, device)?;
    } else {
        // PATO's gate alone: no round runs the flat ablation, whose rollouts and thresholds
        // cost a share of every retraining.
        let env_config = config.simulator("calibrating the retrained gate")?;
        let mut env = crate::bridge::Worker::spawn(&env_config.worker_options(config.gate.seed))?;
        let mut actor = crate::agent::autonomous_actor(&policy);
        crate::assist::calibrate_gate(config, &policy, &mut env, &mut actor)?;
    }
    Ok(())
}

/// One retraining of a person's console session (`pato-train console --continual`), in `dir`:
/// the training set of D_pre's demonstrations and the session's `demonstrations` so far, the
/// models of `previous` continued on it (or trained from scratch, by `[continual] start`),
/// calibrated by the config's rule with a person's thresholds kept. Returns the new models'
/// config and what happened; a diverged retraining is `Failed`, the models in use staying.
pub fn retrain_session(config: &ExperimentConfig, previous: &ExperimentConfig, dir: &Path, demonstrations: &[Episode], device: &burn::prelude::Device) -> Result<(ExperimentConfig, Retraining), Error> {
    let c = config.continual.clone().unwrap_or_default();
    if demonstrations.is_empty() {
        return Ok((previous.clone(), Retraining::Skipped { reason: "no demonstration since the last retraining: the models in use stay".into() }));
    }
    let data = dir.join("dataset");
    let source = Dataset::open_for(config)?;
    write_demonstrations(&data, source.spec(), [source.demonstrations().map(Cow::Owned).map_err(Error::from), Ok(Cow::Borrowed(demonstrations))])?;
    let set = Dataset::open(&data)?;
    let warm = c.start == RetrainStart::Previous;
    let mut next = models_config_in(config, dir, warm, &tasks_in(&set));
    next.dataset.episodes = set.episodes.len();
    // As `pato-train calibrate` chooses: a D_pre a person recorded has no scripted expert to
    // perturb scenes with, so its held-out episodes are the trajectories.
    let on_held_out = next.env.is_none() || config.is_session_dataset();
    let retraining = retrain_into(previous, &next, warm, tasks_in(&set), set.total_frames(), on_held_out, device)?;
    let next = if matches!(retraining, Retraining::Retrained { .. }) { next } else { previous.clone() };
    Ok((next, retraining))
}

/// One warm retraining as a round pays it, for `bench retrain`: the config's models continued
/// on its own D_pre for `continual.warm_steps` per model into `out`, then the gate calibrated
/// there. Returns the training's and the calibration's wall seconds.
pub fn warm_retraining(config: &ExperimentConfig, device: &burn::prelude::Device, out: &Path) -> Result<(f64, f64), Error> {
    let mut next = config.clone();
    next.train.run_dir = out.join("run");
    next.reports_dir = Some(out.join("reports"));
    warm_budget(&mut next);
    let start = Instant::now();
    crate::train::train_all_from(&next, device, true, Some(&RunFolder::new(config.run_dir())))?;
    let train_seconds = start.elapsed().as_secs_f64();
    let start = Instant::now();
    calibrate(&next, device, false)?;
    Ok((train_seconds, start.elapsed().as_secs_f64()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_of_each_operators_tasks_practises_the_user_studys_task_first() {
        let mut config = crate::study::job::tests::config("");
        config.continual = Some(crate::config::ContinualConfig { tasks_per_operator: Some(2), practice_tasks: 1, ..Default::default() });
        let c = session_config(&config, ModelsInUse::DPre, &[], 1, 3);
        let (scored, practice) = super::super::job::user_study_draw(&config.intended_tasks(), 2, 1, 3);
        assert_eq!(c.fleet.intended_tasks, scored, "the scored tasks are those of a round without practice");
        assert_eq!((c.fleet.practice_minutes, c.fleet.practice_tasks.clone()), (Some(config.continual.as_ref().unwrap().minutes), practice));
        assert!(!c.fleet.practice_tasks.is_empty() && !scored.contains(&c.fleet.practice_tasks[0]));
        // Without practice_tasks, none.
        config.continual.as_mut().unwrap().practice_tasks = 0;
        assert_eq!(session_config(&config, ModelsInUse::DPre, &[], 1, 3).fleet.practice_minutes, None);
    }
}
