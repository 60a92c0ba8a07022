//! `pato-train continual` end to end on a tiny blocks experiment (real MuJoCo): the models
//! retrained after a round are the ones the next round runs, with their recalibrated
//! thresholds; a round without a demonstration keeps the models in use; a round killed at any
//! of its stages resumes to the rounds of an uninterrupted run.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{TINY_GATE, copy_dir, pato_train, text, tiny_config};

/// A tiny experiment in `dir` with `[continual]` `rounds` rounds of `minutes` for 2 operators
/// on one robot each, warm retraining for 5 steps per model.
fn continual_config(dir: &Path, rounds: usize, minutes: f64) -> PathBuf {
    let path = dir.join("tiny.toml");
    let rest = format!("{TINY_GATE}[fleet]\nrobots = 1\nq_rollouts = 2\nmax_episode_steps = 300\n[continual]\nrounds = {rounds}\nminutes = {minutes}\nwarm_steps = 5\noperators = 2\noutput_dir = \"continual\"\n");
    std::fs::write(&path, tiny_config("tiny", "", &rest)).unwrap();
    path
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// A round's record without what the wall clock decides.
fn round_without_wall_time(path: &Path) -> serde_json::Value {
    let mut r = json(path);
    for s in r["sessions"].as_array_mut().unwrap() {
        s.as_object_mut().unwrap().remove("wall_seconds");
    }
    if let Some(t) = r.get_mut("retraining").and_then(|t| t.as_object_mut()) {
        t.remove("train_seconds");
        t.remove("calibrate_seconds");
    }
    r
}

fn rounds(dir: &Path, n: usize) -> Vec<serde_json::Value> {
    (1..=n).map(|r| round_without_wall_time(&dir.join(format!("continual/round-{r:02}/round.json")))).collect()
}

/// The values in effect of a thresholds file, with their sources.
fn in_effect(path: &Path) -> (f64, f64, String, String) {
    let t: toml::Value = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let f = |k: &str| t[k].as_float().unwrap();
    let s = |k: &str| t[k].as_str().unwrap().to_string();
    (f("omega"), f("gamma"), s("omega_source"), s("gamma_source"))
}

#[test]
fn each_round_runs_the_models_retrained_after_the_one_before_and_a_killed_round_resumes_to_the_same_rounds() {
    let whole = tempfile::tempdir().unwrap();
    let config = continual_config(whole.path(), 3, 3.0);
    let c = config.to_str().unwrap();
    // The D_pre models first, so that a killed run's copy starts from the same ones.
    for stage in ["generate", "train", "calibrate"] {
        let out = pato_train(&[stage, c]);
        assert!(out.status.success(), "{stage}: {}", text(&out));
    }
    let base = whole.path().to_path_buf();
    let trained = tempfile::tempdir().unwrap();
    copy_dir(&base, trained.path());

    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(["continual", c]).env("PATO_TRACE_WRITES", "1").output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let log = text(&out);
    let writes: Vec<(usize, PathBuf)> = String::from_utf8_lossy(&out.stderr)
        .lines()
        .filter_map(|l| l.strip_prefix("pato write ")?.split_once(": ").map(|(n, p)| (n.parse().unwrap(), PathBuf::from(p))))
        .collect();
    let expected = rounds(whole.path(), 3);
    let round_dir = |r: usize| whole.path().join(format!("continual/round-{r:02}"));

    // Round 1 runs D_pre's models; each later round the models retrained after the one before.
    assert_eq!(expected[0]["models"]["kind"], "d_pre", "{log}");
    let base_models = expected[0]["model_fingerprints"].clone();
    for r in 1..3 {
        let before = &expected[r - 1];
        assert_eq!(before["retraining"]["outcome"], "retrained", "round {r} brought demonstrations, so the models retrain after it: {log}");
        // D_pre's two tasks, then the operators' (stack_left): what the next round's labels call seen.
        assert_eq!(before["retraining"]["tasks"], serde_json::json!(["stack_left", "stack_right"]));
        assert_eq!(expected[r]["models"], serde_json::json!({ "kind": "round", "round": r, "warm": true }), "{log}");
        let run = round_dir(r).join("run");
        let m = json(&run.join("manifest.json"));
        let used = &expected[r]["model_fingerprints"];
        assert_ne!(used, &base_models, "round {} runs other models than D_pre's", r + 1);
        for model in ["subgoal_cvae", "skill_ensemble", "flat_ensemble"] {
            // The round ran the models retrained after the one before, each continuing the
            // checkpoint the round before ran.
            assert_eq!(used[model], m["models"][model]["fingerprint"], "round {}'s {model}", r + 1);
            assert_eq!(m["models"][model]["settings"]["continued_from"], expected[r - 1]["model_fingerprints"][model], "{model}: {m}");
            assert_eq!(m["models"][model]["steps"], 5, "warm retraining runs warm_steps: {m}");
        }
        // The session ran with the thresholds the retraining wrote, recalibrated (`continual`).
        let (omega, gamma, os, gs) = in_effect(&run.join("thresholds.toml"));
        assert!(!run.join("thresholds_pato_flat.toml").exists(), "a round calibrates PATO's gate alone: no arm runs the flat ablation");
        assert_eq!((os.as_str(), gs.as_str()), ("continual", "continual"));
        for operator in 0..2 {
            let session = json(&round_dir(r + 1).join(format!("operator-{operator:02}/session.json")));
            let used = |k: &str| session["thresholds"][k].as_f64().unwrap() as f32;
            assert_eq!((used("omega"), used("gamma")), (omega as f32, gamma as f32), "round {}'s gate, operator {operator}", r + 1);
            assert_eq!(session["thresholds"]["omega_source"], "continual");
        }
        // The training set holds D_pre and every demonstration so far, of both operators, with
        // who drove each step.
        let info = json(&round_dir(r).join("dataset/meta/info.json"));
        let demonstrations = |k: usize| expected[k]["sessions"].as_array().unwrap().iter().map(|s| s["demonstrations"].as_u64().unwrap()).sum::<u64>();
        let collected: u64 = (0..r).map(demonstrations).sum();
        assert_eq!(info["total_episodes"].as_u64().unwrap(), 4 + collected, "{info}");
        assert!(info["features"]["intervention"].is_object(), "{info}");
    }
    assert_eq!(expected[2]["retraining"]["outcome"], "last");

    // Killed inside round 2's second session, and between two of its retraining's models: each
    // rerun gives the same rounds. (A kill inside the calibration is the calibrate stage's own
    // crash test's; two points keep this test's four continual runs to three.)
    let in_round_2 = |part: &str| writes.iter().find(|(_, p)| p.to_string_lossy().contains(&format!("round-02/{part}"))).map(|(n, _)| *n);
    let points = [in_round_2("operator-01.partial"), in_round_2("run/models/skill_ensemble")];
    for n in points {
        let n = n.unwrap_or_else(|| panic!("round 2's writes: {writes:?}"));
        let killed = tempfile::tempdir().unwrap();
        copy_dir(trained.path(), killed.path());
        let c = killed.path().join("tiny.toml");
        let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(["continual", c.to_str().unwrap()]).env("PATO_KILL_AFTER_WRITE", n.to_string()).output().unwrap();
        assert_eq!(std::os::unix::process::ExitStatusExt::signal(&out.status), Some(libc::SIGKILL), "killed after write {n}: {}", text(&out));
        assert!(killed.path().join("continual/round-01/round.json").exists(), "round 1 was committed before the kill");
        let out = pato_train(&["continual", c.to_str().unwrap()]);
        assert!(out.status.success(), "{}", text(&out));
        assert!(text(&out).contains("round 1: reused"), "{}", text(&out));
        assert_eq!(rounds(killed.path(), 3), expected, "killed after write {n} and resumed");
    }
}

#[test]
fn a_round_without_a_demonstration_keeps_the_models_in_use() {
    let dir = tempfile::tempdir().unwrap();
    // 3 simulated seconds: no demonstration finishes.
    let config = continual_config(dir.path(), 2, 0.05);
    let out = pato_train(&["continual", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let log = text(&out);
    assert!(log.contains("no retraining: round 1 collected no demonstration"), "{log}");
    let r = rounds(dir.path(), 2);
    assert!(r[0]["sessions"].as_array().unwrap().iter().all(|s| s["demonstrations"] == 0), "{log}");
    assert_eq!(r[0]["retraining"]["outcome"], "skipped");
    assert_eq!(r[1]["models"]["kind"], "d_pre", "the models in use stay");
    assert_eq!(r[1]["model_fingerprints"], r[0]["model_fingerprints"]);
    assert!(!dir.path().join("continual/round-01/run").exists(), "nothing was trained");
    // The report of the rounds, with the command that made it.
    let report = std::fs::read_to_string(dir.path().join("continual/continual.md")).unwrap();
    assert!(report.contains("## tiny") && report.contains("| 2 | D_pre's | 2 | 0 |") && report.contains("pato-train continual"), "{report}");
    assert!(dir.path().join("continual/continual.png").exists());
}

#[test]
fn a_retraining_that_diverges_keeps_the_models_in_use_and_what_was_collected() {
    let dir = tempfile::tempdir().unwrap();
    let config = continual_config(dir.path(), 2, 3.0);
    // A rate no network survives: the first warm step's loss is not finite.
    let text_before = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, text_before.replace("warm_steps = 5\n", "warm_steps = 5\nwarm_learning_rate = 1e30\n")).unwrap();
    let out = pato_train(&["continual", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let log = text(&out);
    let r = rounds(dir.path(), 2);
    assert_eq!(r[0]["retraining"]["outcome"], "failed", "{log}");
    assert!(r[0]["retraining"]["reason"].as_str().unwrap().contains("diverged"), "{log}");
    assert!(log.contains("no retraining") && log.contains("the models in use stay"), "{log}");
    assert_eq!(r[1]["models"]["kind"], "d_pre", "the models in use stay");
    assert_eq!(r[1]["model_fingerprints"], r[0]["model_fingerprints"]);
    // Nothing collected is lost: round 1's sessions and the training set it wrote are there.
    assert!(r[0]["sessions"].as_array().unwrap().iter().any(|s| s["demonstrations"].as_u64().unwrap() > 0), "{log}");
    assert!(dir.path().join("continual/round-01/operator-00/dataset/meta/info.json").exists());
    assert!(dir.path().join("continual/round-01/dataset/meta/info.json").exists());
}

#[test]
fn a_config_without_continual_rounds_is_refused_with_what_to_set() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plain.toml");
    std::fs::write(&path, tiny_config("plain", "", "")).unwrap();
    let out = pato_train(&["continual", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("no [continual] section"), "{}", text(&out));
    // The console's background retraining needs the section too, and PATO.
    let out = pato_train(&["console", path.to_str().unwrap(), "--continual", "--port", "0"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("--continual") && text(&out).contains("no [continual] section"), "{}", text(&out));
    let with = dir.path().join("with.toml");
    std::fs::write(&with, tiny_config("with", "", "[continual]\n")).unwrap();
    let out = pato_train(&["console", with.to_str().unwrap(), "--continual", "--method", "unassisted", "--port", "0"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("--method pato"), "{}", text(&out));
}

#[test]
fn a_warm_start_continues_the_checkpoints_weights() {
    let dir = tempfile::tempdir().unwrap();
    let config = continual_config(dir.path(), 2, 3.0);
    let c = config.to_str().unwrap();
    for stage in ["generate", "train"] {
        let out = pato_train(&[stage, c]);
        assert!(out.status.success(), "{stage}: {}", text(&out));
    }
    let base = pato_core::config::ExperimentConfig::load(&config).unwrap();
    // One step at a rate too small to move anything: the weights must be the checkpoint's (a
    // fresh initialisation differs from them by about their own size).
    let mut warm = base.clone();
    warm.train.run_dir = dir.path().join("warm");
    warm.train.learning_rate = 1e-12;
    (warm.model.subgoal.steps, warm.model.skill.steps, warm.model.flat.steps) = (1, 1, 1);
    let device = burn::prelude::Device::flex();
    pato_core::train::train_all_from(&warm, &device, false, Some(&pato_core::train::RunFolder::new(base.run_dir()))).unwrap();
    let (before, after) = (pato_core::train::checkpoint_parameters(&base, &device).unwrap(), pato_core::train::checkpoint_parameters(&warm, &device).unwrap());
    for model in ["subgoal_cvae", "skill_ensemble", "flat_ensemble"] {
        let (b, a) = (&before[model], &after[model]);
        assert_eq!(b.keys().collect::<Vec<_>>(), a.keys().collect::<Vec<_>>(), "{model}");
        // The batch norms' running statistics follow the step's batch whatever the rate.
        let learnt = b.iter().filter(|(k, _)| !k.contains("running_"));
        let worst = learnt.map(|(k, v)| v.iter().zip(&a[k]).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max)).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "{model}: a weight moved by {worst} in one step at rate 1e-12: the warm start did not begin from the checkpoint");
    }
}

#[test]
fn the_main_command_runs_the_continual_study_as_sweep_jobs_and_reports_each_arm_against_frozen() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiny.toml");
    let rest = format!(
        "{TINY_GATE}[fleet]\nrobots = 1\nq_rollouts = 2\nmax_episode_steps = 300\n[continual]\nrounds = 2\nminutes = 2.0\nwarm_steps = 5\n\
         [studies]\nresults_dir = \"results\"\n[studies.continual]\noperators = 2\narms = [\"pato\", \"frozen\"]\nfirst_seed_arms = []\n"
    );
    std::fs::write(&path, tiny_config("tiny", "", &rest)).unwrap();
    let c = path.to_str().unwrap();
    let out = pato_train(&[c]);
    assert!(out.status.success(), "{}", text(&out));
    let log = text(&out);
    let result = |arm: &str| json(&dir.path().join(format!("results/continual/{arm}.json")));
    let (pato, frozen) = (result("pato"), result("frozen"));
    // Each arm is one job: its rounds, every operator's session in each.
    for (arm, r) in [("pato", &pato), ("frozen", &frozen)] {
        let rounds = r["continual"].as_array().unwrap_or_else(|| panic!("{arm}: {r}"));
        assert_eq!(rounds.len(), 2, "{arm}");
        for round in rounds {
            let operators: Vec<u64> = round["sessions"].as_array().unwrap().iter().map(|s| s["operator"].as_u64().unwrap()).collect();
            assert_eq!(operators, vec![0, 1], "{arm}: both operators share the assistant");
        }
    }
    let (p, f) = (&pato["continual"], &frozen["continual"]);
    assert_eq!(p[0]["retraining"]["outcome"], "retrained", "{log}");
    assert_eq!(p[1]["models"]["kind"], "round", "continual PATO's second round runs the retrained models");
    assert_eq!(f[0]["retraining"]["outcome"], "skipped");
    assert_eq!(f[1]["models"]["kind"], "d_pre", "frozen PATO keeps D_pre's models");
    // The same scenes for the same operator and round in both arms: the pairs the test uses.
    for round in 0..2 {
        for op in 0..2 {
            assert_eq!(p[round]["sessions"][op]["fleet_seed"], f[round]["sessions"][op]["fleet_seed"]);
        }
    }
    let md = std::fs::read_to_string(dir.path().join("reports/continual.md")).unwrap_or_else(|e| panic!("{e}: {log}"));
    assert!(md.contains("## pato") && md.contains("## frozen") && md.contains("## Against frozen"), "{md}");
    assert!(md.lines().any(|l| l.starts_with("| pato | demonstrations per minute")), "{md}");
    assert!(dir.path().join("reports/continual.png").is_file());
    // Run again: every job is reused.
    let again = pato_train(&["sweep", c]);
    assert!(text(&again).contains("0 to run"), "{}", text(&again));
}
