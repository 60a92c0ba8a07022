//! The jobs of a sweep: every (study, variant, method, fleet size, operator, seed) cell of the
//! config's `[studies]`, each with a stable id that names its result file.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::config::{ExperimentConfig, Method, OperatorConfig};
use crate::seeds::{self, Stream};

/// The paper's studies, in the order a sweep runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StudyKind {
    OperatorCalibration,
    UserStudy,
    RecorderPace,
    TimeScale,
    FleetScaling,
    Ablations,
    Sensitivity,
    Bc,
    Continual,
}

impl StudyKind {
    pub const ALL: [StudyKind; 9] = [StudyKind::OperatorCalibration, StudyKind::UserStudy, StudyKind::RecorderPace, StudyKind::TimeScale, StudyKind::FleetScaling, StudyKind::Ablations, StudyKind::Sensitivity, StudyKind::Bc, StudyKind::Continual];

    /// The study whose sessions run on `variant`'s models.
    pub fn of_variant(variant: crate::config::StudyVariant) -> Self {
        match variant {
            crate::config::StudyVariant::RecorderPace(_) => StudyKind::RecorderPace,
            crate::config::StudyVariant::TimeScale(_) => StudyKind::TimeScale,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            StudyKind::OperatorCalibration => "operator_calibration",
            StudyKind::UserStudy => "user_study",
            StudyKind::RecorderPace => "recorder_pace",
            StudyKind::TimeScale => "time_scale",
            StudyKind::FleetScaling => "fleet_scaling",
            StudyKind::Ablations => "ablations",
            StudyKind::Sensitivity => "sensitivity",
            StudyKind::Bc => "bc",
            StudyKind::Continual => "continual",
        }
    }
}

impl std::fmt::Display for StudyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One operator constant scaled for a sensitivity variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scale {
    pub constant: String,
    pub factor: f64,
}

impl Scale {
    /// How the variant is named in ids and tables, e.g. `reaction_seconds-x0.5`.
    pub fn label(&self) -> String {
        format!("{}-x{}", self.constant, self.factor)
    }
}

/// One collection session with the simulated operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionJob {
    pub method: Method,
    pub robots: usize,
    /// Session length (the cap, when `tasks` is set), simulated minutes.
    pub minutes: f64,
    pub operator: usize,
    /// The tasks to collect, each retried until it succeeds, after which the session ends;
    /// empty: cycle through `fleet.intended_tasks` for `minutes`.
    pub tasks: Vec<String>,
    /// Position of `method` in this operator's (counterbalanced) order of methods.
    pub order: usize,
    pub scale: Option<Scale>,
    /// Keep the recorded dataset (a BC job trains on it).
    pub keep_dataset: bool,
    /// The median teleoperation speed, in place of `[operator] teleop_speed` (the operator
    /// calibration's grid); the operator's own speed is drawn around it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teleop_speed: Option<f64>,
    /// Collect until as many demonstrations as this session job (of the same operator) has;
    /// `minutes` caps it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count_matched_to: Option<String>,
    /// The training seed whose models the session runs (`train.seeds` > 1); none: the first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_seed: Option<u64>,
    /// The unscored practice session before it (`fleet.practice_minutes` and `practice_tasks`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub practice_minutes: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub practice_tasks: Vec<String>,
    /// The experiment's variant whose models the session runs (`[studies.recorder_pace]`,
    /// `[studies.time_scale]`), in place of the experiment's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<crate::config::StudyVariant>,
}

/// A behavioural-cloning policy trained on one session's demonstrations, then evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BcJob {
    /// The id of the session job whose dataset it trains on.
    pub session: String,
    /// The row of `[studies.bc] sessions` the session belongs to.
    pub row: usize,
    pub operator: usize,
    pub seed: u64,
}

