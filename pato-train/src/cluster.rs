//! The experiment on a lab's Slurm cluster: `pato-train <config> --emit-slurm DIR` (every stage,
//! in phases), `pato-train sweep <config> --emit-slurm DIR` (the studies alone), and
//! `pato-train status <config>` (what each phase's tasks have done, from the files on disk).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use pato_core::config::ExperimentConfig;
use pato_core::study::{ExportPlan, Resources, SlurmPaths, SlurmPhase, SlurmTask, TaskState};

use crate::stages::{load, seeds};

/// Stated defaults per phase, where no run measured the phase: a task's cores, memory (MiB)
/// and time limit (minutes). Generation, training and calibration use both cores of a 2-core
/// machine as the local run does; the kitchen's training took up to 25 minutes per seed on one,
/// so 4 hours leaves room for a slower node. A study job gets one core, as the local sweep runs
/// one job per core.
const GENERATE: Resources = Resources { cpus: 2, mem_mib: 4096, minutes: 120, measured: false, mem_measured: false };
const TRAIN: Resources = Resources { cpus: 2, mem_mib: 8192, minutes: 240, measured: false, mem_measured: false };
const CALIBRATE: Resources = Resources { cpus: 2, mem_mib: 4096, minutes: 60, measured: false, mem_measured: false };
const STUDY: Resources = Resources { cpus: 1, mem_mib: 4096, minutes: 60, measured: false, mem_measured: false };
const REPORT: Resources = Resources { cpus: 1, mem_mib: 2048, minutes: 15, measured: false, mem_measured: false };

/// `base` with its memory from the largest of these footprints, where any was recorded.
fn with_memory<'a>(base: Resources, footprints: impl IntoIterator<Item = &'a PathBuf>) -> Resources {
    crate::footprint::largest(footprints).map_or(base, |peak| Resources { mem_mib: Resources::mem_for(peak), mem_measured: true, ..base })
}

/// The file in the config's first run folder that names its last export, for `status`.
fn pointer(config: &ExperimentConfig) -> PathBuf {
    config.run_dir().join("slurm_export.txt")
}

/// The paths the tasks run with: every one absolute.
fn paths(config_path: &Path, binary: Option<&Path>) -> Result<SlurmPaths> {
    let absolute = |p: &Path| std::path::absolute(p).with_context(|| format!("making {} absolute", p.display()));
    let binary = match binary {
        Some(b) => absolute(b)?,
        None => std::env::current_exe().context("finding this pato-train binary for the Slurm tasks")?,
    };
    Ok(SlurmPaths { config: absolute(config_path)?, workdir: std::env::current_dir().context("reading the working folder")?, binary })
}

/// A model set's name in task names: its run folder's.
fn set_name(config: &ExperimentConfig) -> String {
    config.run_dir().file_name().map_or_else(|| "run".into(), |n| n.to_string_lossy().into_owned())
}

/// The study phases, each with the time its slowest current result took, where there are any.
fn study_phases(config: &ExperimentConfig, config_arg: &Path) -> Vec<SlurmPhase> {
    let jobs = pato_core::study::plan(config);
    let results = pato_core::study::results_root(config);
    let slowest = |phase: u8| {
        jobs.iter()
            .filter(|j| j.phase == phase)
            .filter_map(|j| pato_core::study::read_result(&pato_core::study::result_path(&results, &j.id)).ok().flatten())
            .map(|r| r.wall_seconds)
            .fold(None, |m: Option<f64>, s| Some(m.map_or(s, |m| m.max(s))))
    };
    // A job run alone (a Slurm task) recorded its own need; a local sweep ran several at once,
    // so its record bounds any one job's.
    let memory = |phase: u8, base: Resources| {
        let alone: Vec<PathBuf> = jobs.iter().filter(|j| j.phase == phase).map(|j| crate::footprint::path(&results, &format!("job.{}", pato_core::study::task_name(&j.id)))).collect();
        let measured = with_memory(base, &alone);
        if measured.mem_measured { measured } else { with_memory(base, &[crate::footprint::path(&results, "sweep")]) }
    };
    pato_core::study::study_phases(&jobs, config_arg, |phase| {
        let timed = match slowest(phase) {
            Some(s) => Resources { minutes: Resources::minutes_for(s), measured: true, ..STUDY },
            None => STUDY,
        };
        memory(phase, timed)
    })
}

