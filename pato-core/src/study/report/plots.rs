//! The report's charts: one measure across methods, ours beside the paper's.

use super::*;

/// A chart of one measure across methods: ours and, where it has one, the paper's.
pub(super) fn per_method(table: &Table, group: &str, title: &str, y: &str, path: &Path) -> Result<(), Error> {
    let methods = table.methods();
    let mut chart = BarChart::new(title, "method", y, methods.clone()).floor(0.0).series("ours (mean ± std)", methods.iter().map(|m| table.mean_std(group, m)).collect());
    let paper: Vec<Option<(f64, f64)>> = methods.iter().map(|m| table.paper_of(group, m)).collect();
    if paper.iter().any(Option::is_some) {
        chart = chart.series("paper", paper);
    }
    chart.draw(path)?;
    Ok(())
}

pub(super) fn plots(config: &ExperimentConfig, table: &Table, dir: &Path) -> Result<Vec<PathBuf>, Error> {
    let mut files = vec![];
    let mut push = |name: &str| {
        let p = dir.join(name);
        files.push(p.clone());
        p
    };
    match table.name.as_str() {
        "recorder_pace" | "time_scale" => files.extend(super::variants::variant_plot(table, dir)?),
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