/// One continual collection of the continual study: `[continual]`'s rounds for one arm, with
/// one training seed's operators sharing the assistant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContinualJob {
    pub arm: crate::config::ContinualArm,
    /// The training seed whose models it starts from (`train.seeds` > 1); none: the first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_seed: Option<u64>,
    /// The studies' index of its first operator, and how many there are.
    pub first_operator: usize,
    pub operators: usize,
    pub rounds: usize,
    /// The hysteresis arm's `gate.hysteresis`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hysteresis: Option<f32>,
    /// Each assisted session's practice, as the experiment's other studies give it: rounds of
    /// fixed minutes practise `studies.practice_minutes` first (`fleet.practice_minutes`),
    /// rounds of each operator's tasks the user study's `practice_tasks` of their draw
    /// (`[continual] practice_tasks`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub practice_minutes: Option<f64>,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub practice_tasks: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Work {
    Session(SessionJob),
    Bc(BcJob),
    Continual(ContinualJob),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Unique within the sweep; the result file is `<results>/<id>.json`.
    pub id: String,
    pub study: StudyKind,
    /// Jobs of a phase read what earlier phases wrote: 1 sessions, 2 sessions count-matched to
    /// a phase-1 session, 3 BC trainings on collected sessions.
    pub phase: u8,
    pub work: Work,
}

impl Job {
    pub fn session(&self) -> Option<&SessionJob> {
        match &self.work {
            Work::Session(s) => Some(s),
            Work::Bc(_) | Work::Continual(_) => None,
        }
    }

    /// The training seed whose models the job runs.
    pub fn training_seed(&self, config: &ExperimentConfig) -> u64 {
        let seed = match &self.work {
            Work::Session(s) => s.training_seed,
            Work::Continual(c) => c.training_seed,
            Work::Bc(_) => None,
        };
        seed.unwrap_or(config.train.seed)
    }
}

/// The seed of operator `k`'s sessions: the same across methods and fleet sizes, so their
/// results pair up for a paired test.
pub fn operator_seed(operator: usize) -> u64 {
    seeds::derive(Stream::OperatorSessions { operator })
}

/// How much simulated operators differ from one another, in log space around the `[operator]`
/// medians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorSpread {
    /// Reaction, switch and side-task times.
    pub times: f64,
    /// Teleoperation speed and noise.
    pub skill: f64,
}

impl OperatorSpread {
    pub fn of(config: &ExperimentConfig) -> Self {
        Self { times: config.studies.operator_spread, skill: config.studies.skill_spread }
    }
}

/// Operator `k` of a study: the `[operator]` medians with this person's own reaction, switch
/// and side-task times, teleoperation speed and noise (log-normal around them), then `scale`.
/// A speed drawn above the scripted expert's is capped at it: the operator drives through it.
pub fn operator_config(base: &OperatorConfig, operator: usize, spread: OperatorSpread, scale: Option<&Scale>) -> OperatorConfig {
    let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::OperatorTraits { operator }));
    let mut draw = |spread: f64| {
        let z: f64 = StandardNormal.sample(&mut rng);
        (spread * z).exp()
    };
    let mut o = base.clone();
    o.reaction_seconds *= draw(spread.times);
    o.switch_seconds *= draw(spread.times);
    o.side_task_seconds *= draw(spread.times);
    // Drawn after the times, so that adding them left every operator's times as they were.
    o.teleop_speed = (o.teleop_speed * draw(spread.skill) as f32).min(1.0);
    o.teleop_noise *= draw(spread.skill) as f32;
    match scale {
        Some(s) => o.scaled(&s.constant, s.factor).expect("validated constant"),
        None => o,
    }
}

/// The user study's tasks for operator `k`: `n` distinct ones drawn from `tasks`.
pub(crate) fn user_tasks(tasks: &[String], n: usize, operator: usize) -> Vec<String> {
    let mut rng = StdRng::seed_from_u64(seeds::derive(Stream::UserStudyTasks { operator }));
    let mut pool = tasks.to_vec();
    pool.shuffle(&mut rng);
    pool.truncate(n);
    pool
}

