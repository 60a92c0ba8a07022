//! The operator calibration's table and plot: unassisted sessions at each median teleoperation
//! speed, the paper's unassisted figure beside them, and the speed at which they meet it. The
//! config's `[operator] teleop_speed` is set from this fit (by hand, committed with its
//! reason); the studies' own unassisted rows then show how close the baseline lands.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::job::{StudyKind, Work};
use super::paper::{self, UnassistedBaseline};
use super::report::{Comparison, Row, Table, cell_row, with_interval};
use super::sweep::JobResult;
use crate::Error;
use crate::config::ExperimentConfig;
use crate::fleet::Metrics;
use crate::report::{HLine, LineChart, PALETTE, summarize};

/// The share of the paper's value within which the calibrated baseline must land.
pub const TOLERANCE: f64 = 0.15;

/// How a session measures the baseline, and the paper's figure for it (None when the paper
/// reports none for this design, e.g. another session length).
fn baseline(config: &ExperimentConfig) -> Option<(Option<UnassistedBaseline>, fn(&Metrics) -> f64, &'static str)> {
    let s = &config.studies;
    if s.user_study.is_some() {
        Some((Some(paper::unassisted_seconds_per_demonstration()), |m| m.seconds_per_demonstration, "seconds per demonstration"))
    } else {
        let f = s.fleet_scaling.as_ref()?;
        Some((paper::unassisted_demonstrations(f.minutes), |m| m.demonstrations as f64, "demonstrations"))
    }
}

/// Each grid speed's sessions, by operator.
fn by_speed(results: &[&JobResult], measure: fn(&Metrics) -> f64) -> BTreeMap<u64, (f64, BTreeMap<usize, f64>)> {
    let mut out: BTreeMap<u64, (f64, BTreeMap<usize, f64>)> = BTreeMap::new();
    for r in results.iter().filter(|r| r.job.study == StudyKind::OperatorCalibration) {
        if let (Work::Session(s), Some(m), Some(speed)) = (&r.job.work, &r.metrics, r.job.session().and_then(|s| s.teleop_speed)) {
            out.entry(speed.to_bits()).or_insert_with(|| (speed, BTreeMap::new())).1.insert(s.operator, measure(m));
        }
    }
    out
}

/// Where the means cross `target`, by linear interpolation between neighbouring grid speeds
/// (sorted by speed); None when no neighbours bracket it.
pub fn crossing(points: &[(f64, f64)], target: f64) -> Option<f64> {
    points.windows(2).find_map(|w| {
        let ((x0, y0), (x1, y1)) = (w[0], w[1]);
        let between = (y0 - target) * (y1 - target) <= 0.0 && y0 != y1;
        between.then(|| x0 + (target - y0) * (x1 - x0) / (y1 - y0))
    })
}

/// The main study's unassisted sessions at the config's own speed, by operator: the user
/// study's, else the fleet-scaling study's with one robot.
fn unassisted_in_the_studies(config: &ExperimentConfig, results: &[&JobResult], measure: fn(&Metrics) -> f64) -> Option<BTreeMap<usize, f64>> {
    let study = if config.studies.user_study.is_some() { StudyKind::UserStudy } else { StudyKind::FleetScaling };
    let cell: BTreeMap<usize, f64> = results
        .iter()
        .filter(|r| r.job.study == study)
        .filter_map(|r| match (&r.job.work, &r.metrics) {
            (Work::Session(s), Some(m)) if s.method == crate::config::Method::Unassisted && s.robots == 1 && s.scale.is_none() => Some((s.operator, measure(m))),
            _ => None,
        })
        .collect();
    (!cell.is_empty()).then_some(cell)
}

