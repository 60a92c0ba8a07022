//! Damaged stored files are errors that name the file and what to do, never "absent"; a file
//! still being written (a temporary file a kill left behind) is never read as a result; and a
//! stage that refuses a damaged file has written nothing over what was there.

use std::path::{Path, PathBuf};

use pato_core::config::ExperimentConfig;
use pato_core::data::{Dataset, DatasetKind, DatasetWriter, Episode, Frame};
use pato_core::evaluate::Evaluation;
use pato_core::study::{self, Fingerprints, JobResult};
use pato_core::train::RunFolder;
use pato_sim_bridge::EnvSpec;

mod common;

/// A config in `dir` with its run and results folders inside it and one small study.
fn config(dir: &Path) -> ExperimentConfig {
    let text = "name = \"c\"\nreports_dir = \"reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"results\"\n\
        [studies.fleet_scaling]\noperators = 2\nrobots = [1]\nmethods = [\"unassisted\"]\nminutes = 1.0\n";
    let path = dir.join("c.toml");
    std::fs::write(&path, text).unwrap();
    ExperimentConfig::load(&path).unwrap()
}

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

/// Every file under `dir` with its bytes, to check that nothing was written or deleted.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = vec![];
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push((e.path(), std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_damaged_manifest_or_normalisation_file_is_an_error_naming_it_and_a_missing_one_is_not_trained() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunFolder::new(dir.path().join("run"));
    assert!(run.manifest_if_trained().unwrap().is_none(), "absent before training");
    let err = run.read_manifest().unwrap_err().to_string();
    assert!(err.contains("no trained models"), "{err}");

    // Truncated.
    write(&run.manifest_path(), "{\n  \"models\": {\n    \"subgoal_cvae\": {");
    let err = run.manifest_if_trained().unwrap_err().to_string();
    assert!(err.contains("manifest.json") && err.contains("line 3") && err.contains("delete") && err.contains("pato-train train"), "{err}");
    assert_eq!(err, run.read_manifest().unwrap_err().to_string());
    // Valid JSON of another shape (older code): the missing key is named.
    write(&run.manifest_path(), "{\"models\": {}}");
    let err = run.manifest_if_trained().unwrap_err().to_string();
    assert!(err.contains("manifest.json") && err.contains("train_episodes"), "{err}");

    write(&run.normalizer_path(), "[1, 2");
    let err = run.normalizer_if_any().unwrap_err().to_string();
    assert!(err.contains("normalization.json") && err.contains("line 1") && err.contains("pato-train train"), "{err}");
    std::fs::remove_file(run.normalizer_path()).unwrap();
    assert!(run.normalizer_if_any().unwrap().is_none());
}

fn result_of(config: &ExperimentConfig, job: &study::Job) -> JobResult {
    let fp = Fingerprints::of(config).unwrap();
    JobResult { job: job.clone(), fingerprint: fp.for_job(job).into(), code_version: "test".into(), wall_seconds: 1.0, intended_tasks: vec![], metrics: None, session_dir: None, bc: None, learning: None, thresholds: None, continual: None }
}

#[test]
fn a_damaged_result_stops_the_sweep_and_the_report_with_its_name_and_touches_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    let plan = study::plan(&config);
    assert_eq!(plan.len(), 2);
    let results = study::results_root(&config);
    let good = study::result_path(&results, &plan[0].id);
    write(&good, &serde_json::to_string_pretty(&result_of(&config, &plan[0])).unwrap());
    assert_eq!(study::pending(&config).unwrap().len(), 1, "the good result counts");
    let bad = study::result_path(&results, &plan[1].id);
    let full = serde_json::to_string_pretty(&result_of(&config, &plan[1])).unwrap();
    write(&bad, &full[..full.len() / 2]);
    let before = snapshot(dir.path());

    let err = study::pending(&config).unwrap_err().to_string();
    assert!(err.contains(&format!("{}.json", plan[1].id)) && err.contains("line") && err.contains("pato-train sweep"), "{err}");
    let err = study::run_sweep(&config, &burn::prelude::Device::flex(), None).unwrap_err().to_string();
    assert!(err.contains(&format!("{}.json", plan[1].id)), "{err}");
    let err = study::write_report(&config, &[], true).err().expect("refused").to_string();
    assert!(err.contains(&format!("{}.json", plan[1].id)), "{err}");
    assert_eq!(snapshot(dir.path()), before, "nothing written, deleted or overwritten");
    assert!(!config.reports_dir().exists());

    // A JSON file not named for a planned job is passed over as before (it may be anything).
    std::fs::remove_file(&bad).unwrap();
    write(&results.join("notes.json"), "{");
    let found = study::load_results(&[results.clone()], &Fingerprints::of(&config).unwrap(), &plan).unwrap();
    assert_eq!(found.len(), 1);
}

