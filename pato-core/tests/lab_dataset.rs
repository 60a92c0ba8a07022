//! A lab's own LeRobot dataset (`tests/fixtures/lerobot_lab/dataset`, written by LeRobot's
//! writer) read through an experiment's feature mapping, and the bad inputs a lab may bring: an
//! older LeRobot version, a feature that is not there, shapes that do not hold. Each bad case is
//! the committed fixture copied into a temporary folder and damaged there.

use std::path::{Path, PathBuf};

use pato_core::config::ExperimentConfig;
use pato_core::data::{Dataset, DatasetError, DatasetKind, DatasetWriter};
use polars::prelude::*;

mod common;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot_lab/dataset")
}

/// The experiment on the dataset at `root` with `features` as its `[dataset.features]` body.
fn config(root: &Path, features: &str) -> ExperimentConfig {
    let text = format!("name = \"lab\"\n[dataset]\npath = {:?}\nsource = \"lerobot\"\n[dataset.features]\n{features}", root.display().to_string());
    ExperimentConfig::parse(&text, &root.with_file_name("lab.toml")).unwrap()
}

const MAPPING: &str = "state = [\"observation.state\", \"observation.environment_state\"]\naction = \"action\"\ngripper = \"gripper\"\neef_pos = \"observation.state\"\neef_pos_start = 0\nsubtask = \"subtask\"\n";

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &to.join(entry.file_name()));
        } else {
            std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
        }
    }
}

/// Every file under `root` with its bytes.
fn files(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = vec![];
    for entry in std::fs::read_dir(root).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() { out.extend(files(&path)) } else { out.push((path.clone(), std::fs::read(&path).unwrap())) }
    }
    out.sort();
    out
}

/// A copy of the fixture with `info.json` edited by `edit`.
fn with_info(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let root = dir.join("dataset");
    copy_dir(&fixture(), &root);
    let path = root.join("meta/info.json");
    let mut info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut info);
    std::fs::write(&path, serde_json::to_string_pretty(&info).unwrap()).unwrap();
    root
}

fn open_error(root: &Path, features: &str) -> (DatasetError, String) {
    let err = Dataset::open_for(&config(root, features)).expect_err("a bad dataset is refused");
    let text = err.to_string();
    (err, text)
}

