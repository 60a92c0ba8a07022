//! The pipeline's stages as the CLI runs them: load the config, do the work, print a summary.

use std::path::Path;

use anyhow::{Context, Result};
use pato_core::config::{ExperimentConfig, Method};
use pato_core::data::{Dataset, GenerateSummary, generate_dataset_with};
use pato_sim_bridge::Worker;

pub fn load(path: &Path) -> Result<ExperimentConfig> {
    let mut config = ExperimentConfig::load(path)?;
    if config.is_session_dataset() {
        config.dataset.tasks = session_tasks(&config)?;
    }
    Ok(config)
}

/// D_pre's tasks when it is a recorded session: those with a successful episode, in the
/// environment's order (the later stages cycle through them as through a generated D_pre's).
fn session_tasks(config: &ExperimentConfig) -> Result<Vec<String>> {
    let dir = config.dataset_dir();
    if !dir.join("meta/info.json").exists() {
        return Err(crate::exit_code::bad_input(format!(
            "dataset.path {} holds no dataset (dataset.source = \"session\" reads a session PATO recorded: record one first with `pato-train console <config> --method unassisted` and a config whose [dataset] lists the environment's tasks, then point dataset.path at the session's `dataset` folder)",
            dir.display()
        )));
    }
    let dataset = Dataset::open(&dir).with_context(|| format!("reading the session's dataset {} (dataset.source = \"session\")", dir.display()))?;
    let tasks: Vec<String> = dataset.spec().tasks.iter().filter(|t| dataset.episodes.iter().any(|e| e.success && &e.task == *t)).cloned().collect();
    if tasks.is_empty() {
        return Err(crate::exit_code::bad_input(format!(
            "{} is a session's dataset without a successful episode, so it holds no demonstration to train on ({} episodes, none reached its task's success)",
            dir.display(),
            dataset.episodes.len()
        )));
    }
    Ok(tasks)
}

pub fn generate(config_path: &Path, force: bool) -> Result<GenerateSummary> {
    let config = load(config_path)?;
    let meter = crate::footprint::Meter::start();
    let summary = generate_config(&config, force)?;
    let mut recorded = summary.new_episodes;
    // Each recorder pace of the studies records its own D_pre (a time scale uses the experiment's).
    for (_, variant) in config.study_variants() {
        if variant.dataset.path != config.dataset.path {
            recorded += generate_config(&variant, force)?.new_episodes;
        }
    }
    if recorded > 0 {
        meter.record(&crate::footprint::path(&config.run_dir(), "generate"));
    }
    Ok(summary)
}

fn generate_config(config: &ExperimentConfig, force: bool) -> Result<GenerateSummary> {
    if config.is_lab_dataset() {
        return check_lab_dataset(config, force);
    }
    if config.is_session_dataset() {
        let dataset = Dataset::open(&config.dataset_dir()).with_context(|| format!("reading the session's dataset {} (dataset.source = \"session\")", config.dataset_dir().display()))?;
        return session_as_d_pre(config, &dataset, force);
    }
    let env_config = config.simulator("generating D_pre")?;
    // D_pre is the same for any number of workers (generate_dataset): one per core.
    let workers = std::thread::available_parallelism().map_or(1, usize::from);
    let mut options = env_config.worker_options(config.dataset.seed);
    let cameras = &config.dataset.cameras;
    // The expert's frames are rendered from its poses (`[dataset.cameras] d_pre = true`).
    options.with_pose = cameras.d_pre;
    let mut envs = pato_sim_bridge::spawn_fleet_like(&options, workers).with_context(|| format!("starting the `{}` simulator", env_config.name))?;
    let spec = pato_sim_bridge::Env::spec(&envs[0]).clone();
    let summary = generate_dataset_with(config, &mut envs, force, |writer| {
        if cameras.d_pre {
            println!("generate: recording cameras {} at {}x{} with D_pre (dataset.cameras.d_pre)", cameras.names.join(", "), cameras.width, cameras.height);
            pato_core::fleet::record_cameras_with(writer, config, &options, &spec)?;
        }
        Ok(())
    })
    .with_context(|| format!("generating {}", config.dataset_dir().display()))?;
    println!("generate: {summary} -> {}", config.dataset_dir().display());
    if let Some(cost) = summary.camera_cost.filter(|c| c.frames > 0) {
        let (render, encode, all) = cost.per_frame_ms();
        println!("generate: recorded {} camera frames: {render:.1} ms to render and {encode:.1} ms to encode each, {all:.1} ms with everything around them", cost.frames);
    }
    Ok(summary)
}