/// Operator `operator`'s `scored` tasks and `practice` tasks, as the user study draws them. The
/// practice tasks follow the scored ones in the same draw, so the scored tasks are those of a
/// study without practice; with too few tasks left, any are practised.
pub(crate) fn user_study_draw(tasks: &[String], scored: usize, practice: usize, operator: usize) -> (Vec<String>, Vec<String>) {
    let drawn = user_tasks(tasks, scored + practice, operator);
    let mut practised: Vec<String> = drawn.iter().skip(scored).cloned().collect();
    if practised.len() < practice {
        practised.extend(user_tasks(tasks, practice - practised.len(), operator + 1_000));
    }
    (drawn.into_iter().take(scored).collect(), practised)
}

/// Every ordering of `methods` in a fixed sequence, so operator k takes ordering k mod m!: the
/// counterbalanced design of the paper's study.
fn orders(methods: &[Method]) -> Vec<Vec<Method>> {
    if methods.len() <= 1 {
        return vec![methods.to_vec()];
    }
    let mut out = vec![];
    for (i, &first) in methods.iter().enumerate() {
        let rest: Vec<Method> = methods.iter().enumerate().filter(|&(j, _)| j != i).map(|(_, &m)| m).collect();
        for mut tail in orders(&rest) {
            tail.insert(0, first);
            out.push(tail);
        }
    }
    out
}

/// The fleet sizes the sensitivity study reruns: the smallest and the largest, the two the
/// fleet-scaling claims compare.
pub fn sensitivity_fleets(f: &crate::config::FleetScalingConfig) -> Vec<usize> {
    let mut ends: Vec<usize> = f.robots.iter().min().into_iter().chain(f.robots.iter().max()).copied().collect();
    ends.dedup();
    ends
}

