//! Thresholds a person chose survive: a hand edit of `thresholds.toml` or a tune-page save stays
//! in effect through re-runs of the main command and through a recalibration of new models,
//! the sweep's sessions run with it, `--use-calibrated` goes back, and every file replaced is in
//! the history. Calibration is a cached stage. All on the real binary and simulator.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

mod common;
use common::{TINY_GATE, pato_train, text, tiny_config};

/// A tiny blocks experiment with one PATO and one unassisted session in its studies, so that
/// the main command runs every stage. `skill_steps` is the skill ensemble's training budget:
/// changing it changes the models.
fn experiment(dir: &Path, skill_steps: usize) -> PathBuf {
    let path = dir.join("hand.toml");
    let text = tiny_config("hand", "", &format!("{TINY_GATE}[fleet]\nintended_tasks = [\"stack_left\"]\nq_rollouts = 2\nmax_episode_steps = 100\n"))
        .replace("[model.skill]\nsteps = 10\n", &format!("[model.skill]\nsteps = {skill_steps}\n"))
        + "[studies]\nresults_dir = \"results\"\n[studies.fleet_scaling]\noperators = 1\nrobots = [1]\nmethods = [\"pato\", \"unassisted\"]\nminutes = 0.1\n";
    std::fs::write(&path, text).unwrap();
    path
}

fn run(args: &[&str]) -> String {
    let out = pato_train(args);
    assert!(out.status.success(), "{args:?}: {}", text(&out));
    text(&out)
}

fn thresholds(dir: &Path) -> toml::Table {
    toml::from_str(&std::fs::read_to_string(dir.join("run/thresholds.toml")).unwrap()).unwrap()
}

fn float(t: &toml::Table, key: &str) -> f32 {
    t[key].as_float().unwrap() as f32
}

/// The thresholds the sweep's PATO session ran with, from its result file.
fn session_thresholds(dir: &Path) -> serde_json::Value {
    let result: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("results/fleet_scaling/r1-pato-op00.json")).unwrap()).unwrap();
    result["thresholds"].clone()
}

fn history(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let Ok(entries) = std::fs::read_dir(dir.join("run/thresholds.history")) else { return vec![] };
    let mut files: Vec<(String, Vec<u8>)> = entries.flatten().map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap())).collect();
    files.sort();
    files
}