/// The calibration table and its comparison.
pub fn table(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let c = config.studies.operator_calibration.as_ref()?;
    let (target, measure, what) = baseline(config)?;
    let grid = by_speed(results, measure);
    let unassisted = unassisted_in_the_studies(config, results, measure);
    let unassisted = unassisted.as_ref();
    let paper_value = target.map(|t| t.value());
    let mut rows: Vec<Row> = grid.values().map(|(speed, values)| cell_row(&format!("teleop_speed {speed}"), "unassisted", values, paper_value)).collect();
    let points: Vec<(f64, f64)> = grid.values().map(|(speed, v)| (*speed, summarize(&v.values().copied().collect::<Vec<_>>()).mean)).filter(|(_, m)| m.is_finite()).collect();
    let fit = paper_value.and_then(|p| crossing(&points, p.mean));
    if let Some(u) = unassisted {
        rows.push(cell_row(&format!("teleop_speed {} (the config's, in the studies)", config.operator.teleop_speed), "unassisted", u, paper_value));
    }
    let design = if config.studies.user_study.is_some() {
        "as the user study runs them: one robot, the operator's tasks".to_string()
    } else {
        format!("one robot for {} minutes", config.studies.fleet_scaling.as_ref().map_or(0.0, |f| f.minutes))
    };
    let table = Table {
        name: "operator_calibration".into(),
        title: format!("Operator calibration: unassisted {what} by the operator's median teleoperation speed"),
        group_header: "median speed (fraction of the scripted expert's)".into(),
        note: format!("unassisted sessions {design}, {} simulated operators per speed, each with their own speed and noise around the median; the paper's unassisted figure beside them. No assisted session enters this fit", c.operators),
        rows,
    };
    let Some(paper_value) = paper_value else { return Some((table, vec![])) };
    let ours_now = unassisted.map(|u| (with_interval(u), summarize(&u.values().copied().collect::<Vec<_>>()).mean));
    let within = ours_now.as_ref().map(|(_, m)| ((m - paper_value.mean) / paper_value.mean).abs() <= TOLERANCE);
    let bracketed = |v: Option<f64>| v.map_or_else(|| "– (not bracketed by the grid)".to_string(), |v| format!("{v:.3}"));
    // D_pre's recorder is an experienced operator (the paper's authors): the speed at which the
    // same sessions take the paper's mean less one std, where the paper gives one.
    let recorder = recorder_target(paper_value).map(|t| (t, crossing(&points, t)));
    let ours = format!(
        "{}; the grid meets the paper's value at speed {}{}",
        ours_now.as_ref().map_or_else(|| "the studies have no unassisted cell yet".to_string(), |(text, _)| format!("{text} at the config's speed {}", config.operator.teleop_speed)),
        bracketed(fit),
        recorder.map_or_else(String::new, |(t, v)| format!(", and the experienced recorder's (its mean less one std, {t:.1}) at speed {} (D_pre's recorder in the config: {})", bracketed(v), config.dataset.expert_speed)),
    );
    let verdict_word = match within {
        Some(true) => format!("within {:.0} % of the paper", 100.0 * TOLERANCE),
        Some(false) => format!("outside {:.0} % of the paper", 100.0 * TOLERANCE),
        None => String::new(),
    };
    let cmp = vec![Comparison {
        result: format!("{}: the unassisted baseline the operator is calibrated on ({what}){}", config.env_name(), if verdict_word.is_empty() { String::new() } else { format!(", {verdict_word}") }),
        paper: format!("unassisted {}", paper_value.text()),
        ours,
        verdict: None,
        judgement: None,
    }];
    Some((table, cmp))
}

/// The experienced recorder's figure: the paper's mean less one std (a faster operator has the
/// lower time), where the paper gives a std.
pub fn recorder_target(paper: crate::study::paper::PaperValue) -> Option<f64> {
    paper.std.map(|s| paper.mean - s)
}

/// The fit as a plot: the mean (and its bootstrap interval) at each grid speed, the paper's
/// value as a line.
pub fn plot(config: &ExperimentConfig, results: &[&JobResult], dir: &Path) -> Result<Option<PathBuf>, Error> {
    let Some((target, measure, what)) = baseline(config) else { return Ok(None) };
    let grid = by_speed(results, measure);
    if grid.is_empty() {
        return Ok(None);
    }
    let summaries: Vec<(f64, crate::report::Summary)> = grid.values().map(|(speed, v)| (*speed, summarize(&v.values().copied().collect::<Vec<_>>()))).collect();
    let mut chart = LineChart::new(format!("Operator calibration: unassisted {what} by teleoperation speed"), "median teleoperation speed (fraction of the scripted expert's)", what)
        .series("ours, mean", summaries.iter().map(|(x, s)| (*x, s.mean)).collect())
        .series("ours, 95 % interval (low)", summaries.iter().map(|(x, s)| (*x, s.ci_low)).collect())
        .series("ours, 95 % interval (high)", summaries.iter().map(|(x, s)| (*x, s.ci_high)).collect());
    // The interval's two ends in one colour, apart from the mean's.
    for end in &mut chart.series[1..] {
        end.color = PALETTE[1];
    }
    if let Some(target) = target {
        chart.hlines.push(HLine { name: format!("paper, unassisted: {}", target.value().text()), y: target.value().mean, color: PALETTE[3] });
        if let Some(t) = recorder_target(target.value()).filter(|_| config.studies.user_study.is_some()) {
            chart.hlines.push(HLine { name: format!("the experienced recorder: the paper's mean less one std, {t:.1}"), y: t, color: PALETTE[4] });
        }
    }
    let path = dir.join("operator_calibration.png");
    chart.draw(&path)?;
    Ok(Some(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_interpolates_between_the_speeds_that_bracket_the_paper() {
        // Demonstrations rise with speed: 6 at 0.2, 10 at 0.3, 16 at 0.4; 11 lies a sixth of the way from 0.3 to 0.4.
        let points = [(0.2, 6.0), (0.3, 10.0), (0.4, 16.0)];
        let v = crossing(&points, 11.0).unwrap();
        assert!((v - (0.3 + 0.1 / 6.0)).abs() < 1e-12, "{v}");
        // Seconds per demonstration fall with speed; the same rule finds the crossing.
        assert!((crossing(&[(0.2, 200.0), (0.4, 100.0)], 150.0).unwrap() - 0.3).abs() < 1e-12);
        // A target beyond the grid is not extrapolated.
        assert_eq!(crossing(&points, 30.0), None);
    }
}