#[test]
fn the_fixture_lerobot_wrote_reads_through_the_mapping_and_stays_as_it_was() {
    let before = files(&fixture());
    let dataset = Dataset::open_for(&config(&fixture(), MAPPING)).unwrap();
    assert!(dataset.is_lab() && dataset.kind() == DatasetKind::Demonstrations);
    let spec = dataset.spec();
    assert_eq!((dataset.episodes.len(), dataset.total_frames(), spec.control_hz), (8, 262, 10.0));
    assert_eq!(spec.name, "synthetic_gripper", "robot_type names the environment");
    assert_eq!(spec.observation_size, 7, "observation.state (4) and observation.environment_state (3) side by side");
    let slices: Vec<(&str, usize, usize)> = spec.observation_slices.iter().map(|s| (s.name.as_str(), s.start, s.size)).collect();
    assert_eq!(slices, [("eef_pos", 0, 3), ("observation.state[3..]", 3, 1), ("observation.environment_state", 4, 3)]);
    assert_eq!(spec.observation_names, ["eef.x", "eef.y", "eef.z", "gripper.opening", "cube.x", "cube.y", "cube.z"]);
    assert_eq!(spec.action_names, ["eef.dx", "eef.dy", "eef.dz", "gripper"]);
    assert_eq!(spec.tasks, ["place the cube on the left pad", "place the cube on the right pad"]);
    assert_eq!(spec.subtasks, ["reach", "grasp", "carry", "release"]);
    assert_eq!((spec.action_low[3], spec.action_high[3]), (-1.0, 1.0), "the gripper's commands bound it");

    // The values are the data file's, row for row: compared with polars' own reading of it.
    let df = ParquetReader::new(std::fs::File::open(fixture().join("data/chunk-000/file-000.parquet")).unwrap()).finish().unwrap();
    let row = |column: &str, i: usize| -> Vec<f32> { df.column(column).unwrap().array().unwrap().get_as_series(i).unwrap().f32().unwrap().into_no_null_iter().collect() };
    let episodes = dataset.load_episodes().unwrap();
    assert_eq!(episodes.iter().map(|e| e.len()).sum::<usize>(), 262);
    let (second, first_row) = (&episodes[1], dataset.episodes[1].from_index);
    assert_eq!(second.task, "place the cube on the right pad");
    assert_eq!(second.frames[0].observation, [row("observation.state", first_row), row("observation.environment_state", first_row)].concat());
    assert_eq!(second.frames[5].action, row("action", first_row + 5));
    assert_eq!(second.frames[0].subtask, "reach");
    assert!(second.frames.last().unwrap().done && second.success && second.seed.is_none());
    assert!(episodes.iter().flat_map(|e| &e.frames).all(|f| !f.decision_point && !f.unseen && !f.intervention), "LeRobot has no such labels");

    // Without a subtask mapping every frame is one subtask; another mapping is other data.
    let plain = Dataset::open_for(&config(&fixture(), "state = [\"observation.state\"]\naction = \"action\"\ngripper = \"gripper\"\neef_pos = \"observation.state\"\neef_pos_start = 0\n")).unwrap();
    assert_eq!((plain.spec().observation_size, plain.spec().subtasks.as_slice()), (4, ["episode".to_string()].as_slice()));
    assert_ne!(plain.content_hash, dataset.content_hash);
    assert_eq!(Dataset::open_for(&config(&fixture(), MAPPING)).unwrap().content_hash, dataset.content_hash, "the same files and mapping are the same data");
    assert_eq!(files(&fixture()), before, "reading writes nothing into the lab's dataset");
}

#[test]
fn an_older_lerobot_version_is_refused_naming_info_json_and_the_converter() {
    let dir = tempfile::tempdir().unwrap();
    let root = with_info(dir.path(), |info| info["codebase_version"] = "v2.1".into());
    let (err, text) = open_error(&root, MAPPING);
    assert!(matches!(err, DatasetError::LeRobotVersion { .. }), "{err:?}");
    assert!(text.contains("meta/info.json") && text.contains("`v2.1`") && text.contains("v3") && text.contains("convert_dataset_v21_to_v30"), "{text}");
    let (_, text) = open_error(&dir.path().join("nowhere"), MAPPING);
    assert!(text.contains("no LeRobot dataset") && text.contains("nowhere"), "{text}");
}

#[test]
fn a_mapped_feature_that_is_not_there_is_named_with_the_file() {
    let dir = tempfile::tempdir().unwrap();
    // Not in the schema at all.
    let (err, text) = open_error(&fixture(), &MAPPING.replace("\"observation.environment_state\"", "\"observation.joints\""));
    assert!(matches!(err, DatasetError::Feature { .. }), "{err:?}");
    assert!(text.contains("meta/info.json") && text.contains("`observation.joints`") && text.contains("dataset.features.state") && text.contains("observation.environment_state"), "lists what there is: {text}");
    let (_, text) = open_error(&fixture(), &MAPPING.replace("subtask = \"subtask\"", "subtask = \"phase\""));
    assert!(text.contains("`phase`") && text.contains("dataset.features.subtask"), "{text}");
    // In the schema, but no data file has it.
    let root = with_info(dir.path(), |info| info["features"]["observation.velocity"] = serde_json::json!({ "dtype": "float32", "shape": [3], "names": null }));
    let (_, text) = open_error(&root, &MAPPING.replace("\"observation.environment_state\"]", "\"observation.velocity\"]"));
    assert!(text.contains("data/chunk-000/file-000.parquet") && text.contains("`observation.velocity`") && text.contains("no column"), "{text}");
}