#[test]
fn a_damaged_timing_file_stops_the_report_before_it_writes() {
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    let results = study::results_root(&config);
    write(&results.join("timing.json"), "{\"fleet_scaling\": {\"jobs\": 2,");
    let err = study::write_report(&config, &[], true).err().expect("refused").to_string();
    assert!(err.contains("timing.json") && err.contains("delete"), "{err}");
    assert!(!config.reports_dir().exists());
}

#[test]
fn a_result_a_kill_left_half_written_is_a_temporary_file_that_no_reader_counts() {
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    let plan = study::plan(&config);
    let results = study::results_root(&config);
    let full = serde_json::to_string_pretty(&result_of(&config, &plan[0])).unwrap();
    // What the atomic writer leaves when killed: a temporary file beside the target, half or
    // all of the text in it, never the target's name.
    let folder = study::result_path(&results, &plan[0].id).parent().unwrap().to_path_buf();
    write(&folder.join(".tmpK1ll3d"), &full[..full.len() / 3]);
    write(&folder.join(".tmpC0mpl3"), &full);
    assert_eq!(study::pending(&config).unwrap().len(), 2, "neither counts as a result");
    let found = study::load_results(&[results.clone()], &Fingerprints::of(&config).unwrap(), &plan).unwrap();
    assert!(found.is_empty(), "{found:?}");
    // Renamed into place (the last step of a write), it is the job's result.
    std::fs::rename(folder.join(".tmpC0mpl3"), study::result_path(&results, &plan[0].id)).unwrap();
    assert_eq!(study::pending(&config).unwrap().len(), 1);
}

#[test]
fn a_damaged_evaluation_is_an_error_naming_it_and_stops_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    let run = RunFolder::new(config.run_dir());
    assert!(Evaluation::read(&run).unwrap().is_none());
    write(&run.evaluation_path(), "{\"episodes\": 50, \"achieved\": {\"stack_left\": 4");
    let err = Evaluation::read(&run).unwrap_err().to_string();
    assert!(err.contains("evaluation.json") && err.contains("line 1") && err.contains("pato-train evaluate"), "{err}");
    let err = study::write_report(&config, &[], true).err().expect("refused").to_string();
    assert!(err.contains("evaluation.json"), "{err}");
    assert!(!config.reports_dir().exists());
}

#[test]
fn damaged_thresholds_or_calibration_signals_are_errors_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    let run = RunFolder::new(config.run_dir());
    let method = pato_core::config::Method::Pato;
    assert!(pato_core::assist::Thresholds::load_method_if_calibrated(&config, method).unwrap().is_none());
    assert!(pato_core::assist::Thresholds::load_method(&config, method).unwrap_err().to_string().contains("pato-train calibrate"));
    let path = pato_core::assist::Thresholds::path(&run);
    write(&path, "method = \"pato\"\ngamma = 0.1\nomega = [\n");
    let err = pato_core::assist::Thresholds::load_method(&config, method).unwrap_err().to_string();
    assert!(err.contains("thresholds.toml") && err.contains("line") && err.contains("pato-train calibrate"), "{err}");

    assert!(pato_core::assist::read_calibration_signals(&run).unwrap().is_none());
    write(&run.root.join("calibration_signals.json"), "[{\"name\": \"held_out_0\"");
    let err = pato_core::assist::read_calibration_signals(&run).unwrap_err().to_string();
    assert!(err.contains("calibration_signals.json") && err.contains("pato-train calibrate"), "{err}");
}

fn spec() -> EnvSpec {
    common::toy_spec(1, &["left"], &["reach"])
}

/// Frame `i` of a 3-frame demonstration episode that succeeds at its last frame.
fn frame(i: usize) -> Frame {
    common::demo_frame(vec![i as f32], vec![0.1, 1.0], "reach", i == 2)
}

#[test]
fn the_dataset_hash_is_an_error_when_a_data_file_cannot_be_read_not_a_hash_of_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Demonstrations, false).unwrap();
    w.append(&Episode { task: "left".into(), seed: Some(1), success: true, frames: (0..3).map(frame).collect() }).unwrap();
    drop(w);
    let hash = Dataset::open(&root).unwrap().content_hash;
    assert_eq!(hash.len(), 16);
    assert_eq!(Dataset::open(&root).unwrap().content_hash, hash, "the same bytes, the same hash");
    // A data file that cannot be read (here: a folder in its place).
    let data = root.join("data/chunk-000/file-000.parquet");
    std::fs::remove_file(&data).unwrap();
    std::fs::create_dir(&data).unwrap();
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(err.contains("file-000.parquet"), "{err}");
}

