//! The calibration plots: one per trajectory (the paper's qualitative figure) and the sweep of
//! what each threshold would do.

use super::*;

pub(super) fn bands(steps: &[StepSignals], pred: impl Fn(&StepSignals) -> bool) -> Vec<(f64, f64)> {
    let mut out = vec![];
    let mut start = None;
    for (i, s) in steps.iter().enumerate() {
        match (pred(s), start) {
            (true, None) => start = Some(i),
            (false, Some(a)) => {
                out.push((a as f64 - 0.5, i as f64 - 0.5));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(a) = start {
        out.push((a as f64 - 0.5, steps.len() as f64 - 0.5));
    }
    out
}

/// The paper's qualitative figure for one trajectory: task uncertainty (top) and policy
/// uncertainty (bottom) over time on log scales, thresholds as dashed lines (calibrated and,
/// when the config overrides, the value in effect), shaded decision-point and unseen steps,
/// and dots where the gate would ask.
/// The time axis's label, at the data's rate.
fn time_axis(control_hz: f64) -> String {
    format!("control step ({control_hz} Hz)")
}

/// `control_hz`: the dataset's rate, which the time axis names.
pub fn plot_trajectory(path: &Path, t: &CalibrationTrajectory, th: &Thresholds, skill_horizon: usize, control_hz: f64) -> Result<(), Error> {
    let axis = time_axis(control_hz);
    let gate = th.gate();
    let asks: Vec<&StepSignals> = t.steps.iter().filter(|s| !gate.decide(s.policy_uncertainty, s.task_uncertainty, false).assist).collect();
    let panel = |title: &str, y: &str, value: fn(&StepSignals) -> f32, threshold: (&str, f32, f32, ThresholdSource)| {
        let mut c = LineChart::new(title, &axis, y);
        c.log_y = true;
        c.series.push(Series { name: y.split(" [").next().unwrap_or(y).into(), points: t.steps.iter().map(|s| (s.step as f64, value(s).max(1e-12) as f64)).collect(), color: PALETTE[0], dots: false });
        c.series.push(Series { name: "gate asks".into(), points: asks.iter().map(|s| (s.step as f64, value(s).max(1e-12) as f64)).collect(), color: PALETTE[3], dots: true });
        let (name, in_effect, calibrated, source) = threshold;
        c.hlines.push(HLine { name: format!("{name} = {in_effect:.2e} ({source})"), y: in_effect as f64, color: PALETTE[1] });
        if source != ThresholdSource::Calibrated && in_effect != calibrated {
            c.hlines.push(HLine { name: format!("calibrated {name} = {calibrated:.2e}"), y: calibrated as f64, color: PALETTE[4] });
        }
        c.bands.push(Band { name: "decision point".into(), ranges: bands(&t.steps, |s| s.decision_point), color: PALETTE[2] });
        c.bands.push(Band { name: "unseen state".into(), ranges: bands(&t.steps, |s| s.unseen), color: PALETTE[5] });
        // A dataset's own subtask labels, where it has them, one shade each.
        let mut subtasks: Vec<&str> = vec![];
        for label in t.steps.iter().filter_map(|s| s.subtask.as_deref()) {
            if !subtasks.contains(&label) {
                subtasks.push(label);
            }
        }
        for (k, label) in subtasks.into_iter().enumerate() {
            c.bands.push(Band { name: format!("subtask {label}"), ranges: bands(&t.steps, |s| s.subtask.as_deref() == Some(label)), color: PALETTE[[2, 4, 5, 0][k % 4]] });
        }
        c
    };
    let kind = match t.kind {
        TrajectoryKind::HeldOut => "held-out D_pre episode",
        TrajectoryKind::Perturbed => "expert, off D_pre",
        TrajectoryKind::Rollout => "the policy on its own",
    };
    let top = panel(
        &format!("{} ({kind}): task uncertainty", t.name),
        "subgoal variance [m^2]",
        |s| s.task_uncertainty,
        ("omega", th.omega, th.calibrated_omega.value, th.omega_source),
    );
    let bottom = panel(
        &format!("policy uncertainty (gate evaluated every step; PATO replans every {skill_horizon})"),
        "ensemble disagreement [(m/step)^2]",
        |s| s.policy_uncertainty,
        ("gamma", th.gamma, th.calibrated_gamma.value, th.gamma_source),
    );
    draw_stacked(path, &[top, bottom], 430)?;
    Ok(())
}

/// Where calibration draws its threshold sweep (beside the per-trajectory plots).
pub fn threshold_sweep_path(config: &ExperimentConfig) -> PathBuf {
    config.reports_dir().join("calibration").join(THRESHOLD_SWEEP)
}

pub(super) const THRESHOLD_SWEEP: &str = "thresholds.png";

/// Whether a file of the calibration folder is a trajectory's plot (not the threshold sweep).
pub fn is_trajectory_plot(file_name: &str) -> bool {
    // Hidden names are temporary files of a write that did not finish.
    file_name.ends_with(".png") && file_name != THRESHOLD_SWEEP && !file_name.starts_with('.')
}

/// What every threshold would do, one panel per signal: the share of the should-ask values it
/// catches and of the should-not-ask steps it asks at, over the values the rule chose from, with
/// the threshold in effect (and the calibrated one, when the config overrides it) as a vertical
/// line. Tuning by eye starts here; the per-trajectory plots show where the asks fall.
pub fn plot_threshold_sweep(path: &Path, trajectories: &[CalibrationTrajectory], th: &Thresholds, per_segment: bool) -> Result<(), Error> {
    let ((tp, tn), (pp, pn)) = labelled_values(trajectories, per_segment);
    let panel = |title: &str, x_label: &str, positives: &[f32], negatives: &[f32], caught: &str, (name, in_effect, calibrated, source): (&str, f32, f32, ThresholdSource)| {
        let values: Vec<f64> = positives.iter().chain(negatives).map(|v| *v as f64).filter(|v| v.is_finite() && *v > 0.0).collect();
        let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
        let (lo, hi) = if lo.is_finite() { (lo / 2.0, hi * 2.0) } else { (1e-9, 1.0) };
        let grid: Vec<f64> = (0..=240).map(|i| lo * (hi / lo).powf(i as f64 / 240.0)).collect();
        let share = |set: &[f32], t: f64| 100.0 * set.iter().filter(|v| **v as f64 > t).count() as f64 / set.len().max(1) as f64;
        let mut c = LineChart::new(title, x_label, "share of steps or stretches [%]");
        c.log_x = true;
        c.series.push(Series { name: format!("{caught} caught ({})", positives.len()), points: grid.iter().map(|&t| (t, share(positives, t))).collect(), color: PALETTE[2], dots: false });
        c.series.push(Series { name: format!("false asks ({} should-not-ask steps)", negatives.len()), points: grid.iter().map(|&t| (t, share(negatives, t))).collect(), color: PALETTE[3], dots: false });
        let vertical = |label: String, x: f32, color| Series { name: label, points: vec![(x as f64, 0.0), (x as f64, 100.0)], color, dots: false };
        c.series.push(vertical(format!("{name} in effect = {in_effect:.2e} ({source})"), in_effect, PALETTE[1]));
        if source != ThresholdSource::Calibrated && in_effect != calibrated {
            c.series.push(vertical(format!("calibrated {name} = {calibrated:.2e}"), calibrated, PALETTE[4]));
        }
        c
    };
    let top = panel(
        &format!("omega: what each threshold would do ({} rule; all calibration trajectories)", th.rule),
        "omega, task-uncertainty threshold [m^2]",
        &tp,
        &tn,
        "decision-point steps",
        ("omega", th.omega, th.calibrated_omega.value, th.omega_source),
    );
    let bottom = panel("gamma: what each threshold would do (all calibration trajectories)", "gamma, policy-uncertainty threshold [(m/step)^2]", &pp, &pn, gamma_positives(per_segment), ("gamma", th.gamma, th.calibrated_gamma.value, th.gamma_source));
    draw_stacked(path, &[top, bottom], 430)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_time_axis_names_the_data_s_rate() {
        assert_eq!(super::time_axis(10.0), "control step (10 Hz)");
        assert_eq!(super::time_axis(20.0), "control step (20 Hz)");
        assert_eq!(super::time_axis(29.97), "control step (29.97 Hz)");
    }
}
