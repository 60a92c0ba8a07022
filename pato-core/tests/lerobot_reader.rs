//! Our datasets read the way LeRobot reads them: `lerobot_reader.py` (beside this file) loads
//! them with pyarrow and pandas in the project's Python as LeRobot v3's loader does (the task
//! text through the index of `tasks.parquet`, the statistics' schema, the features without a
//! null), for both kinds of dataset; and it fails on the faults older PATO datasets had.

use std::path::{Path, PathBuf};

use pato_core::data::{DatasetKind, DatasetWriter, Episode, Frame};
use pato_sim_bridge::EnvSpec;
use polars::prelude::*;

mod common;

fn spec() -> EnvSpec {
    common::toy_spec(3, &["stack on the left", "stack on the right"], &["reach", "lift"])
}

/// An episode; `assisted` gives it an operator, uncertainties and gate reasons on some steps.
fn episode(task: &str, n: usize, assisted: bool) -> Episode {
    let frames = (0..n)
        .map(|i| Frame {
            observation: vec![i as f32 * 0.1, -0.5, 1.0 / 3.0],
            action: vec![0.01 * i as f32, if i % 2 == 0 { 1.0 } else { -1.0 }],
            subtask: if i < n / 2 { "reach".into() } else { "lift".into() },
            decision_point: i == n / 2,
            unseen: false,
            intervention: assisted && i % 3 == 0,
            task_uncertainty: (assisted && i % 2 == 0).then_some(0.25 + i as f32),
            policy_uncertainty: (assisted && i % 3 != 0).then_some(1e-3 * i as f32),
            gate_reason: (assisted && i % 3 == 0).then(|| "uncertain_task".to_string()),
            done: i == n - 1,
            success: i == n - 1,
            pose: None,
        })
        .collect();
    Episode { task: task.into(), seed: assisted.then_some(3), success: true, frames }
}

fn write(root: &Path, kind: DatasetKind, episodes: &[Episode]) {
    let mut w = DatasetWriter::open(root, &spec(), kind, false).unwrap();
    for e in episodes {
        w.append(e).unwrap();
    }
}

/// Runs the reader on `roots`: whether every dataset passed, and its report.
fn read_as_lerobot(roots: &[&Path]) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lerobot_reader.py");
    let out = pato_sim_bridge::python_env::python_command().expect("the project's Python is available").arg(script).args(roots).output().expect("the reader runs");
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

fn datasets(dir: &Path) -> (PathBuf, PathBuf) {
    let (demos, session) = (dir.join("demonstrations"), dir.join("session"));
    write(&demos, DatasetKind::Demonstrations, &[episode("stack on the left", 6, false), episode("stack on the right", 9, false), episode("stack on the left", 1, false)]);
    // The second episode is the operator's alone: no gate ran in it.
    let mut unassisted = episode("stack on the right", 4, false);
    unassisted.frames.iter_mut().for_each(|f| f.intervention = true);
    write(&session, DatasetKind::Session, &[episode("stack on the right", 7, true), unassisted, episode("stack on the left", 5, true)]);
    (demos, session)
}

#[test]
fn both_kinds_of_dataset_read_as_lerobot_reads_them() {
    let dir = tempfile::tempdir().unwrap();
    let (demos, session) = datasets(dir.path());
    let (ok, report) = read_as_lerobot(&[&demos, &session]);
    println!("{report}");
    assert!(ok, "{report}");
    assert!(report.contains("2 of 2 datasets"), "{report}");
    assert!(report.contains("'stack on the left', 'stack on the right'"), "the task texts are the index: {report}");
}

#[test]
fn the_reader_finds_a_task_index_that_is_not_the_task_text_and_a_null() {
    let dir = tempfile::tempdir().unwrap();
    let (demos, session) = datasets(dir.path());
    // tasks.parquet as a plain table (no pandas index), as an older PATO wrote it.
    let tasks = demos.join("meta/tasks.parquet");
    let mut df = ParquetReader::new(std::fs::File::open(&tasks).unwrap()).finish().unwrap();
    ParquetWriter::new(std::fs::File::create(&tasks).unwrap()).finish(&mut df).unwrap();
    // A null uncertainty, as an older PATO wrote for a step without one.
    let data = session.join("data/chunk-000/file-000.parquet");
    let mut df = ParquetReader::new(std::fs::File::open(&data).unwrap()).finish().unwrap();
    let n = df.height();
    df.replace("task_uncertainty", Column::new("task_uncertainty".into(), (0..n).map(|i| (i > 0).then_some(0.5f32)).collect::<Vec<_>>())).unwrap();
    ParquetWriter::new(std::fs::File::create(&data).unwrap()).finish(&mut df).unwrap();

    let (ok, report) = read_as_lerobot(&[&demos, &session]);
    assert!(!ok, "{report}");
    assert!(report.contains("tasks.parquet") && report.contains("task_index"), "{report}");
    assert!(report.contains("task_uncertainty has 1 nulls"), "{report}");
}

/// Runs `lerobot_act.py` (beside this file) on `roots`: whether every dataset passed, and its report.
fn check_for_act(roots: &[&Path]) -> (bool, String) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lerobot_act.py");
    let out = pato_sim_bridge::python_env::python_command().expect("the project's Python is available").arg(script).args(roots).output().expect("the check runs");
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn lerobots_act_finds_the_environment_state_with_its_statistics_only_where_the_state_is_split() {
    let dir = tempfile::tempdir().unwrap();
    let mut split = spec();
    split.observation_slices = vec![
        pato_sim_bridge::ObservationSlice { name: "eef".into(), start: 0, size: 2 },
        pato_sim_bridge::ObservationSlice { name: "cube".into(), start: 2, size: 1 },
    ];
    split.robot_state_size = Some(2);
    let root = dir.path().join("split");
    let mut w = DatasetWriter::open(&root, &split, DatasetKind::Session, false).unwrap();
    w.append(&episode("stack on the left", 5, true)).unwrap();
    let whole = dir.path().join("whole");
    write(&whole, DatasetKind::Demonstrations, &[episode("stack on the left", 4, false)]);
    let (ok, report) = check_for_act(&[&root]);
    assert!(ok && report.contains("observation.environment_state (1)") && report.contains("observation.state (2)"), "{report}");
    // Everything in observation.state: what ACT refused before the split.
    let (ok, report) = check_for_act(&[&whole]);
    assert!(!ok && report.contains("at least one image or the environment state"), "{report}");
    // Statistics ACT normalises by must be there.
    let stats = root.join("meta/stats.json");
    let mut s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    s.as_object_mut().unwrap().remove("observation.environment_state");
    std::fs::write(&stats, s.to_string()).unwrap();
    let (ok, report) = check_for_act(&[&root]);
    assert!(!ok && report.contains("stats.json") && report.contains("no statistics for `observation.environment_state`"), "{report}");
}