#[test]
fn totals_in_info_json_beyond_the_episode_table_are_an_error_naming_it_and_totals_behind_it_are_the_crash_window() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Demonstrations, false).unwrap();
    for seed in 0..2 {
        w.append(&Episode { task: "left".into(), seed: Some(seed), success: true, frames: (0..3).map(frame).collect() }).unwrap();
    }
    drop(w);
    let info_path = root.join("meta/info.json");
    let original = std::fs::read_to_string(&info_path).unwrap();
    let edit = |key: &str, value: u64| {
        let mut info: serde_json::Value = serde_json::from_str(&original).unwrap();
        info[key] = value.into();
        std::fs::write(&info_path, info.to_string()).unwrap();
    };
    for (key, value, says) in [("total_episodes", 3, "says 3 episodes and 6 frames"), ("total_frames", 9, "says 2 episodes and 9 frames")] {
        edit(key, value);
        for err in [Dataset::open(&root).unwrap_err().to_string(), DatasetWriter::open(&root, &spec(), DatasetKind::Demonstrations, false).err().unwrap().to_string()] {
            assert!(err.contains("info.json") && err.contains(says) && err.contains("holds 2 episodes and 6 frames"), "{err}");
        }
    }
    // Behind the table: a crash between an episode's commit and info.json. The table is read,
    // and the writer brings info.json up to date.
    edit("total_episodes", 1);
    assert_eq!(Dataset::open(&root).unwrap().load_episodes().unwrap().len(), 2);
    drop(DatasetWriter::open(&root, &spec(), DatasetKind::Demonstrations, false).unwrap());
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
    assert_eq!(info["total_episodes"], 2, "{info}");
}

#[test]
fn an_unreadable_input_of_the_sweep_fingerprint_is_an_error_not_a_reason_to_rerun_every_job() {
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    // A folder where the manifest should be: it exists, and cannot be read.
    std::fs::create_dir_all(RunFolder::new(config.run_dir()).manifest_path()).unwrap();
    let err = study::pending(&config).unwrap_err().to_string();
    assert!(err.contains("manifest.json"), "{err}");
}

#[test]
fn a_damaged_thriftydagger_preparation_is_an_error_naming_it_not_unprepared() {
    use pato_core::assist::thrifty::ThriftyPreparation;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path());
    let run = RunFolder::new(config.run_dir());
    let err = ThriftyPreparation::load(&config).unwrap_err().to_string();
    assert!(err.contains("not prepared") && err.contains("pato-train train"), "absent: {err}");
    // Cut short mid-value, as a disk-full write outside the atomic writer would leave it.
    write(&ThriftyPreparation::path(&run), "# Written by `pato-train train`\nfingerprint = \"ab12\"\ntarget_rate = 0.0\nrollouts = ");
    let err = ThriftyPreparation::load(&config).unwrap_err().to_string();
    assert!(err.contains("thriftydagger.toml") && err.contains("line 4") && err.contains("delete it") && err.contains("pato-train train"), "{err}");
    assert!(!err.contains("not prepared"), "{err}");
    // Valid TOML of another shape (older code): the missing key is named.
    write(&ThriftyPreparation::path(&run), "fingerprint = \"ab12\"\n");
    let err = ThriftyPreparation::load(&config).unwrap_err().to_string();
    assert!(err.contains("thriftydagger.toml") && err.contains("target_rate"), "{err}");
    // Well-formed, but with values no preparation writes: refused before they reach a session.
    let whole = |discrepancy: &str, novelty: &str| {
        format!(
            "fingerprint = \"ab12\"\ntarget_rate = 0.01\nrollouts = 2\nrollout_successes = 1\nd_pre_transitions = 10\nrollout_transitions = 5\nswitch_back_discrepancy = {discrepancy}\ndiscrepancy_states = 10\ninitial_novelty = {novelty}\nheld_out_states = 4\n"
        )
    };
    for (discrepancy, novelty, key, line) in [("nan", "0.5", "switch_back_discrepancy", "line 7"), ("0.8", "-1.0", "initial_novelty", "line 9")] {
        write(&ThriftyPreparation::path(&run), &whole(discrepancy, novelty));
        let err = ThriftyPreparation::load(&config).unwrap_err().to_string();
        assert!(err.contains("thriftydagger.toml") && err.contains(key) && err.contains(line) && err.contains("pato-train train"), "{err}");
    }
}