/// Replaces the value of the top-level `key` (the values in effect, above every table).
fn edit_top_level(text: &str, key: &str, value: &str) -> String {
    let mut done = false;
    text.lines()
        .map(|l| {
            if !done && l.starts_with(&format!("{key} = ")) {
                done = true;
                format!("{key} = {value}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

#[test]
fn a_hand_edit_takes_effect_survives_re_runs_and_a_recalibration_and_use_calibrated_goes_back() {
    let dir = tempfile::tempdir().unwrap();
    let config = experiment(dir.path(), 10);
    let c = config.to_str().unwrap();
    let first = run(&[c, "--allow-dirty"]);
    assert!(first.contains("calibrate: 4 trajectories"), "{first}");
    let calibrated = thresholds(dir.path());
    let calibrated_gamma = float(&calibrated, "gamma");
    assert_eq!(calibrated["gamma_source"].as_str(), Some("calibrated"));

    // Nothing changed: calibration is reused, and so is every study result.
    let again = run(&[c, "--allow-dirty"]);
    assert!(again.contains("calibrate: reused"), "{again}");
    assert!(again.contains("2 with an up-to-date result, 0 to run"), "{again}");

    // The edit: gamma by hand, with a source of the person's own wording.
    let path = dir.path().join("run/thresholds.toml");
    let original = std::fs::read(&path).unwrap();
    let edited = edit_top_level(&String::from_utf8_lossy(&original), "gamma", "0.000001");
    let edited = edit_top_level(&edited, "gamma_source", "\"edited by hand\"");
    std::fs::write(&path, &edited).unwrap();
    let out = run(&[c, "--allow-dirty"]);
    assert!(out.contains("calibrate: reused") && out.contains("gamma 1.000e-6 [edited;"), "{out}");
    // The sweep reran the PATO session only, and it ran with the edit.
    assert!(out.contains("1 with an up-to-date result, 1 to run"), "{out}");
    let used = session_thresholds(dir.path());
    assert_eq!((used["gamma"].as_f64().unwrap() as f32, used["gamma_source"].as_str()), (1e-6, Some("edited")), "{used}");
    assert_eq!(used["omega"].as_f64().unwrap() as f32, float(&calibrated, "omega"), "{used}");
    // The reuse wrote nothing: the person's file is as they left it.
    assert_eq!(std::fs::read_to_string(&path).unwrap(), edited);
    assert!(history(dir.path()).is_empty());

    // New models (another skill budget): calibration runs again, the edit stays in effect and
    // both values are printed with what they catch.
    let config = experiment(dir.path(), 12);
    let out = run(&[c, "--allow-dirty"]);
    assert!(out.contains("calibrate: 4 trajectories"), "{out}");
    assert!(out.contains("`pato` gamma, edited, stays in effect: 1.000e-6: catches") && out.contains("the new calibration chose"), "{out}");
    assert!(out.contains("--use-calibrated"), "{out}");
    let after = thresholds(dir.path());
    assert_eq!((float(&after, "gamma"), after["gamma_source"].as_str()), (1e-6, Some("edited")));
    assert_eq!(after["omega_source"].as_str(), Some("calibrated"));
    let new_gamma = after["calibrated_gamma"]["value"].as_float().unwrap() as f32;
    assert_eq!(session_thresholds(dir.path())["gamma"].as_f64().unwrap() as f32, 1e-6);
    // The file the recalibration replaced is the edited one.
    let kept = history(dir.path());
    assert_eq!(kept.len(), 1, "{:?}", kept.iter().map(|k| &k.0).collect::<Vec<_>>());
    assert_eq!(String::from_utf8_lossy(&kept[0].1), edited);

    // --use-calibrated puts the new calibrated values in effect; the file before joins the history.
    let out = run(&["calibrate", config.to_str().unwrap(), "--use-calibrated"]);
    assert!(out.contains("`pato` uses its calibrated thresholds") && out.contains("calibrate: reused"), "{out}");
    let restored = thresholds(dir.path());
    assert_eq!((float(&restored, "gamma"), restored["gamma_source"].as_str()), (new_gamma, Some("calibrated")));
    let kept = history(dir.path());
    assert_eq!(kept.len(), 2);
    assert_eq!(kept[1].1, std::fs::read(dir.path().join("run/thresholds.history").join(&kept[1].0)).unwrap());
    assert!(String::from_utf8_lossy(&kept[1].1).contains("gamma_source = \"edited\""), "the file --use-calibrated replaced");
    assert_ne!(calibrated_gamma, 0.0);
}

#[test]
fn a_thresholds_file_with_a_bad_value_stops_calibration_naming_file_key_and_value_and_is_left_as_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    std::fs::write(&config, tiny_config("bad", "", &format!("{TINY_GATE}[fleet]\nq_rollouts = 2\n"))).unwrap();
    let c = config.to_str().unwrap();
    for stage in ["generate", "train", "calibrate"] {
        run(&[stage, c]);
    }
    let path = dir.path().join("run/thresholds.toml");
    let good = std::fs::read_to_string(&path).unwrap();
    let flat = dir.path().join("run/thresholds_pato_flat.toml");
    let cases = [
        (path.clone(), edit_top_level(&good, "gamma", "nan"), "`gamma` = NaN"),
        (path.clone(), edit_top_level(&good, "omega", "-0.5"), "`omega` = -0.5"),
        (path.clone(), edit_top_level(&good, "method", "\"pato_flat\""), "`method` = \"pato_flat\""),
        (path.clone(), edit_top_level(&good, "gamma", "\"small\""), "gamma"),
        (flat.clone(), edit_top_level(&std::fs::read_to_string(&flat).unwrap(), "gamma", "inf"), "`gamma` = inf"),
    ];
    for (file, damaged, named) in cases {
        let before = std::fs::read_to_string(&file).unwrap();
        std::fs::write(&file, &damaged).unwrap();
        for args in [vec!["calibrate", c], vec!["calibrate", c, "--recalibrate"]] {
            let out = pato_train(&args);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {}", text(&out));
            let msg = text(&out);
            assert!(msg.contains(file.file_name().unwrap().to_str().unwrap()) && msg.contains(named), "{named}: {msg}");
            assert_eq!(std::fs::read_to_string(&file).unwrap(), damaged, "left as the person wrote it");
        }
        // A session with the gate refuses it too, rather than asking always (NaN) or never.
        let out = pato_train(&["collect", c, "--method", if file == flat { "pato_flat" } else { "pato" }, "--minutes", "0.1"]);
        assert!(!out.status.success() && text(&out).contains(named), "{named}: {}", text(&out));
        std::fs::write(&file, before).unwrap();
    }
    assert!(!dir.path().join("run/thresholds.history").exists(), "nothing was replaced");
    let out = run(&["calibrate", c]);
    assert!(out.contains("calibrate: reused"), "{out}");
}

/// The tune server's address from its first line.
fn serve_tune(config: &str) -> (std::process::Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(["console", config, "--tune", "--port", "0"]).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().unwrap()).read_line(&mut first).unwrap();
    let url = first.split_whitespace().find(|w| w.starts_with("http://")).unwrap_or_else(|| panic!("no address in {first:?}"));
    (child, url.trim_start_matches("http://").trim_end_matches('/').to_string())
}

/// A POST from the tune page's own origin, as its script sends it; the answer's body.
fn post(address: &str, path: &str, body: &str) -> serde_json::Value {
    let mut stream = std::net::TcpStream::connect(address).unwrap();
    write!(stream, "POST {path} HTTP/1.1\r\nHost: {address}\r\nOrigin: http://{address}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len()).unwrap();
    let mut answer = String::new();
    stream.read_to_string(&mut answer).unwrap();
    let (head, body) = answer.split_once("\r\n\r\n").unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{answer}");
    serde_json::from_str(body).unwrap()
}

#[test]
fn a_tune_page_save_survives_re_runs_and_a_recalibration_and_restore_calibrated_goes_back() {
    let dir = tempfile::tempdir().unwrap();
    let config = experiment(dir.path(), 10);
    let c = config.to_str().unwrap();
    run(&[c, "--allow-dirty"]);
    let calibrated = thresholds(dir.path());
    let first_file = std::fs::read(dir.path().join("run/thresholds.toml")).unwrap();

    let (mut server, address) = serve_tune(c);
    let answer = post(&address, "/thresholds", "{\"omega\": 0.25, \"gamma\": 0.5}");
    assert_eq!((answer["omega"]["value"].as_f64(), answer["gamma"]["value"].as_f64(), answer["source"].as_str()), (Some(0.25), Some(0.5), Some("by hand")), "{answer}");
    assert_eq!(answer["history"]["files"].as_array().unwrap().len(), 1, "{answer}");
    let saved = thresholds(dir.path());
    assert_eq!((float(&saved, "omega"), saved["omega_source"].as_str()), (0.25, Some("by hand")));
    // The calibrated section and rule are the calibration's, not the person's.
    assert_eq!(saved["calibrated_omega"], calibrated["calibrated_omega"]);
    assert_eq!(saved["rule"], calibrated["rule"]);
    assert_eq!(history(dir.path())[0].1, first_file, "the calibrated file is kept");
    server.kill().unwrap();
    server.wait().unwrap();

    // Re-runs keep the save, and the sweep's PATO session runs with it.
    let out = run(&[c, "--allow-dirty"]);
    assert!(out.contains("calibrate: reused") && out.contains("omega 2.500e-1 [by hand;"), "{out}");
    let used = session_thresholds(dir.path());
    assert_eq!((used["omega"].as_f64(), used["gamma"].as_f64(), used["omega_source"].as_str()), (Some(0.25), Some(0.5), Some("by hand")), "{used}");
    // So does a recalibration of new models, printing both.
    experiment(dir.path(), 12);
    let out = run(&[c, "--allow-dirty"]);
    assert!(out.contains("`pato` omega, by hand, stays in effect: 2.500e-1") && out.contains("`pato` gamma, by hand, stays in effect: 5.000e-1"), "{out}");
    let after = thresholds(dir.path());
    assert_eq!((float(&after, "omega"), float(&after, "gamma"), after["gamma_source"].as_str()), (0.25, 0.5, Some("by hand")));
    assert_eq!(history(dir.path()).len(), 2);

    // "Restore calibrated" on the page: the new calibrated values in effect, the save in the history.
    let (mut server, address) = serve_tune(c);
    let answer = post(&address, "/restore", "{}");
    assert_eq!(answer["source"].as_str(), Some("calibrated"), "{answer}");
    let restored = thresholds(dir.path());
    assert_eq!(float(&restored, "omega"), restored["calibrated_omega"]["value"].as_float().unwrap() as f32);
    assert_eq!(restored["omega_source"].as_str(), Some("calibrated"));
    let kept = history(dir.path());
    assert_eq!(kept.len(), 3);
    assert!(String::from_utf8_lossy(&kept[2].1).contains("omega_source = \"by hand\""));
    assert_eq!(answer["history"]["files"].as_array().unwrap().len(), 3, "the page lists the history: {answer}");
    server.kill().unwrap();
    server.wait().unwrap();
}
