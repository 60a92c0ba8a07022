//! How much the kitchen's verdicts hang on a pre-declared choice: who recorded D_pre
//! (`[studies.recorder_pace]`) and the models' time scale (`[studies.time_scale]`). Each verdict's
//! paired difference, with its interval, at every variant and at the experiment's own setting, on
//! the first training seed's operators and models, as a table and a plot per choice.

use super::*;
use crate::config::StudyVariant;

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

/// Which choice a table is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Choice {
    RecorderPace,
    TimeScale,
}

impl Choice {
    fn study(self) -> StudyKind {
        match self {
            Self::RecorderPace => StudyKind::RecorderPace,
            Self::TimeScale => StudyKind::TimeScale,
        }
    }

    fn of(self, v: &StudyVariant) -> bool {
        StudyKind::of_variant(*v) == self.study()
    }

    /// The experiment's own setting, and a variant's, in words; with its sort key.
    fn own(self, config: &ExperimentConfig) -> (f64, String) {
        match self {
            Self::RecorderPace => (prior_pace(config), format!("D_pre at {:.2}x the operator's pace (the prior)", prior_pace(config))),
            Self::TimeScale => (config.model.goal_horizon as f64, time_scale_label(config, config.model.goal_horizon, config.model.skill_horizon, " (the experiment's)")),
        }
    }

    fn variant(self, config: &ExperimentConfig, v: &StudyVariant) -> (f64, String) {
        match v {
            StudyVariant::RecorderPace(p) => (*p, format!("D_pre at {p:.2}x the operator's pace")),
            StudyVariant::TimeScale(t) => (t.goal_horizon as f64, time_scale_label(config, t.goal_horizon, t.skill_horizon, "")),
        }
    }
}

fn time_scale_label(config: &ExperimentConfig, h: usize, l: usize, tail: &str) -> String {
    // Seconds at the environment's 10 Hz control rate (both built-in environments).
    let k = config.model.action_repeat as f64;
    format!("H = {h}, L = {l} decisions ({:.1} s, {:.1} s){tail}", h as f64 * k / 10.0, l as f64 * k / 10.0)
}

/// Per operator, `value` of `method`'s session: the user study's (first training seed) for the
/// experiment's own setting, the variant study's for a variant; unassisted sessions are the user
/// study's whatever the variant.
fn per_operator(config: &ExperimentConfig, results: &[&JobResult], method: Method, variant: Option<(Choice, StudyVariant)>, value: MetricFn) -> BTreeMap<usize, f64> {
    let first = config.train.seed;
    results
        .iter()
        .filter_map(|r| {
            let s = r.job.session()?;
            let m = r.metrics.as_ref()?;
            let wanted = match (variant, method) {
                (_, Method::Unassisted) | (None, _) => r.job.study == StudyKind::UserStudy && s.training_seed.is_none_or(|t| t == first),
                (Some((choice, v)), _) => r.job.study == choice.study() && s.variant == Some(v),
            };
            (wanted && s.method == method).then(|| (s.operator, value(m)))
        })
        .collect()
}

pub(super) fn variant_table(config: &ExperimentConfig, results: &[&JobResult], choice: Choice) -> Option<Table> {
    let variants: Vec<StudyVariant> = config.study_variants().into_iter().map(|(v, _)| v).filter(|v| choice.of(v)).collect();
    if variants.is_empty() {
        return None;
    }
    // Each setting: its sort key, its label, and its variant (none: the experiment's own).
    type Setting = (f64, String, Option<(Choice, StudyVariant)>);
    let mut settings: Vec<Setting> = variants.iter().map(|v| {
        let (key, label) = choice.variant(config, v);
        (key, label, Some((choice, *v)))
    }).collect();
    let (key, label) = choice.own(config);
    settings.push((key, label, None));
    settings.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rows = vec![];
    for v in verdicts() {
        for (_, label, variant) in &settings {
            let a = per_operator(config, results, v.first, *variant, v.value);
            let b = per_operator(config, results, v.second, *variant, v.value);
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
                method: label.clone(),
                ours: summarize(&diffs),
                paper_mean: v.paper.0.zip(v.paper.1).map(|(x, y)| x.mean - y.mean),
                paper,
                versus: j.map(|j| format!("0 ({})", j.verdict.text())),
                p_value: j.map(|j| j.p_value),
                pairs: j.map(|j| j.pairs),
            });
        }
    }
    let operators = config.studies.user_study.as_ref().map_or(0, |u| u.operators);
    let (name, title, what) = match choice {
        Choice::RecorderPace => (
            "recorder_pace",
            "The user study's verdicts by who recorded D_pre",
            format!("D_pre recorded at each multiple of the median operator's speed ([operator] teleop_speed {}), the prior's being the experiment's own ([dataset] expert_speed {}), each pace with its own D_pre and models; the unassisted sessions do not depend on D_pre", config.operator.teleop_speed, config.dataset.expert_speed),
        ),
        Choice::TimeScale => (
            "time_scale",
            "The user study's verdicts by the models' time scale",
            format!("the models with each subgoal horizon H and skill length L, in decisions of {} control steps ([model] action_repeat) on the experiment's D_pre, each with its own models; the unassisted sessions do not depend on the models", config.model.action_repeat),
        ),
    };
    let table = Table {
        name: name.into(),
        title: title.into(),
        group_header: "paired difference".into(),
        note: format!(
            "each row: the paired difference, per operator, of the two methods (mean ± std, 95 % bootstrap interval of the mean) over the {operators} operators of training seed {} (one training seed for every setting), with the paired test against no difference and its verdict by the stated rule; {what}",
            config.train.seed
        ),
        rows,
    };
    Some(table)
}

/// A variant table as bar charts: a group per verdict, a bar per setting (the mean paired
/// difference with its 95 % interval as the error bar's half-height), one chart per unit.
pub(super) fn variant_plot(t: &Table, dir: &Path) -> Result<Vec<PathBuf>, Error> {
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
        let mut chart = BarChart::new(format!("{} ({})", t.title, suffix.replace('_', " ")), "verdict", "first method minus second", mine.clone());
        for label in &labels {
            let values = mine
                .iter()
                .map(|g| t.rows.iter().find(|r| &r.group == g && &r.method == label).filter(|r| r.ours.n > 0).map(|r| (r.ours.mean, (r.ours.ci_high - r.ours.ci_low) / 2.0)))
                .collect();
            chart = chart.series(label.clone(), values);
        }
        let path = dir.join(format!("{}_{suffix}.png", t.name));
        chart.draw(&path)?;
        out.push(path);
    }
    Ok(out)
}
