//! End-to-end tests of the real `pato-train` binary on small configs (real MuJoCo).

use std::path::{Path, PathBuf};
use std::process::Command;

use pato_core::data::Dataset;

mod common;
use common::{TINY_GATE, pato_train, text, tiny_config};

/// A blocks config with `episodes` demonstrations in a fresh folder.
fn small_config(dir: &Path, episodes: usize) -> PathBuf {
    let path = dir.join("small.toml");
    let text = format!(
        "name = \"small\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data/small\"\nepisodes = {episodes}\ntasks = [\"stack_left\", \"stack_right\"]\nexpert_noise = 0.1\n"
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn generate_writes_resumes_and_reuses_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let config = small_config(dir.path(), 6);
    let out = pato_train(&["generate", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("6 episodes"), "{}", text(&out));

    let root = dir.path().join("data/small");
    let ds = Dataset::open(&root).unwrap();
    let episodes = ds.load_episodes().unwrap();
    assert_eq!(episodes.len(), 6);
    for task in ["stack_left", "stack_right"] {
        assert_eq!(episodes.iter().filter(|e| e.task == task && e.success).count(), 3, "three successful {task} episodes");
    }
    for (i, e) in episodes.iter().enumerate() {
        let first_lift = e.frames.iter().position(|f| f.subtask == "lift").expect("every episode lifts");
        let first_decision = e.frames.iter().position(|f| f.decision_point);
        let first_decision = first_decision.unwrap_or_else(|| panic!("episode {i} has no decision point"));
        assert!(first_decision >= first_lift, "episode {i}: the decision point is not before the lift");
        assert!(
            e.frames.iter().filter(|f| f.decision_point).all(|f| f.subtask == "lift" || f.subtask == "carry"),
            "episode {i}: decision points lie between lift and carry"
        );
        assert!(e.frames[first_decision..].iter().any(|f| f.subtask == "carry"), "episode {i}: the carry follows the decision");
        assert!(e.frames.last().unwrap().done && e.frames.last().unwrap().success);
        assert!(e.frames.iter().all(|f| !f.intervention && f.task_uncertainty.is_none()));
    }
    // Both outcomes: the middle block ends on different sides.
    let middle_x = ds.spec().slice("block_middle_pos").unwrap().start;
    let end_x = |e: &pato_core::data::Episode| e.frames.last().unwrap().observation[middle_x];
    assert!(end_x(&episodes[0]) < -0.05 && end_x(&episodes[1]) > 0.05, "left ends left, right ends right");

    // A complete dataset is reused.
    let out = pato_train(&["generate", config.to_str().unwrap()]);
    assert!(text(&out).contains("reused"), "{}", text(&out));

    // Asking for more resumes from what is there.
    let config = small_config(dir.path(), 8);
    let out = pato_train(&["generate", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("8 episodes (2 new)"), "{}", text(&out));
    let again = Dataset::open(&root).unwrap().load_episodes().unwrap();
    assert_eq!(&again[..6], &episodes[..], "resuming keeps what was written");
}

#[test]
fn a_malformed_config_is_rejected_with_key_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "name = \"x\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"d\"\nepisodes = 2\ntasks = [\"stack_left\"]\nexpert_nosie = 0.1\n").unwrap();
    let out = pato_train(&["generate", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "bad input");
    let msg = text(&out);
    assert!(msg.contains("bad.toml") && msg.contains("expert_nosie") && msg.contains("line 8"), "{msg}");
    assert!(!dir.path().join("d").exists(), "nothing is written for a bad config");

    let out = pato_train(&["generate", dir.path().join("missing.toml").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "a missing file");
    assert!(text(&out).contains("missing.toml"), "{}", text(&out));
}

#[test]
fn an_unknown_task_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("task.toml");
    std::fs::write(&path, "name = \"x\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"d\"\nepisodes = 2\ntasks = [\"stack_up\"]\n").unwrap();
    let out = pato_train(&["generate", path.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("dataset.tasks") && text(&out).contains("stack_up"), "{}", text(&out));
}

#[test]
fn train_reuses_unchanged_checkpoints_calibrate_writes_thresholds_and_plots_and_collect_records_a_session() {
    let dir = tempfile::tempdir().unwrap();
    // Tiny budgets: this checks the stages' plumbing; model quality is tested in pato-core.
    let config = dir.path().join("tiny.toml");
    let tiny = tiny_config("tiny", "", &format!("{TINY_GATE}[fleet]\noutput_dir = \"collected\"\nq_rollouts = 2\n"));
    std::fs::write(&config, tiny).unwrap();
    let c = config.to_str().unwrap();
    assert!(pato_train(&["generate", c]).status.success());
    let out = pato_train(&["train", c]);
    assert!(out.status.success(), "{}", text(&out));
    let first = text(&out);
    for model in ["subgoal_cvae", "skill_ensemble", "flat_ensemble", "q_function"] {
        assert!(first.contains(model), "{first}");
        assert!(dir.path().join(format!("run/models/{model}.bpk")).exists());
        let csv = std::fs::read_to_string(dir.path().join(format!("run/losses/{model}.csv"))).unwrap();
        assert!(csv.lines().count() >= 3 && csv.starts_with("step,train_loss,validation_loss"), "{csv}");
        assert!(dir.path().join(format!("run/losses/{model}.png")).exists());
    }
    // ThriftyDAgger++ is prepared by `train`, not by its agent: the Q-function's data and the
    // thresholds' starting values.
    let prep = std::fs::read_to_string(dir.path().join("run/thriftydagger.toml")).unwrap();
    assert!(prep.contains("switch_back_discrepancy") && prep.contains("initial_novelty") && prep.contains("rollouts = 2"), "{prep}");
    let again = text(&pato_train(&["train", c]));
    assert_eq!(again.matches("reused").count(), 4, "{again}");
    let retrain = text(&pato_train(&["train", c, "--retrain"]));
    assert_eq!(retrain.matches("reused").count(), 0, "{retrain}");

    let out = pato_train(&["calibrate", c]);
    assert!(out.status.success(), "{}", text(&out));
    let thresholds = std::fs::read_to_string(dir.path().join("run/thresholds.toml")).unwrap();
    assert!(thresholds.contains("gamma") && thresholds.contains("omega"), "{thresholds}");
    // The flat ablation is calibrated here too, by the same rule, on the same expert episodes.
    let flat = std::fs::read_to_string(dir.path().join("run/thresholds_pato_flat.toml")).unwrap();
    assert!(flat.contains("method = \"pato_flat\"") && flat.contains("rule = \"max_margin\"") && flat.contains("rollout_policy = \"flat\""), "{flat}");
    let plots: Vec<String> = std::fs::read_dir(dir.path().join("reports/calibration")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(plots.iter().filter(|p| *p != "thresholds.png").count(), 4, "one plot per trajectory (2 held-out, 1 perturbed, 1 rollout): {plots:?}");
    assert!(plots.iter().any(|p| p == "thresholds.png"), "the threshold sweep beside them: {plots:?}");

    // One short session: the dataset, the event log and the metrics land in one folder.
    let out = pato_train(&["collect", c, "--method", "pato", "--robots", "2", "--minutes", "0.5"]);
    assert!(out.status.success(), "{}", text(&out));
    let session = dir.path().join("collected/pato-r2-m0.5-s0");
    assert!(text(&out).contains("demonstrations") && text(&out).contains(session.file_name().unwrap().to_str().unwrap()), "{}", text(&out));
    assert!(session.join("dataset/meta/info.json").exists() && session.join("events.parquet").exists());
    let metrics: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(session.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["robots"], 2);
    assert!((metrics["session_seconds"].as_f64().unwrap() - 30.0).abs() < 1e-6, "{metrics}");
    let log = text(&pato_train(&["events", session.to_str().unwrap()]));
    assert!(log.matches("episode_start").count() >= 2, "{log}");
    // Both datasets, D_pre and the session's, read as LeRobot reads them.
    let reader = Path::new(env!("CARGO_MANIFEST_DIR")).join("../pato-core/tests/lerobot_reader.py");
    let out = pato_sim_bridge::python_env::python_command().unwrap().arg(reader).arg(dir.path().join("data")).arg(session.join("dataset")).output().unwrap();
    assert!(out.status.success() && text(&out).contains("2 of 2 datasets"), "{}", text(&out));
    // And both hold what LeRobot's ACT needs to train on them: the robot's state apart from the
    // blocks', each with its statistics.
    let act = Path::new(env!("CARGO_MANIFEST_DIR")).join("../pato-core/tests/lerobot_act.py");
    let out = pato_sim_bridge::python_env::python_command().unwrap().arg(act).arg(dir.path().join("data")).arg(session.join("dataset")).output().unwrap();
    assert!(out.status.success() && text(&out).contains("2 of 2 datasets meet ACT's requirements"), "{}", text(&out));
    assert!(text(&out).contains("observation.state (7)") && text(&out).contains("observation.environment_state (21)"), "{}", text(&out));

    // The baselines only load what train and calibrate prepared.
    for method in ["thriftydagger", "pato_flat"] {
        let out = pato_train(&["collect", c, "--method", method, "--robots", "1", "--minutes", "0.3"]);
        assert!(out.status.success(), "{method}: {}", text(&out));
        assert!(!text(&out).contains("Q-function rollouts"), "{}", text(&out));
    }

    let out = pato_train(&["collect", c, "--method", "pato_fast"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("pato_fast") && text(&out).contains("thriftydagger"), "{}", text(&out));
}

#[test]
fn sweep_and_report_name_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_config(dir.path(), 2);
    let config = path.to_str().unwrap();
    let out = pato_train(&["sweep", config]);
    assert_eq!(out.status.code(), Some(2), "bad input");
    assert!(text(&out).contains("no [studies] section"), "{}", text(&out));
    let missing = dir.path().join("elsewhere");
    let out = pato_train(&["report", config, "--results", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "a missing folder");
    assert!(text(&out).contains("elsewhere") && text(&out).contains("no such results folder"), "{}", text(&out));
}

#[test]
fn evaluate_names_a_bad_flag_and_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let path = small_config(dir.path(), 2);
    let config = path.to_str().unwrap();
    let out = pato_train(&["evaluate", config, "--episodes", "0"]);
    assert_eq!(out.status.code(), Some(2), "bad input");
    assert!(text(&out).contains("--episodes"), "{}", text(&out));
    let out = pato_train(&["evaluate", config]);
    assert_eq!(out.status.code(), Some(3), "a stage not yet run");
    assert!(text(&out).contains("no dataset") && text(&out).contains("pato-train generate"), "{}", text(&out));
}

#[test]
fn the_operator_calibration_sweeps_the_unassisted_speed_and_reports_the_fit() {
    // Unassisted sessions only: no models needed, so this runs on a config without training.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calib.toml");
    let text_config = "name = \"calib\"\nreports_dir = \"reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n\
        [studies]\nresults_dir = \"results\"\n\
        [studies.fleet_scaling]\noperators = 2\nrobots = [1]\nmethods = [\"unassisted\"]\nminutes = 1.0\n\
        [studies.operator_calibration]\noperators = 2\nspeeds = [0.2, 0.9]\n";
    std::fs::write(&path, text_config).unwrap();
    let config = path.to_str().unwrap();
    let out = pato_train(&["sweep", config]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("operator_calibration"), "{}", text(&out));
    // Not a git checkout: the code version is the crate's, so the report is written.
    let out = pato_train(&["report", config]);
    assert!(out.status.success(), "{}", text(&out));
    let table = std::fs::read_to_string(dir.path().join("reports/operator_calibration.md")).unwrap();
    for speed in ["teleop_speed 0.2", "teleop_speed 0.9", "the config's, in the studies"] {
        assert!(table.contains(speed), "{table}");
    }
    assert!(dir.path().join("reports/operator_calibration.png").exists());
    // A faster operator collects more: the mean at 0.9 is above the mean at 0.2.
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("reports/summary.json")).unwrap()).unwrap();
    let rows = summary["tables"].as_array().unwrap().iter().find(|t| t["name"] == "operator_calibration").unwrap()["rows"].as_array().unwrap().clone();
    let mean = |group: &str| rows.iter().find(|r| r["group"] == group).unwrap()["mean"].as_f64().unwrap();
    assert!(mean("teleop_speed 0.9") > mean("teleop_speed 0.2"), "{rows:?}");
    // The comparison states the paper's unassisted figure (1 robot, 1 minute: not in the paper, so no target here).
    let readme = std::fs::read_to_string(dir.path().join("reports/README.md")).unwrap();
    assert!(readme.contains("Same direction: the paired two-sided Wilcoxon"), "{readme}");
}

#[test]
fn damaged_stored_files_stop_train_and_sweep_with_their_name_and_nothing_is_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.toml");
    let text_config = "name = \"damaged\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"results\"\n\
        [studies.fleet_scaling]\noperators = 1\nrobots = [1]\nmethods = [\"unassisted\"]\nminutes = 0.2\n";
    std::fs::write(&path, text_config).unwrap();
    let config = path.to_str().unwrap();
    assert!(pato_train(&["generate", config]).status.success());

    // A manifest cut short (a disk filled up, a copy interrupted): train refuses it instead of
    // retraining every model over it.
    let manifest = dir.path().join("run/manifest.json");
    std::fs::create_dir_all(manifest.parent().unwrap()).unwrap();
    std::fs::write(&manifest, "{\n  \"models\": {\n").unwrap();
    let out = pato_train(&["train", config]);
    assert!(!out.status.success());
    let msg = text(&out);
    assert!(msg.contains("manifest.json") && msg.contains("line 3") && msg.contains("delete"), "{msg}");
    assert_eq!(std::fs::read_to_string(&manifest).unwrap(), "{\n  \"models\": {\n", "left as it was");
    assert!(!dir.path().join("run/models").exists() && !dir.path().join("run/normalization.json").exists(), "nothing trained or written");

    // A damaged result file: the sweep runs nothing and names it.
    let result = dir.path().join("results/fleet_scaling");
    std::fs::create_dir_all(&result).unwrap();
    let ids: Vec<String> = pato_core::study::plan(&pato_core::config::ExperimentConfig::load(&path).unwrap()).into_iter().map(|j| j.id).collect();
    assert_eq!(ids.len(), 1);
    let file = dir.path().join("results").join(format!("{}.json", ids[0]));
    std::fs::write(&file, "{\"job\": ").unwrap();
    let out = pato_train(&["sweep", config]);
    assert!(!out.status.success());
    let msg = text(&out);
    assert!(msg.contains(&format!("{}.json", ids[0])) && msg.contains("pato-train sweep"), "{msg}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "{\"job\": ");
    assert_eq!(std::fs::read_dir(&result).unwrap().count(), 1, "no session was run");
    println!("{msg}");
}

/// A sweep of unassisted sessions (no models needed), one job at a time so a kill lands between
/// or inside jobs.
fn resumable_sweep(dir: &Path) -> PathBuf {
    let path = dir.join("resume.toml");
    let text = "name = \"resume\"\nreports_dir = \"reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"results\"\nparallel = 1\n\
        [studies.fleet_scaling]\noperators = 3\nrobots = [1, 2]\nmethods = [\"unassisted\"]\nminutes = 1.0\n";
    std::fs::write(&path, text).unwrap();
    path
}

/// The job result files under `results`, by path relative to it.
fn result_files(results: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(results.join("fleet_scaling"))
        .map(|entries| entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "json")).map(|p| (p.strip_prefix(results).unwrap().to_path_buf(), std::fs::read(&p).unwrap())).collect())
        .unwrap_or_default()
}

