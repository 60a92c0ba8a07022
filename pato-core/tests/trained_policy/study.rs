//! The studies end to end on the trained run of `main.rs`: a smoke sweep of every study with
//! tiny budgets (2 operators, 1-minute sessions), its reports, and resuming an interrupted sweep.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use pato_core::config::{AblationsConfig, BcConfig, BcSession, ExperimentConfig, FleetScalingConfig, Method, OperatorCalibrationConfig, SensitivityConfig, UserStudyConfig};
use pato_core::study::{self, StudyKind};

use super::gate::calibrated;
use super::trained;

fn smoke_config(root: &Path) -> ExperimentConfig {
    calibrated();
    let mut c = trained().clone();
    c.fleet.intended_tasks = vec!["stack_left".into()];
    let s = &mut c.studies;
    s.results_dir = Some(root.join("results"));
    s.user_study = Some(UserStudyConfig { operators: 2, methods: vec![Method::Unassisted, Method::Thriftydagger, Method::Pato], tasks_per_operator: 1, max_minutes: 1.0, practice_tasks: 0 });
    s.fleet_scaling = Some(FleetScalingConfig { operators: 2, robots: vec![1, 2], methods: vec![Method::Unassisted, Method::Pato], minutes: 1.0 });
    s.ablations = Some(AblationsConfig { operators: 2, robots: 2, methods: vec![Method::Pato, Method::PatoFlat, Method::PatoNoUncertainty], minutes: 1.0 });
    s.sensitivity = Some(SensitivityConfig { constants: vec!["switch_seconds".into()], factors: vec![2.0], operators: Some(2) });
    s.bc = Some(BcConfig {
        sessions: vec![
            BcSession { method: Method::Unassisted, robots: 1, minutes: 1.0, count_matched: None },
            BcSession { method: Method::Unassisted, robots: 1, minutes: 1.0, count_matched: Some(2) },
            BcSession { method: Method::Pato, robots: 2, minutes: 1.0, count_matched: None },
        ],
        operators: Some(2),
        seeds: 1,
        epochs: 2,
        rollouts: 3,
    });
    s.operator_calibration = Some(OperatorCalibrationConfig { operators: 2, speeds: vec![0.5] });
    c.reports_dir = Some(root.join("reports").join("smoke"));
    c
}

/// CSV rows (header first) of a report table.
fn csv(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // Quoted fields hold commas ("pato, 2 robots, 1 min"); split outside quotes.
    text.lines()
        .map(|line| {
            let (mut fields, mut field, mut quoted) = (vec![], String::new(), false);
            for ch in line.chars() {
                match ch {
                    '"' => quoted = !quoted,
                    ',' if !quoted => fields.push(std::mem::take(&mut field)),
                    c => field.push(c),
                }
            }
            fields.push(field);
            fields
        })
        .collect()
}

fn column(rows: &[Vec<String>], name: &str) -> usize {
    rows[0].iter().position(|h| h == name).unwrap_or_else(|| panic!("no column `{name}` in {:?}", rows[0]))
}

