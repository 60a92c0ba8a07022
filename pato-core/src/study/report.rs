//! `pato-train report <config>`: merges the sweep's result files (from one or more folders)
//! into `reports/<experiment>/`: per study a Markdown and a CSV table (mean ± std over
//! operators or seeds, n, the paper's value, a paired Wilcoxon signed-rank test where the paper
//! compares methods per person) and grouped-bar PNGs; `summary.json` with every figure, the
//! config and the code version; `README.md` with the tables, plots, commands and times; and the
//! experiment's block of the top-level `reports/README.md`, comparing each result with the paper.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use polars::prelude::*;
use serde::Serialize;

use super::job::{Job, StudyKind, Work, plan};
use super::paper::{self, PaperValue};
use super::sweep::{Fingerprints, JobResult, StudyTiming, read_timing, results_root};
use crate::Error;
use crate::agent::RequestReason;
use crate::config::{ExperimentConfig, Method};
use crate::fleet::Metrics;
use crate::stored::StoredFileError;
use crate::report::{BarChart, Direction, Judgement, Summary, Verdict, judge, summarize, wilcoxon_signed_rank};
use crate::train::{RunError, RunFolder, write_atomic};

/// One row of a study table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// What is measured, or the cell (fleet size, variant, data set).
    pub group: String,
    pub method: String,
    #[serde(flatten)]
    pub ours: Summary,
    pub paper: Option<String>,
    pub paper_mean: Option<f64>,
    /// The paired test against `versus` over the same operators (or seeds).
    pub versus: Option<String>,
    pub p_value: Option<f64>,
    pub pairs: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Table {
    pub name: String,
    pub title: String,
    pub group_header: String,
    /// How the rows were measured (operators, seeds, sessions).
    pub note: String,
    pub rows: Vec<Row>,
}

/// A result of the paper next to ours.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub result: String,
    pub paper: String,
    /// Ours: each side's mean with its 95 % bootstrap interval.
    pub ours: String,
    /// Whether ours points the paper's way, by the rule of `report::verdict`; None where the
    /// paper makes no directional claim.
    pub verdict: Option<Verdict>,
    /// The paired test the verdict rests on.
    pub judgement: Option<Judgement>,
}

impl Comparison {
    fn verdict_text(&self) -> &'static str {
        self.verdict.map_or("–", Verdict::text)
    }

    fn evidence(&self) -> String {
        self.judgement.as_ref().map_or_else(String::new, Judgement::evidence)
    }
}

/// Paired values of two cells, by operator (a pair needs both).
fn pairs(a: &BTreeMap<usize, f64>, b: &BTreeMap<usize, f64>) -> Vec<(f64, f64)> {
    a.iter().filter_map(|(k, x)| b.get(k).map(|y| (*x, *y))).collect()
}

/// "15.2 [12.1, 18.0]": the mean and its 95 % bootstrap interval.
pub(super) fn with_interval(values: &BTreeMap<usize, f64>) -> String {
    let s = summarize(&values.values().copied().collect::<Vec<_>>());
    if s.n == 0 { "–".into() } else { format!("{} [{}, {}]", fmt_value(s.mean), fmt_value(s.ci_low), fmt_value(s.ci_high)) }
}

/// The paper's claim that `a` lies `expected` of `b`, judged on our paired values.
fn claim(result: String, paper: String, a: (&str, &BTreeMap<usize, f64>), b: (&str, &BTreeMap<usize, f64>), expected: Direction) -> Comparison {
    let j = judge(&pairs(a.1, b.1), expected);
    Comparison { result, paper, ours: format!("{} {} vs {} {}", a.0, with_interval(a.1), b.0, with_interval(b.1)), verdict: Some(j.verdict), judgement: Some(j) }
}

/// A claim the paper makes with numbers: its direction is the order of the paper's means.
fn numeric_claim(result: String, a: (&str, &BTreeMap<usize, f64>, Option<PaperValue>), b: (&str, &BTreeMap<usize, f64>, Option<PaperValue>)) -> Option<Comparison> {
    let (pa, pb) = (a.2?, b.2?);
    let expected = Direction::of(pa.mean, pb.mean)?;
    let paper = format!("{} {} {} {} {}", a.0, pa.text(), expected.symbol(), b.0, pb.text());
    Some(claim(result, paper, (a.0, a.1), (b.0, b.1), expected))
}

/// A claim the paper makes in words or by a figure.
fn stated_claim(result: String, statement: paper::Statement, a: (&str, &BTreeMap<usize, f64>), b: (&str, &BTreeMap<usize, f64>)) -> Comparison {
    let paper = format!("{} {} {}: \"{}\"", a.0, statement.direction.symbol(), b.0, statement.quote);
    claim(result, paper, a, b, statement.direction)
}

#[derive(Debug, Clone, Serialize)]
pub struct JobsFound {
    pub planned: usize,
    pub found: usize,
    pub stale: usize,
    pub missing: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ReportSummary {
    pub experiment: String,
    pub config_file: String,
    pub code_versions: Vec<String>,
    pub inputs_fingerprint: String,
    pub jobs: JobsFound,
    /// Of the sweeps' `timing.json`, only the runs that ran a whole study.
    pub timing: BTreeMap<StudyKind, StudyTiming>,
    /// Per study, the results used and the sum of their jobs' own wall times: what the report
    /// can say of a study whose results come from several sweeps.
    pub job_seconds: BTreeMap<StudyKind, (usize, f64)>,
    pub tables: Vec<Table>,
    pub comparisons: Vec<Comparison>,
    pub config: serde_json::Value,
}

pub struct ReportOutput {
    pub dir: PathBuf,
    pub files: Vec<PathBuf>,
    pub summary: ReportSummary,
}

/// Every result file under `dirs` (searched recursively), by job id; of several for one id the
/// one with a current fingerprint wins. A file named for a job of `planned` (`<id>.json`) must be
/// a readable result: a damaged one is an error, not a missing job. Other JSON files (sessions'
/// metrics, files of jobs no longer planned) are used when they are results and passed over
/// otherwise; unfinished writes are temporary files without the `.json` name.
pub fn load_results(dirs: &[PathBuf], fingerprints: &Fingerprints, planned: &[Job]) -> Result<HashMap<String, JobResult>, StoredFileError> {
    // Ids have a study folder (`fleet_scaling/...`), so a file is a job's when its path ends so.
    let planned: Vec<PathBuf> = planned.iter().map(|j| PathBuf::from(format!("{}.json", j.id))).collect();
    let mut out: HashMap<String, JobResult> = HashMap::new();
    let mut stack: Vec<PathBuf> = dirs.to_vec();
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "json")
                && let Some(r) = match super::sweep::read_result(&path) {
                    Err(e) if planned.iter().any(|p| path.ends_with(p)) => return Err(e),
                    read => read.ok().flatten(),
                }
            {
                let better = out.get(&r.job.id).is_none_or(|old| old.fingerprint != fingerprints.for_job(&old.job));
                if better {
                    let mut r = r;
                    if r.learning.is_none() {
                        r.learning = session_learning(&path, &r);
                    }
                    if r.metrics.as_ref().is_some_and(|m| m.operator_steps_to_completion.is_nan() && m.demonstrations > 0) {
                        let steps = session_log(&path, &r).map_or(f64::NAN, |log| Metrics::operator_steps_to_completion_of(&log));
                        r.metrics.as_mut().expect("checked above").operator_steps_to_completion = steps;
                    }
                    out.insert(r.job.id.clone(), r);
                }
            }
        }
    }
    Ok(out)
}