/// A console session's dataset as D_pre (an environment without a scripted expert gets its
/// demonstrations from a person): its successful episodes are the demonstrations, and nothing
/// is generated or deleted.
fn session_as_d_pre(config: &ExperimentConfig, dataset: &Dataset, force: bool) -> Result<GenerateSummary> {
    let dir = config.dataset_dir();
    if force {
        return Err(crate::exit_code::bad_input(format!("--force would delete {}, a session's recording (a person's demonstrations cannot be recorded again); point dataset.path elsewhere to generate", dir.display())));
    }
    // `load` refused a session without a successful episode.
    let demos = dataset.demonstrations().with_context(|| format!("reading {}", dir.display()))?;
    let per_task = dataset.spec().tasks.iter().map(|t| (t.clone(), demos.iter().filter(|e| &e.task == t).count(), 0, 0)).collect();
    let frames = demos.iter().map(|e| e.frames.len()).sum();
    println!(
        "generate: nothing to generate: {} is a session's dataset; its {} successful episodes of {} ({frames} frames) are D_pre",
        dir.display(),
        demos.len(),
        dataset.episodes.len()
    );
    Ok(GenerateSummary { episodes: demos.len(), new_episodes: 0, frames, per_task, seconds: 0.0, workers: 0, camera_cost: None })
}

/// A lab's LeRobot dataset is D_pre as it is: instead of generating, read it through the
/// config's mapping (every mapped value checked) and say what it holds.
fn check_lab_dataset(config: &ExperimentConfig, force: bool) -> Result<GenerateSummary> {
    let dir = config.dataset_dir();
    if force {
        return Err(crate::exit_code::bad_input(format!("--force would delete {}, a LeRobot dataset PATO did not write (dataset.source = \"lerobot\"): PATO reads it and never writes it", dir.display())));
    }
    let dataset = Dataset::open_for(config).with_context(|| format!("reading the LeRobot dataset {}", dir.display()))?;
    let spec = dataset.spec();
    let per_task = spec.tasks.iter().map(|t| (t.clone(), dataset.episodes.iter().filter(|m| &m.task == t).count(), 0, 0)).collect();
    let summary = GenerateSummary { episodes: dataset.episodes.len(), new_episodes: 0, frames: dataset.total_frames(), per_task, seconds: 0.0, workers: 0, camera_cost: None };
    println!(
        "generate: nothing to generate: {} is a LeRobot dataset (dataset.source = \"lerobot\"), read as it is: {} episodes, {} frames at {} Hz; state {} values ({}), action {} values; {} tasks; subtasks: {}",
        dir.display(),
        summary.episodes,
        summary.frames,
        spec.control_hz,
        spec.observation_size,
        spec.observation_slices.iter().map(|s| format!("{} {}", s.name, s.size)).collect::<Vec<_>>().join(", "),
        spec.action_size,
        spec.tasks.len(),
        spec.subtasks.join(", ")
    );
    Ok(summary)
}

/// The config of each training seed (`train.seeds`), the first seed's being the config's own,
/// then each study variant's (`[studies.recorder_pace]`, `[studies.time_scale]`: its own models).
pub(crate) fn seeds(config: &ExperimentConfig) -> Vec<ExperimentConfig> {
    let mut all: Vec<ExperimentConfig> = config.training_seeds().into_iter().map(|s| config.for_training_seed(s)).collect();
    all.extend(config.study_variants().into_iter().map(|(_, c)| c));
    all
}

/// Every model set, or only the `only`-th (as a Slurm task runs it).
fn model_sets(config: &ExperimentConfig, only: Option<usize>) -> Result<Vec<ExperimentConfig>> {
    let all = seeds(config);
    match only {
        None => Ok(all),
        Some(i) if i < all.len() => Ok(vec![all[i].clone()]),
        Some(i) => Err(crate::exit_code::bad_input(format!(
            "--model-set {i}: {} has {} model sets (0 to {}: its training seeds, then its study variants)",
            config.source.display(),
            all.len(),
            all.len() - 1
        ))),
    }
}

/// Names the seed (or the study variant) in a stage's output when there are several.
fn seed_label(config: &ExperimentConfig, all: &ExperimentConfig) -> String {
    if let Some((variant, _)) = all.study_variants().into_iter().find(|(_, c)| c.train.run_dir == config.train.run_dir) {
        return format!(" ({})", variant.describe());
    }
    if all.train.seeds > 1 { format!(" (training seed {})", config.train.seed) } else { String::new() }
}

pub fn run_all(config_path: &Path, allow_dirty: bool, calibrate: CalibrateOptions) -> Result<()> {
    generate(config_path, false)?;
    let all = load(config_path)?;
    // Seed by seed, so that the first seed's models are complete before the next one trains.
    for config in seeds(&all) {
        train_seed(&config, &all, false)?;
        calibrate_seed(&config, &all, calibrate)?;
        if config.env.is_none() {
            println!("evaluate{}: skipped: the policy alone runs in a simulator, and this experiment has none ([env] is not set)", seed_label(&config, &all));
            continue;
        }
        evaluate_seed(&config, &all, pato_core::evaluate::EPISODES, pato_core::evaluate::WORKERS)?;
    }
    let config = all;
    if !pato_core::study::plan(&config).is_empty() {
        sweep(config_path, &[], None, None)?;
        // The studies' results are kept, so a refused report costs only this command again.
        report(config_path, &[], allow_dirty)?;
    }
    Ok(())
}

