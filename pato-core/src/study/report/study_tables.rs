//! One table per study (user study, fleet scaling, ablations, sensitivity, BC), with the
//! comparisons each makes with the paper.

use super::*;

pub(super) fn user_study(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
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
        // A branch choice after a decision point: the robot asked there (between reaching it
        // and the choice), or the operator reached it already driving, or the robot chose.
        ("correct elicitation at decision points [%]".into(), Box::new(|m: &Metrics| percent(m.correct_elicitation)), Some(paper::correct_elicitation)),
        ("asked at the decision point, any reason [%]".into(), Box::new(|m: &Metrics| percent(m.asked_at_decision)), None),
        ("decision points reached with the operator already driving [%]".into(), Box::new(|m: &Metrics| percent(m.already_driven_at_decision)), None),
        ("erroneous skill executions, of decision points the robot reached in control [%]".into(), Box::new(|m: &Metrics| percent(m.wrong_branch_rate)), Some(paper::wrong_branch_rate)),
        ("wrong subtasks pursued".into(), Box::new(|m: &Metrics| m.wrong_subtask as f64), None),
        ("overrides".into(), Box::new(|m: &Metrics| m.overrides as f64), None),
        ("of them, ahead of a situation the operator distrusts".into(), Box::new(|m: &Metrics| m.preemptive_takeovers as f64), None),
        ("of them, of a robot the operator saw stuck".into(), Box::new(|m: &Metrics| m.stall_takeovers as f64), None),
        ("hand-backs to the robot".into(), Box::new(|m: &Metrics| m.handbacks as f64), None),
        // How a demonstration the robot took the wrong way was finished: who drove after it.
        ("steps from a wrong subtask to success".into(), Box::new(|m: &Metrics| m.corrections.map_or(f64::NAN, |c| c.steps_after_wrong_subtask)), None),
        ("demonstrations handed back to the robot after a wrong subtask [%]".into(), Box::new(|m: &Metrics| m.corrections.map_or(f64::NAN, |c| percent(c.handed_back_rate()))), None),
    ];
    for reason in reasons {
        let key = reason.clone();
        metrics.push((format!("requests: {reason}"), Box::new(move |m: &Metrics| *m.requests.get(&key).unwrap_or(&0) as f64), None));
    }
    // Per situation of the task (the kitchen's meat lift, transition, vegetable lift): how often
    // the robot reached it in control, asked there, and went its own way (or the wrong way).
    // The paper's figure's situations: the choices (lifts) and the transitions between subtasks.
    let mut kinds: Vec<String> = cells.values().flatten().flat_map(|(_, m)| m.situations.keys().cloned()).filter(|k| k.ends_with("/lift") || k.ends_with("/transition")).collect();
    kinds.sort();
    kinds.dedup();
    for kind in kinds {
        let key = kind.clone();
        let of = move |m: &Metrics, f: fn(&crate::fleet::SituationCounts) -> f64| m.situations.get(&key).map_or(f64::NAN, f);
        let k = kind.clone();
        metrics.push((format!("{kind}: reached by the robot in control"), Box::new(move |m: &Metrics| m.situations.get(&k).map_or(0.0, |c| c.reached as f64)), None));
        let of_asked = of.clone();
        metrics.push((format!("{kind}: asked there [%]"), Box::new(move |m: &Metrics| percent(of_asked(m, |c| c.asked_rate()))), None));
        let of_own = of.clone();
        metrics.push((format!("{kind}: went its own way [%]"), Box::new(move |m: &Metrics| percent(of_own(m, |c| c.own_way_rate()))), None));
        if kind.ends_with("/lift") {
            metrics.push((format!("{kind}: went the wrong way [%]"), Box::new(move |m: &Metrics| percent(of(m, |c| c.wrong_rate()))), None));
        }
    }
    let mut rows = vec![];
    let reference = methods.iter().copied().find(|&m| m == Method::Pato);
    for (name, f, paper) in &metrics {
        let pato = reference.map(|m| values(&get(m), f.as_ref()));
        for &m in &methods {
            let ours = values(&get(m), f.as_ref());
            // What the robot does in control has no value where no robot ever drives.
            if m == Method::Unassisted && ((!ours.is_empty() && ours.values().all(|v| v.is_nan())) || name.contains("reached by the robot in control")) {
                continue;
            }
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
        note: format!(
            "mean ± std over {operators} simulated operators{} (one session per operator and method; sessions end once the operator's tasks are collected, or after {} simulated minutes; a session without demonstrations has no per-demonstration figures, so n counts the others{}); p: Wilcoxon signed-rank test against PATO, paired by operator. Rows by situation (`food[@where the meat lies]/phase`) count the times the robot reached it in control",
            seeds_note(config),
            u.max_minutes,
            if u.practice_tasks > 0 { format!("; every assisted session follows {} unscored practice task(s) with its method, whose learning carries over", u.practice_tasks) } else { String::new() }
        ),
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
        cmp.push(stated_claim(format!("{env}: asks at decision points, between reaching one and the branch choice [%] (paper: PATO's correct elicitation {})", paper::correct_elicitation(p).map_or_else(String::new, |v| format!("{} %", v.text()))), paper::THRIFTYDAGGER_RARELY_ASKS, (p.as_str(), &asked(p)), (t.as_str(), &asked(t))));
        let wrong = |m: Method| by(m, &|x| percent(x.wrong_branch_rate));
        let paper_wrong = paper::wrong_branch_rate(t).map_or_else(String::new, |v| format!("{} %", v.text()));
        cmp.push(claim(
            format!("{env}: erroneous skill executions, of decision points the robot reached in control [%]"),
            format!("{} > {}: ThriftyDAgger++ erroneous in {paper_wrong} of the cases; PATO asks instead", t.as_str(), p.as_str()),
            (t.as_str(), &wrong(t)),
            (p.as_str(), &wrong(p)),
            Direction::Greater,
        ));
    }
    Some((table, cmp))
}

