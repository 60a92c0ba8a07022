//! The experiment's README: how the report was made, its timings, its tables and comparisons.

use super::*;

/// The command that makes a config's reports, as the README shows it.
pub(super) fn command(config: &ExperimentConfig) -> String {
    let name = config.source.file_name().map_or_else(|| config.source.display().to_string(), |n| format!("experiments/{}", n.to_string_lossy()));
    format!("cargo run -p pato-train -- {name}")
}

/// How the operators nest in the models' training seeds, for a table's note.
pub(super) fn seeds_note(config: &ExperimentConfig) -> String {
    match config.train.seeds {
        1 => String::new(),
        n => format!(", nested in {n} training seeds of the models (each operator meets one seed's models with every method, so a pair is the same person on the same models)"),
    }
}

pub(super) fn job_seconds(used: &[&JobResult]) -> BTreeMap<StudyKind, (usize, f64)> {
    let mut out: BTreeMap<StudyKind, (usize, f64)> = BTreeMap::new();
    for r in used {
        let e = out.entry(r.job.study).or_default();
        e.0 += 1;
        e.1 += r.wall_seconds;
    }
    out
}

/// Each study's wall time from the sweep that ran all of it; a study whose results were reused
/// from earlier sweeps has none on record, and shows its jobs' own run times summed instead
/// (jobs ran side by side, so that sum exceeds the wall time they took).
pub(super) fn timing_line(summary: &ReportSummary) -> String {
    study_times(&summary.timing, &summary.job_seconds)
}

pub(super) fn study_times(timing: &BTreeMap<StudyKind, StudyTiming>, job_seconds: &BTreeMap<StudyKind, (usize, f64)>) -> String {
    let mut parts = vec![];
    let (mut total, mut all_timed) = (0.0, true);
    for (k, &(jobs, seconds)) in job_seconds {
        match timing.get(k) {
            Some(t) if t.jobs == jobs => {
                parts.push(format!("{k} {:.1} min ({jobs} jobs)", t.wall_seconds / 60.0));
                total += t.wall_seconds;
            }
            _ => {
                parts.push(format!("{k}: no sweep ran all {jobs} jobs, whose own run times sum to {:.1} min", seconds / 60.0));
                all_timed = false;
            }
        }
    }
    match all_timed {
        true => format!("{} — {:.1} min in all", parts.join(", "), total / 60.0),
        false if total > 0.0 => format!("{}; {:.1} min in all for the studies timed whole", parts.join("; "), total / 60.0),
        false => format!("{} (none timed whole)", parts.join("; ")),
    }
}

/// What the README shows of the run folder: the evaluation, the thresholds with their signals,
/// the methods table.
pub(super) struct RunFiles {
    evaluation: Option<crate::evaluate::Evaluation>,
    /// Of the other training seeds, by seed.
    seed_evaluations: Vec<(u64, crate::evaluate::Evaluation)>,
    /// Of the study variants' models (`[studies.recorder_pace]`, `[studies.time_scale]`).
    variant_evaluations: Vec<(crate::config::StudyVariant, crate::evaluate::Evaluation)>,
    thresholds: Option<(crate::assist::Thresholds, Vec<crate::assist::CalibrationTrajectory>)>,
    /// PATO's thresholds of every model set the studies use: this seed's, the other training
    /// seeds', the variants'. The gate of each set is calibrated on its own models, so what one
    /// set's gate catches and falsely asks says little about another's.
    model_set_thresholds: Vec<(String, crate::assist::Thresholds)>,
    methods: Option<String>,
}