/// The burn device for the config's backend: the only place a backend is chosen.
pub fn device(backend: pato_core::config::Backend) -> burn::prelude::Device {
    match backend {
        pato_core::config::Backend::Flex => burn::prelude::Device::flex(),
        #[allow(deprecated)]
        pato_core::config::Backend::Ndarray => burn::prelude::Device::ndarray(),
    }
}

/// Trains every training seed's models (each seed is its own cached stage).
pub fn train(config_path: &Path, retrain: bool, model_set: Option<usize>) -> Result<()> {
    let all = load(config_path)?;
    model_sets(&all, model_set)?.iter().try_for_each(|config| train_seed(config, &all, retrain))
}

fn train_seed(config: &ExperimentConfig, all: &ExperimentConfig, retrain: bool) -> Result<()> {
    let config = config.clone();
    let device = device(config.train.backend);
    let start = std::time::Instant::now();
    let meter = crate::footprint::Meter::start();
    let footprint = crate::footprint::path(&config.run_dir(), "train");
    let mut report = pato_core::train::train_all(&config, &device, retrain).with_context(|| format!("training into {}", config.run_dir().display()))?;
    let rss = || crate::bench::peak_rss_mib().map_or(String::new(), |mib| format!(", peak RSS {mib:.0} MiB"));
    let Some(env_config) = &config.env else {
        println!("train: {}{} in {:.1} s{} -> {}\n{report}", config.name, seed_label(&config, all), start.elapsed().as_secs_f64(), rss(), config.run_dir().display());
        println!("  ThriftyDAgger++: not prepared: its Q-function learns from the policy's own rollouts in a simulator, and this experiment has none ([env] is not set)");
        if report.models.iter().any(|m| !m.reused) {
            meter.record(&footprint);
        }
        return Ok(());
    };
    // ThriftyDAgger++'s Q-function needs the trained policy's own rollouts, so it comes last.
    let policy = load_policy(&config, &device)?;
    // The rollouts over both cores, as the evaluation's.
    let workers = pato_core::evaluate::WORKERS.min(config.fleet.q_rollouts).max(1);
    let mut fleet = pato_sim_bridge::spawn_fleet_like(&env_config.worker_options(config.train.seed), workers).with_context(|| format!("starting the `{}` simulator", env_config.name))?;
    let mut actor = pato_core::agent::autonomous_fleet_actor(&policy);
    let (prep, q) = pato_core::assist::thrifty::prepare(&config, &policy, &mut fleet, &mut actor, &device, retrain).context("preparing ThriftyDAgger++ (its Q-function)")?;
    report.models.push(q);
    if report.models.iter().any(|m| !m.reused) {
        meter.record(&footprint);
    }
    println!("train: {}{} in {:.1} s{} -> {}\n{report}", config.name, seed_label(&config, all), start.elapsed().as_secs_f64(), rss(), config.run_dir().display());
    println!(
        "  ThriftyDAgger++: Q on {} D_pre and {} rollout transitions ({} rollouts, {} successful{}); switch-back discrepancy {:.4}; first novelty threshold {:.3e} (alpha {}) -> {}",
        prep.d_pre_transitions,
        prep.rollout_transitions,
        prep.rollouts,
        prep.rollout_successes,
        if prep.rollout_workers == 0 {
            String::new()
        } else {
            let plural = if prep.rollout_workers == 1 { "" } else { "s" };
            format!(", in {:.1} s on {} simulator worker{plural}; pi(s') for the Q targets in {:.1} s", prep.rollout_seconds, prep.rollout_workers, prep.targets_seconds)
        },
        prep.switch_back_discrepancy,
        prep.initial_novelty,
        prep.target_rate,
        pato_core::assist::thrifty::ThriftyPreparation::path(&pato_core::train::RunFolder::new(config.run_dir())).display()
    );
    Ok(())
}

/// How `calibrate` treats what an earlier calibration left.
#[derive(Debug, Clone, Copy, Default)]
pub struct CalibrateOptions {
    /// Calibrate although the stored calibration is of the same inputs.
    pub recalibrate: bool,
    /// Put the calibrated values back in effect, over values a person chose.
    pub use_calibrated: bool,
}

/// Calibrates every training seed's gate.
pub fn calibrate(config_path: &Path, options: CalibrateOptions, model_set: Option<usize>) -> Result<()> {
    let all = load(config_path)?;
    model_sets(&all, model_set)?.iter().try_for_each(|config| calibrate_seed(config, &all, options))
}