/// The session folder of `result`, whose result file is `path` (under the same results folder).
fn session_folder(path: &Path, result: &JobResult) -> Option<PathBuf> {
    let root = path.to_str()?.strip_suffix(&format!("{}.json", result.job.id))?;
    Some(Path::new(root).join(result.session_dir.as_ref()?))
}

/// What the agent of `result`'s session learned, from the `session.json` in its session folder;
/// none when absent.
fn session_learning(path: &Path, result: &JobResult) -> Option<crate::agent::SessionLearning> {
    let text = std::fs::read_to_string(session_folder(path, result)?.join("session.json")).ok()?;
    serde_json::from_str::<crate::fleet::SessionInfo>(&text).ok()?.learning
}

/// The event log of `result`'s session, for the metrics added after it was written.
fn session_log(path: &Path, result: &JobResult) -> Option<crate::fleet::EventLog> {
    crate::fleet::EventLog::read(&session_folder(path, result)?.join("events.parquet")).ok()
}

/// The results of one study's session jobs, keyed by (method, robots, variant label), each a
/// list of (operator, metrics).
type Cells<'a> = BTreeMap<(String, usize, String), Vec<(usize, &'a Metrics)>>;

fn cells<'a>(results: &[&'a JobResult], study: StudyKind) -> Cells<'a> {
    let mut out: Cells<'a> = BTreeMap::new();
    for r in results.iter().filter(|r| r.job.study == study) {
        if let (Work::Session(s), Some(m)) = (&r.job.work, &r.metrics) {
            let variant = s.scale.as_ref().map_or("base".to_string(), |s| s.label());
            out.entry((s.method.to_string(), s.robots, variant)).or_default().push((s.operator, m));
        }
    }
    for v in out.values_mut() {
        v.sort_by_key(|(op, _)| *op);
    }
    out
}

fn values(cell: &[(usize, &Metrics)], f: &dyn Fn(&Metrics) -> f64) -> BTreeMap<usize, f64> {
    cell.iter().map(|(op, m)| (*op, f(m))).collect()
}

/// A row of `cell`'s values, with a paired test against `reference` where given.
fn row(group: &str, method: &str, ours: &BTreeMap<usize, f64>, paper: Option<PaperValue>, versus: Option<(&str, &BTreeMap<usize, f64>)>) -> Row {
    let list: Vec<f64> = ours.values().copied().collect();
    let (mut name, mut p, mut pairs) = (None, None, None);
    if let Some((vname, reference)) = versus {
        let (x, y): (Vec<f64>, Vec<f64>) = ours.iter().filter_map(|(op, v)| reference.get(op).map(|r| (*v, *r))).filter(|(a, b)| a.is_finite() && b.is_finite()).unzip();
        name = Some(vname.to_string());
        pairs = Some(x.len());
        // All pairs equal: no evidence either way.
        p = Some(wilcoxon_signed_rank(&x, &y).map_or(1.0, |w| w.p_value));
    }
    Row { group: group.into(), method: method.into(), ours: summarize(&list), paper: paper.map(|v| v.text()), paper_mean: paper.map(|v| v.mean), versus: name, p_value: p, pairs }
}

/// A row of one cell's values with no paired test.
pub(super) fn cell_row(group: &str, method: &str, values: &BTreeMap<usize, f64>, paper: Option<PaperValue>) -> Row {
    row(group, method, values, paper, None)
}

fn percent(v: f64) -> f64 {
    100.0 * v
}

type MetricFn = fn(&Metrics) -> f64;

/// A measure of a session, and where the paper has one, its value per method.
type Measure = Box<dyn Fn(&Metrics) -> f64>;
type PaperFn = fn(Method) -> Option<PaperValue>;

/// What a by-seed table shows of one study: its cells (fleet sizes and methods) and measures.
struct BySeed<'a> {
    study: StudyKind,
    /// As the note names it: "user study".
    label: &'a str,
    name: &'a str,
    title: String,
    fleets: &'a [usize],
    methods: &'a [Method],
    measures: &'a [(&'a str, MetricFn)],
    operators: usize,
}

/// One study's main measures for each training seed's operators apart (`train.seeds` > 1), so
/// that a result carried by one seed's models shows. The study's own rows pool the seeds.
fn by_seed(config: &ExperimentConfig, results: &[&JobResult], spec: BySeed<'_>) -> Option<Table> {
    if config.train.seeds < 2 {
        return None;
    }
    let seed_of: BTreeMap<usize, u64> = results.iter().filter(|r| r.job.study == spec.study).filter_map(|r| r.job.session().map(|s| (s.operator, r.job.training_seed(config)))).collect();
    let cells = cells(results, spec.study);
    let mut rows = vec![];
    for &(name, f) in spec.measures {
        for &robots in spec.fleets {
            let fleet = if spec.fleets.len() > 1 { format!(", {}", robots_label(robots)) } else { String::new() };
            for seed in config.training_seeds() {
                for &m in spec.methods {
                    let cell = cells.get(&(m.to_string(), robots, "base".to_string())).cloned().unwrap_or_default();
                    let ours: BTreeMap<usize, f64> = values(&cell, &f).into_iter().filter(|(op, _)| seed_of.get(op) == Some(&seed)).collect();
                    rows.push(cell_row(&format!("{name}{fleet}, training seed {seed}"), m.as_str(), &ours, None));
                }
            }
        }
    }
    Some(Table {
        name: spec.name.into(),
        title: spec.title,
        group_header: "measure, seed".into(),
        note: format!("mean ± std over the {} simulated operators of each training seed (the {}'s own rows pool them)", spec.operators, spec.label),
        rows,
    })
}

fn user_study_by_seed(config: &ExperimentConfig, results: &[&JobResult]) -> Option<Table> {
    let u = config.studies.user_study.as_ref()?;
    let measures: [(&str, MetricFn); 4] = [
        ("time per demonstration [s]", |m| m.seconds_per_demonstration),
        ("demonstrations", |m| m.demonstrations as f64),
        ("side tasks per demonstration", |m| m.side_tasks_per_demonstration),
        ("wrong-branch executions at decision points [%]", |m| percent(m.wrong_branch_rate)),
    ];
    let title = format!("User study ({}) by training seed", config.env_name());
    by_seed(config, results, BySeed { study: StudyKind::UserStudy, label: "user study", name: "user_study_by_seed", title, fleets: &[1], methods: &u.methods, measures: &measures, operators: u.operators })
}