/// The fleet studies' practice, in words, for a table's note.
fn practice_note(config: &ExperimentConfig) -> String {
    config.studies.practice_minutes.map_or_else(String::new, |m| format!(" (every assisted session follows its operator's {m} unscored minute(s) of practice with its method on one robot, whose learning carries over)"))
}

pub(super) fn fleet_rows(cells: &Cells<'_>, variant: &str, robots: &[usize], methods: &[Method], metric: MetricFn, group: &dyn Fn(usize) -> String, paper: &dyn Fn(Method) -> Option<PaperValue>) -> Vec<Row> {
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

pub(super) fn robots_label(r: usize) -> String {
    if r == 1 { "1 robot".into() } else { format!("{r} robots") }
}

/// The paper's fleet-scaling claims on one variant's cells: PATO with the largest fleet against
/// PATO with the smallest, and against unassisted teleoperation with the largest.
pub(super) fn fleet_claims(config: &ExperimentConfig, cells: &Cells<'_>, variant: &str) -> Vec<Comparison> {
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

pub(super) fn fleet_scaling(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let f = config.studies.fleet_scaling.as_ref()?;
    let cells = cells(results, StudyKind::FleetScaling);
    let rows = fleet_rows(&cells, "base", &f.robots, &f.methods, |m| m.demonstrations as f64, &robots_label, &|_| None);
    let operators = cells.values().map(Vec::len).max().unwrap_or(0);
    let table = Table {
        name: "fleet_scaling".into(),
        title: format!("Demonstrations in {} minutes by fleet size", f.minutes),
        group_header: "fleet".into(),
        note: format!("mean ± std over {operators} simulated operators{}{}; p: Wilcoxon signed-rank test against PATO, paired by operator. The paper gives this result as a figure: PATO grows with the fleet, unassisted cannot use more than one robot", seeds_note(config), practice_note(config)),
        rows,
    };
    let cmp = fleet_claims(config, &cells, "base");
    Some((table, cmp))
}

pub(super) fn ablations(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let a = config.studies.ablations.as_ref()?;
    let cells = cells(results, StudyKind::Ablations);
    let mut rows = fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.demonstrations as f64, &|_| "demonstrations".into(), &|_| None);
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.steps_to_completion, &|_| "steps to completion".into(), &paper::steps_to_completion));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.steps_to_completion_with_waiting, &|_| "steps to completion, waiting included".into(), &paper::steps_to_completion));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.failures as f64, &|_| "failed episodes".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| percent(m.wrong_branch_rate), &|_| "erroneous skill executions, of decision points the robot reached in control [%]".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.resets as f64, &|_| "scene resets".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.step_caps as f64, &|_| "episodes at the step cap".into(), &|_| None));
    // Where a demonstration's steps and time go: who drove, and how often the robots asked.
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.operator_steps_to_completion, &|_| "steps to completion the operator drove".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.human_input_seconds_per_demonstration, &|_| "human input per demonstration [s]".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| if m.demonstrations == 0 { f64::NAN } else { m.requests.values().sum::<usize>() as f64 / m.demonstrations as f64 }, &|_| "requests per demonstration".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.overrides as f64, &|_| "overrides".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.preemptive_takeovers as f64, &|_| "of them, ahead of a situation the operator distrusts".into(), &|_| None));
    rows.extend(fleet_rows(&cells, "base", &[a.robots], &a.methods, |m| m.stall_takeovers as f64, &|_| "of them, of a robot the operator saw stuck".into(), &|_| None));
    let operators = cells.values().map(Vec::len).max().unwrap_or(0);
    // Which count the paper's steps are, read from its numbers (paper::steps_per_robot_demonstration).
    let hz = crate::data::Dataset::open_for(config).map(|d| d.spec().control_hz).unwrap_or(10.0);
    let reading = paper::steps_per_robot_demonstration(hz).map_or_else(String::new, |(seconds, steps, pato)| {
        format!(
            ". Steps to completion: the paper's PATO collected its demonstrations with 4 robots in 4 minutes at {seconds:.1} s of one robot's time each, {steps:.0} control steps at this environment's {hz} Hz (the paper gives no rate for its simulated environment: our reading), and its PATO's {} steps fill {:.0} % of that, so its count includes the steps a robot stood waiting; the verdict on steps to completion is decided on the count with the waiting, the moving count beside it",
            pato.mean,
            100.0 * pato.mean / steps
        )
    });
    let table = Table {
        name: "ablations".into(),
        title: format!("Ablations with {} robots, {} minutes", a.robots, a.minutes),
        group_header: "measure".into(),
        note: format!("mean ± std over {operators} simulated operators{}{}; p: Wilcoxon signed-rank test against PATO, paired by operator{reading}", seeds_note(config), practice_note(config)),
        rows,
    };
    let get = |m: Method, f: MetricFn| cells.get(&(m.to_string(), a.robots, "base".to_string())).map(|c| values(c, &f)).unwrap_or_default();
    let env = config.env_name();
    let p = Method::Pato;
    let mut cmp = vec![];
    if a.methods.contains(&p) {
        for &m in a.methods.iter().filter(|&&m| m != p) {
            cmp.push(stated_claim(format!("{env} ablations: demonstrations in {} min, {} robots", a.minutes, a.robots), paper::ABLATIONS_COLLECT_LESS, (p.as_str(), &get(p, |x| x.demonstrations as f64)), (m.as_str(), &get(m, |x| x.demonstrations as f64))));
            let steps = |m: Method| get(m, |x| x.steps_to_completion_with_waiting);
            cmp.extend(numeric_claim(format!("{env} ablations: steps to completion, waiting included (the count the paper's numbers imply; see the ablations table)"), (p.as_str(), &steps(p), paper::steps_to_completion(p)), (m.as_str(), &steps(m), paper::steps_to_completion(m))));
        }
    }
    Some((table, cmp))
}

