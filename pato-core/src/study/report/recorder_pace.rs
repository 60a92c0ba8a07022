//! How much the kitchen's verdicts hang on who recorded D_pre: each verdict's paired difference,
//! with its interval, at every recorder pace of `[studies.recorder_pace]` and at the
//! experiment's own (`[dataset] expert_speed`, the prior), on the first training seed's
//! operators and models, as a table and a plot.

use super::*;

/// One verdict of the user study, as its difference of two paired measurements.
struct Measured {
    name: &'static str,
    first: Method,
    second: Method,
    value: MetricFn,
    /// The paper's two means, first and second, or its stated direction.
    paper: (Option<PaperValue>, Option<PaperValue>, Option<Direction>),
}

fn verdicts() -> Vec<Measured> {
    let (u, t, p) = (Method::Unassisted, Method::Thriftydagger, Method::Pato);
    vec![
        Measured { name: "side tasks per demonstration", first: p, second: u, value: |m| m.side_tasks_per_demonstration, paper: (paper::side_tasks(p), paper::side_tasks(u), None) },
        Measured { name: "side tasks per demonstration", first: t, second: u, value: |m| m.side_tasks_per_demonstration, paper: (paper::side_tasks(t), paper::side_tasks(u), None) },
        Measured { name: "time per demonstration [s]", first: p, second: u, value: |m| m.seconds_per_demonstration, paper: (paper::time_per_demonstration(p), paper::time_per_demonstration(u), None) },
        Measured { name: "time per demonstration [s]", first: p, second: t, value: |m| m.seconds_per_demonstration, paper: (paper::time_per_demonstration(p), paper::time_per_demonstration(t), None) },
        Measured { name: "asked at the decision point [%]", first: p, second: t, value: |m| 100.0 * m.asked_at_decision, paper: (None, None, Some(paper::THRIFTYDAGGER_RARELY_ASKS.direction)) },
        Measured { name: "erroneous skill executions [%]", first: t, second: p, value: |m| 100.0 * m.wrong_branch_rate, paper: (None, None, Some(Direction::Greater)) },
    ]
}

/// The recorder pace of the experiment's own D_pre, as a multiple of the median operator's speed.
pub(super) fn prior_pace(config: &ExperimentConfig) -> f64 {
    f64::from(config.dataset.expert_speed) / f64::from(config.operator.teleop_speed)
}

fn pace_label(pace: f64, prior: f64) -> String {
    if (pace - prior).abs() < 1e-9 { format!("D_pre at {pace:.2}x the operator's pace (the prior)") } else { format!("D_pre at {pace:.2}x the operator's pace") }
}

/// Per operator, `value` of `method`'s session: the user study's (first training seed) at the
/// prior, the recorder-pace study's at another pace; unassisted sessions are the user study's.
fn per_operator(config: &ExperimentConfig, results: &[&JobResult], method: Method, pace: Option<f64>, value: MetricFn) -> BTreeMap<usize, f64> {
    let first = config.train.seed;
    results
        .iter()
        .filter_map(|r| {
            let s = r.job.session()?;
            let m = r.metrics.as_ref()?;
            let wanted = match (pace, method) {
                (_, Method::Unassisted) | (None, _) => r.job.study == StudyKind::UserStudy && s.training_seed.is_none_or(|t| t == first),
                (Some(p), _) => r.job.study == StudyKind::RecorderPace && s.recorder_pace == Some(p),
            };
            (wanted && s.method == method).then(|| (s.operator, value(m)))
        })
        .collect()
}