fn fleet_scaling_by_seed(config: &ExperimentConfig, results: &[&JobResult]) -> Option<Table> {
    let f = config.studies.fleet_scaling.as_ref()?;
    // Beside the count, what a seed's sessions spent it on: each training seed's own gate, and
    // operators whose own teleoperation reaches the step cap.
    let measures: [(&str, MetricFn); 4] = [
        ("demonstrations", |m| m.demonstrations as f64),
        ("task-uncertainty requests", |m| requests(m, RequestReason::UncertainTask)),
        ("policy-uncertainty requests", |m| requests(m, RequestReason::UnseenState)),
        ("episodes at the step cap", |m| m.step_caps as f64),
    ];
    let title = format!("Demonstrations in {} minutes by fleet size and training seed", f.minutes);
    by_seed(config, results, BySeed { study: StudyKind::FleetScaling, label: "fleet-scaling study", name: "fleet_scaling_by_seed", title, fleets: &f.robots, methods: &f.methods, measures: &measures, operators: f.operators })
}

fn ablations_by_seed(config: &ExperimentConfig, results: &[&JobResult]) -> Option<Table> {
    let a = config.studies.ablations.as_ref()?;
    let measures: [(&str, MetricFn); 3] = [("demonstrations", |m| m.demonstrations as f64), ("steps to completion", |m| m.steps_to_completion), ("steps to completion the operator drove", |m| m.operator_steps_to_completion)];
    let title = format!("Ablations with {} robots by training seed", a.robots);
    by_seed(config, results, BySeed { study: StudyKind::Ablations, label: "ablation study", name: "ablations_by_seed", title, fleets: &[a.robots], methods: &a.methods, measures: &measures, operators: a.operators })
}

/// A session's requests for `reason`.
fn requests(m: &Metrics, reason: RequestReason) -> f64 {
    m.requests.get(reason.as_str()).copied().unwrap_or(0) as f64
}

fn user_study(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let u = config.studies.user_study.as_ref()?;
    let cells = cells(results, StudyKind::UserStudy);
    let methods: Vec<Method> = u.methods.clone();
    let get = |m: Method| cells.get(&(m.to_string(), 1, "base".to_string())).cloned().unwrap_or_default();
    let mut reasons: Vec<String> = cells.values().flatten().flat_map(|(_, m)| m.requests.keys().cloned()).collect();
    reasons.sort();
    reasons.dedup();
    let mut metrics: Vec<(String, Measure, Option<PaperFn>)> = vec![
        ("side tasks per demonstration".into(), Box::new(|m: &Metrics| m.side_tasks_per_demonstration), Some(paper::side_tasks)),
        ("time per demonstration [s]".into(), Box::new(|m: &Metrics| m.seconds_per_demonstration), Some(paper::time_per_demonstration)),
        ("session time per demonstration [s]".into(), Box::new(|m: &Metrics| m.session_seconds_per_demonstration), None),
        ("human input per demonstration [s]".into(), Box::new(|m: &Metrics| m.human_input_seconds_per_demonstration), None),
        // Where a demonstration's time goes: the steps the robot moved, those the operator drove,
        // and the whole window at the control rate (the rest is waiting for the operator).
        ("steps to completion".into(), Box::new(|m: &Metrics| m.steps_to_completion), None),
        ("steps to completion the operator drove".into(), Box::new(|m: &Metrics| m.operator_steps_to_completion), None),
        ("steps to completion, waiting included".into(), Box::new(|m: &Metrics| m.steps_to_completion_with_waiting), None),
        ("demonstrations".into(), Box::new(|m: &Metrics| m.demonstrations as f64), None),
        ("failed episodes".into(), Box::new(|m: &Metrics| m.failures as f64), None),
        ("episodes at the step cap".into(), Box::new(|m: &Metrics| m.step_caps as f64), None),
        ("scene resets".into(), Box::new(|m: &Metrics| m.resets as f64), None),
        ("correct elicitation at decision points [%]".into(), Box::new(|m: &Metrics| percent(m.correct_elicitation)), Some(paper::correct_elicitation)),
        ("asked at decision points, any reason [%]".into(), Box::new(|m: &Metrics| percent(m.asked_at_decision)), None),
        ("wrong-branch executions at decision points [%]".into(), Box::new(|m: &Metrics| percent(m.wrong_branch_rate)), Some(paper::wrong_branch_rate)),
        ("override-only choices (D_pre shows one way)".into(), Box::new(|m: &Metrics| m.override_only_choices as f64), None),
        ("override-only choices wrong by the robot".into(), Box::new(|m: &Metrics| m.override_only_wrong_by_robot as f64), None),
        ("wrong subtasks pursued".into(), Box::new(|m: &Metrics| m.wrong_subtask as f64), None),
        ("overrides".into(), Box::new(|m: &Metrics| m.overrides as f64), None),
        ("hand-backs to the robot".into(), Box::new(|m: &Metrics| m.handbacks as f64), None),
    ];
    for reason in reasons {
        let key = reason.clone();
        metrics.push((format!("requests: {reason}"), Box::new(move |m: &Metrics| *m.requests.get(&key).unwrap_or(&0) as f64), None));
    }
    let mut rows = vec![];
    let reference = methods.iter().copied().find(|&m| m == Method::Pato);
    for (name, f, paper) in &metrics {
        let pato = reference.map(|m| values(&get(m), f.as_ref()));
        for &m in &methods {
            let ours = values(&get(m), f.as_ref());
            let versus = match (&pato, Some(m) == reference) {
                (Some(p), false) => Some(("pato", p)),
                _ => None,
            };
            rows.push(row(name, m.as_str(), &ours, paper.and_then(|p| p(m)), versus));
        }
    }
    // What the learning methods (ThriftyDAgger++) did between episodes; the simulated clock
    // stands still meanwhile, so the wall time is the machine's, not the operator's.
    let learned: [(&str, fn(&crate::agent::SessionLearning) -> f64); 2] = [("Q updates per session", |l| l.q_updates as f64), ("Q-update wall time per session [s]", |l| l.q_update_seconds)];
    for (name, f) in learned {
        for &m in &methods {
            let ours: BTreeMap<usize, f64> = results
                .iter()
                .filter(|r| r.job.study == StudyKind::UserStudy)
                .filter_map(|r| Some((r.job.session().filter(|s| s.method == m)?.operator, f(r.learning.as_ref()?))))
                .collect();
            if !ours.is_empty() {
                rows.push(cell_row(name, m.as_str(), &ours, None));
            }
        }
    }
    let operators = cells.values().map(Vec::len).max().unwrap_or(0);
    let table = Table {
        name: "user_study".into(),
        title: format!("User study ({}): {} tasks per operator, one robot", config.env_name(), u.tasks_per_operator),
        group_header: "measure".into(),
        note: format!("mean ± std over {operators} simulated operators{} (one session per operator and method; sessions end once the operator's tasks are collected, or after {} simulated minutes; a session without demonstrations has no per-demonstration figures, so n counts the others); p: Wilcoxon signed-rank test against PATO, paired by operator", seeds_note(config), u.max_minutes),
        rows,
    };
    let env = config.env_name();
    let has = |m: Method| methods.contains(&m);
    let by = |m: Method, f: &dyn Fn(&Metrics) -> f64| values(&get(m), f);
    let side = |m: Method| by(m, &|x| x.side_tasks_per_demonstration);
    let time = |m: Method| by(m, &|x| x.seconds_per_demonstration);
    let (u, t, p) = (Method::Unassisted, Method::Thriftydagger, Method::Pato);
    let mut cmp = vec![];
    for (assisted, side_of) in [(p, side(p)), (t, side(t))] {
        if has(assisted) && has(u) {
            cmp.extend(numeric_claim(format!("{env}: side tasks per demonstration"), (assisted.as_str(), &side_of, paper::side_tasks(assisted)), (u.as_str(), &side(u), paper::side_tasks(u))));
        }
    }
    for other in [u, t] {
        if has(p) && has(other) {
            cmp.extend(numeric_claim(format!("{env}: time per demonstration [s]"), (p.as_str(), &time(p), paper::time_per_demonstration(p)), (other.as_str(), &time(other), paper::time_per_demonstration(other))));
        }
    }
    if has(p) && has(t) {
        // ThriftyDAgger++ has no task uncertainty to ask with: its asks at decision points are
        // counted whatever their reason.
        let asked = |m: Method| by(m, &|x| percent(x.asked_at_decision));
        cmp.push(stated_claim(format!("{env}: asks before a branch choice at decision points [%] (paper: PATO's correct elicitation {})", paper::correct_elicitation(p).map_or_else(String::new, |v| format!("{} %", v.text()))), paper::THRIFTYDAGGER_RARELY_ASKS, (p.as_str(), &asked(p)), (t.as_str(), &asked(t))));
        let wrong = |m: Method| by(m, &|x| percent(x.wrong_branch_rate));
        let paper_wrong = paper::wrong_branch_rate(t).map_or_else(String::new, |v| format!("{} %", v.text()));
        cmp.push(claim(
            format!("{env}: wrong-branch executions at decision points [%]"),
            format!("{} > {}: ThriftyDAgger++ erroneous in {paper_wrong} of the cases; PATO asks instead", t.as_str(), p.as_str()),
            (t.as_str(), &wrong(t)),
            (p.as_str(), &wrong(p)),
            Direction::Greater,
        ));
    }
    Some((table, cmp))
}