/// A result without its wall time (the one thing a rerun may change) and the tables of the report.
fn outcome(dir: &Path) -> (Vec<serde_json::Value>, serde_json::Value) {
    let jobs = result_files(&dir.join("results"))
        .values()
        .map(|bytes| {
            let mut v: serde_json::Value = serde_json::from_slice(bytes).unwrap();
            v.as_object_mut().unwrap().remove("wall_seconds");
            v
        })
        .collect();
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("reports/summary.json")).unwrap()).unwrap();
    (jobs, summary["tables"].clone())
}

#[test]
fn a_sweep_killed_mid_run_resumes_keeping_every_finished_result_byte_for_byte() {
    let whole = tempfile::tempdir().unwrap();
    let config = resumable_sweep(whole.path());
    let out = pato_train(&["sweep", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(pato_train(&["report", config.to_str().unwrap()]).status.success());
    let uninterrupted = outcome(whole.path());
    assert_eq!(uninterrupted.0.len(), 6);

    let killed = tempfile::tempdir().unwrap();
    let config = resumable_sweep(killed.path());
    let results = killed.path().join("results");
    let mut child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(["sweep", config.to_str().unwrap()]).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
    let start = std::time::Instant::now();
    while result_files(&results).is_empty() {
        assert!(child.try_wait().unwrap().is_none(), "the sweep ended before it was killed");
        assert!(start.elapsed().as_secs() < 300, "no result file within 5 minutes");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL: no cleanup runs
    child.wait().unwrap();
    let before = result_files(&results);
    assert!(!before.is_empty() && before.len() < 6, "killed inside the sweep: {} of 6 results", before.len());

    let out = pato_train(&["sweep", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!("{} with an up-to-date result, {} to run", before.len(), 6 - before.len())), "{}", text(&out));
    let after = result_files(&results);
    for (path, bytes) in &before {
        assert_eq!(after.get(path), Some(bytes), "{} was rewritten by the rerun", path.display());
    }
    assert_eq!(after.len(), 6);
    assert!(pato_train(&["report", config.to_str().unwrap()]).status.success());
    assert_eq!(outcome(killed.path()), uninterrupted, "the resumed sweep measured what an uninterrupted one does");
}

#[test]
fn several_training_seeds_train_calibrate_and_run_the_studies_each_on_their_own_models() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("seeds.toml");
    let tiny = tiny_config("seeds", "seeds = 2\n", TINY_GATE)
        + "[fleet]\nintended_tasks = [\"stack_left\"]\nq_rollouts = 2\nmax_episode_steps = 100\n\
        [studies]\nresults_dir = \"results\"\n[thriftydagger]\nq_update_steps = 20\n\
        [studies.user_study]\noperators = 1\nmethods = [\"pato\", \"thriftydagger\"]\ntasks_per_operator = 1\nmax_minutes = 0.2\n\
        [studies.fleet_scaling]\noperators = 1\nrobots = [1, 2]\nmethods = [\"pato\"]\nminutes = 0.1\n";
    std::fs::write(&config, tiny).unwrap();
    let c = config.to_str().unwrap();
    assert!(pato_train(&["generate", c]).status.success());
    let out = pato_train(&["train", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("(training seed 1)"), "{}", text(&out));
    let model = |run: &str| std::fs::read(dir.path().join(run).join("models/skill_ensemble.bpk")).unwrap();
    assert_ne!(model("run"), model("run-seed1"), "each seed trains its own models");
    let out = pato_train(&["calibrate", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(dir.path().join("run-seed1/thresholds.toml").exists());
    // The committed reports show the first seed's calibration; the others' stay in their run folder.
    assert!(dir.path().join("run-seed1/reports/calibration/thresholds.png").exists());
    let out = pato_train(&["sweep", c]);
    assert!(out.status.success(), "{}", text(&out));
    let result = |id: &str| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(dir.path().join(format!("results/{id}.json"))).unwrap()).unwrap() };
    let (first, second) = (result("user_study/seed0/op00-pato"), result("user_study/seed1/op01-pato"));
    assert_eq!(second["job"]["work"]["training_seed"], 1, "{second}");
    assert_ne!(first["fingerprint"], second["fingerprint"], "the seeds' models differ, so do their sessions' inputs");
    let out = pato_train(&["report", c, "--allow-dirty"]);
    assert!(out.status.success(), "{}", text(&out));
    let table = std::fs::read_to_string(dir.path().join("reports/user_study.md")).unwrap();
    assert!(table.contains("nested in 2 training seeds"), "{table}");
    let by_seed = std::fs::read_to_string(dir.path().join("reports/user_study_by_seed.md")).unwrap();
    assert!(by_seed.contains("demonstrations, training seed 0") && by_seed.contains("demonstrations, training seed 1"), "{by_seed}");
    let fleet = std::fs::read_to_string(dir.path().join("reports/fleet_scaling_by_seed.md")).unwrap();
    assert!(fleet.contains("demonstrations, 2 robots, training seed 1"), "{fleet}");
    // ThriftyDAgger++'s between-episode Q updates, from the results or, for results written
    // before they carried them, from the session folder's session.json.
    let q_rows = |table: &str| table.lines().filter(|l| l.contains("Q updates per session") && l.contains("thriftydagger")).count();
    assert_eq!(q_rows(&table), 1, "{table}");
    let path = dir.path().join("results/user_study/seed1/op01-thriftydagger.json");
    let mut value: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert!(value.as_object_mut().unwrap().remove("learning").is_some(), "{value}");
    std::fs::write(&path, value.to_string()).unwrap();
    assert!(pato_train(&["report", c, "--allow-dirty"]).status.success());
    let again = std::fs::read_to_string(dir.path().join("reports/user_study.md")).unwrap();
    assert_eq!(again, table, "the same figures from session.json");
}

#[test]
fn the_all_stages_command_reuses_an_evaluation_of_the_same_models() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("again.toml");
    let tiny = tiny_config("again", "", &format!("{TINY_GATE}[fleet]\nq_rollouts = 2\n"));
    std::fs::write(&config, tiny).unwrap();
    let c = config.to_str().unwrap();
    let out = pato_train(&[c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!text(&out).contains("reused: the same models"), "{}", text(&out));
    let evaluation = dir.path().join("run/evaluation.json");
    let first = std::fs::read(&evaluation).unwrap();
    let out = pato_train(&[c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("reused: the same models"), "{}", text(&out));
    assert_eq!(std::fs::read(&evaluation).unwrap(), first, "the evaluation file is kept as it was");
}

#[test]
fn an_environment_from_a_factory_loads_and_says_what_it_cannot_do() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, env: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, format!("name = \"mine\"\n{env}[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"Reacher-v5\"]\n[train]\nrun_dir = \"run\"\n")).unwrap();
        path
    };
    // Gymnasium's Reacher loads and steps, but has no scripted expert to generate D_pre with.
    let reacher = write("reacher.toml", "[env]\nname = \"reacher\"\nfactory = \"pato_sim.adapters.gymnasium:make\"\noptions = { id = \"Reacher-v5\" }\n");
    let out = pato_train(&["generate", reacher.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("Reacher-v5 has no scripted expert"), "{}", text(&out));
    // A package the bridge's Python cannot import: the error names the factory.
    let missing = write("missing.toml", "[env]\nname = \"mine\"\nfactory = \"no_such_lab_package.envs:make\"\n");
    let out = pato_train(&["generate", missing.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("no_such_lab_package.envs:make") && text(&out).contains("cannot import"), "{}", text(&out));
}

/// A copy of the LeRobot fixture (`pato-core/tests/fixtures/lerobot_lab`, written by LeRobot's
/// own writer) at `to`, with every file's bytes for comparing later.
fn lab_dataset_copy(to: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap().map(Result::unwrap) {
            if entry.file_type().unwrap().is_dir() { copy(&entry.path(), &to.join(entry.file_name())) } else { std::fs::copy(entry.path(), to.join(entry.file_name())).map(|_| ()).unwrap() }
        }
    }
    copy(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../pato-core/tests/fixtures/lerobot_lab/dataset"), to);
    files_under(to)
}

fn files_under(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = vec![];
    for path in std::fs::read_dir(root).unwrap().map(|e| e.unwrap().path()) {
        if path.is_dir() { out.extend(files_under(&path)) } else { out.push((path.clone(), std::fs::read(&path).unwrap())) }
    }
    out.sort();
    out
}

/// An experiment on the lab dataset in `data/`, with the tiny budgets of `tiny_config` and a
/// quarter of the episodes held out for calibration.
fn tiny_lab_config(name: &str) -> String {
    format!(
        "name = \"{name}\"\nreports_dir = \"reports\"\n[dataset]\npath = \"data\"\nsource = \"lerobot\"\n\
        [dataset.features]\nstate = [\"observation.state\", \"observation.environment_state\"]\naction = \"action\"\ngripper = \"gripper\"\neef_pos = \"observation.state\"\neef_pos_start = 0\nsubtask = \"subtask\"\n\
        [model.subgoal]\nsteps = 20\n[model.skill]\nsteps = 10\n[model.flat]\nsteps = 10\n\
        [train]\nrun_dir = \"run\"\neval_every = 5\nvalidation_fraction = 0.25\n[gate]\nsubgoal_samples = 64\nheld_out_episodes = 2\n"
    )
}

#[test]
fn a_lab_lerobot_dataset_trains_and_calibrates_end_to_end_by_the_quantile_rule_and_is_never_written() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let before = lab_dataset_copy(&data);
    let config = dir.path().join("lab.toml");
    std::fs::write(&config, tiny_lab_config("lab")).unwrap();
    let c = config.to_str().unwrap();
    // Every stage that exists: the dataset is read, not generated; no simulator stage runs.
    let out = pato_train(&[c]);
    let all = text(&out);
    assert!(out.status.success(), "{all}");
    assert!(all.contains("nothing to generate") && all.contains("8 episodes, 262 frames"), "{all}");
    for model in ["subgoal_cvae", "skill_ensemble", "flat_ensemble"] {
        assert!(all.contains(model), "{all}");
        assert!(dir.path().join(format!("run/models/{model}.bpk")).exists(), "{model}: {all}");
    }
    assert!(all.contains("ThriftyDAgger++: not prepared") && !dir.path().join("run/models/q_function.bpk").exists(), "{all}");
    assert!(all.contains("falling back from the max-margin rule to the quantile rule") && all.contains("label no decision point"), "{all}");
    assert!(all.contains("evaluate: skipped"), "{all}");
    let thresholds = std::fs::read_to_string(dir.path().join("run/thresholds.toml")).unwrap();
    assert!(thresholds.contains("rule = \"target_rate\"") && thresholds.contains("held_out = 2") && thresholds.contains("rollouts = 0"), "{thresholds}");
    let flat = std::fs::read_to_string(dir.path().join("run/thresholds_pato_flat.toml")).unwrap();
    assert!(flat.contains("rule = \"target_rate\""), "{flat}");
    let plots: Vec<String> = std::fs::read_dir(dir.path().join("reports/calibration")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(plots.len(), 3, "one plot per held-out episode and the threshold sweep: {plots:?}");
    let signals = std::fs::read_to_string(dir.path().join("run/calibration_signals.json")).unwrap();
    assert!(signals.contains("\"subtask\":\"reach\""), "the dataset's subtask labels go with the signals");
    assert_eq!(files_under(&data), before, "nothing is written into the lab's dataset");

    // Checkpoints of the same data and settings are reused.
    let again = text(&pato_train(&["train", c]));
    assert_eq!(again.matches("reused").count(), 3, "{again}");
    // The stages that need a simulator say so, and --force never deletes the lab's dataset.
    let out = pato_train(&["evaluate", c]);
    assert!(!out.status.success() && text(&out).contains("`env`") && text(&out).contains("needs a simulator"), "{}", text(&out));
    let out = pato_train(&["collect", c]);
    assert!(!out.status.success() && text(&out).contains("needs a simulator"), "{}", text(&out));
    let out = pato_train(&["generate", c, "--force"]);
    assert!(!out.status.success() && text(&out).contains("never writes it"), "{}", text(&out));
    assert_eq!(files_under(&data), before);
}

#[test]
fn a_lab_dataset_mapped_without_a_gripper_trains_and_calibrates_with_no_gripper_loss_or_normalisation() {
    let dir = tempfile::tempdir().unwrap();
    lab_dataset_copy(&dir.path().join("data"));
    let config = dir.path().join("lab.toml");
    std::fs::write(&config, tiny_lab_config("lab").replace("gripper = \"gripper\"", "gripper = \"none\"")).unwrap();
    let out = pato_train(&[config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    // Every action dimension is continuous, and normalised as one.
    let norm: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/normalization.json")).unwrap()).unwrap();
    assert_eq!((norm["action_mean"].as_array().unwrap().len(), norm["action_std"].as_array().unwrap().len()), (4, 4), "{norm}");
    assert_eq!(norm["gripper"], false, "{norm}");
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["models"]["skill_ensemble"]["loss_terms"], serde_json::json!(["continuous_mse"]), "no gripper cross-entropy: {manifest}");
    let everything = files_under(&dir.path().join("run"));
    let named = everything.iter().filter(|(p, bytes)| p.extension().is_some_and(|e| e == "json" || e == "csv" || e == "toml") && String::from_utf8_lossy(bytes).contains("gripper_cross_entropy")).count();
    assert_eq!(named, 0, "no file of the run names a gripper loss");
    // The same dataset mapped with its gripper trains one.
    let with = dir.path().join("with.toml");
    std::fs::write(&with, tiny_lab_config("with").replace("run_dir = \"run\"", "run_dir = \"run_with\"")).unwrap();
    let out = pato_train(&["train", with.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("run_with/manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["models"]["skill_ensemble"]["loss_terms"], serde_json::json!(["continuous_mse", "gripper_cross_entropy"]), "{manifest}");
    let norm = std::fs::read_to_string(dir.path().join("run_with/normalization.json")).unwrap();
    assert!(norm.contains("\"action_mean\"") && !norm.contains("\"gripper\""), "the gripper is a class, not normalised: {norm}");
}

#[test]
fn a_lab_dataset_of_an_older_lerobot_or_with_a_missing_feature_stops_train_naming_the_file_and_feature() {
    let dir = tempfile::tempdir().unwrap();
    lab_dataset_copy(&dir.path().join("data"));
    let info = dir.path().join("data/meta/info.json");
    let original = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, original.replace("\"v3.0\"", "\"v2.1\"")).unwrap();
    let config = dir.path().join("lab.toml");
    std::fs::write(&config, tiny_lab_config("lab")).unwrap();
    let out = pato_train(&["train", config.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("info.json") && text(&out).contains("`v2.1`") && text(&out).contains("convert"), "{}", text(&out));
    std::fs::write(&info, &original).unwrap();
    std::fs::write(&config, tiny_lab_config("lab").replace("\"observation.environment_state\"]", "\"observation.joints\"]")).unwrap();
    let out = pato_train(&["train", config.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("info.json") && text(&out).contains("`observation.joints`"), "{}", text(&out));
    assert!(!dir.path().join("run/models").exists(), "nothing is trained on a dataset that does not read");
}

#[test]
fn migrate_writes_an_old_layout_dataset_split_to_a_new_folder_and_asks_where_the_robot_ends() {
    use pato_core::data::{DatasetKind, DatasetWriter, Episode, Frame};
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("session");
    let spec = pato_sim_bridge::EnvSpec {
        name: "lab_arm".into(),
        observation_size: 3,
        observation_slices: vec![
            pato_sim_bridge::ObservationSlice { name: "eef_pos".into(), start: 0, size: 2 },
            pato_sim_bridge::ObservationSlice { name: "cube".into(), start: 2, size: 1 },
        ],
        observation_names: vec!["eef_pos.x".into(), "eef_pos.y".into(), "cube".into()],
        action_size: 2,
        action_low: vec![-1.0; 2],
        action_high: vec![1.0; 2],
        action_names: vec!["dx".into(), "gripper".into()],
        control_hz: 10.0,
        max_episode_steps: 50,
        tasks: vec!["push".into()],
        subtasks: vec!["reach".into()],
        default_expert_noise: 0.0,
        robot_state_size: None,
        gripper: true,
    };
    let frames = (0..4).map(|i| Frame::demonstration(vec![i as f32, 0.5, -1.0], vec![0.1, 1.0], "reach".into(), i == 3)).collect();
    let mut w = DatasetWriter::open(&old, &spec, DatasetKind::Demonstrations, false).unwrap();
    w.append(&Episode { task: "push".into(), seed: None, success: true, frames }).unwrap();
    let before = files_under(&old);
    // Not a built-in environment: its simulator cannot say where the robot's state ends.
    let out = pato_train(&["migrate", old.to_str().unwrap()]);
    assert!(!out.status.success() && text(&out).contains("--robot-state-size"), "{}", text(&out));
    let out = pato_train(&["migrate", old.to_str().unwrap(), "--robot-state-size", "2"]);
    assert!(out.status.success(), "{}", text(&out));
    let new = dir.path().join("session-split");
    assert!(text(&out).contains("wrote 1 episodes, 4 frames") && text(&out).contains("is as it was"), "{}", text(&out));
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(new.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!((info["features"]["observation.state"]["shape"][0].as_u64(), info["features"]["observation.environment_state"]["shape"][0].as_u64()), (Some(2), Some(1)), "{info}");
    assert_eq!(files_under(&old), before, "the original is only read");
    let out = pato_train(&["migrate", new.to_str().unwrap()]);
    assert!(out.status.success() && text(&out).contains("nothing to do"), "{}", text(&out));
}

#[test]
fn d_pre_records_its_cameras_as_lerobot_videos_resumes_them_and_refuses_to_add_them_later() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("cameras.toml");
    let cameras = "[dataset.cameras]\nd_pre = true\nnames = [\"front\", \"wrist\"]\nwidth = 64\nheight = 48\n";
    let with = |episodes: usize, cameras: &str| tiny_config("cameras", "", cameras).replace("episodes = 4", &format!("episodes = {episodes}"));
    std::fs::write(&config, with(2, cameras)).unwrap();
    let c = config.to_str().unwrap();
    let out = pato_train(&["generate", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("recording cameras front, wrist at 64x48") && text(&out).contains("camera frames:"), "{}", text(&out));
    // Resumed with the same cameras: the new episode gets its videos too.
    std::fs::write(&config, with(3, cameras)).unwrap();
    let out = pato_train(&["generate", c]);
    assert!(out.status.success(), "{}", text(&out));
    let data = dir.path().join("data");
    for camera in ["front", "wrist"] {
        for episode in 0..3 {
            assert!(data.join(format!("videos/observation.images.{camera}/chunk-000/file-{episode:03}.mp4")).exists(), "{camera} {episode}");
        }
    }
    assert!(std::fs::read_dir(data.join("videos/observation.images.front/chunk-000")).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().contains("partial")), "no partial video left");
    for script in ["lerobot_reader.py", "lerobot_act.py"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../pato-core/tests").join(script);
        let out = pato_sim_bridge::python_env::python_command().unwrap().arg(path).arg(&data).output().unwrap();
        assert!(out.status.success(), "{script}: {}", text(&out));
        if script == "lerobot_act.py" {
            assert!(text(&out).contains("cameras: observation.images.front, observation.images.wrist"), "{}", text(&out));
        }
    }
    // Cameras cannot be added to episodes recorded without them, nor taken away.
    let plain = dir.path().join("plain.toml");
    std::fs::write(&plain, with(4, "")).unwrap();
    let out = pato_train(&["generate", plain.to_str().unwrap()]);
    assert!(!out.status.success() && text(&out).contains("records cameras"), "{}", text(&out));
    std::fs::write(&config, with(4, &cameras.replace("width = 64", "width = 96"))).unwrap();
    let out = pato_train(&["generate", c]);
    assert!(!out.status.success() && text(&out).contains("cameras:") && text(&out).contains("96x48 now"), "{}", text(&out));
}

#[test]
fn a_recorded_sessions_successful_episodes_are_d_pre_for_the_next_experiment_and_the_session_is_never_written() {
    // An environment without a scripted expert gets D_pre from a person's unassisted session;
    // here the simulated operator records it, on blocks, so that the test needs no browser.
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("record.toml");
    std::fs::write(&first, tiny_config("record", "", "[fleet]\noutput_dir = \"collected\"\n")).unwrap();
    let out = pato_train(&["collect", first.to_str().unwrap(), "--method", "unassisted", "--robots", "1", "--minutes", "2"]);
    assert!(out.status.success(), "{}", text(&out));
    let session = dir.path().join("collected/unassisted-r1-m2-s0/dataset");
    let recorded = Dataset::open(&session).unwrap();
    let successes = recorded.episodes.iter().filter(|e| e.success).count();
    assert!(successes >= 3, "the operator's 2 minutes gave {successes} demonstrations");
    let before = files_under(&session);

    let next = dir.path().join("next.toml");
    let text_of = |dataset: &str| {
        let tiny = tiny_config("next", "", &format!("{TINY_GATE}[fleet]\noutput_dir = \"collected\"\nq_rollouts = 1\n"));
        tiny.replace("[dataset]\npath = \"data\"\nepisodes = 4\ntasks = [\"stack_left\", \"stack_right\"]\n", dataset)
    };
    std::fs::write(&next, text_of("[dataset]\npath = \"collected/unassisted-r1-m2-s0/dataset\"\nsource = \"session\"\n")).unwrap();
    let c = next.to_str().unwrap();
    let out = pato_train(&["generate", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!("its {successes} successful episodes of {} (", recorded.episodes.len())) && text(&out).contains("nothing to generate"), "{}", text(&out));
    let out = pato_train(&["generate", c, "--force"]);
    assert!(!out.status.success() && text(&out).contains("cannot be recorded again"), "{}", text(&out));
    let out = pato_train(&["train", c]);
    assert!(out.status.success(), "{}", text(&out));
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/manifest.json")).unwrap()).unwrap();
    let split = manifest["train_episodes"].as_array().unwrap().len() + manifest["validation_episodes"].as_array().unwrap().len();
    assert_eq!(split, successes, "only the successful episodes are demonstrations: {manifest}");
    let out = pato_train(&["calibrate", c]);
    assert!(out.status.success(), "{}", text(&out));
    // On its own held-out episodes (2 of them: gate.held_out_episodes), with no perturbed scenes
    // or rollouts, which would need a scripted expert the environment may lack.
    assert!(text(&out).contains("calibrate: 2 trajectories") && dir.path().join("run/thresholds.toml").exists(), "{}", text(&out));
    let out = pato_train(&["collect", c, "--method", "pato", "--robots", "2", "--minutes", "0.3"]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(files_under(&session), before, "the session's recording is input only");

    // A generator setting beside it is named.
    std::fs::write(&next, text_of("[dataset]\npath = \"collected/unassisted-r1-m2-s0/dataset\"\nsource = \"session\"\nepisodes = 4\n")).unwrap();
    let out = pato_train(&["generate", c]);
    assert!(!out.status.success() && text(&out).contains("dataset.episodes") && text(&out).contains("brings its own episodes"), "{}", text(&out));
}