fn calibrate_seed(config: &ExperimentConfig, all: &ExperimentConfig, options: CalibrateOptions) -> Result<()> {
    let config = config.clone();
    let label = seed_label(&config, all);
    let run = pato_core::train::RunFolder::new(config.run_dir());
    let per_segment = config.gate.unseen_per_segment;
    if options.use_calibrated {
        for method in [Method::Pato, Method::PatoFlat] {
            let path = pato_core::assist::Thresholds::path_for(&run, method);
            if !path.exists() {
                continue;
            }
            let (th, kept) = pato_core::assist::restore_calibrated(&config, method).with_context(|| format!("putting the calibrated thresholds back in effect in {}", path.display()))?;
            let before = kept.map_or(" (they already were)".to_string(), |k| format!("; the file before -> {}", k.display()));
            println!("calibrate{label}: `{method}` uses its calibrated thresholds: omega {:.3e}, gamma {:.3e} -> {}{before}", th.calibrated_omega.value, th.calibrated_gamma.value, path.display());
        }
    }
    if let Some(cal) = pato_core::assist::reuse(&config, options.recalibrate).context("reading the stored calibration")? {
        let th = &cal.pato;
        let shown = |value: f32, source: pato_core::assist::ThresholdSource, calibrated: f32| {
            if value == calibrated { format!("{value:.3e} [{source}]") } else { format!("{value:.3e} [{source}; calibrated {calibrated:.3e}]") }
        };
        println!(
            "calibrate{label}: reused (the same models, dataset, settings and simulator; --recalibrate runs it again): omega {}, gamma {} -> {}",
            shown(th.omega, th.omega_source, th.calibrated_omega.value),
            shown(th.gamma, th.gamma_source, th.calibrated_gamma.value),
            pato_core::assist::Thresholds::path(&run).display()
        );
        return Ok(());
    }
    let meter = crate::footprint::Meter::start();
    let device = device(config.train.backend);
    let policy = load_policy(&config, &device)?;
    let cal = match &config.env {
        // A session's D_pre was recorded by a person: perturbed scenes need a scripted expert,
        // which an environment a person demonstrates (a Gymnasium id) may lack, so its held-out
        // episodes are the trajectories, as for a lab's dataset.
        Some(env_config) if !config.is_session_dataset() => {
            let mut env = Worker::spawn(&env_config.worker_options(config.gate.seed)).with_context(|| format!("starting the `{}` simulator", env_config.name))?;
            let mut actor = pato_core::agent::autonomous_actor(&policy);
            pato_core::assist::calibrate(&config, &policy, &mut env, &mut actor, &device)
        }
        _ => pato_core::assist::calibrate_on_dataset(&config, &policy, &device),
    }
    .context("calibrating the gate")?;
    meter.record(&crate::footprint::path(&config.run_dir(), "calibrate"));
    let (th, trajectories, plots) = (&cal.pato, &cal.trajectories, &cal.plots);
    println!("calibrate{label}: {} trajectories ({} rule)", trajectories.len(), th.rule);
    let held_out = pato_core::assist::GateRates::measure(&th.gate(), trajectories, pato_core::assist::TrajectoryKind::HeldOut);
    let flat = &cal.flat;
    if let Some(f) = &cal.fallback {
        // No should-ask steps: what each threshold does is how often it asks.
        println!("  falling back from the {} rule to the quantile rule ({}, gate.target_rate = {}: each threshold asks at that share of the held-out steps): {}", f.configured, f.used, config.gate.target_rate, f.reason);
        let asks = |c: &pato_core::assist::ThresholdChoice| format!("asks at {}/{} held-out steps ({:.1} %)", c.false_asks, c.should_not_ask, 100.0 * c.false_ask_rate());
        println!("  omega (task uncertainty, m^2)            {:.3e} [{}]; calibrated {}", th.omega, th.omega_source, asks(&th.calibrated_omega));
        println!("  gamma (policy uncertainty, (m/step)^2) {:.3e} [{}]; calibrated {}", th.gamma, th.gamma_source, asks(&th.calibrated_gamma));
        let pct = 100.0 * held_out.asked_elsewhere as f64 / held_out.elsewhere.max(1) as f64;
        println!("  the whole gate asks at {}/{} held-out steps ({pct:.1} %)", held_out.asked_elsewhere, held_out.elsewhere);
        println!("  thresholds -> {}", pato_core::assist::Thresholds::path(&run).display());
        println!("  pato_flat ({} rule, {} trajectories): omega {:.3e} {}; gamma {:.3e} {}", flat.rule, cal.flat_trajectories.len(), flat.calibrated_omega.value, asks(&flat.calibrated_omega), flat.calibrated_gamma.value, asks(&flat.calibrated_gamma));
    } else {
        println!("  omega (task uncertainty, m^2)            {:.3e} [{}]; calibrated {}", th.omega, th.omega_source, th.calibrated_omega);
        println!("  gamma (policy uncertainty, (m/step)^2) {:.3e} [{}]; calibrated {}", th.gamma, th.gamma_source, th.calibrated_gamma.describe(pato_core::assist::gamma_positives(per_segment)));
        println!("  the whole gate on the held-out episodes {held_out}");
        println!("  thresholds -> {}", pato_core::assist::Thresholds::path(&run).display());
        println!("  pato_flat ({} rule, {} trajectories): omega {}; gamma {}", flat.rule, cal.flat_trajectories.len(), flat.calibrated_omega, flat.calibrated_gamma.describe(pato_core::assist::gamma_positives(per_segment)));
    }
    // A person's values stay in effect over the new calibration: both, side by side.
    let mut kept = false;
    for (th, trajectories) in [(&cal.pato, &cal.trajectories), (flat, &cal.flat_trajectories)] {
        let (omega, gamma) = th.in_effect_choices(trajectories, per_segment);
        let own = th.own;
        for (name, value, source, mine, calibrated, positives) in [
            ("omega", own.omega, own.omega_source, omega, th.calibrated_omega, "should-ask steps"),
            ("gamma", own.gamma, own.gamma_source, gamma, th.calibrated_gamma, pato_core::assist::gamma_positives(per_segment)),
        ] {
            if source.is_a_persons() && value != calibrated.value {
                kept = true;
                println!("  `{}` {name}, {source}, stays in effect: {}; the new calibration chose {}", th.method, mine.describe(positives), calibrated.describe(positives));
            }
        }
    }
    if kept {
        println!("  to use the calibrated values instead: pato-train calibrate <config> --use-calibrated, or the tune page's \"restore calibrated\"");
    }
    for file in &cal.history {
        println!("  the file before -> {}", file.display());
    }
    println!("  pato_flat thresholds -> {}", pato_core::assist::Thresholds::path_for(&run, Method::PatoFlat).display());
    if let Some(dir) = plots.first().and_then(|p| p.parent()) {
        println!("  {} plots -> {}", plots.len(), dir.display());
        println!("  what every threshold would do -> {}", pato_core::assist::threshold_sweep_path(&config).display());
    }
    Ok(())
}

