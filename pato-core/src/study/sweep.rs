//! Running a sweep: every job of the plan that has no up-to-date result file runs, jobs in
//! parallel on the machine's cores, each writing `<results>/<id>.json` when it finishes. An
//! interrupted sweep therefore resumes where it stopped, and result files computed elsewhere
//! (a cluster, see `slurm`) merge by being copied in.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::bc::{BcOutcome, train_and_evaluate};
use super::job::{Job, OperatorSpread, StudyKind, Work, operator_config, operator_seed, plan};
use crate::config::ExperimentConfig;
use crate::fleet::{CollectOptions, Metrics, collect_with};
use crate::stored::{FileKind, StoredFileError, read_bytes, read_json};
use crate::train::RunFolder;
use crate::{Error, progress};

/// What a job wrote: its cell, the inputs it ran with (by fingerprint) and what it measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    pub job: Job,
    /// Of everything the job's outcome depends on besides the job itself; a result with another
    /// fingerprint is stale.
    pub fingerprint: String,
    pub code_version: String,
    pub wall_seconds: f64,
    pub intended_tasks: Vec<String>,
    pub metrics: Option<Metrics>,
    /// The session folder, relative to the results folder.
    pub session_dir: Option<String>,
    pub bc: Option<BcOutcome>,
    /// What the agent learned in the session (ThriftyDAgger++'s Q updates), as its
    /// `session.json` says; read from there for results written before this field.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning: Option<crate::agent::SessionLearning>,
    /// The gate's thresholds in effect in the session, for the methods with one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<crate::assist::InEffect>,
    /// A continual study job's rounds, as its `round.json` files record them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continual: Option<Vec<super::continual::RoundRecord>>,
}

impl JobResult {
    /// Whether this is `job`'s result for the inputs with `fingerprint` (else it is stale).
    pub fn is_current(&self, job: &Job, fingerprint: &str) -> bool {
        self.fingerprint == fingerprint && self.job == *job
    }
}

/// Whether `job` has a current result file under `results`; a damaged one is an error, since
/// taking it for absent would rerun the job over it and taking it for stale would hide it.
fn done(results: &Path, job: &Job, fingerprints: &Fingerprints) -> Result<bool, StoredFileError> {
    Ok(read_result(&result_path(results, &job.id))?.is_some_and(|r| r.is_current(job, fingerprints.for_job(job))))
}

/// A sweep asked for something it cannot do.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("job `{job}` is not in the sweep of {}", config.display())]
    UnknownJob { job: String, config: PathBuf },
    #[error("job `{job}` collects as many demonstrations as `{target}`, whose result is missing in {}; run its phase first", results.display())]
    CountMatchedToMissing { job: String, target: String, results: PathBuf },
    #[error("BC job `{job}` trains on session `{session}`, whose result is missing in {}; run phase 1 first", results.display())]
    SessionMissing { job: String, session: String, results: PathBuf },
    #[error("the Slurm export cannot carry the argument {argument:?}: a tab or a line break in it would split a task's arguments")]
    SlurmArgument { argument: String },
}

/// The result file of `job` under `results`.
pub fn result_path(results: &Path, id: &str) -> PathBuf {
    results.join(format!("{id}.json"))
}

/// What a damaged result file is and what to do about it.
pub const RESULT_FILE: FileKind = FileKind { name: "sweep job result", remedy: "delete it and run `pato-train sweep <config>` again to rerun that job" };
const TIMING_FILE: FileKind = FileKind { name: "sweep timing file", remedy: "delete it (the next sweep writes it again; the studies' wall times start over)" };

/// Reads a result file; `None` when absent (the job then runs), an error when damaged. A
/// result being written is a temporary file until complete, so a half result is never read.
pub fn read_result(path: &Path) -> Result<Option<JobResult>, StoredFileError> {
    read_json(path, RESULT_FILE)
}

/// The fingerprint of the inputs every job of `config` shares: the config without its
/// `[studies]` presentation, the trained models and the thresholds.
pub fn inputs_fingerprint(config: &ExperimentConfig) -> Result<String, StoredFileError> {
    Ok(Fingerprints::of(config)?.models)
}