#[test]
fn a_smoke_sweep_runs_every_study_and_resumes_only_missing_jobs() {
    let root: PathBuf = tempfile::Builder::new().prefix("pato-study-test").tempdir().unwrap().keep();
    let config = smoke_config(&root);
    let device = Device::flex();
    let plan = study::plan(&config);
    // Calibration 2, user study 6, fleet 8, ablations 6, sensitivity 8, BC 3 rows x 2 operators x (a session and a policy).
    assert_eq!(plan.len(), 2 + 6 + 8 + 6 + 8 + 12);

    let first = study::run_sweep(&config, &device, None).unwrap();
    assert!(first.failures.is_empty(), "{:?}", first.failures);
    assert_eq!(first.studies.values().map(|t| t.ran).sum::<usize>(), plan.len());
    let report = study::write_report(&config, &[], true).unwrap();
    assert_eq!(report.summary.jobs.found, plan.len());
    let dir = config.reports_dir();
    for name in ["operator_calibration", "user_study", "fleet_scaling", "ablations", "sensitivity", "bc"] {
        let rows = csv(&dir.join(format!("{name}.csv")));
        let md = std::fs::read_to_string(dir.join(format!("{name}.md"))).unwrap();
        assert_eq!(md.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| ---")).count(), rows.len(), "{name}: the Markdown and CSV tables have the same rows");
        for c in ["mean", "std", "n", "paper", "wilcoxon_p"] {
            column(&rows, c);
        }
        let (mean, n) = (column(&rows, "mean"), column(&rows, "n"));
        // A figure per demonstration or per decision point has no sample where the method
        // collected no demonstration in any session (a 1-minute smoke session can end inside
        // one long episode, before any decision point); its "demonstrations" row still counts
        // every session.
        let no_demonstrations = |row: &[String]| {
            row[0] != "demonstrations" && rows[1..].iter().any(|r| r[0] == "demonstrations" && r[1] == row[1] && r[mean].parse::<f64>() == Ok(0.0))
        };
        // The corrections' rows count only demonstrations in which the robot went the wrong way,
        // which unassisted teleoperation (and a short session) may have none of.
        let over_corrections = |row: &[String]| ["steps from a wrong subtask to success", "demonstrations handed back to the robot after a wrong subtask [%]"].contains(&row[0].as_str());
        // So do the rows of what a robot did at the decision points it reached in control, and
        // in each situation, which a short session may never see.
        let over_control = |row: &[String]| row[0].contains("the robot reached in control") || row[0].ends_with("there [%]") || row[0].ends_with("way [%]");
        for row in &rows[1..] {
            let count: usize = row[n].parse().unwrap();
            assert!(count >= 1 || no_demonstrations(row) || over_corrections(row) || over_control(row), "{name}: every cell has results: {row:?}");
            // Ratios without demonstrations are empty (NaN); everything else is a finite number.
            if !row[mean].is_empty() {
                assert!(row[mean].parse::<f64>().unwrap().is_finite(), "{name}: {row:?}");
            }
        }
    }
    let fleet = csv(&dir.join("fleet_scaling.csv"));
    assert_eq!(fleet.len() - 1, 2 * 2, "fleet sizes x methods");
    let (mean, method) = (column(&fleet, "mean"), column(&fleet, "method"));
    assert!(fleet[1..].iter().filter(|r| r[method] == "unassisted").all(|r| r[mean].parse::<f64>().unwrap() >= 1.0), "the operator teleoperates at least one demonstration a minute: {fleet:?}");
    let p = column(&fleet, "wilcoxon_p");
    assert!(fleet[1..].iter().filter(|r| r[method] == "unassisted").all(|r| r[p].parse::<f64>().is_ok_and(|p| (0.0..=1.0).contains(&p))), "paired test against PATO: {fleet:?}");
    let user = csv(&dir.join("user_study.csv"));
    let (group, mean, method) = (column(&user, "measure"), column(&user, "mean"), column(&user, "method"));
    let paper = column(&user, "paper_mean");
    let pato_side = user.iter().find(|r| r[group] == "side tasks per demonstration" && r[method] == "pato").expect("PATO's side tasks");
    assert_eq!(pato_side[paper], "15.88");
    let demos = user.iter().filter(|r| r[group] == "demonstrations").collect::<Vec<_>>();
    assert!(demos.iter().all(|r| r[mean].parse::<f64>().unwrap() <= 1.0), "user-study sessions end once their one task is collected: {demos:?}");
    assert!(demos.iter().any(|r| r[method] == "unassisted" && r[mean] == "1.0"), "{demos:?}");
    let bc = csv(&dir.join("bc.csv"));
    assert_eq!(bc.len() - 1, 3 * 3, "success, trajectories and collection time per data set");
    // The count-matched session stops at the PATO session's count, operator by operator.
    let results = study::results_root(&config);
    for op in 0..2 {
        let demos = |id: &str| study::read_result(&study::result_path(&results, id)).unwrap().unwrap().metrics.unwrap().demonstrations;
        assert!(demos(&format!("bc/session1-unassisted-r1-matched2-op{op:02}")) <= demos(&format!("bc/session2-pato-r2-op{op:02}")));
    }
    for png in ["operator_calibration.png", "fleet_scaling.png", "ablations_demos.png", "ablations_steps.png", "sensitivity.png", "bc.png", "user_study_side_tasks.png", "user_study_time.png", "user_study_requests.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 5000, "{png}");
    }
    // The run is calibrated: the page shows the thresholds and how the whole gate does.
    let page = std::fs::read_to_string(dir.join("README.md")).unwrap();
    assert!(page.contains("| omega, task uncertainty (m^2) |") && page.contains("on the held-out episodes the whole gate asks at"), "{page}");
    // Each scaled constant is read against the same operators unscaled, whose rows are in the table.
    assert!(page.contains("— with one operator constant halved or doubled") && page.contains("the variants' 2 operators unscaled: "), "{page}");
    let sensitivity = std::fs::read_to_string(dir.join("sensitivity.md")).unwrap();
    assert!(sensitivity.contains("| base, the variants' 2 operators, 2 robots | pato |"), "{sensitivity}");
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["jobs"]["found"], plan.len());
    assert!(summary["config"]["studies"]["fleet_scaling"].is_object() && !summary["code_versions"].as_array().unwrap().is_empty());
    let before: Vec<Vec<u8>> = ["user_study.csv", "fleet_scaling.csv", "bc.csv"].iter().map(|f| std::fs::read(dir.join(f)).unwrap()).collect();

    // Interrupted: three results lost, one of them a BC job's session.
    let lost = ["fleet_scaling/r2-pato-op01", "ablations/r2-pato_flat-op00", "bc/session0-unassisted-r1-op00"];
    for id in lost {
        std::fs::remove_file(study::result_path(&results, id)).unwrap();
    }
    assert_eq!(study::pending(&config).unwrap().len(), 3);
    let second = study::run_sweep(&config, &device, None).unwrap();
    assert_eq!(second.studies.values().map(|t| t.ran).sum::<usize>(), 3, "only the missing jobs ran: {:?}", second.studies);
    assert_eq!(second.studies[&StudyKind::FleetScaling].reused, 7);
    study::write_report(&config, &[], true).unwrap();
    let after: Vec<Vec<u8>> = ["user_study.csv", "fleet_scaling.csv", "bc.csv"].iter().map(|f| std::fs::read(dir.join(f)).unwrap()).collect();
    assert_eq!(before, after, "the same merged tables after resuming");
}