/// The run folder's trained policy, shared by the stages that run it.
fn load_policy(config: &pato_core::config::ExperimentConfig, device: &burn::prelude::Device) -> Result<std::sync::Arc<pato_core::AssistivePolicy>> {
    let policy = pato_core::AssistivePolicy::load(config, device).with_context(|| format!("loading the trained policy from {}", config.run_dir().display()))?;
    Ok(std::sync::Arc::new(policy))
}

/// Evaluates every training seed's policy alone.
pub fn evaluate(config_path: &Path, episodes: usize, workers: usize, model_set: Option<usize>) -> Result<Vec<pato_core::evaluate::Evaluation>> {
    let all = load(config_path)?;
    if episodes == 0 || workers == 0 {
        return Err(crate::exit_code::bad_input("--episodes and --workers must be at least 1"));
    }
    model_sets(&all, model_set)?.iter().map(|config| evaluate_seed(config, &all, episodes, workers)).collect()
}

/// Evaluates one model set's policy alone, or reuses its stored evaluation of the same models
/// and episodes (the evaluation seeds are fixed, so it would come out the same).
fn evaluate_seed(config: &ExperimentConfig, all: &ExperimentConfig, episodes: usize, workers: usize) -> Result<pato_core::evaluate::Evaluation> {
    let config = config.clone();
    let run = pato_core::train::RunFolder::new(config.run_dir());
    let models = pato_core::evaluate::models_fingerprint(&run)?;
    if let Some(e) = pato_core::evaluate::Evaluation::read(&run)?
        && e.models.is_some()
        && e.models == models
        && e.episodes == episodes
    {
        println!("evaluate{}: {e} (reused: the same models and episodes)", seed_label(&config, all));
        return Ok(e);
    }
    let meter = crate::footprint::Meter::start();
    let device = device(config.train.backend);
    let policy = load_policy(&config, &device)?;
    let env_config = config.simulator("evaluating the policy alone")?;
    let mut fleet = pato_sim_bridge::spawn_fleet_like(&env_config.worker_options(pato_core::evaluate::EVALUATION_SEED), workers.min(episodes)).with_context(|| format!("starting the `{}` simulator", env_config.name))?;
    let bar = pato_core::progress::stage_bar(episodes as u64, "episodes", "evaluate");
    let pace = pato_core::data::ExpertPace::of_dataset(&config, &policy.spec);
    let eval = pato_core::evaluate::evaluate(policy, &mut fleet, episodes, pato_core::evaluate::EVALUATION_SEED, pace, |e| {
        bar.set_position(e.episodes as u64);
        bar.set_message(format!("{} achieved", e.successes()));
    })
    .context("evaluating the policy")?;
    bar.finish_and_clear();
    let run = pato_core::train::RunFolder::new(config.run_dir());
    let mut eval = eval;
    eval.models = pato_core::evaluate::models_fingerprint(&run)?;
    let path = eval.write(&run)?;
    meter.record(&crate::footprint::path(&config.run_dir(), "evaluate"));
    println!("evaluate{}: {eval} -> {}", seed_label(&config, all), path.display());
    Ok(eval)
}

/// The session flags of `collect` and `console`, which win over the config's `[fleet]` section.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct SessionFlags {
    /// unassisted, pato, thriftydagger, pato_flat or pato_no_uncertainty (default: the config's).
    #[arg(long)]
    pub method: Option<pato_core::config::Method>,
    /// Robots served by the one operator (default: the config's).
    #[arg(long)]
    pub robots: Option<usize>,
    /// Session length in simulated minutes (default: the config's).
    #[arg(long)]
    pub minutes: Option<f64>,
}

/// Command-line values that win over the config's `[fleet]` section.
#[derive(Debug, Clone, Copy, Default)]
pub struct SessionOverrides {
    pub session: SessionFlags,
    pub seed: Option<u64>,
}

