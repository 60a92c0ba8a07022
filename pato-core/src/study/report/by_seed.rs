//! The by-seed tables: each training seed's models on their own, measure by measure.

use super::*;

/// What a by-seed table shows of one study: its cells (fleet sizes and methods) and measures.
pub(super) struct BySeed<'a> {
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
pub(super) fn by_seed(config: &ExperimentConfig, results: &[&JobResult], spec: BySeed<'_>) -> Option<Table> {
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

pub(super) fn user_study_by_seed(config: &ExperimentConfig, results: &[&JobResult]) -> Option<Table> {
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

pub(super) fn fleet_scaling_by_seed(config: &ExperimentConfig, results: &[&JobResult]) -> Option<Table> {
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

pub(super) fn ablations_by_seed(config: &ExperimentConfig, results: &[&JobResult]) -> Option<Table> {
    let a = config.studies.ablations.as_ref()?;
    let measures: [(&str, MetricFn); 3] = [("demonstrations", |m| m.demonstrations as f64), ("steps to completion", |m| m.steps_to_completion), ("steps to completion the operator drove", |m| m.operator_steps_to_completion)];
    let title = format!("Ablations with {} robots by training seed", a.robots);
    by_seed(config, results, BySeed { study: StudyKind::Ablations, label: "ablation study", name: "ablations_by_seed", title, fleets: &[a.robots], methods: &a.methods, measures: &measures, operators: a.operators })
}

/// A session's requests for `reason`.
pub(super) fn requests(m: &Metrics, reason: RequestReason) -> f64 {
    m.requests.get(reason.as_str()).copied().unwrap_or(0) as f64
}
