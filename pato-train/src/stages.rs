//! The pipeline's stages as the CLI runs them: load the config, do the work, print a summary.

use std::path::Path;

use anyhow::{Context, Result};
use pato_core::config::ExperimentConfig;
use pato_core::data::{GenerateSummary, generate_dataset};
use pato_sim_bridge::{Worker, WorkerOptions};

pub fn load(path: &Path) -> Result<ExperimentConfig> {
    Ok(ExperimentConfig::load(path)?)
}

pub fn generate(config_path: &Path, force: bool) -> Result<GenerateSummary> {
    let config = load(config_path)?;
    let mut env = Worker::spawn(&WorkerOptions::new(&config.env.name, config.dataset.seed))
        .with_context(|| format!("starting the `{}` simulator", config.env.name))?;
    let summary = generate_dataset(&config, &mut env, force)
        .with_context(|| format!("generating {}", config.dataset_dir().display()))?;
    println!("generate: {summary} -> {}", config.dataset_dir().display());
    Ok(summary)
}

pub fn run_all(config_path: &Path) -> Result<()> {
    generate(config_path, false)?;
    train(config_path, false)?;
    calibrate(config_path)?;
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

pub fn train(config_path: &Path, retrain: bool) -> Result<()> {
    let config = load(config_path)?;
    let device = device(config.train.backend);
    let start = std::time::Instant::now();
    let report = pato_core::train::train_all(&config, &device, retrain).with_context(|| format!("training into {}", config.run_dir().display()))?;
    println!("train: {} in {:.1} s -> {}\n{report}", config.name, start.elapsed().as_secs_f64(), config.run_dir().display());
    Ok(())
}

pub fn calibrate(config_path: &Path) -> Result<()> {
    let config = load(config_path)?;
    let device = device(config.train.backend);
    let policy = pato_core::AssistivePolicy::load(&config, &device).with_context(|| format!("loading the trained policy from {}", config.run_dir().display()))?;
    let mut env = Worker::spawn(&WorkerOptions::new(&config.env.name, config.gate.seed)).with_context(|| format!("starting the `{}` simulator", config.env.name))?;
    let (th, trajectories, plots) = pato_core::assist::calibrate(&config, &policy, &mut env).context("calibrating the gate")?;
    println!("calibrate: {} trajectories ({} rule)", trajectories.len(), match th.rule {
        pato_core::config::ThresholdRule::MaxMargin => "max-margin",
        pato_core::config::ThresholdRule::TargetRate => "target-rate",
    });
    println!("  omega (task uncertainty, m^2)            {:.3e} [{}]; calibrated {}", th.omega, th.omega_source, th.calibrated_omega);
    println!("  gamma (policy uncertainty, (m/step)^2) {:.3e} [{}]; calibrated {}", th.gamma, th.gamma_source, th.calibrated_gamma);
    println!("  thresholds -> {}", pato_core::assist::Thresholds::path(&pato_core::train::RunFolder::new(config.run_dir())).display());
    if let Some(dir) = plots.first().and_then(|p| p.parent()) {
        println!("  {} plots -> {}", plots.len(), dir.display());
    }
    Ok(())
}