pub(super) fn sensitivity(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
    let v = config.studies.sensitivity.as_ref()?;
    let f = config.studies.fleet_scaling.as_ref()?;
    let base = cells(results, StudyKind::FleetScaling);
    let scaled = cells(results, StudyKind::Sensitivity);
    let mut variants = vec![];
    for c in &v.constants {
        for x in &v.factors {
            variants.push(crate::study::job::Scale { constant: c.clone(), factor: *x }.label());
        }
    }
    let mut rows = fleet_rows(&base, "base", &f.robots, &f.methods, |m| m.demonstrations as f64, &|r| format!("base, {}", robots_label(r)), &|_| None);
    let ends = crate::study::job::sensitivity_fleets(f);
    // The variants run fewer operators than the study, on the first seed's models; their
    // sessions with no constant scaled are the study's own sessions of those operators, and that
    // is the base each variant is read against, so a flip is the constant's and not the sample's.
    let same = same_operators(&base, &scaled, SAME_OPERATORS);
    let n_same = same.values().map(Vec::len).max().unwrap_or(0);
    rows.extend(fleet_rows(&same, SAME_OPERATORS, &ends, &f.methods, |m| m.demonstrations as f64, &|r| format!("base, the variants' {n_same} operators, {}", robots_label(r)), &|_| None));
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
    // difference: whether it still points the way it points for the same operators unscaled.
    let reference = fleet_claims(config, &same, SAME_OPERATORS);
    let sign = |c: &Comparison| c.judgement.and_then(|j| Direction::of(j.mean_difference, 0.0));
    // A constant that changed no session's count at all plays no part in these sessions (a
    // side-task constant with no side task, say); the reader should not read it as robustness.
    let demos = |cells: &Cells<'_>, m: Method, r: usize, variant: &str| cells.get(&(m.to_string(), r, variant.to_string())).map(|c| values(c, &|x: &Metrics| x.demonstrations as f64));
    let unchanged: Vec<&String> = variants.iter().filter(|v| ends.iter().all(|&r| f.methods.iter().all(|&m| demos(&scaled, m, r, v).is_some_and(|x| Some(x) == demos(&same, m, r, SAME_OPERATORS))))).collect();
    let no_effect = match unchanged.len() {
        0 => String::new(),
        n => format!(" ({n} of them changed no session's count: {})", unchanged.iter().map(|v| v.as_str()).collect::<Vec<_>>().join(", ")),
    };
    let way = |d: Option<Direction>| match d {
        Some(Direction::Greater) => "first ahead",
        Some(Direction::Less) => "first behind",
        None => "tied",
    };
    let mut cmp = vec![];
    for (k, claim) in reference.iter().enumerate() {
        let base_sign = sign(claim);
        let mut flipped = vec![];
        let mut judged = 0;
        for variant in &variants {
            let Some(again) = fleet_claims(config, &scaled, variant).into_iter().nth(k) else { continue };
            judged += 1;
            if sign(&again) != base_sign {
                flipped.push(format!("{variant} ({})", way(sign(&again))));
            }
        }
        let unscaled = format!("the variants' {n_same} operators unscaled: {}", way(base_sign));
        let ours = if flipped.is_empty() {
            format!("{unscaled}; the mean difference keeps that sign with all {judged} scaled constants{no_effect}")
        } else {
            format!("{unscaled}; the mean difference keeps that sign in {} of {judged} scaled variants{no_effect}; it changes with {}", judged - flipped.len(), flipped.join(", "))
        };
        cmp.push(Comparison { result: format!("{} — with one operator constant halved or doubled", claim.result), paper: "(not studied in the paper)".into(), ours, verdict: None, judgement: None });
    }
    Some((table, cmp))
}