impl RunFiles {
    pub(super) fn read(config: &ExperimentConfig) -> Result<Self, Error> {
        let run = RunFolder::new(config.run_dir());
        let mut seed_evaluations = vec![];
        for seed in config.training_seeds().into_iter().skip(1) {
            if let Some(e) = crate::evaluate::Evaluation::read(&RunFolder::new(config.for_training_seed(seed).run_dir()))? {
                seed_evaluations.push((seed, e));
            }
        }
        let mut model_set_thresholds = vec![];
        for seed in config.training_seeds() {
            if let Some(t) = crate::assist::Thresholds::load_method_if_calibrated(&config.for_training_seed(seed), Method::Pato)? {
                model_set_thresholds.push((format!("training seed {seed}"), t));
            }
        }
        let mut variant_evaluations = vec![];
        for (variant, c) in config.study_variants() {
            if let Some(e) = crate::evaluate::Evaluation::read(&RunFolder::new(c.run_dir()))? {
                variant_evaluations.push((variant, e));
            }
            if let Some(t) = crate::assist::Thresholds::load_method_if_calibrated(&c, Method::Pato)? {
                model_set_thresholds.push((variant.describe(), t));
            }
        }
        Ok(Self {
            evaluation: crate::evaluate::Evaluation::read(&run)?,
            seed_evaluations,
            variant_evaluations,
            model_set_thresholds,
            thresholds: crate::assist::Thresholds::load_method_if_calibrated(config, Method::Pato)?.zip(crate::assist::read_calibration_signals(&run)?),
            methods: crate::study::methods_table::markdown(config)?,
        })
    }
}

pub(super) fn experiment_readme(config: &ExperimentConfig, summary: &ReportSummary, files: &[PathBuf], run_files: RunFiles) -> String {
    let mut s = format!(
        "# Reports: {}\n\nMade by `{}` (studies: `pato-train sweep`, tables and plots: `pato-train report`) from {} of {} job results{}; code {}.\n\nStudy wall times on the machine that ran them: {}.\n\n",
        summary.experiment,
        command(config),
        summary.jobs.found,
        summary.jobs.planned,
        if summary.jobs.missing.is_empty() { String::new() } else { format!(" ({} missing or stale)", summary.jobs.missing.len()) },
        summary.code_versions.join(", "),
        timing_line(summary)
    );
    s.push_str(&format!("## Compared with the paper\n\n{}\n\n{}", VERDICT_RULE, comparison_table(&summary.comparisons)));
    // Written by `pato-train evaluate`; read as found, so that an older file says what it says.
    if let Some(e) = run_files.evaluation {
        s.push_str(&format!(
            "\n## The policy alone\n\n`pato-train evaluate` (run by the command above) rolls the hierarchical policy out with no operator and no gate, from seeds {}..: {e}.\n",
            e.first_seed
        ));
        if !run_files.seed_evaluations.is_empty() {
            s.push_str(&format!("\nThat is training seed {}'s policy; the studies' other training seeds (their run folders beside it):\n\n", config.train.seed));
            for (seed, e) in &run_files.seed_evaluations {
                s.push_str(&format!("- training seed {seed}: {e}\n"));
            }
        }
        if !run_files.variant_evaluations.is_empty() {
            s.push_str(&format!(
                "\nThe study variants' models (training seed {}; this experiment's own D_pre is at {:.2}x the median operator's speed, its H = {} and L = {} decisions of {} control steps):\n\n",
                config.train.seed,
                super::variants::prior_pace(config),
                config.model.goal_horizon,
                config.model.skill_horizon,
                config.model.action_repeat
            ));
            for (variant, e) in &run_files.variant_evaluations {
                s.push_str(&format!("- {}: {e}\n", variant.describe()));
            }
        }
    }
    let calibration = config.reports_dir().join("calibration");
    let thresholds = run_files.thresholds;
    let plots: Option<Vec<String>> = std::fs::read_dir(&calibration).ok().map(|entries| {
        let mut plots: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| crate::assist::is_trajectory_plot(n)).collect();
        plots.sort();
        plots
    });
    if plots.is_some() || thresholds.is_some() {
        s.push_str("\n## Calibration\n\nThe gate's thresholds come from `pato-train calibrate` (run by the command above)");
    }
    match &plots {
        Some(plots) => {
            s.push_str(&format!(": both uncertainties along {} labelled trajectories, one plot each, in [calibration/](calibration/):\n\n", plots.len()));
            for p in plots {
                s.push_str(&format!("- [{p}](calibration/{p})\n"));
            }
        }
        None if thresholds.is_some() => s.push_str(".\n"),
        None => {}
    }
    if let Some((th, trajectories)) = thresholds {
        let held_out = crate::assist::GateRates::measure(&th.gate(), &trajectories, crate::assist::TrajectoryKind::HeldOut);
        s.push_str("\n| threshold | in effect | from | the calibrated value |\n| --- | --- | --- | --- |\n");
        let from = |source: &crate::assist::ThresholdSource| if *source == crate::assist::ThresholdSource::Calibrated { format!("calibrated ({} rule)", th.rule) } else { format!("{source} (overrides the calibrated value)") };
        s.push_str(&format!("| omega, task uncertainty (m^2) | {:.3e} | {} | {} |\n", th.omega, from(&th.omega_source), th.calibrated_omega.describe("should-ask steps")));
        s.push_str(&format!("| gamma, policy uncertainty ((m/step)^2) | {:.3e} | {} | {} |\n", th.gamma, from(&th.gamma_source), th.calibrated_gamma.describe(crate::assist::gamma_positives(config.gate.unseen_per_segment))));
        s.push_str(&format!("\nWith these thresholds, on the held-out episodes the whole gate {held_out}.\n"));
    }
    if run_files.model_set_thresholds.len() > 1 {
        s.push_str(&model_sets_calibration(&run_files.model_set_thresholds, &crate::assist::gamma_positives(config.gate.unseen_per_segment)));
    }
    if let Some(table) = run_files.methods {
        s.push_str(&format!("\n## How each method decides to ask\n\nFrom the run folder, as `pato-train train` and `pato-train calibrate` wrote it:\n\n{table}"));
    }
    let sweep = crate::assist::threshold_sweep_path(config);
    if let Some(name) = sweep.file_name().filter(|_| sweep.is_file()).map(|n| n.to_string_lossy()) {
        s.push_str(&format!("\nWhat every threshold would catch and falsely ask, with the ones in effect marked:\n\n![thresholds](calibration/{name})\n"));
    }
    for t in &summary.tables {
        s.push_str(&format!("\n{}\n", t.markdown()));
        for f in files.iter().filter(|f| f.extension().is_some_and(|e| e == "png")) {
            let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if name.starts_with(&t.name) {
                s.push_str(&format!("![{name}]({name})\n"));
            }
        }
    }
    s
}