/// Every stage of the experiment as phases: generate; train each model set (with
/// ThriftyDAgger++'s preparation after its policy); calibrate and evaluate each; the studies'
/// phases; the report.
fn experiment_phases(config: &ExperimentConfig, config_arg: &Path, allow_dirty: bool) -> Vec<SlurmPhase> {
    let c = config_arg.display().to_string();
    let task = |name: String, args: &[&str]| SlurmTask { name, args: args.iter().map(|a| a.to_string()).collect() };
    let sets = seeds(config);
    let recorded = |name: &str| -> Vec<PathBuf> { sets.iter().map(|s| crate::footprint::path(&s.run_dir(), name)).collect() };
    let generate = with_memory(GENERATE, &[crate::footprint::path(&config.run_dir(), "generate")]);
    let mut phases = vec![SlurmPhase { name: "generate".into(), tasks: vec![task("generate".into(), &["generate", &c])], resources: generate }];
    // The slowest measured training of a set, its models' times summed.
    let trained = sets
        .iter()
        .filter_map(|s| pato_core::train::RunFolder::new(s.run_dir()).manifest_if_trained().ok().flatten())
        .map(|m| m.models.values().map(|e| e.seconds).sum::<f64>())
        .fold(None, |m: Option<f64>, s| Some(m.map_or(s, |m| m.max(s))));
    let train = with_memory(trained.map_or(TRAIN, |s| Resources { minutes: Resources::minutes_for(s), measured: true, ..TRAIN }), &recorded("train"));
    let numbered: Vec<(String, String)> = sets.iter().enumerate().map(|(i, s)| (i.to_string(), set_name(s))).collect();
    phases.push(SlurmPhase { name: "train".into(), tasks: numbered.iter().map(|(i, n)| task(format!("train.{n}"), &["train", &c, "--model-set", i])).collect(), resources: train });
    let mut gate = vec![];
    for (i, n) in &numbered {
        gate.push(task(format!("calibrate.{n}"), &["calibrate", &c, "--model-set", i]));
        if config.env.is_some() {
            gate.push(task(format!("evaluate.{n}"), &["evaluate", &c, "--model-set", i]));
        }
    }
    let calibrate = with_memory(CALIBRATE, recorded("calibrate").iter().chain(&recorded("evaluate")));
    phases.push(SlurmPhase { name: "calibrate".into(), tasks: gate, resources: calibrate });
    if !pato_core::study::plan(config).is_empty() {
        phases.extend(study_phases(config, config_arg));
        let mut args = vec!["report", c.as_str()];
        if allow_dirty {
            args.push("--allow-dirty");
        }
        let report = with_memory(REPORT, &[crate::footprint::path(&config.run_dir(), "report")]);
        phases.push(SlurmPhase { name: "report".into(), tasks: vec![task("report".into(), &args)], resources: report });
    }
    phases
}

/// Writes the export and says how to submit it and follow it.
fn write(config: &ExperimentConfig, config_path: &Path, phases: &[SlurmPhase], paths: &SlurmPaths, dir: &Path, what: &str) -> Result<()> {
    let export = pato_core::study::emit_slurm(phases, paths, &config.slurm, dir).with_context(|| format!("writing the Slurm export to {}", dir.display()))?;
    pato_core::files::create_dir_all(&config.run_dir())?;
    pato_core::files::write_bytes(&pointer(config), format!("{}\n", export.dir.display()).as_bytes())?;
    let tasks: usize = phases.iter().map(|p| p.tasks.len()).sum();
    println!("{what}: {tasks} tasks in {} phases as Slurm arrays -> {}", phases.len(), export.dir.display());
    let plural = |n: usize| if n == 1 { "task" } else { "tasks" };
    for (phase, list) in phases.iter().zip(&export.task_lists) {
        let r = phase.resources.overridden_by(&config.slurm);
        let source = match (r.measured, r.mem_measured) {
            (true, true) => "memory and time from the last run's",
            (true, false) => "time from the last run's, memory a stated default",
            (false, true) => "memory from the last run's, time a stated default",
            (false, false) => "stated defaults",
        };
        let cores = if r.cpus == 1 { "core" } else { "cores" };
        println!("  {:<10} {:>4} {}, each {} {cores}, {} MiB, {} min ({source}) <- {}", phase.name, phase.tasks.len(), plural(phase.tasks.len()), r.cpus, r.mem_mib, r.minutes, list.display());
    }
    println!("  tasks run {} in {}", paths.binary.display(), paths.workdir.display());
    println!("  submit with: sh {}   (again after a failure: it resumes at the first task not done)", export.submit.display());
    println!("  follow with: pato-train status {}", config_path.display());
    Ok(())
}