/// The variant key of the study's own sessions of the sensitivity variants' operators.
const SAME_OPERATORS: &str = "base, same operators";

/// The cells of `base` (no constant scaled) of only the operators that `scaled` ran, under the
/// variant key `key`; an operator's sessions depend on its index alone, so these are the
/// sessions the variants would have run with every constant at its prior.
pub(super) fn same_operators<'a>(base: &Cells<'a>, scaled: &Cells<'a>, key: &str) -> Cells<'a> {
    let operators: std::collections::BTreeSet<usize> = scaled.values().flatten().map(|(op, _)| *op).collect();
    base.iter()
        .filter(|((_, _, variant), _)| variant == "base")
        .map(|((method, robots, _), v)| ((method.clone(), *robots, key.to_string()), v.iter().filter(|(op, _)| operators.contains(op)).copied().collect::<Vec<_>>()))
        .filter(|(_, v)| !v.is_empty())
        .collect()
}

/// A BC row's label: the session that collected its data.
pub(super) fn bc_label(c: &crate::config::BcSession, sessions: &[crate::config::BcSession]) -> String {
    match c.count_matched.and_then(|k| sessions.get(k)) {
        Some(t) => format!("{}, {}, count-matched to {} x{}", c.method, robots_label(c.robots), t.method, t.robots),
        None => format!("{}, {}, {} min", c.method, robots_label(c.robots), c.minutes),
    }
}

pub(super) fn bc(config: &ExperimentConfig, results: &[&JobResult]) -> Option<(Table, Vec<Comparison>)> {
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