/// The fingerprints a sweep's jobs are checked against: jobs that run a policy depend on the
/// whole config, the trained models and the thresholds; unassisted sessions only on the
/// environment, the fleet and the operator, so retraining does not make them stale; and the
/// operator calibration's sessions, which set the speed themselves, not even on the config's
/// speed, so setting it from their fit does not make them stale either.
#[derive(Debug, Clone, PartialEq)]
pub struct Fingerprints {
    /// The first training seed's models (BC and sensitivity jobs, and every job with one seed).
    pub models: String,
    /// Each training seed's models, the first included.
    pub seed_models: BTreeMap<u64, String>,
    /// Each study variant's models (`[studies.recorder_pace]`, `[studies.time_scale]`), by its label.
    pub variant_models: BTreeMap<String, String>,
    pub operator_only: String,
    pub own_speed: String,
    /// The continual study's: each seed's models with `[continual]`'s rounds (which no other
    /// job depends on), and its unassisted arm's, the operator's with them.
    pub continual_seed_models: BTreeMap<u64, String>,
    pub continual_operator_only: String,
}

impl Fingerprints {
    /// A missing input file counts as empty (not trained or calibrated yet); one that cannot be
    /// read is an error, since hashing it as empty would make every result look stale.
    pub fn of(config: &ExperimentConfig) -> Result<Self, StoredFileError> {
        let mut seed_models = BTreeMap::new();
        for seed in config.training_seeds() {
            seed_models.insert(seed, Self::of_seed(&config.for_training_seed(seed))?.models);
        }
        let mut variant_models = BTreeMap::new();
        for (variant, c) in config.study_variants() {
            variant_models.insert(variant.label(), Self::of_seed(&c)?.models);
        }
        let first = Self::of_seed(&config.for_training_seed(config.train.seed))?;
        let continual = serde_json::to_value(&config.continual).expect("config serialises");
        let with_rounds = |fp: &str| crate::train::fingerprint(&serde_json::json!([fp, continual]));
        let continual_seed_models = seed_models.iter().map(|(&seed, fp)| (seed, with_rounds(fp))).collect();
        let continual_operator_only = with_rounds(&first.operator_only);
        Ok(Self { seed_models, variant_models, continual_seed_models, continual_operator_only, ..first })
    }

    /// The fingerprints of one training seed's config (`ExperimentConfig::for_training_seed`).
    fn of_seed(config: &ExperimentConfig) -> Result<Self, StoredFileError> {
        let mut value = serde_json::to_value(config).expect("config serialises");
        if let Some(map) = value.as_object_mut() {
            map.remove("studies");
            map.remove("reports_dir");
            map.remove("slurm");
            // Continual rounds are not a sweep job's session.
            map.remove("continual");
        }
        let run = RunFolder::new(config.run_dir());
        let read = |p: PathBuf| -> Result<String, StoredFileError> { Ok(read_bytes(&p)?.map(|b| String::from_utf8_lossy(&b).into_owned()).unwrap_or_default()) };
        let manifest = read(run.manifest_path())?;
        // Every method's prepared thresholds and ThriftyDAgger++'s preparation, as `calibrate`
        // and `train` write them beside the models.
        let root = config.run_dir();
        let thresholds: Vec<String> = ["thresholds.toml", "thresholds_pato_flat.toml", "thriftydagger.toml"].iter().map(|f| read(root.join(f))).collect::<Result<_, _>>()?;
        let bc = config.studies.bc.as_ref().map(|b| (b.epochs, b.rollouts));
        let spreads = (config.studies.operator_spread, config.studies.skill_spread);
        let operator = serde_json::to_value(&config.operator).expect("config serialises");
        let mut without_speed = operator.clone();
        if let Some(map) = without_speed.as_object_mut() {
            map.remove("teleop_speed");
        }
        let session = |operator: &serde_json::Value| crate::train::fingerprint(&serde_json::json!([config.env, config.fleet, operator, spreads]));
        let models = crate::train::fingerprint(&serde_json::json!([value, manifest, thresholds, spreads, bc]));
        Ok(Self {
            seed_models: BTreeMap::from([(config.train.seed, models.clone())]),
            variant_models: BTreeMap::new(),
            models,
            operator_only: session(&operator),
            own_speed: session(&without_speed),
            continual_seed_models: BTreeMap::new(),
            continual_operator_only: String::new(),
        })
    }

    /// The fingerprint `job`'s result must carry to be current.
    pub fn for_job(&self, job: &Job) -> &str {
        if let Work::Continual(c) = &job.work {
            if c.arm == crate::config::ContinualArm::Unassisted {
                return &self.continual_operator_only;
            }
            let seed = c.training_seed.or_else(|| self.continual_seed_models.keys().next().copied());
            return seed.and_then(|s| self.continual_seed_models.get(&s)).map_or("", String::as_str);
        }
        match job.session() {
            Some(s) if s.method == crate::config::Method::Unassisted && s.teleop_speed.is_some() => &self.own_speed,
            Some(s) if s.method == crate::config::Method::Unassisted => &self.operator_only,
            Some(s) if s.variant.is_some() => s.variant.and_then(|v| self.variant_models.get(&v.label())).map_or("", String::as_str),
            Some(s) => s.training_seed.and_then(|seed| self.seed_models.get(&seed)).unwrap_or(&self.models),
            None => &self.models,
        }
    }
}