pub(super) fn recorder_pace(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let r = config.studies.recorder_pace.as_ref()?;
    let prior = prior_pace(config);
    let mut paces: Vec<(f64, Option<f64>)> = r.paces.iter().map(|&p| (p, Some(p))).chain(std::iter::once((prior, None))).collect();
    paces.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rows = vec![];
    for v in verdicts() {
        for &(pace, study_pace) in &paces {
            let a = per_operator(config, results, v.first, study_pace, v.value);
            let b = per_operator(config, results, v.second, study_pace, v.value);
            let diffs: Vec<f64> = pairs(&a, &b).into_iter().map(|(x, y)| x - y).filter(|d| d.is_finite()).collect();
            let expected = v.paper.2.or_else(|| Direction::of(v.paper.0?.mean, v.paper.1?.mean));
            let j = expected.map(|e| judge(&pairs(&a, &b), e));
            let paper = match v.paper {
                (Some(x), Some(y), _) => Some(format!("{} - {} = {}", x.mean, y.mean, fmt_value(x.mean - y.mean))),
                (_, _, Some(d)) => Some(format!("{} {}", d.symbol(), 0)),
                _ => None,
            };
            rows.push(Row {
                group: format!("{}: {} - {}", v.name, v.first, v.second),
                method: pace_label(pace, prior),
                ours: summarize(&diffs),
                paper_mean: v.paper.0.zip(v.paper.1).map(|(x, y)| x.mean - y.mean),
                paper,
                versus: j.map(|j| format!("0 ({})", j.verdict.text())),
                p_value: j.map(|j| j.p_value),
                pairs: j.map(|j| j.pairs),
            });
        }
    }
    let table = Table {
        name: "recorder_pace".into(),
        title: "The user study's verdicts by who recorded D_pre".into(),
        group_header: "paired difference".into(),
        note: format!(
            "each row: the paired difference, per operator, of the two methods (mean ± std, 95 % bootstrap interval of the mean) over the {} operators of training seed {} (one training seed at every pace: each pace has its own D_pre and models), with the paired test against no difference and its verdict by the stated rule; D_pre recorded at each multiple of the median operator's speed ([operator] teleop_speed {}), the prior's being the experiment's own ([dataset] expert_speed {}); the unassisted sessions do not depend on D_pre",
            config.studies.user_study.as_ref().map_or(0, |u| u.operators),
            config.train.seed,
            config.operator.teleop_speed,
            config.dataset.expert_speed
        ),
        rows,
    };
    Some((table, vec![]))
}

/// The table as one bar chart: a group per verdict, a bar per pace (the mean paired difference
/// with its 95 % interval as the error bar's half-height).
pub(super) fn recorder_pace_plot(config: &ExperimentConfig, t: &Table, dir: &Path) -> Result<Vec<PathBuf>, Error> {
    let prior = prior_pace(config);
    let mut groups: Vec<String> = vec![];
    let mut labels: Vec<String> = vec![];
    for row in &t.rows {
        if !groups.contains(&row.group) {
            groups.push(row.group.clone());
        }
        if !labels.contains(&row.method) {
            labels.push(row.method.clone());
        }
    }
    // Seconds and percents on one axis would hide the small ones: one chart per unit.
    let mut out = vec![];
    for (unit, suffix) in [("[s]", "time"), ("[%]", "asks"), ("per demonstration", "side_tasks")] {
        let mine: Vec<String> = groups.iter().filter(|g| g.contains(unit)).cloned().collect();
        if mine.is_empty() {
            continue;
        }
        let mut chart = BarChart::new(format!("Paired differences by recorder pace ({})", suffix.replace('_', " ")), "verdict", "first method minus second", mine.clone());
        for label in &labels {
            let values = mine
                .iter()
                .map(|g| t.rows.iter().find(|r| &r.group == g && &r.method == label).filter(|r| r.ours.n > 0).map(|r| (r.ours.mean, (r.ours.ci_high - r.ours.ci_low) / 2.0)))
                .collect();
            chart = chart.series(label.replace(" (the prior)", &format!(" (prior {prior:.2})")), values);
        }
        let path = dir.join(format!("recorder_pace_{suffix}.png"));
        chart.draw(&path)?;
        out.push(path);
    }
    Ok(out)
}