fn fleet_rows(cells: &Cells<'_>, variant: &str, robots: &[usize], methods: &[Method], metric: MetricFn, group: &dyn Fn(usize) -> String, paper: &dyn Fn(Method) -> Option<PaperValue>) -> Vec<Row> {
    let mut rows = vec![];
    for &r in robots {
        let get = |m: Method| cells.get(&(m.to_string(), r, variant.to_string())).map(|c| values(c, &metric)).unwrap_or_default();
        let pato = methods.contains(&Method::Pato).then(|| get(Method::Pato));
        for &m in methods {
            let ours = get(m);
            let versus = pato.as_ref().filter(|_| m != Method::Pato).map(|p| ("pato", p));
            rows.push(row(&group(r), m.as_str(), &ours, paper(m), versus));
        }
    }
    rows
}

fn robots_label(r: usize) -> String {
    if r == 1 { "1 robot".into() } else { format!("{r} robots") }
}

/// The paper's fleet-scaling claims on one variant's cells: PATO with the largest fleet against
/// PATO with the smallest, and against unassisted teleoperation with the largest.
fn fleet_claims(config: &ExperimentConfig, cells: &Cells<'_>, variant: &str) -> Vec<Comparison> {
    let Some(f) = config.studies.fleet_scaling.as_ref() else { return vec![] };
    let (Some(&small), Some(&large)) = (f.robots.iter().min(), f.robots.iter().max()) else { return vec![] };
    let get = |m: Method, r: usize| cells.get(&(m.to_string(), r, variant.to_string())).map(|c| values(c, &|x: &Metrics| x.demonstrations as f64)).unwrap_or_default();
    let (p, u) = (Method::Pato, Method::Unassisted);
    let env = config.env_name();
    let mut out = vec![];
    if f.methods.contains(&p) && small != large {
        let (a, b) = (format!("{p}, {}", robots_label(large)), format!("{p}, {}", robots_label(small)));
        out.push(stated_claim(format!("{env}: demonstrations in {} min, PATO by fleet size", f.minutes), paper::PATO_GROWS_WITH_THE_FLEET, (&a, &get(p, large)), (&b, &get(p, small))));
    }
    if f.methods.contains(&p) && f.methods.contains(&u) && large > 1 {
        let (a, b) = (format!("{p}, {}", robots_label(large)), format!("{u}, {}", robots_label(large)));
        out.push(stated_claim(format!("{env}: demonstrations in {} min with {}", f.minutes, robots_label(large)), paper::PATO_BEATS_UNASSISTED_WITH_A_FLEET, (&a, &get(p, large)), (&b, &get(u, large))));
    }
    out
}

fn fleet_scaling(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let f = config.studies.fleet_scaling.as_ref()?;
    let cells = cells(results, StudyKind::FleetScaling);
    let rows = fleet_rows(&cells, "base", &f.robots, &f.methods, |m| m.demonstrations as f64, &robots_label, &|_| None);
    let operators = cells.values().map(Vec::len).max().unwrap_or(0);
    let table = Table {
        name: "fleet_scaling".into(),
        title: format!("Demonstrations in {} minutes by fleet size", f.minutes),
        group_header: "fleet".into(),
        note: format!("mean ± std over {operators} simulated operators{}; p: Wilcoxon signed-rank test against PATO, paired by operator. The paper gives this result as a figure: PATO grows with the fleet, unassisted cannot use more than one robot", seeds_note(config)),
        rows,
    };
    let cmp = fleet_claims(config, &cells, "base");
    Some((table, cmp))
}