/// The code that ran: `git describe` of the config's checkout with `-dirty` when a tracked file
/// outside `reports/` differs from the commit, else the crate version. The reports are what
/// the run writes, not code: calibration plots written into the tracked `reports/` folder
/// before the studies run must not mark the studies' code as uncommitted.
pub fn code_version(config: &ExperimentConfig) -> String {
    let dir = if config.base_dir.as_os_str().is_empty() { Path::new(".") } else { config.base_dir.as_path() };
    let git = |args: &[&str]| {
        std::process::Command::new("git").args(args).current_dir(dir).output().ok().filter(|o| o.status.success()).and_then(|o| String::from_utf8(o.stdout).ok())
    };
    let Some(described) = git(&["describe", "--always", "--tags"]).map(|s| s.trim().to_string()).filter(|s| !s.is_empty()) else {
        return format!("pato-core {}", env!("CARGO_PKG_VERSION"));
    };
    // Porcelain paths are relative to the repository's root, whatever the working folder.
    let changed = git(&["status", "--porcelain", "--untracked-files=no"]).unwrap_or_default();
    let dirty = changed.lines().filter_map(|l| l.get(3..)).any(|path| !path.starts_with("reports/"));
    if dirty { format!("{described}-dirty") } else { described }
}

/// Whether a code version names uncommitted code.
pub fn is_dirty(version: &str) -> bool {
    version.ends_with("-dirty")
}

/// The results folder, absolute, so job configs can point into it.
pub fn results_root(config: &ExperimentConfig) -> PathBuf {
    let dir = config.results_dir();
    std::path::absolute(&dir).unwrap_or(dir)
}

/// Runs one job and writes its result file.
pub fn run_job(config: &ExperimentConfig, job: &Job, results: &Path, fingerprint: &str, version: &str, device: &burn::prelude::Device) -> Result<JobResult, Error> {
    let start = Instant::now();
    // The models of the job's training seed (and their run folder), or of its recorder pace; the
    // first seed's config is the experiment's own.
    let config = &match job.session().and_then(|s| s.variant) {
        Some(variant) => config.for_variant(variant),
        None => config.for_training_seed(job.training_seed(config)),
    };
    let mut result = JobResult { job: job.clone(), fingerprint: fingerprint.into(), code_version: version.into(), wall_seconds: 0.0, intended_tasks: vec![], metrics: None, session_dir: None, bc: None, learning: None, thresholds: None, continual: None };
    match &job.work {
        Work::Session(s) => {
            let mut c = config.clone();
            let f = &mut c.fleet;
            f.method = s.method;
            f.robots = s.robots;
            f.minutes = s.minutes;
            f.seed = operator_seed(s.operator);
            f.output_dir = Some(results.join(&job.id));
            if !s.tasks.is_empty() {
                f.intended_tasks = s.tasks.clone();
                f.stop_after_demonstrations = Some(s.tasks.len());
                f.retry_failed = true;
            }
            f.practice_minutes = s.practice_minutes;
            f.practice_tasks = s.practice_tasks.clone();
            if let Some(target) = &s.count_matched_to {
                let matched = read_result(&result_path(results, target))?
                    .and_then(|r| r.metrics)
                    .ok_or_else(|| SweepError::CountMatchedToMissing { job: job.id.clone(), target: target.clone(), results: results.to_path_buf() })?;
                f.stop_after_demonstrations = Some(matched.demonstrations);
            }
            let mut median = config.operator.clone();
            if let Some(speed) = s.teleop_speed {
                median.teleop_speed = speed as f32;
            }
            c.operator = operator_config(&median, s.operator, OperatorSpread::of(config), s.scale.as_ref());
            let report = collect_with(&c, device, CollectOptions { progress: false, dataset: s.keep_dataset, keep_interrupted: false, poses: false, cameras: false })?;
            result.intended_tasks = c.intended_tasks();
            result.session_dir = report.dir.strip_prefix(results).ok().map(|p| p.to_string_lossy().into_owned());
            result.metrics = Some(report.metrics);
            result.learning = report.info.learning;
            result.thresholds = report.info.thresholds;
        }
        Work::Bc(b) => {
            let source = read_result(&result_path(results, &b.session))?
                .and_then(|r| r.session_dir)
                .ok_or_else(|| SweepError::SessionMissing { job: job.id.clone(), session: b.session.clone(), results: results.to_path_buf() })?;
            let bc = config.studies.bc.clone().unwrap_or_default();
            let out = results.join(&job.id);
            crate::files::create_dir_all(&out)?;
            result.intended_tasks = config.intended_tasks();
            result.bc = Some(train_and_evaluate(config, &results.join(source).join("dataset"), b.seed, bc.epochs, bc.rollouts, &out, device)?);
        }
        Work::Continual(k) => {
            let c = super::continual::arm_config(config, k, &results.join(&job.id));
            result.intended_tasks = c.intended_tasks();
            result.session_dir = Some(job.id.clone());
            result.continual = Some(super::continual::run_continual(&c, device, |_| {})?);
        }
    }
    result.wall_seconds = start.elapsed().as_secs_f64();
    let path = result_path(results, &job.id);
    if let Some(dir) = path.parent() {
        crate::files::create_dir_all(dir)?;
    }
    crate::files::write_bytes(&path, serde_json::to_string_pretty(&result).expect("serialises").as_bytes())?;
    Ok(result)
}