/// `pato-train <config> --emit-slurm DIR`.
pub fn export_experiment(config_path: &Path, dir: &Path, binary: Option<&Path>, allow_dirty: bool) -> Result<()> {
    let config = load(config_path)?;
    let paths = paths(config_path, binary)?;
    let phases = experiment_phases(&config, &paths.config, allow_dirty);
    write(&config, config_path, &phases, &paths, dir, "experiment")
}

/// `pato-train sweep <config> --emit-slurm DIR`.
pub fn export_sweep(config: &ExperimentConfig, config_path: &Path, dir: &Path, binary: Option<&Path>) -> Result<()> {
    let paths = paths(config_path, binary)?;
    let phases = study_phases(config, &paths.config);
    write(config, config_path, &phases, &paths, dir, "sweep")?;
    println!("  results land in {}; merge them with: pato-train report {}", pato_core::study::results_root(config).display(), config_path.display());
    Ok(())
}

/// `pato-train status <config> [--slurm DIR]`: per phase, its tasks done, started, failed and
/// missing, and the tasks that are not done by name, with their log files.
pub fn status(config_path: &Path, dir: Option<&Path>) -> Result<()> {
    let config = load(config_path)?;
    let dir = match dir {
        Some(d) => d.to_path_buf(),
        None => {
            let p = pointer(&config);
            let text = std::fs::read_to_string(&p).map_err(|_| crate::exit_code::bad_input(format!("{} was not exported for Slurm (no {}): export it with `pato-train {} --emit-slurm DIR`, or name the export with --slurm DIR", config_path.display(), p.display(), config_path.display())))?;
            PathBuf::from(text.trim())
        }
    };
    let plan = ExportPlan::read(&dir).with_context(|| format!("reading the Slurm export in {}", dir.display()))?;
    println!("status of {} (Slurm export {})", plan.config.display(), dir.display());
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    for (i, phase) in plan.phases.iter().enumerate() {
        let states: Vec<(&SlurmTask, TaskState)> = phase.tasks.iter().map(|t| (t, TaskState::of(&dir, &t.name))).collect();
        let count = |f: fn(&TaskState) -> bool| states.iter().filter(|(_, s)| f(s)).count();
        let (done, started, failed, missing) = (count(|s| matches!(s, TaskState::Done { .. })), count(|s| matches!(s, TaskState::Started { .. })), count(|s| matches!(s, TaskState::Failed { .. })), count(|s| matches!(s, TaskState::Missing)));
        println!("  {} {:<10} {done:>4} done, {started} running, {failed} failed, {missing} not started, of {}", i + 1, phase.name, phase.tasks.len());
        for (task, state) in &states {
            let log = || format!("{}/logs/pato-{}-{}_{}.out", dir.display(), phase.name, job_of(state), 1 + phase.tasks.iter().position(|t| t.name == task.name).unwrap_or(0));
            match state {
                TaskState::Started { since, .. } => println!("      running  {} for {:.1} min (no end recorded yet; or its node stopped) {}", task.name, (now - since) / 60.0, log()),
                TaskState::Failed { status, .. } => println!("      failed   {} (exit status {status}) {}", task.name, log()),
                _ => {}
            }
        }
    }
    for (file, what) in [("FAILED", "the chain stopped"), ("COMPLETE", "complete")] {
        if let Ok(text) = std::fs::read_to_string(dir.join("state").join(file)) {
            println!("  {what}: {}", text.trim());
        }
    }
    Ok(())
}

/// The Slurm array job a state names (the log file's `%A`).
fn job_of(state: &TaskState) -> String {
    match state {
        TaskState::Done { job, .. } | TaskState::Failed { job, .. } | TaskState::Started { job, .. } => job.split('_').next().unwrap_or(job).to_string(),
        TaskState::Missing => "*".into(),
    }
}
