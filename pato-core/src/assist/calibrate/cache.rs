//! Calibration as a cached stage, like training: its outputs (signals, thresholds, plots) carry
//! the fingerprint of what they were computed from, in `calibration.json`, written last. A
//! run whose inputs match reuses them; a killed calibration leaves no stamp, so it runs again.

use super::*;

/// Bumped whenever calibration's code changes what it computes from the same inputs.
const CALIBRATION_VERSION: u32 = 1;

/// The stamp calibration writes after every other output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStamp {
    /// Of the inputs ([`inputs_fingerprint`]).
    pub fingerprint: String,
    /// PATO's thresholds the plots were drawn with (gamma, omega): the plots are drawn again,
    /// without the simulator, when the thresholds in effect have changed since.
    pub plotted: [f32; 2],
}

const STAMP_FILE: FileKind = FileKind { name: "calibration stamp", remedy: "delete it and run `pato-train calibrate <config>` to calibrate again" };

pub fn stamp_path(run: &RunFolder) -> PathBuf {
    run.root.join("calibration.json")
}

/// What calibration's outputs depend on: the trained models (their manifest, which names each
/// checkpoint's settings and training, and the normalisation), the dataset's frames, the
/// settings calibration reads (the config's `[env]`, `[dataset]`, `[model]`, `[gate]` apart from
/// the thresholds set in it, the training seed and backend, the sessions' step cap), the
/// trajectories' seeds (`gate.seed`, in `[gate]`) and the simulator's sources.
pub fn inputs_fingerprint(config: &ExperimentConfig) -> Result<String, Error> {
    let run = RunFolder::new(config.run_dir());
    let hash = |path: PathBuf| -> Result<String, Error> { Ok(crate::stored::read_bytes(&path)?.map(|b| crate::train::fingerprint(&serde_json::json!(String::from_utf8_lossy(&b)))).unwrap_or_default()) };
    let dataset = Dataset::open_for(config)?;
    let mut gate = serde_json::to_value(&config.gate).expect("config serialises");
    if let Some(map) = gate.as_object_mut() {
        // They win over the file at loading; calibration does not read them.
        map.remove("gamma");
        map.remove("omega");
    }
    let simulator = match &config.env {
        Some(_) => Some(pato_sim_bridge::python_env::simulator_version()?),
        None => None,
    };
    Ok(crate::train::fingerprint(&serde_json::json!({
        "version": CALIBRATION_VERSION,
        "manifest": hash(run.manifest_path())?,
        "normalization": hash(run.normalizer_path())?,
        "dataset": crate::train::dataset_fingerprint(&dataset),
        "env": config.env,
        "dataset_settings": config.dataset,
        "model": config.model,
        "gate": gate,
        "train": { "seed": config.train.seed, "backend": config.train.backend },
        "max_episode_steps": config.fleet.max_episode_steps,
        "simulator": simulator,
    })))
}

/// The previous calibration, when its stamp matches the inputs and every output is there; its
/// plots are drawn again if the thresholds in effect changed since. Both thresholds files are
/// read (and so checked) either way: a file that is damaged or holds a value no gate can use
/// stops the stage here, before anything is computed or written over it. `recalibrate`
/// forces a new calibration.
pub fn reuse(config: &ExperimentConfig, recalibrate: bool) -> Result<Option<Calibration>, Error> {
    let run = RunFolder::new(config.run_dir());
    let pato = Thresholds::read(&Thresholds::path_for(&run, Method::Pato), Method::Pato)?;
    let flat = Thresholds::read(&Thresholds::path_for(&run, Method::PatoFlat), Method::PatoFlat)?;
    let stamp: Option<CalibrationStamp> = read_json(&stamp_path(&run), STAMP_FILE)?;
    let (Some(mut pato), Some(flat), Some(stamp)) = (pato, flat, stamp) else { return Ok(None) };
    if recalibrate || stamp.fingerprint != inputs_fingerprint(config)? {
        return Ok(None);
    }
    let (Some(trajectories), Some(flat_trajectories)) = (read_calibration_signals_for(&run, Method::Pato)?, read_calibration_signals_for(&run, Method::PatoFlat)?) else { return Ok(None) };
    pato.apply_config(config);
    let mut cal = Calibration { pato, trajectories, plots: vec![], flat, flat_trajectories, fallback: None, reused: true, history: vec![] };
    let drawn = threshold_sweep_path(config).is_file() && cal.trajectories.iter().all(|t| trajectory_plot_path(config, t).is_file());
    if drawn && stamp.plotted == [cal.pato.gamma, cal.pato.omega] {
        cal.plots = cal.trajectories.iter().map(|t| trajectory_plot_path(config, t)).collect();
    } else {
        draw_plots(config, &mut cal)?;
        write_stamp(&run, &CalibrationStamp { plotted: [cal.pato.gamma, cal.pato.omega], ..stamp })?;
    }
    Ok(Some(cal))
}

/// Whether PATO's thresholds of a [`calibrate_gate`] are there for these inputs (the stamp
/// matches, the signals and the thresholds file are whole).
pub fn gate_calibrated(config: &ExperimentConfig) -> Result<bool, Error> {
    let run = RunFolder::new(config.run_dir());
    let thresholds = Thresholds::read(&Thresholds::path_for(&run, Method::Pato), Method::Pato)?;
    let stamp: Option<CalibrationStamp> = read_json(&stamp_path(&run), STAMP_FILE)?;
    let (Some(_), Some(stamp)) = (thresholds, stamp) else { return Ok(false) };
    Ok(stamp.fingerprint == inputs_fingerprint(config)? && read_calibration_signals_for(&run, Method::Pato)?.is_some())
}

pub(super) fn write_stamp(run: &RunFolder, stamp: &CalibrationStamp) -> Result<(), Error> {
    crate::files::write_bytes(&stamp_path(run), serde_json::to_string_pretty(stamp).expect("stamp serialises").as_bytes())?;
    Ok(())
}