/// How a study went in this run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyTiming {
    pub jobs: usize,
    pub reused: usize,
    pub ran: usize,
    pub failed: usize,
    /// Wall time of this run's share of the study.
    pub wall_seconds: f64,
}

impl StudyTiming {
    /// Whether this run ran every job of the study, so its wall time is the study's (`ran`
    /// counts only the jobs that succeeded, so none reused or failed).
    pub fn is_full_run(&self) -> bool {
        self.ran == self.jobs
    }
}

#[derive(Debug, Clone, Default)]
pub struct SweepSummary {
    pub studies: BTreeMap<StudyKind, StudyTiming>,
    /// (job id, error) of the jobs that failed; their result files are absent, so the next
    /// run retries them.
    pub failures: Vec<(String, String)>,
}

/// The jobs that would run now: those without a result of the current fingerprint.
pub fn pending(config: &ExperimentConfig) -> Result<Vec<Job>, StoredFileError> {
    let results = results_root(config);
    let fp = Fingerprints::of(config)?;
    let mut out = vec![];
    for job in plan(config) {
        if !done(&results, &job, &fp)? {
            out.push(job);
        }
    }
    Ok(out)
}

/// Runs every pending job of `config`'s studies, `studies.parallel` at once (default: the
/// machine's cores), study by study so each study's wall time
/// is its own. `only` restricts the run to some job ids (a cluster task runs one).
pub fn run_sweep(config: &ExperimentConfig, device: &burn::prelude::Device, only: Option<&[String]>) -> Result<SweepSummary, Error> {
    let results = results_root(config);
    let fp = Fingerprints::of(config)?;
    let version = code_version(config);
    let all = plan(config);
    if let Some(ids) = only
        && let Some(unknown) = ids.iter().find(|id| !all.iter().any(|j| &j.id == *id))
    {
        return Err(SweepError::UnknownJob { job: unknown.clone(), config: config.source.clone() }.into());
    }
    let selected: Vec<Job> = all.into_iter().filter(|j| only.is_none_or(|ids| ids.contains(&j.id))).collect();
    // Every result is read before any job runs: a damaged one stops the sweep untouched.
    let mut todo: Vec<&Job> = vec![];
    for job in &selected {
        if !done(&results, job, &fp)? {
            todo.push(job);
        }
    }
    let threads = config.studies.parallel.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get())).max(1);
    let bar = progress::bar(todo.len() as u64, "jobs");
    let failures = Mutex::new(vec![]);
    let mut summary = SweepSummary::default();
    for study in StudyKind::ALL {
        let jobs = selected.iter().filter(|j| j.study == study).count();
        if jobs == 0 {
            continue;
        }
        let start = Instant::now();
        let mut ran = 0;
        let before = failures.lock().expect("not poisoned").len();
        for phase in [1u8, 2, 3] {
            let batch: Vec<&&Job> = todo.iter().filter(|j| j.study == study && j.phase == phase).collect();
            ran += batch.len();
            // Plain threads pulling from one queue, not a rayon pool: burn parallelises inside
            // a job with rayon, and a rayon worker waiting on that nested work steals whole
            // other jobs onto its stack, so one job's time would include another's.
            let next = AtomicUsize::new(0);
            std::thread::scope(|scope| {
                for _ in 0..threads.min(batch.len()) {
                    scope.spawn(|| {
                        while let Some(job) = batch.get(next.fetch_add(1, Ordering::Relaxed)) {
                            bar.set_message(job.id.clone());
                            match run_job(config, job, &results, fp.for_job(job), &version, device) {
                                // Without a terminal the bar is hidden; a log still shows progress.
                                Ok(r) if bar.is_hidden() => println!("[{}/{}] {} ({:.1} s)", bar.position() + 1, bar.length().unwrap_or(0), job.id, r.wall_seconds),
                                Ok(_) => {}
                                Err(e) => {
                                    bar.println(format!("job {} failed: {e}", job.id));
                                    failures.lock().expect("not poisoned").push((job.id.clone(), e.to_string()));
                                }
                            }
                            bar.inc(1);
                        }
                    });
                }
            });
        }
        let failed = failures.lock().expect("not poisoned").len() - before;
        let timing = StudyTiming { jobs, reused: jobs - ran, ran: ran - failed, failed, wall_seconds: start.elapsed().as_secs_f64() };
        summary.studies.insert(study, timing);
    }
    bar.finish_and_clear();
    summary.failures = failures.into_inner().expect("not poisoned");
    write_timing(&results, &summary)?;
    Ok(summary)
}