impl SessionOverrides {
    /// Sets `config`'s `[fleet]` from the flags given, refusing values no session runs with.
    pub fn apply(self, config: &mut ExperimentConfig) -> Result<()> {
        let (f, s) = (&mut config.fleet, self.session);
        f.method = s.method.unwrap_or(f.method);
        f.robots = s.robots.unwrap_or(f.robots);
        f.minutes = s.minutes.unwrap_or(f.minutes);
        f.seed = self.seed.unwrap_or(f.seed);
        if f.robots == 0 {
            return Err(crate::exit_code::bad_input("--robots must be at least 1"));
        }
        if !(f.minutes.is_finite() && f.minutes > 0.0) {
            return Err(crate::exit_code::bad_input(format!("--minutes must be a positive number, got {}", f.minutes)));
        }
        Ok(())
    }
}

pub fn collect(config_path: &Path, o: SessionOverrides) -> Result<pato_core::fleet::CollectReport> {
    let mut config = load(config_path)?;
    o.apply(&mut config)?;
    let f = &config.fleet;
    let device = device(config.train.backend);
    let (method, robots, minutes) = (f.method, f.robots, f.minutes);
    let report = pato_core::fleet::collect(&config, &device).with_context(|| format!("collecting with `{method}`, {robots} robot(s), {minutes} min"))?;
    let i = &report.info;
    if let Some((kept, held)) = &report.kept_interrupted {
        println!("collect: the session killed before this one is kept in {} ({held})", kept.display());
    }
    println!("collect: {} with {} robot(s), {} simulated min in {:.1} s wall ({:.0}x real time) -> {}", i.method, i.robots, i.minutes, i.wall_seconds, i.speed, report.dir.display());
    println!("  agent: {}", i.agent);
    if let Some(l) = &i.learning {
        println!("  Q updates: {} of {} steps, {:.1} s wall in all (longest {:.1} s), on {} prepared + {} session rows", l.q_updates, l.q_update_steps, l.q_update_seconds, l.q_update_max_seconds, l.prepared_transitions, l.session_transitions);
    }
    println!("{}", report.metrics);
    Ok(report)
}

pub fn events(dir: &Path, robot: Option<usize>) -> Result<()> {
    let path = if dir.is_dir() { dir.join("events.parquet") } else { dir.to_path_buf() };
    // A session killed before its end left only its journal (`<session>.partial/events.jsonl`).
    let journal = dir.join("events.jsonl");
    let log = if dir.is_dir() && !path.exists() && journal.exists() {
        println!("{} has no events.parquet (the session did not end): its journal {}, up to where it stopped", dir.display(), journal.display());
        pato_core::fleet::EventLog::read_journal(&journal)?
    } else {
        pato_core::fleet::EventLog::read(&path)?
    };
    let show = |v: Option<usize>| v.map_or("-".to_string(), |v| v.to_string());
    println!("{:>8} {:>5} {:>7} {:>5}  {:<15} {:<15} detail", "time [s]", "robot", "episode", "step", "event", "reason");
    for e in log.events.iter().filter(|e| robot.is_none() || e.robot == robot) {
        println!(
            "{:>8.1} {:>5} {:>7} {:>5}  {:<15} {:<15} {}",
            e.time,
            show(e.robot),
            show(e.episode),
            show(e.step),
            e.kind.as_str(),
            e.reason.as_deref().unwrap_or("-"),
            e.detail.as_deref().unwrap_or("")
        );
    }
    Ok(())
}

pub fn migrate(dataset: &Path, to: Option<&Path>, robot_state_size: Option<usize>) -> Result<()> {
    let (needed, spec) = pato_core::data::needs_migration(dataset).with_context(|| format!("reading {}", dataset.display()))?;
    if !needed {
        println!("{} already stores the robot's state apart from the scene's; nothing to do", dataset.display());
        return Ok(());
    }
    let robot = match robot_state_size {
        Some(n) => n,
        None => robot_state_size_now(&spec)?,
    };
    let default_to = || {
        let name = dataset.file_name().map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
        dataset.with_file_name(format!("{name}-split"))
    };
    let to = to.map_or_else(default_to, Path::to_path_buf);
    println!("migrating {} to {}: the first {robot} observation values as observation.state, the other {} as observation.environment_state", dataset.display(), to.display(), spec.observation_size.saturating_sub(robot));
    let done = pato_core::data::migrate(dataset, &to, robot).with_context(|| format!("migrating {}", dataset.display()))?;
    println!("wrote {} episodes, {} frames to {}; {} is as it was", done.episodes, done.frames, done.to.display(), dataset.display());
    Ok(())
}