#[test]
fn shapes_that_do_not_hold_are_named_with_the_file_and_the_feature() {
    // The schema says 4 values, the rows hold 3.
    let dir = tempfile::tempdir().unwrap();
    let root = with_info(dir.path(), |info| info["features"]["observation.environment_state"]["shape"] = serde_json::json!([4]));
    let (err, text) = open_error(&root, MAPPING);
    assert!(matches!(err, DatasetError::BadValue { episode: 0, frame: 0, .. }), "{err:?}");
    assert!(text.contains("data/chunk-000/file-000.parquet") && text.contains("`observation.environment_state`") && text.contains("has 3 values") && text.contains("[4]"), "{text}");

    // An action that is not a 1-D float: a string, an integer, a matrix, a single value.
    for (action, words) in [("subtask", "is `string`"), ("frame_index", "is `int64`")] {
        let (_, text) = open_error(&fixture(), &MAPPING.replace("action = \"action\"", &format!("action = \"{action}\"")).replace("subtask = \"subtask\"\n", ""));
        assert!(text.contains("meta/info.json") && text.contains(&format!("`{action}`")) && text.contains(words) && text.contains("float32"), "{text}");
    }
    let dir = tempfile::tempdir().unwrap();
    let root = with_info(dir.path(), |info| info["features"]["action"]["shape"] = serde_json::json!([2, 2]));
    let (_, text) = open_error(&root, MAPPING);
    assert!(text.contains("`action`") && text.contains("[2, 2]") && text.contains("one dimension"), "{text}");
    let (_, text) = open_error(&fixture(), &MAPPING.replace("action = \"action\"", "action = \"timestamp\""));
    assert!(text.contains("`timestamp`") && text.contains("no dimension `gripper`"), "{text}");
    let (_, text) = open_error(&fixture(), &MAPPING.replace("action = \"action\"", "action = \"timestamp\"").replace("gripper = \"gripper\"", "gripper = \"timestamp[0]\""));
    assert!(text.contains("`timestamp`") && text.contains("has 1 value"), "{text}");
    // The gripper is the action's last dimension, or there is none: nothing is assumed.
    let (_, text) = open_error(&fixture(), &MAPPING.replace("gripper = \"gripper\"", "gripper = \"eef.dz\""));
    assert!(text.contains("`action`") && text.contains("`eef.dz` at dimension 2 of 4") && text.contains("\"none\""), "{text}");
    // The end-effector position must fit in its feature, and be placed where the feature has
    // more than its 3 values.
    let (_, text) = open_error(&fixture(), &MAPPING.replace("eef_pos_start = 0", "eef_pos_start = 2"));
    assert!(text.contains("`observation.state`") && text.contains("eef_pos_start = 2"), "{text}");
    let (_, text) = open_error(&fixture(), &MAPPING.replace("eef_pos_start = 0\n", ""));
    assert!(text.contains("`observation.state`") && text.contains("has 4 values") && text.contains("add dataset.features.eef_pos_start"), "{text}");
}

#[test]
fn generate_force_never_deletes_a_dataset_pato_did_not_write() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("dataset");
    copy_dir(&fixture(), &root);
    let before = files(&root);
    let spec = common::toy_spec(3, &["t"], &["s"]);
    let err = DatasetWriter::open(&root, &spec, DatasetKind::Demonstrations, true).err().expect("refused");
    assert!(matches!(err, DatasetError::NotOurs(_)) && err.to_string().contains("dataset.source = \"lerobot\""), "{err}");
    assert_eq!(files(&root), before);
    // Without --force it is not PATO's either, and the error says what to do.
    let err = DatasetWriter::open(&root, &spec, DatasetKind::Demonstrations, false).err().expect("refused").to_string();
    assert!(err.contains("pato.json") && err.contains("dataset.source"), "{err}");
}

#[test]
fn the_example_lab_experiment_reads_the_fixture() {
    let config = ExperimentConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/lab_lerobot.toml")).unwrap();
    assert!(config.is_lab_dataset() && config.env.is_none());
    let dataset = Dataset::open_for(&config).unwrap();
    assert_eq!(dataset.root.canonicalize().unwrap(), fixture().canonicalize().unwrap());
    assert_eq!(dataset.spec().observation_size, 7);
}