fn ablations(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let a = config.studies.ablations.as_ref()?;
    let cells = cells(results, StudyKind::Ablations);
    let mut rows = fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.demonstrations as f64, &|_| "demonstrations".into(), &|_| None);
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.steps_to_completion, &|_| "steps to completion".into(), &paper::steps_to_completion));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.steps_to_completion_with_waiting, &|_| "steps to completion, waiting included".into(), &paper::steps_to_completion));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.failures as f64, &|_| "failed episodes".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| percent(m.wrong_branch_rate), &|_| "wrong-branch executions at decision points [%]".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.resets as f64, &|_| "scene resets".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.step_caps as f64, &|_| "episodes at the step cap".into(), &|_| None));
    // Where a demonstration's steps and time go: who drove, and how often the robots asked.
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.operator_steps_to_completion, &|_| "steps to completion the operator drove".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.human_input_seconds_per_demonstration, &|_| "human input per demonstration [s]".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| if m.demonstrations == 0 { f64::NAN } else { m.requests.values().sum::<usize>() as f64 / m.demonstrations as f64 }, &|_| "requests per demonstration".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.overrides as f64, &|_| "overrides".into(), &|_| None));
    let operators = cells.values().map(Vec::len).max().unwrap_or(0);
    let table = Table {
        name: "ablations".into(),
        title: format!("Ablations with {} robots, {} minutes", a.robots, a.minutes),
        group_header: "measure".into(),
        note: format!("mean ± std over {operators} simulated operators{}; p: Wilcoxon signed-rank test against PATO, paired by operator", seeds_note(config)),
        rows,
    };
    let get = |m: Method, f: MetricFn| cells.get(&(m.to_string(), a.robots, "base".to_string())).map(|c| values(c, &f)).unwrap_or_default();
    let env = config.env_name();
    let p = Method::Pato;
    let mut cmp = vec![];
    if a.methods.contains(&p) {
        for &m in a.methods.iter().filter(|&&m| m != p) {
            cmp.push(stated_claim(format!("{env} ablations: demonstrations in {} min, {} robots", a.minutes, a.robots), paper::ABLATIONS_COLLECT_LESS, (p.as_str(), &get(p, |x| x.demonstrations as f64)), (m.as_str(), &get(m, |x| x.demonstrations as f64))));
            let steps = |m: Method| get(m, |x| x.steps_to_completion);
            cmp.extend(numeric_claim(format!("{env} ablations: steps to completion"), (p.as_str(), &steps(p), paper::steps_to_completion(p)), (m.as_str(), &steps(m), paper::steps_to_completion(m))));
        }
    }
    Some((table, cmp))
}

fn sensitivity(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let v = config.studies.sensitivity.as_ref()?;
    let f = config.studies.fleet_scaling.as_ref()?;
    let base = cells(results, StudyKind::FleetScaling);
    let scaled = cells(results, StudyKind::Sensitivity);
    let mut variants = vec![];
    for c in &v.constants {
        for x in &v.factors {
            variants.push(super::job::Scale { constant: c.clone(), factor: *x }.label());
        }
    }
    let mut rows = fleet_rows(&base, "base", &f.robots, &f.methods, |m| m.demonstrations as f64, &|r| format!("base, {}", robots_label(r)), &|_| None);
    let ends = super::job::sensitivity_fleets(f);
    for variant in &variants {
        rows.extend(fleet_rows(&scaled, variant, &ends, &f.methods, |m| m.demonstrations as f64, &|r| format!("{variant}, {}", robots_label(r)), &|_| None));
    }
    let operators = scaled.values().map(Vec::len).max().unwrap_or(0);
    let table = Table {
        name: "sensitivity".into(),
        title: "Operator-model sensitivity: fleet scaling with one constant scaled".into(),
        group_header: "variant, fleet".into(),
        note: format!("demonstrations in {} minutes; mean ± std over {operators} simulated operators per variant; p: Wilcoxon signed-rank test against PATO, paired by operator", f.minutes),
        rows,
    };
    // Which results hinge on which constant. A variant has fewer operators than the study (too
    // few for the test to reach p < 0.05), so it is read by the sign of the paired mean
    // difference: whether it still points the way it points in the study itself.
    let reference = fleet_claims(config, &base, "base");
    let sign = |c: &Comparison| c.judgement.and_then(|j| Direction::of(j.mean_difference, 0.0));
    let mut cmp = vec![];
    for (k, claim) in reference.iter().enumerate() {
        let Some(base_sign) = sign(claim) else { continue };
        let mut flipped = vec![];
        let mut judged = 0;
        for variant in &variants {
            let Some(again) = fleet_claims(config, &scaled, variant).into_iter().nth(k) else { continue };
            let Some(s) = sign(&again) else { continue };
            judged += 1;
            if s != base_sign {
                flipped.push(variant.clone());
            }
        }
        let way = if base_sign == Direction::Greater { "first ahead" } else { "first behind" };
        let ours = if flipped.is_empty() {
            format!("the mean difference keeps its sign ({way}) with all {judged} scaled constants")
        } else {
            format!("the mean difference keeps its sign ({way}) in {} of {judged} scaled variants; it flips with {}", judged - flipped.len(), flipped.join(", "))
        };
        cmp.push(Comparison { result: format!("{} — with one operator constant halved or doubled", claim.result), paper: "(not studied in the paper)".into(), ours, verdict: None, judgement: None });
    }
    Some((table, cmp))
}

/// A BC row's label: the session that collected its data.
fn bc_label(c: &crate::config::BcSession, sessions: &[crate::config::BcSession]) -> String {
    match c.count_matched.and_then(|k| sessions.get(k)) {
        Some(t) => format!("{}, {}, count-matched to {} x{}", c.method, robots_label(c.robots), t.method, t.robots),
        None => format!("{}, {}, {} min", c.method, robots_label(c.robots), c.minutes),
    }
}

fn bc(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let b = config.studies.bc.as_ref()?;
    let mut rows = vec![];
    // Per row: each operator's success rate (the mean over training seeds) and demonstrations.
    let mut success: Vec<BTreeMap<usize, f64>> = vec![];
    for (i, c) in b.sessions.iter().enumerate() {
        let label = bc_label(c, &b.sessions);
        let mut by_operator: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
        let mut demos: BTreeMap<usize, f64> = BTreeMap::new();
        let mut minutes: BTreeMap<usize, f64> = BTreeMap::new();
        for r in results {
            match (&r.job.work, &r.bc, &r.metrics) {
                (Work::Bc(j), Some(o), _) if j.row == i => by_operator.entry(j.operator).or_default().push(100.0 * o.success_rate),
                (Work::Session(s), _, Some(m)) if r.job.study == StudyKind::Bc && r.job.id.starts_with(&format!("bc/session{i}-")) => {
                    demos.insert(s.operator, m.demonstrations as f64);
                    minutes.insert(s.operator, m.session_seconds / 60.0);
                }
                _ => {}
            }
        }
        let per_operator: BTreeMap<usize, f64> = by_operator.iter().map(|(op, v)| (*op, summarize(v).mean)).collect();
        let paper = paper::bc_row(c.method, c.robots, c.minutes, c.count_matched.is_some());
        let versus = (i > 0).then(|| (bc_label(&b.sessions[0], &b.sessions), success[0].clone()));
        rows.push(row(&label, "success rate [%]", &per_operator, paper.map(|p| p.1), versus.as_ref().map(|(l, v)| (l.as_str(), v))));
        rows.push(row(&label, "trajectories collected", &demos, paper.map(|p| PaperValue { mean: p.0 as f64, std: None }), None));
        rows.push(row(&label, "collection time [min]", &minutes, None, None));
        success.push(per_operator);
    }
    let operators = success.iter().map(BTreeMap::len).max().unwrap_or(0);
    let table = Table {
        name: "bc".into(),
        title: "Behavioural cloning on collected data".into(),
        group_header: "data".into(),
        note: format!(
            "a Gaussian MLP policy (the flat policy's network, one member; the paper does not name its BC model) trained {} epochs over the session's successful episodes only, {} training seeds per session; success over {} rollouts from scenes no session used, each capped at {}x the mean length of the policy's demonstrations; mean ± std over {operators} simulated operators, one session per operator and row, each operator's success the mean over its seeds; p: Wilcoxon signed-rank test against the first row, paired by operator",
            b.epochs,
            b.seeds,
            b.rollouts,
            crate::study::bc::ROLLOUT_CAP_LENGTHS
        ),
        rows,
    };
    let mut cmp = vec![];
    // The paper's point: 4 robots with PATO in 4 minutes train a better policy than 1 robot in
    // the same time.
    let small = b.sessions.iter().position(|s| s.method == Method::Unassisted && s.robots == 1 && s.count_matched.is_none());
    let fleet = b.sessions.iter().position(|s| s.method == Method::Pato && s.robots > 1);
    if let (Some(small), Some(fleet)) = (small, fleet) {
        let (cs, cf) = (&b.sessions[small], &b.sessions[fleet]);
        let (ls, lf) = (bc_label(cs, &b.sessions), bc_label(cf, &b.sessions));
        let (ps, pf) = (paper::bc_row(cs.method, cs.robots, cs.minutes, false).map(|p| p.1), paper::bc_row(cf.method, cf.robots, cf.minutes, false).map(|p| p.1));
        cmp.extend(numeric_claim(format!("{}: BC success on collected data [%]", config.env_name()), (&lf, &success[fleet], pf), (&ls, &success[small], ps)));
    }
    Some((table, cmp))
}