/// Every job of the config's studies, in run order.
pub fn plan(config: &ExperimentConfig) -> Vec<Job> {
    let s = &config.studies;
    let mut jobs = vec![];
    let session = |study: StudyKind, id: String, job: SessionJob| Job { id: format!("{study}/{id}"), study, phase: 1, work: Work::Session(job) };
    if let Some(c) = &s.operator_calibration {
        // As the main study runs unassisted sessions: the user study's tasks (as many, drawn
        // the same way), else one robot for the fleet-scaling study's minutes.
        for &speed in &c.speeds {
            for op in 0..c.operators {
                let job = match (&s.user_study, &s.fleet_scaling) {
                    (Some(u), _) => SessionJob { method: Method::Unassisted, robots: 1, minutes: u.max_minutes, operator: op, tasks: user_tasks(&config.fleet.intended_tasks, u.tasks_per_operator, op), order: 0, scale: None, keep_dataset: false, teleop_speed: Some(speed), count_matched_to: None, training_seed: None, practice_minutes: None, practice_tasks: vec![], variant: None },
                    (None, Some(f)) => SessionJob { method: Method::Unassisted, robots: 1, minutes: f.minutes, operator: op, tasks: vec![], order: 0, scale: None, keep_dataset: false, teleop_speed: Some(speed), count_matched_to: None, training_seed: None, practice_minutes: None, practice_tasks: vec![], variant: None },
                    (None, None) => continue,
                };
                jobs.push(session(StudyKind::OperatorCalibration, format!("speed{speed}-op{op:02}"), job));
            }
        }
    }
    // Operators nested in training seeds: with several seeds, each seed's models meet their own
    // `operators` people (operator k of seed i is operator i * operators + k, its own person),
    // so that a pair of methods is always the same person on the same models.
    let seeds = config.training_seeds();
    let nested = |operators: usize| -> Vec<(Option<u64>, usize)> {
        if seeds.len() <= 1 {
            (0..operators).map(|op| (None, op)).collect()
        } else {
            seeds.iter().enumerate().flat_map(|(i, &seed)| (0..operators).map(move |op| (Some(seed), i * operators + op))).collect()
        }
    };
    let seed_prefix = |seed: Option<u64>| seed.map_or(String::new(), |s| format!("seed{s}/"));
    if let Some(u) = &s.user_study {
        let orders = orders(&u.methods);
        for (training_seed, op) in nested(u.operators) {
            let (tasks, practice) = user_study_draw(&config.fleet.intended_tasks, u.tasks_per_operator, u.practice_tasks, op);
            for (order, &method) in orders[op % orders.len()].iter().enumerate() {
                let (practice_minutes, practice_tasks) = if method == Method::Unassisted || practice.is_empty() { (None, vec![]) } else { (Some(u.max_minutes), practice.clone()) };
                let job = SessionJob { method, robots: 1, minutes: u.max_minutes, operator: op, tasks: tasks.clone(), order, scale: None, keep_dataset: false, teleop_speed: None, count_matched_to: None, training_seed, practice_minutes, practice_tasks, variant: None };
                jobs.push(session(StudyKind::UserStudy, format!("{}op{op:02}-{method}", seed_prefix(training_seed)), job));
            }
        }
    }
    // The user study's assisted sessions of the first training seed's operators, on the models of
    // each variant (another recorder pace, another time scale); its unassisted sessions pair
    // with them as they are.
    if s.user_study.is_some() {
        let first = seeds.first().copied();
        let sessions: Vec<SessionJob> = jobs.iter().filter(|j| j.study == StudyKind::UserStudy).filter_map(Job::session).filter(|s| s.method != Method::Unassisted && (s.training_seed.is_none() || s.training_seed == first)).cloned().collect();
        for (variant, _) in config.study_variants() {
            let study = StudyKind::of_variant(variant);
            for s in &sessions {
                let job = SessionJob { variant: Some(variant), training_seed: None, ..s.clone() };
                jobs.push(session(study, format!("{}/op{:02}-{}", variant.label(), s.operator, s.method), job));
            }
        }
    }
    let fleet_cells = |study: StudyKind, operators: &[(Option<u64>, usize)], robots: &[usize], methods: &[Method], minutes: f64, scale: Option<Scale>, jobs: &mut Vec<Job>| {
        let prefix = scale.as_ref().map_or(String::new(), |s| format!("{}/", s.label()));
        for &r in robots {
            for &method in methods {
                for &(training_seed, op) in operators {
                    let practice_minutes = s.practice_minutes.filter(|_| method != Method::Unassisted);
                    let job = SessionJob { method, robots: r, minutes, operator: op, tasks: vec![], order: 0, scale: scale.clone(), keep_dataset: false, teleop_speed: None, count_matched_to: None, training_seed, practice_minutes, practice_tasks: vec![], variant: None };
                    jobs.push(session(study, format!("{prefix}{}r{r}-{method}-op{op:02}", seed_prefix(training_seed)), job));
                }
            }
        }
    };
    if let Some(f) = &s.fleet_scaling {
        fleet_cells(StudyKind::FleetScaling, &nested(f.operators), &f.robots, &f.methods, f.minutes, None, &mut jobs);
    }
    if let Some(a) = &s.ablations {
        fleet_cells(StudyKind::Ablations, &nested(a.operators), &[a.robots], &a.methods, a.minutes, None, &mut jobs);
    }
    // The sensitivity study and BC stay on the first seed: they ask how results move with one
    // constant or one dataset, which the first seed's models answer at a third of the cost.
    if let (Some(v), Some(f)) = (&s.sensitivity, &s.fleet_scaling) {
        let ends = sensitivity_fleets(f);
        let operators: Vec<(Option<u64>, usize)> = (0..v.operators.unwrap_or(f.operators)).map(|op| (None, op)).collect();
        for constant in &v.constants {
            for &factor in &v.factors {
                let scale = Scale { constant: constant.clone(), factor };
                fleet_cells(StudyKind::Sensitivity, &operators, &ends, &f.methods, f.minutes, Some(scale), &mut jobs);
            }
        }
    }
    if let Some(b) = &s.bc {
        let operators = b.operators.or(s.fleet_scaling.as_ref().map(|f| f.operators)).unwrap_or(1);
        let source = |row: usize, op: usize| {
            let c = &b.sessions[row];
            let matched = c.count_matched.map_or(String::new(), |k| format!("-matched{k}"));
            format!("bc/session{row}-{}-r{}{matched}-op{op:02}", c.method, c.robots)
        };
        for (row, c) in b.sessions.iter().enumerate() {
            for op in 0..operators {
                let count_matched_to = c.count_matched.map(|k| source(k, op));
                let phase = if count_matched_to.is_some() { 2 } else { 1 };
                let practice_minutes = s.practice_minutes.filter(|_| c.method != Method::Unassisted);
                let job = SessionJob { method: c.method, robots: c.robots, minutes: c.minutes, operator: op, tasks: vec![], order: 0, scale: None, keep_dataset: true, teleop_speed: None, count_matched_to, training_seed: None, practice_minutes, practice_tasks: vec![], variant: None };
                let id = source(row, op);
                jobs.push(Job { id: id.clone(), study: StudyKind::Bc, phase, work: Work::Session(job) });
                for seed in 0..b.seeds as u64 {
                    let work = Work::Bc(BcJob { session: id.clone(), row, operator: op, seed });
                    jobs.push(Job { id: format!("{id}-bc-seed{seed}"), study: StudyKind::Bc, phase: 3, work });
                }
            }
        }
    }
    if let (Some(k), Some(c)) = (&s.continual, &config.continual) {
        for (i, (training_seed, first)) in nested(k.operators).into_iter().step_by(k.operators).enumerate() {
            let arms = if i == 0 { k.arms.iter().chain(&k.first_seed_arms).copied().collect() } else { k.arms.clone() };
            for arm in arms {
                let rounds = if arm == crate::config::ContinualArm::FromNothing { k.from_nothing_rounds.unwrap_or(c.rounds) } else { c.rounds };
                let hysteresis = (arm == crate::config::ContinualArm::Hysteresis).then_some(k.hysteresis);
                let (practice_minutes, practice_tasks) = match c.tasks_per_operator {
                    Some(_) => (None, s.user_study.as_ref().map_or(0, |u| u.practice_tasks)),
                    None => (s.practice_minutes, 0),
                };
                let work = Work::Continual(ContinualJob { arm, training_seed, first_operator: first, operators: k.operators, rounds, hysteresis, practice_minutes, practice_tasks });
                jobs.push(Job { id: format!("continual/{}{arm}", seed_prefix(training_seed)), study: StudyKind::Continual, phase: 1, work });
            }
        }
    }
    jobs
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::collections::HashSet;
    use std::path::Path;

    /// A config with four intended tasks and the given `[studies]` sections.
    pub(crate) fn config(studies: &str) -> ExperimentConfig {
        let text = format!(
            r#"
name = "t"
[env]
name = "blocks"
[dataset]
path = "d"
episodes = 2
tasks = ["a", "b"]
[fleet]
intended_tasks = ["a", "b", "c", "d"]
{studies}"#
        );
        ExperimentConfig::parse(&text, Path::new("t.toml")).unwrap()
    }

    #[test]
    fn every_cell_is_one_job_with_a_unique_id() {
        let c = config(
            "[studies.user_study]\noperators = 6\n[studies.fleet_scaling]\noperators = 3\n[studies.ablations]\noperators = 2\n[studies.sensitivity]\n[studies.bc]\nseeds = 2\n",
        );
        let jobs = plan(&c);
        let ids: HashSet<&str> = jobs.iter().map(|j| j.id.as_str()).collect();
        assert_eq!(ids.len(), jobs.len());
        let count = |k: StudyKind| jobs.iter().filter(|j| j.study == k).count();
        assert_eq!(count(StudyKind::UserStudy), 6 * 3);
        assert_eq!(count(StudyKind::FleetScaling), 3 * 3 * 2);
        assert_eq!(count(StudyKind::Ablations), 2 * 3);
        // Two constants, two factors, the smallest and largest of the 3 fleet sizes, 3 operators, 2 methods.
        assert_eq!(count(StudyKind::Sensitivity), 2 * 2 * 2 * 3 * 2);
        // Three rows (one count-matched) for each of the fleet-scaling study's 3 operators, 2 seeds each.
        assert_eq!(count(StudyKind::Bc), 3 * 3 + 3 * 3 * 2);
        // BC jobs train on a session job of the plan, of an earlier phase; a count-matched
        // session follows the session it matches.
        let phase_of = |id: &str| jobs.iter().find(|j| j.id == id).unwrap().phase;
        for j in &jobs {
            if let Work::Bc(b) = &j.work {
                assert!(ids.contains(b.session.as_str()), "{}", b.session);
                assert!(j.phase > phase_of(&b.session));
            }
            if let Some(target) = j.session().and_then(|s| s.count_matched_to.as_deref()) {
                assert!(j.phase > phase_of(target), "{} runs after {target}", j.id);
                assert_eq!(jobs.iter().find(|t| t.id == target).unwrap().session().unwrap().operator, j.session().unwrap().operator);
            }
        }
    }

    #[test]
    fn user_study_is_counterbalanced_and_tasks_are_distinct_per_operator() {
        let c = config("[studies.user_study]\noperators = 6\n");
        let jobs = plan(&c);
        let mut firsts = HashSet::new();
        for op in 0..6 {
            let mine: Vec<&SessionJob> = jobs.iter().filter_map(Job::session).filter(|s| s.operator == op).collect();
            assert_eq!(mine.len(), 3);
            let tasks: HashSet<&String> = mine[0].tasks.iter().collect();
            assert_eq!(tasks.len(), 3, "three distinct tasks");
            assert!(mine.iter().all(|s| s.tasks == mine[0].tasks), "the same tasks with every method");
            firsts.insert(mine.iter().find(|s| s.order == 0).unwrap().method);
        }
        assert_eq!(firsts.len(), 3, "each method comes first for some operators");
    }

    #[test]
    fn with_several_training_seeds_operators_nest_in_seeds_and_single_seed_ids_stay() {
        let one = plan(&config("[studies.user_study]\noperators = 2\n[studies.fleet_scaling]\noperators = 2\n[studies.sensitivity]\n"));
        assert!(one.iter().filter_map(Job::session).all(|s| s.training_seed.is_none()));
        assert!(one.iter().any(|j| j.id == "user_study/op01-pato"), "one seed: the ids of before");
        let mut c = config("[studies.user_study]\noperators = 2\n[studies.fleet_scaling]\noperators = 2\n[studies.sensitivity]\n");
        c.train.seeds = 3;
        let jobs = plan(&c);
        let user: Vec<&SessionJob> = jobs.iter().filter(|j| j.study == StudyKind::UserStudy).filter_map(Job::session).collect();
        assert_eq!(user.len(), 3 * 2 * 3, "3 seeds x 2 operators x 3 methods");
        // Each operator belongs to one seed, and meets every method on it.
        let mut seed_of = std::collections::HashMap::new();
        for s in &user {
            assert_eq!(*seed_of.entry(s.operator).or_insert(s.training_seed), s.training_seed, "operator {}", s.operator);
        }
        assert_eq!(seed_of.len(), 6);
        assert_eq!((0..3).map(|k| seed_of.values().filter(|&&s| s == Some(k)).count()).collect::<Vec<_>>(), vec![2, 2, 2]);
        assert!(jobs.iter().any(|j| j.id == "user_study/seed2/op05-pato"));
        let sens: Vec<&Job> = jobs.iter().filter(|j| j.study == StudyKind::Sensitivity).collect();
        assert!(!sens.is_empty() && sens.iter().all(|j| j.training_seed(&c) == 0), "the sensitivity study runs the first seed's models");
        let ids: HashSet<&str> = jobs.iter().map(|j| j.id.as_str()).collect();
        assert_eq!(ids.len(), jobs.len());
    }

    #[test]
    fn the_continual_study_is_one_job_per_seed_and_arm_with_each_seeds_own_operators() {
        let mut c = config("[continual]\n[studies.continual]\noperators = 2\nfirst_seed_arms = [\"hysteresis\", \"from_nothing\"]\nfrom_nothing_rounds = 8\n");
        c.train.seeds = 3;
        let all = plan(&c);
        let jobs: Vec<&ContinualJob> = all
            .iter()
            .filter_map(|j| match &j.work {
                Work::Continual(k) => Some(k),
                _ => None,
            })
            .collect();
        // pato, frozen, unassisted on each of 3 seeds; the first seed's two more.
        assert_eq!(jobs.len(), 3 * 3 + 2);
        for k in &jobs {
            let seed = k.training_seed.unwrap();
            assert_eq!((k.first_operator, k.operators), (2 * seed as usize, 2), "{k:?}");
        }
        let arm = |a: crate::config::ContinualArm| jobs.iter().find(|k| k.arm == a).unwrap();
        assert_eq!(arm(crate::config::ContinualArm::FromNothing).rounds, 8);
        assert_eq!(arm(crate::config::ContinualArm::Pato).rounds, 4, "[continual] rounds");
        assert_eq!(arm(crate::config::ContinualArm::Hysteresis).hysteresis, Some(0.5));
        assert_eq!(arm(crate::config::ContinualArm::Hysteresis).training_seed, Some(0));
        assert!(plan(&c).iter().any(|j| j.id == "continual/seed2/unassisted"));
        assert!(jobs.iter().all(|k| (k.practice_minutes, k.practice_tasks) == (None, 0)), "no practice where the studies give none");
        // Each session practises as the experiment's other studies do: a minute before rounds of
        // minutes, the user study's practice task before rounds of each operator's tasks.
        c.studies.practice_minutes = Some(1.0);
        c.studies.user_study = Some(Default::default());
        let practice = |c: &ExperimentConfig| plan(c).into_iter().find_map(|j| match j.work {
            Work::Continual(k) => Some((k.practice_minutes, k.practice_tasks)),
            _ => None,
        });
        assert_eq!(practice(&c), Some((Some(1.0), 0)));
        c.continual.as_mut().unwrap().tasks_per_operator = Some(3);
        assert_eq!(practice(&c), Some((None, 1)));
        // Without [continual] there are no rounds to run (validation refuses it in a file).
        c.continual = None;
        assert!(plan(&c).iter().all(|j| j.study != StudyKind::Continual));
    }

    #[test]
    fn operators_differ_and_scales_apply() {
        let base = OperatorConfig::default();
        let spread = OperatorSpread { times: 0.2, skill: 0.25 };
        let a = operator_config(&base, 0, spread, None);
        let b = operator_config(&base, 1, spread, None);
        assert_ne!(a.reaction_seconds, b.reaction_seconds);
        assert_ne!(a.teleop_speed, b.teleop_speed, "each operator teleoperates at their own speed");
        assert_ne!(a.teleop_noise, b.teleop_noise);
        assert_eq!(operator_config(&base, 3, OperatorSpread { times: 0.0, skill: 0.0 }, None), base);
        let doubled = operator_config(&base, 0, spread, Some(&Scale { constant: "switch_seconds".into(), factor: 2.0 }));
        assert!((doubled.switch_seconds - 2.0 * a.switch_seconds).abs() < 1e-12);
    }
}