/// `timing.json` in the results folder: per study, the latest run that ran all its jobs.
fn write_timing(results: &Path, summary: &SweepSummary) -> Result<(), Error> {
    let path = results.join("timing.json");
    let mut all = read_timing(results)?;
    for (study, t) in &summary.studies {
        // A run that reused or lost results says nothing about the study's full cost.
        if t.is_full_run() {
            all.insert(*study, t.clone());
        }
    }
    crate::files::create_dir_all(results)?;
    crate::files::write_bytes(&path, serde_json::to_string_pretty(&all).expect("serialises").as_bytes())?;
    Ok(())
}

/// Reads `timing.json` of a results folder (empty when there is none).
pub fn read_timing(results: &Path) -> Result<BTreeMap<StudyKind, StudyTiming>, StoredFileError> {
    Ok(read_json(&results.join("timing.json"), TIMING_FILE)?.unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unassisted_sessions_do_not_go_stale_with_the_models_nor_calibration_jobs_with_the_speed() {
        let base = crate::study::job::tests::config("");
        let a = Fingerprints::of(&base).unwrap();
        let mut retrained = base.clone();
        retrained.model.skill.steps += 1;
        let b = Fingerprints::of(&retrained).unwrap();
        assert_ne!(a.models, b.models);
        assert_eq!(a.operator_only, b.operator_only, "an unassisted session uses no model");
        let mut faster = base.clone();
        faster.operator.teleop_speed = 0.3;
        let c = Fingerprints::of(&faster).unwrap();
        assert_ne!(a.operator_only, c.operator_only, "the config's speed drives the studies' unassisted sessions");
        assert_eq!(a.own_speed, c.own_speed, "a calibration session sets its own speed");
    }

    #[test]
    fn each_training_seed_has_its_own_models_fingerprint_and_adding_seeds_keeps_the_first() {
        let dir = tempfile::tempdir().unwrap();
        let mut one = crate::study::job::tests::config("[studies.user_study]\noperators = 1\n");
        one.base_dir = dir.path().to_path_buf();
        one.train.run_dir = "runs/t".into();
        let mut three = one.clone();
        three.train.seeds = 3;
        let (a, b) = (Fingerprints::of(&one).unwrap(), Fingerprints::of(&three).unwrap());
        assert_eq!(a.models, b.models, "the first seed's results stay current when seeds are added");
        assert_eq!(b.seed_models.len(), 3);
        assert_ne!(b.seed_models[&0], b.seed_models[&1]);
        // Calibrating seed 1 again changes its sessions' fingerprint only.
        let seed1 = three.for_training_seed(1).run_dir();
        std::fs::create_dir_all(&seed1).unwrap();
        std::fs::write(seed1.join("thresholds.toml"), "omega = 1.0\n").unwrap();
        let c = Fingerprints::of(&three).unwrap();
        assert_ne!(c.seed_models[&1], b.seed_models[&1]);
        assert_eq!((&c.seed_models[&0], &c.seed_models[&2]), (&b.seed_models[&0], &b.seed_models[&2]));
        let job = plan(&three).into_iter().find(|j| j.session().is_some_and(|s| s.training_seed == Some(1) && s.method != crate::config::Method::Unassisted)).unwrap();
        assert_eq!(c.for_job(&job), c.seed_models[&1]);
    }
}