/// PATO's gate on every model set the studies use, each calibrated on its own models: the
/// calibrated values and what they catch and falsely ask there, and the values in effect.
pub(super) fn model_sets_calibration(sets: &[(String, crate::assist::Thresholds)], gamma_positives: &str) -> String {
    let mut s = format!(
        "\nEvery model set the studies use is calibrated on its own models by the same rule (`pato-train calibrate` on its run folder):\n\n| models | omega in effect | omega catches (should-ask steps) | omega false asks (steps) | gamma in effect | gamma catches ({gamma_positives}) | gamma false asks (steps) |\n| --- | --- | --- | --- | --- | --- | --- |\n"
    );
    let caught = |c: &crate::assist::ThresholdChoice| format!("{}/{} ({:.0} %)", c.caught, c.should_ask, 100.0 * c.catch_rate());
    let false_asks = |c: &crate::assist::ThresholdChoice| format!("{}/{} ({:.1} %)", c.false_asks, c.should_not_ask, 100.0 * c.false_ask_rate());
    let value = |v: f32, source: crate::assist::ThresholdSource| match source {
        crate::assist::ThresholdSource::Calibrated => format!("{v:.3e}"),
        other => format!("{v:.3e} ({other})"),
    };
    for (name, t) in sets {
        // The rates are the calibrated values'; a value a person chose is marked beside it.
        s.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            value(t.omega, t.omega_source),
            caught(&t.calibrated_omega),
            false_asks(&t.calibrated_omega),
            value(t.gamma, t.gamma_source),
            caught(&t.calibrated_gamma),
            false_asks(&t.calibrated_gamma)
        ));
    }
    s.push_str("\nThe catches and false asks are the calibrated values' on that set's calibration trajectories; a value in effect that a person chose is marked with its source.\n");
    s
}