/// Where the robot's state ends in the observation of `spec`'s environment, as its simulator
/// says now: only for a built-in environment whose spec is otherwise the dataset's.
fn robot_state_size_now(spec: &pato_sim_bridge::EnvSpec) -> Result<usize> {
    let flag = "pass --robot-state-size N (how many leading observation values are the robot's own)";
    println!("asking the `{}` simulator where the robot's state ends", spec.name);
    // The registry knows its built-in environments; a lab's factory needs its options, which a
    // dataset does not store.
    let worker = Worker::spawn(&pato_sim_bridge::WorkerOptions::new(&spec.name, 0))
        .map_err(|e| anyhow::anyhow!("`{}` is not an environment the simulator can start by name ({e}): {flag}", spec.name))?;
    let now = pato_sim_bridge::Env::spec(&worker).clone();
    drop(worker);
    let same_otherwise = pato_sim_bridge::EnvSpec { robot_state_size: None, ..now.clone() } == pato_sim_bridge::EnvSpec { robot_state_size: None, ..spec.clone() };
    match now.robot_state_size {
        Some(n) if same_otherwise => Ok(n),
        Some(_) => anyhow::bail!("the `{}` simulator's spec differs from the one the dataset was recorded with (beyond where the robot's state ends): {flag}", spec.name),
        None => anyhow::bail!("the `{}` simulator does not say where the robot's state ends: {flag}", spec.name),
    }
}

pub fn sweep(config_path: &Path, jobs: &[String], emit_slurm: Option<&Path>, binary: Option<&Path>) -> Result<()> {
    let config = load(config_path)?;
    let plan = pato_core::study::plan(&config);
    if plan.is_empty() {
        return Err(crate::exit_code::bad_input(format!("{} has no [studies] section, so there is nothing to sweep", config_path.display())));
    }
    if let Some(dir) = emit_slurm {
        return crate::cluster::export_sweep(&config, config_path, dir, binary);
    }
    let pending = pato_core::study::pending(&config).context("reading the sweep's result files")?;
    let only = (!jobs.is_empty()).then_some(jobs);
    let todo = pending.iter().filter(|j| only.is_none_or(|ids| ids.contains(&j.id))).count();
    let selected = only.map_or(plan.len(), |ids| ids.len());
    println!("sweep: {} jobs, {} with an up-to-date result, {} to run -> {}", selected, selected.saturating_sub(todo), todo, pato_core::study::results_root(&config).display());
    let device = device(config.train.backend);
    let meter = crate::footprint::Meter::start();
    let summary = pato_core::study::run_sweep(&config, &device, only).context("running the sweep")?;
    if summary.studies.values().any(|t| t.ran > 0) {
        // One job alone (a Slurm task) is that job's need; a sweep of several at once, an upper
        // bound on any one's.
        let name = match jobs {
            [one] => format!("job.{}", pato_core::study::task_name(one)),
            _ => "sweep".into(),
        };
        meter.record(&crate::footprint::path(&pato_core::study::results_root(&config), &name));
    }
    for (study, t) in &summary.studies {
        println!("  {:<14} {:>4} jobs ({} reused, {} ran, {} failed) in {:.1} min", study.as_str(), t.jobs, t.reused, t.ran, t.failed, t.wall_seconds / 60.0);
    }
    if !summary.failures.is_empty() {
        for (id, e) in &summary.failures {
            eprintln!("  failed: {id}: {e}");
        }
        anyhow::bail!("{} of the sweep's jobs failed; run the sweep again to retry them", summary.failures.len());
    }
    Ok(())
}

pub fn report(config_path: &Path, results: &[std::path::PathBuf], allow_dirty: bool) -> Result<()> {
    let config = load(config_path)?;
    let meter = crate::footprint::Meter::start();
    let out = pato_core::study::write_report(&config, results, allow_dirty).context("writing the reports")?;
    meter.record(&crate::footprint::path(&config.run_dir(), "report"));
    let index = pato_core::study::update_index(&config, &out.summary).context("updating the reports index")?;
    let j = &out.summary.jobs;
    println!("report: {} of {} job results{} -> {}", j.found, j.planned, if j.missing.is_empty() { String::new() } else { format!(" ({} missing or stale: run the sweep)", j.missing.len()) }, out.dir.display());
    for c in &out.summary.comparisons {
        let verdict = c.verdict.map_or(String::new(), |v| format!(" [same direction: {}]", v.text()));
        println!("  {}: {}{verdict}", c.result, c.ours);
    }
    println!("  {} files; index {}", out.files.len(), index.display());
    Ok(())
}