fn fmt_value(v: f64) -> String {
    if !v.is_finite() {
        "–".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn fmt_p(p: f64) -> String {
    if p < 0.001 { "p < 0.001".into() } else { format!("p = {p:.3}") }
}

impl Table {
    pub fn markdown(&self) -> String {
        let mut s = format!("### {}\n\n{}.\n\n| {} | method | ours (mean ± std) | 95 % interval | n | paper | paired test |\n| --- | --- | --- | --- | --- | --- | --- |\n", self.title, self.note, self.group_header);
        for r in &self.rows {
            let ours = if r.ours.n == 0 { "–".to_string() } else { format!("{} ± {}", fmt_value(r.ours.mean), fmt_value(r.ours.std)) };
            let interval = if r.ours.n == 0 { "–".to_string() } else { format!("[{}, {}]", fmt_value(r.ours.ci_low), fmt_value(r.ours.ci_high)) };
            let test = match (&r.versus, r.p_value, r.pairs) {
                (Some(v), Some(p), Some(n)) => format!("vs {v}: {} (n = {n})", fmt_p(p)),
                _ => String::new(),
            };
            s.push_str(&format!("| {} | {} | {} | {} | {} | {} | {} |\n", r.group, r.method, ours, interval, r.ours.n, r.paper.as_deref().unwrap_or(""), test));
        }
        s
    }

    fn frame(&self) -> PolarsResult<DataFrame> {
        let n = self.rows.len();
        let text = |f: &dyn Fn(&Row) -> Option<String>| self.rows.iter().map(f).collect::<Vec<Option<String>>>();
        let num = |f: &dyn Fn(&Row) -> Option<f64>| self.rows.iter().map(f).collect::<Vec<Option<f64>>>();
        DataFrame::new(
            n,
            vec![
                Column::new(self.group_header.as_str().into(), text(&|r| Some(r.group.clone()))),
                Column::new("method".into(), text(&|r| Some(r.method.clone()))),
                Column::new("mean".into(), num(&|r| Some(r.ours.mean).filter(|v| v.is_finite()))),
                Column::new("std".into(), num(&|r| Some(r.ours.std).filter(|v| v.is_finite()))),
                Column::new("ci95_low".into(), num(&|r| Some(r.ours.ci_low).filter(|v| v.is_finite()))),
                Column::new("ci95_high".into(), num(&|r| Some(r.ours.ci_high).filter(|v| v.is_finite()))),
                Column::new("n".into(), self.rows.iter().map(|r| r.ours.n as u32).collect::<Vec<_>>()),
                Column::new("paper".into(), text(&|r| r.paper.clone())),
                Column::new("paper_mean".into(), num(&|r| r.paper_mean)),
                Column::new("versus".into(), text(&|r| r.versus.clone())),
                Column::new("wilcoxon_p".into(), num(&|r| r.p_value)),
                Column::new("pairs".into(), self.rows.iter().map(|r| r.pairs.map(|p| p as u32)).collect::<Vec<_>>()),
            ],
        )
    }

    /// Writes `<dir>/<name>.md` and `<dir>/<name>.csv`.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>, Error> {
        let md = dir.join(format!("{}.md", self.name));
        write_atomic(&md, self.markdown().as_bytes())?;
        let csv = dir.join(format!("{}.csv", self.name));
        let mut df = self.frame().map_err(|e| RunError::Io { path: csv.clone(), message: e.to_string() })?;
        let mut bytes = vec![];
        CsvWriter::new(&mut bytes).finish(&mut df).map_err(|e| RunError::Io { path: csv.clone(), message: e.to_string() })?;
        write_atomic(&csv, &bytes)?;
        Ok(vec![md, csv])
    }

    fn mean_std(&self, group: &str, method: &str) -> Option<(f64, f64)> {
        self.rows.iter().find(|r| r.group == group && r.method == method).filter(|r| r.ours.n > 0 && r.ours.mean.is_finite()).map(|r| (r.ours.mean, if r.ours.std.is_finite() { r.ours.std } else { 0.0 }))
    }

    fn paper_of(&self, group: &str, method: &str) -> Option<(f64, f64)> {
        self.rows.iter().find(|r| r.group == group && r.method == method).and_then(|r| r.paper_mean.map(|m| (m, 0.0)))
    }

    fn groups(&self) -> Vec<String> {
        let mut g: Vec<String> = vec![];
        for r in &self.rows {
            if !g.contains(&r.group) {
                g.push(r.group.clone());
            }
        }
        g
    }

    fn methods(&self) -> Vec<String> {
        let mut m: Vec<String> = vec![];
        for r in &self.rows {
            if !m.contains(&r.method) {
                m.push(r.method.clone());
            }
        }
        m
    }
}

/// A chart of one measure across methods: ours and, where it has one, the paper's.
fn per_method(table: &Table, group: &str, title: &str, y: &str, path: &Path) -> Result<(), Error> {
    let methods = table.methods();
    let mut chart = BarChart::new(title, "method", y, methods.clone()).floor(0.0).series("ours (mean ± std)", methods.iter().map(|m| table.mean_std(group, m)).collect());
    let paper: Vec<Option<(f64, f64)>> = methods.iter().map(|m| table.paper_of(group, m)).collect();
    if paper.iter().any(Option::is_some) {
        chart = chart.series("paper", paper);
    }
    chart.draw(path)?;
    Ok(())
}

fn plots(config: &ExperimentConfig, table: &Table, dir: &Path) -> Result<Vec<PathBuf>, Error> {
    let mut files = vec![];
    let mut push = |name: &str| {
        let p = dir.join(name);
        files.push(p.clone());
        p
    };
    match table.name.as_str() {
        "user_study" => {
            per_method(table, "side tasks per demonstration", "User study: side tasks completed per demonstration", "side tasks per demonstration", &push("user_study_side_tasks.png"))?;
            per_method(table, "time per demonstration [s]", "User study: time per demonstration", "seconds per demonstration (simulated)", &push("user_study_time.png"))?;
            per_method(table, "human input per demonstration [s]", "User study: operator driving time per demonstration", "seconds per demonstration (simulated)", &push("user_study_human_input.png"))?;
            let methods = table.methods();
            let reasons: Vec<String> = table.groups().into_iter().filter(|g| g.starts_with("requests: ")).collect();
            let mut chart = BarChart::new("User study: requests for input per session, by reason", "method", "requests per session", methods.clone()).floor(0.0);
            for g in &reasons {
                chart = chart.series(g.trim_start_matches("requests: "), methods.iter().map(|m| table.mean_std(g, m)).collect());
            }
            chart.draw(&push("user_study_requests.png"))?;
        }
        "fleet_scaling" => {
            let minutes = config.studies.fleet_scaling.as_ref().map_or(0.0, |f| f.minutes);
            let groups = table.groups();
            let mut chart = BarChart::new(format!("Demonstrations collected in {minutes} minutes by one operator"), "fleet size", "demonstrations", groups.clone()).floor(0.0);
            for m in table.methods() {
                chart = chart.series(m.clone(), groups.iter().map(|g| table.mean_std(g, &m)).collect());
            }
            chart.draw(&push("fleet_scaling.png"))?;
        }
        "ablations" => {
            per_method(table, "demonstrations", "Ablations: demonstrations collected", "demonstrations", &push("ablations_demos.png"))?;
            per_method(table, "steps to completion", "Ablations: control steps to complete a demonstration", "steps", &push("ablations_steps.png"))?;
        }
        "sensitivity" => {
            let Some(f) = config.studies.fleet_scaling.as_ref() else { return Ok(files) };
            let r = *f.robots.iter().max().unwrap_or(&1);
            let suffix = format!(", {}", robots_label(r));
            let groups: Vec<String> = table.groups().into_iter().filter(|g| g.ends_with(&suffix)).collect();
            let labels: Vec<String> = groups.iter().map(|g| g.trim_end_matches(&suffix).replace("_seconds", "")).collect();
            let mut chart = BarChart::new(format!("Operator sensitivity: demonstrations with {}", robots_label(r)), "operator variant", "demonstrations", labels).floor(0.0);
            for m in table.methods() {
                chart = chart.series(m.clone(), groups.iter().map(|g| table.mean_std(g, &m)).collect());
            }
            chart.draw(&push("sensitivity.png"))?;
        }
        "bc" => {
            let groups: Vec<String> = table.groups();
            let chart = BarChart::new("BC success rate on collected data", "collected data", "success rate [%]", groups.clone()).floor(0.0)
                .series("ours (mean ± std over operators)", groups.iter().map(|g| table.mean_std(g, "success rate [%]")).collect())
                .series("paper", groups.iter().map(|g| table.paper_of(g, "success rate [%]")).collect());
            chart.draw(&push("bc.png"))?;
        }
        _ => {}
    }
    Ok(files)
}

/// Merges the results found under `dirs` (default: the config's results folder) into the
/// config's reports folder. Reports are committed beside the code that made them, so unless
/// `allow_dirty`, results of uncommitted code (or a report written by it) are refused before
/// anything is written.
pub fn write_report(config: &ExperimentConfig, dirs: &[PathBuf], allow_dirty: bool) -> Result<ReportOutput, Error> {
    let fps = Fingerprints::of(config)?;
    let fp = fps.models.clone();
    let root = results_root(config);
    if let Some(missing) = dirs.iter().find(|d| !d.is_dir()) {
        return Err(Error::Run(RunError::NoResultsFolder(missing.clone())));
    }
    let dirs: Vec<PathBuf> = if dirs.is_empty() { vec![root.clone()] } else { dirs.to_vec() };
    let planned: Vec<Job> = plan(config);
    // Everything the report reads is read before anything is written, so a damaged file stops
    // it with the earlier report untouched.
    let found = load_results(&dirs, &fps, &planned)?;
    let mut timing = BTreeMap::new();
    // The config's own results folder first: its timing wins.
    for d in std::iter::once(&root).chain(&dirs) {
        for (k, v) in read_timing(d)? {
            if v.is_full_run() {
                timing.entry(k).or_insert(v);
            }
        }
    }
    let run_files = RunFiles::read(config)?;
    let (mut used, mut stale, mut missing) = (vec![], 0, vec![]);
    for job in &planned {
        match found.get(&job.id) {
            Some(r) if r.is_current(job, fps.for_job(job)) => used.push(r),
            Some(_) => {
                stale += 1;
                missing.push(job.id.clone());
            }
            None => missing.push(job.id.clone()),
        }
    }
    let dir = config.reports_dir();
    let mut versions: Vec<String> = used.iter().map(|r| r.code_version.clone()).chain(std::iter::once(super::sweep::code_version(config))).collect();
    versions.sort();
    versions.dedup();
    let dirty: Vec<&String> = versions.iter().filter(|v| super::sweep::is_dirty(v)).collect();
    if !allow_dirty && !dirty.is_empty() {
        return Err(Error::DirtyCode { report: dir, versions: dirty.iter().map(|v| v.as_str()).collect::<Vec<_>>().join(", ") });
    }
    std::fs::create_dir_all(&dir).map_err(|e| RunError::Io { path: dir.clone(), message: e.to_string() })?;
    let mut tables = vec![];
    let mut comparisons = vec![];
    let no_claims = |t: Table| (t, vec![]);
    let studies = [
        super::operator_calibration::table(config, &used),
        user_study(config, &used),
        user_study_by_seed(config, &used).map(no_claims),
        fleet_scaling(config, &used),
        fleet_scaling_by_seed(config, &used).map(no_claims),
        ablations(config, &used),
        ablations_by_seed(config, &used).map(no_claims),
        sensitivity(config, &used),
        bc(config, &used),
    ];
    for (table, cmp) in studies.into_iter().flatten() {
        tables.push(table);
        comparisons.extend(cmp);
    }
    let mut files = vec![];
    for t in &tables {
        files.extend(t.write(&dir)?);
        files.extend(plots(config, t, &dir)?);
    }
    files.extend(super::operator_calibration::plot(config, &used, &dir)?);
    let summary = ReportSummary {
        experiment: config.name.clone(),
        config_file: config.source.display().to_string(),
        code_versions: versions,
        inputs_fingerprint: fp,
        jobs: JobsFound { planned: planned.len(), found: used.len(), stale, missing },
        timing,
        job_seconds: job_seconds(&used),
        tables,
        comparisons,
        config: serde_json::to_value(config).expect("config serialises"),
    };
    let json = dir.join("summary.json");
    write_atomic(&json, serde_json::to_string_pretty(&summary).expect("serialises").as_bytes())?;
    files.push(json);
    let readme = dir.join("README.md");
    write_atomic(&readme, experiment_readme(config, &summary, &files, run_files).as_bytes())?;
    files.push(readme);
    Ok(ReportOutput { dir, files, summary })
}

/// How "same direction" is decided, as every report states it.
pub const VERDICT_RULE: &str = "Same direction: the paired two-sided Wilcoxon signed-rank test (paired by operator) on the two measurements the paper compares; p < 0.05 with the mean difference the paper's way is \"yes\", p < 0.05 the other way is \"no\", p >= 0.05 is \"not resolved\". Ours: mean [95 % bootstrap interval].";

/// The comparisons as a Markdown table.
fn comparison_table(comparisons: &[Comparison]) -> String {
    let mut s = "| result | paper | ours | paired test | same direction |\n| --- | --- | --- | --- | --- |\n".to_string();
    for c in comparisons {
        s.push_str(&format!("| {} | {} | {} | {} | {} |\n", c.result, c.paper, c.ours, c.evidence(), c.verdict_text()));
    }
    s
}

/// The command that makes a config's reports, as the README shows it.
fn command(config: &ExperimentConfig) -> String {
    let name = config.source.file_name().map_or_else(|| config.source.display().to_string(), |n| format!("experiments/{}", n.to_string_lossy()));
    format!("cargo run -p pato-train -- {name}")
}

/// How the operators nest in the models' training seeds, for a table's note.
fn seeds_note(config: &ExperimentConfig) -> String {
    match config.train.seeds {
        1 => String::new(),
        n => format!(", nested in {n} training seeds of the models (each operator meets one seed's models with every method, so a pair is the same person on the same models)"),
    }
}

fn job_seconds(used: &[&JobResult]) -> BTreeMap<StudyKind, (usize, f64)> {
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
fn timing_line(summary: &ReportSummary) -> String {
    study_times(&summary.timing, &summary.job_seconds)
}

fn study_times(timing: &BTreeMap<StudyKind, StudyTiming>, job_seconds: &BTreeMap<StudyKind, (usize, f64)>) -> String {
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
struct RunFiles {
    evaluation: Option<crate::evaluate::Evaluation>,
    /// Of the other training seeds, by seed.
    seed_evaluations: Vec<(u64, crate::evaluate::Evaluation)>,
    thresholds: Option<(crate::assist::Thresholds, Vec<crate::assist::CalibrationTrajectory>)>,
    methods: Option<String>,
}

impl RunFiles {
    fn read(config: &ExperimentConfig) -> Result<Self, Error> {
        let run = RunFolder::new(config.run_dir());
        let mut seed_evaluations = vec![];
        for seed in config.training_seeds().into_iter().skip(1) {
            if let Some(e) = crate::evaluate::Evaluation::read(&RunFolder::new(config.for_training_seed(seed).run_dir()))? {
                seed_evaluations.push((seed, e));
            }
        }
        Ok(Self {
            evaluation: crate::evaluate::Evaluation::read(&run)?,
            seed_evaluations,
            thresholds: crate::assist::Thresholds::load_method_if_calibrated(config, Method::Pato)?.zip(crate::assist::read_calibration_signals(&run)?),
            methods: super::methods_table::markdown(config)?,
        })
    }
}

fn experiment_readme(config: &ExperimentConfig, summary: &ReportSummary, files: &[PathBuf], run_files: RunFiles) -> String {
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
        let from = |source: &str| if source == "calibrated" { format!("calibrated ({} rule)", th.rule) } else { format!("{source} (overrides the calibrated value)") };
        s.push_str(&format!("| omega, task uncertainty (m^2) | {:.3e} | {} | {} |\n", th.omega, from(&th.omega_source), th.calibrated_omega.describe("should-ask steps")));
        s.push_str(&format!("| gamma, policy uncertainty ((m/step)^2) | {:.3e} | {} | {} |\n", th.gamma, from(&th.gamma_source), th.calibrated_gamma.describe(crate::assist::gamma_positives(config.gate.unseen_per_segment))));
        s.push_str(&format!("\nWith these thresholds, on the held-out episodes the whole gate {held_out}.\n"));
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

/// Rewrites this experiment's block of `reports/README.md` (between its markers), leaving the
/// rest of the page, written by people, as it is.
pub fn update_index(config: &ExperimentConfig, summary: &ReportSummary) -> Result<PathBuf, Error> {
    let dir = config.reports_dir();
    let index = dir.parent().map_or_else(|| PathBuf::from("README.md"), |p| p.join("README.md"));
    let (begin, end) = (format!("<!-- {}: begin (written by pato-train report) -->", config.name), format!("<!-- {}: end -->", config.name));
    let mut block = format!("{begin}\n### {}\n\nCommand: `{}`. Study wall times: {}.\n\n{}", config.name, command(config), timing_line(summary), comparison_table(&summary.comparisons));
    block.push_str(&format!("\nAll tables and plots: [{0}/README.md]({0}/README.md).\n{end}", config.name));
    let old = std::fs::read_to_string(&index).unwrap_or_else(|_| "# Reports\n\n".into());
    let new = match (old.find(&begin), old.find(&end)) {
        (Some(a), Some(b)) if b > a => format!("{}{}{}", &old[..a], block, &old[b + end.len()..]),
        _ => format!("{}\n{}\n", old.trim_end(), block),
    };
    write_atomic(&index, new.as_bytes())?;
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_study_reused_from_earlier_sweeps_shows_its_jobs_run_times_not_a_wall_time_of_zero() {
        let full = StudyTiming { jobs: 4, reused: 0, ran: 4, failed: 0, wall_seconds: 120.0 };
        let timing = BTreeMap::from([(StudyKind::FleetScaling, full.clone()), (StudyKind::Bc, StudyTiming { jobs: 6, ..full.clone() })]);
        let jobs = BTreeMap::from([(StudyKind::FleetScaling, (4, 200.0)), (StudyKind::Bc, (3, 90.0))]);
        let line = study_times(&timing, &jobs);
        assert!(line.contains("fleet_scaling 2.0 min (4 jobs)"), "{line}");
        // BC's timed run had another job count (the config changed since): not this study's.
        assert!(line.contains("bc: no sweep ran all 3 jobs, whose own run times sum to 1.5 min"), "{line}");
        assert!(line.ends_with("2.0 min in all for the studies timed whole"), "{line}");
        let none = study_times(&BTreeMap::new(), &BTreeMap::from([(StudyKind::Bc, (3, 90.0))]));
        assert!(none.ends_with("sum to 1.5 min (none timed whole)"), "{none}");
        let whole = study_times(&timing, &BTreeMap::from([(StudyKind::FleetScaling, (4, 200.0))]));
        assert!(whole.ends_with("— 2.0 min in all"), "{whole}");
        assert!(!StudyTiming { reused: 1, ran: 3, ..full.clone() }.is_full_run() && !StudyTiming { failed: 1, ran: 3, ..full.clone() }.is_full_run() && full.is_full_run());
    }
}