/// One continual collection of the config's `[continual]`, on its first training seed: the
/// D_pre models trained and calibrated first (reused where they are), unless it begins from
/// nothing.
pub fn continual(config_path: &Path, compare: &[std::path::PathBuf], against: Option<&str>) -> Result<()> {
    use pato_core::study::{ContinualEvent, Retraining};
    let all = load(config_path)?;
    let Some(c) = all.continual.clone() else {
        return Err(crate::exit_code::bad_input(pato_core::study::continual::ContinualError::NotConfigured(config_path.to_path_buf()).to_string()));
    };
    let config = all.for_training_seed(all.train.seed);
    if c.d_pre {
        generate(config_path, false)?;
        train_seed(&config, &all, false)?;
        calibrate_seed(&config, &all, CalibrateOptions::default())?;
    } else {
        println!("continual: from nothing ([continual] d_pre = false): round 1 is unassisted, and the first retraining trains on its demonstrations alone");
    }
    println!(
        "continual: {} rounds of {} simulated min with {} robot(s) for each of {} operator(s), {}, each retraining from {} -> {}",
        c.rounds,
        c.minutes,
        config.fleet.robots,
        c.operators,
        if c.retrain { "retraining between rounds" } else { "no retraining (continual.retrain = false)" },
        match c.start {
            pato_core::config::RetrainStart::Previous => format!("the previous round's weights for {} steps per model", c.warm_steps),
            pato_core::config::RetrainStart::Scratch => "fresh weights".to_string(),
        },
        config.continual_dir().display()
    );
    let device = device(config.train.backend);
    let show = |r: &pato_core::study::RoundRecord| {
        let share = r.operator_share().map_or("-".into(), |s| format!("{:.0} %", 100.0 * s));
        let asks = r.asks_per_demonstration().map_or("-".into(), |a| format!("{a:.2}"));
        let per = if r.sessions.len() > 1 { format!(" from {} operators", r.sessions.len()) } else { String::new() };
        format!("{} demonstrations{per} ({:.2} per operator-minute), {asks} asks per demonstration, the operators drove {share} of steps, with {} models", r.demonstrations(), r.throughput(), r.models.describe())
    };
    let records = pato_core::study::run_continual(&config, &device, |event| match event {
        ContinualEvent::Reused(r) => println!("round {}: reused: {}", r.round, show(r)),
        ContinualEvent::Started { round, models } => println!("round {round}: collecting with {} models", models.describe()),
        ContinualEvent::Collected { round, operator, demonstrations, reused: true } => println!("round {round}: operator {operator}'s session was complete ({demonstrations} demonstrations)"),
        ContinualEvent::Collected { round, operator, demonstrations, reused: false } => println!("round {round}: operator {operator}: {demonstrations} demonstrations"),
        ContinualEvent::Retraining { round, episodes, warm } => println!("round {round}: retraining {} on {episodes} episodes", if warm { "warm" } else { "from scratch" }),
        ContinualEvent::Committed(r) => {
            println!("round {}: {}", r.round, show(r));
            match &r.retraining {
                Retraining::Retrained { train_seconds, calibrate_seconds, thresholds: t, calibrated_omega, calibrated_gamma, on_held_out_episodes, .. } => {
                    let beside = |v: f32, c: f32| if v == c { String::new() } else { format!(" (recalibrated {c:.3e})") };
                    println!(
                        "  retrained in {train_seconds:.1} s, recalibrated in {calibrate_seconds:.1} s{}: omega {:.3e} [{}]{}, gamma {:.3e} [{}]{}",
                        if *on_held_out_episodes { " on the held-out collected episodes by the quantile rule (the first calibration from nothing)" } else { "" },
                        t.omega,
                        t.omega_source,
                        beside(t.omega, *calibrated_omega),
                        t.gamma,
                        t.gamma_source,
                        beside(t.gamma, *calibrated_gamma)
                    );
                }
                Retraining::Skipped { reason } | Retraining::Failed { reason } => println!("  no retraining: {reason}"),
                Retraining::Last => {}
            }
        }
    })
    .context("running the continual collection")?;
    println!("continual: {} rounds -> {}", records.len(), config.continual_dir().display());
    // The report: this collection, and the others named beside it (read, never run).
    let label = |p: &Path| p.file_stem().map_or("collection".into(), |s| s.to_string_lossy().into_owned());
    let mut collections = vec![pato_core::study::Collection::new(label(config_path), records)];
    for other in compare {
        let c = load(other)?;
        if c.continual.is_none() {
            return Err(crate::exit_code::bad_input(pato_core::study::continual::ContinualError::NotConfigured(other.clone()).to_string()));
        }
        let rounds = pato_core::study::read_rounds(&c.for_training_seed(c.train.seed)).with_context(|| format!("reading the rounds of {}", other.display()))?;
        println!("continual: beside it, {} rounds of {} ({})", rounds.len(), other.display(), c.continual_dir().display());
        collections.push(pato_core::study::Collection::new(label(other), rounds));
    }
    let reference = against.map(str::to_string).or_else(|| compare.first().map(|p| label(p)));
    if let Some(r) = &reference
        && !collections.iter().any(|c| &c.label == r)
    {
        return Err(crate::exit_code::bad_input(format!("--against {r}: no collection of that name (they are: {})", collections.iter().map(|c| c.label.as_str()).collect::<Vec<_>>().join(", "))));
    }
    let command = std::iter::once("pato-train".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" ");
    let comparisons: Vec<(String, String)> = reference.iter().flat_map(|r| collections.iter().filter(move |c| &c.label != r).map(move |c| (c.label.clone(), r.clone()))).collect();
    let files = pato_core::study::write_continual_report(&config.continual_dir(), &collections, &comparisons, pato_core::study::Goal::of(&c), &command).context("writing the continual report")?;
    println!("  report -> {}", files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(", "));
    Ok(())
}
