//! The dataset format: what is written is exactly what is read, commits are per episode, and bad
//! values are named.

use pato_core::data::{Dataset, DatasetError, DatasetKind, DatasetWriter, Episode, Frame};
use pato_sim_bridge::EnvSpec;

mod common;

fn spec() -> EnvSpec {
    common::toy_spec(3, &["left", "right"], &["reach", "lift"])
}

fn episode(task: &str, n: usize, offset: f32) -> Episode {
    let frames = (0..n)
        .map(|i| Frame {
            observation: vec![offset + i as f32 * 0.1, -0.5, 1.0 / 3.0],
            action: vec![0.01 * i as f32, if i % 2 == 0 { 1.0 } else { -1.0 }],
            subtask: if i < n / 2 { "reach".into() } else { "lift".into() },
            decision_point: i == n / 2,
            unseen: i == 1,
            intervention: i % 3 == 0,
            task_uncertainty: if i % 2 == 0 { Some(0.25 + i as f32) } else { None },
            policy_uncertainty: Some(1e-6 * i as f32),
            gate_reason: (i % 3 == 0).then(|| "uncertain_task".to_string()),
            done: i == n - 1,
            success: i == n - 1 && task == "left",
            pose: None,
        })
        .collect();
    Episode { task: task.into(), seed: Some(7 + n as u64), success: task == "left", frames }
}

#[test]
fn reading_back_yields_exactly_what_was_written() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let written = vec![episode("left", 5, 0.0), episode("right", 8, 10.0), episode("left", 1, -3.0)];
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    for e in &written {
        w.append(e).unwrap();
    }
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.episodes.len(), 3);
    assert_eq!(ds.total_frames(), 14);
    assert_eq!(ds.load_episodes().unwrap(), written);

    // LeRobot v3 layout and schema.
    for f in ["meta/info.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet"] {
        assert!(root.join(f).exists(), "{f} missing");
    }
    let info = json(&root.join("meta/info.json"));
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["fps"], 10, "LeRobot's fps is an integer");
    assert_eq!(info["total_episodes"], 3);
    assert_eq!(info["features"]["observation.state"]["names"][1], "pos.y");
    assert_eq!(info["features"]["action"]["shape"][0], 2);
    let keys: Vec<&str> = info.as_object().unwrap().keys().map(String::as_str).collect();
    let lerobot = ["chunks_size", "codebase_version", "data_files_size_in_mb", "data_path", "features", "fps", "robot_type", "splits", "total_episodes", "total_frames", "total_tasks", "video_files_size_in_mb", "video_path"];
    assert_eq!(keys, lerobot, "LeRobot's keys only");
    let pato = json(&root.join("meta/pato.json"));
    assert_eq!((pato["kind"].as_str(), pato["env"]["name"].as_str()), (Some("session"), Some("toy")));

    // Statistics: per numeric feature, per dataset and per episode; strings have none.
    let stats = json(&root.join("meta/stats.json"));
    assert_eq!(stats["action"]["count"], serde_json::json!([14]));
    assert_eq!(stats["observation.state"]["min"].as_array().unwrap().len(), 3);
    for stat in ["min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"] {
        assert!(stats["timestamp"][stat].is_array(), "{stat}");
    }
    // As stored, the sentinel of the steps without one included.
    assert_eq!(stats["task_uncertainty"]["count"], serde_json::json!([14]));
    assert_eq!(stats["task_uncertainty"]["min"], serde_json::json!([-1.0]));
    assert!(stats.get("subtask").is_none() && stats.get("gate_reason").is_none());
    let episodes = parquet(&root.join("meta/episodes/chunk-000/file-000.parquet"));
    assert!(episodes.column("stats/action/q99").is_ok() && episodes.column("meta/episodes/file_index").is_ok());

    // No nulls: a step without an uncertainty holds -1, one without a gate reason "".
    let data = parquet(&root.join("data/chunk-000/file-000.parquet"));
    for c in data.columns() {
        assert_eq!(c.null_count(), 0, "{} has nulls", c.name());
    }
    assert_eq!(data.column("task_uncertainty").unwrap().f32().unwrap().get(1), Some(-1.0));
    assert_eq!(data.column("gate_reason").unwrap().str().unwrap().get(1), Some(""));
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn parquet(path: &std::path::Path) -> polars::prelude::DataFrame {
    use polars::prelude::*;
    ParquetReader::new(std::fs::File::open(path).unwrap()).finish().unwrap()
}

#[test]
fn demonstrations_have_no_operator_or_gate_columns_and_refuse_values_for_them() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let plain = |task: &str, n: usize| {
        let mut e = episode(task, n, 0.0);
        for f in &mut e.frames {
            (f.intervention, f.task_uncertainty, f.policy_uncertainty, f.gate_reason) = (false, None, None, None);
        }
        e
    };
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Demonstrations, false).unwrap();
    w.append(&plain("left", 4)).unwrap();
    let err = w.append(&episode("right", 4, 0.0)).unwrap_err().to_string();
    assert!(err.contains("frame 0") && err.contains("demonstrations") && err.contains("session"), "{err}");
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.kind(), DatasetKind::Demonstrations);
    assert_eq!(ds.load_episodes().unwrap(), vec![plain("left", 4)]);
    let features = &ds.info.features;
    for column in ["intervention", "task_uncertainty", "policy_uncertainty", "gate_reason"] {
        assert!(!features.contains_key(column), "{column}");
        assert!(parquet(&root.join("data/chunk-000/file-000.parquet")).column(column).is_err(), "{column}");
    }
    // The other kind is not appended to it.
    let err = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).err().unwrap().to_string();
    assert!(err.contains("demonstrations dataset"), "{err}");
}

#[test]
fn a_dataset_of_an_older_pato_is_refused_with_how_to_regenerate_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    std::fs::create_dir_all(root.join("meta")).unwrap();
    std::fs::write(root.join("meta/info.json"), r#"{"codebase_version": "v3.0", "fps": 10.0, "features": {}, "pato": {"format_version": 1}}"#).unwrap();
    for err in [Dataset::open(&root).unwrap_err().to_string(), DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).err().unwrap().to_string()] {
        assert!(err.contains("older PATO") && err.contains("--force") && err.contains(&root.display().to_string()), "{err}");
    }
}

#[test]
fn files_derived_from_the_episode_table_are_repaired_after_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    w.append(&episode("left", 4, 0.0)).unwrap();
    let (info, stats) = (std::fs::read(root.join("meta/info.json")).unwrap(), std::fs::read(root.join("meta/stats.json")).unwrap());
    w.append(&episode("right", 6, 1.0)).unwrap();
    drop(w);
    // Killed after the commit of the second episode, before its info and statistics.
    std::fs::write(root.join("meta/info.json"), &info).unwrap();
    std::fs::write(root.join("meta/stats.json"), &stats).unwrap();
    DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    assert_eq!(json(&root.join("meta/info.json"))["total_frames"], 10);
    assert_eq!(json(&root.join("meta/stats.json"))["index"]["count"], serde_json::json!([10]));
}

#[test]
fn appending_after_reopening_continues_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    w.append(&episode("left", 4, 0.0)).unwrap();
    drop(w);
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    assert_eq!(w.episodes().len(), 1);
    w.append(&episode("right", 6, 1.0)).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let eps = ds.load_episodes().unwrap();
    assert_eq!(eps, vec![episode("left", 4, 0.0), episode("right", 6, 1.0)]);
    assert_eq!(ds.episodes[1].from_index, 4);

    // force starts over
    let w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, true).unwrap();
    assert!(w.episodes().is_empty());
}

#[test]
fn a_different_environment_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap().append(&episode("left", 3, 0.0)).unwrap();
    let mut other = spec();
    other.action_size = 3;
    other.action_low.push(-1.0);
    other.action_high.push(1.0);
    other.action_names.push("dz".into());
    match DatasetWriter::open(&root, &other, DatasetKind::Session, false) {
        Err(DatasetError::SpecMismatch { .. }) => {}
        other => panic!("expected SpecMismatch, got {:?}", other.err()),
    }
}

#[test]
fn a_dataset_recorded_otherwise_is_refused_and_kept() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let recording = |speed: f32| serde_json::json!({ "tasks": ["left"], "seed": 0, "expert_noise": 0.1, "expert_speed": speed });
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    w.ensure_recording(recording(1.0)).unwrap();
    w.append(&episode("left", 3, 0.0)).unwrap();
    let mut again = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    again.ensure_recording(recording(1.0)).unwrap();
    match DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap().ensure_recording(recording(0.1)) {
        Err(e @ DatasetError::RecordingMismatch { .. }) => {
            let text = e.to_string();
            assert!(text.contains("expert_speed: 1.0 recorded, 0.10000000149011612 now"), "{text}");
            assert!(text.contains(&root.display().to_string()), "{text}");
        }
        other => panic!("expected RecordingMismatch, got {other:?}"),
    }
    assert_eq!(Dataset::open(&root).unwrap().load_episodes().unwrap().len(), 1, "nothing recorded is lost");
    // The expert's step cap joined the settings later: an older dataset without it is resumed,
    // one recorded with another cap is refused.
    let capped = |cap: usize| serde_json::json!({ "tasks": ["left"], "seed": 0, "expert_noise": 0.1, "expert_speed": 1.0, "step_cap": cap });
    DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap().ensure_recording(capped(120)).unwrap();
    let root2 = dir.path().join("ds2");
    let mut w = DatasetWriter::open(&root2, &spec(), DatasetKind::Session, false).unwrap();
    w.ensure_recording(capped(3600)).unwrap();
    w.append(&episode("left", 3, 0.0)).unwrap();
    match DatasetWriter::open(&root2, &spec(), DatasetKind::Session, false).unwrap().ensure_recording(capped(25714)) {
        Err(e @ DatasetError::RecordingMismatch { .. }) => assert!(e.to_string().contains("step_cap: 3600 recorded, 25714 now"), "{e}"),
        other => panic!("expected RecordingMismatch, got {other:?}"),
    }
}

#[test]
fn bad_episodes_are_refused_and_nothing_written_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    w.append(&episode("left", 3, 0.0)).unwrap();
    let mut nan = episode("right", 3, 0.0);
    nan.frames[2].observation[1] = f32::NAN;
    let err = w.append(&nan).unwrap_err().to_string();
    assert!(err.contains("frame 2") && err.contains("NaN"), "{err}");
    let mut negative = episode("right", 3, 0.0);
    negative.frames[1].policy_uncertainty = Some(-0.5);
    let err = w.append(&negative).unwrap_err().to_string();
    assert!(err.contains("frame 1") && err.contains("policy_uncertainty") && err.contains("not a variance"), "{err}");
    let mut unknown = episode("up", 3, 0.0);
    unknown.task = "up".into();
    assert!(w.append(&unknown).unwrap_err().to_string().contains("`up`"));
    assert_eq!(Dataset::open(&root).unwrap().load_episodes().unwrap(), vec![episode("left", 3, 0.0)]);
}

#[test]
fn a_missing_dataset_says_how_to_make_one() {
    let dir = tempfile::tempdir().unwrap();
    let err = Dataset::open(&dir.path().join("nothing")).unwrap_err().to_string();
    assert!(err.contains("nothing") && err.contains("generate"), "{err}");
}

#[test]
fn nan_in_a_data_file_is_named_on_read() {
    use polars::prelude::*;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    w.append(&episode("left", 4, 0.0)).unwrap();
    // Corrupt one value the way a broken external tool might.
    let path = root.join("data/chunk-000/file-000.parquet");
    let mut df = ParquetReader::new(std::fs::File::open(&path).unwrap()).finish().unwrap();
    let mut b = ListPrimitiveChunkedBuilder::<Float32Type>::new("action".into(), 4, 8, DataType::Float32);
    for i in 0..4 {
        b.append_slice(&[if i == 2 { f32::NAN } else { 0.0 }, 1.0]);
    }
    df.replace("action", b.finish().into_series().into_column()).unwrap();
    ParquetWriter::new(std::fs::File::create(&path).unwrap()).finish(&mut df).unwrap();
    let err = Dataset::open(&root).unwrap().load_episodes().unwrap_err().to_string();
    assert!(err.contains("episode 0, frame 2") && err.contains("`action`") && err.contains("NaN"), "{err}");
}

/// `spec()` with the robot's state (`pos.x`, `pos.y`) apart from the scene's (`cube`).
fn split_spec() -> EnvSpec {
    let mut s = spec();
    s.observation_slices = vec![
        pato_sim_bridge::ObservationSlice { name: "pos".into(), start: 0, size: 2 },
        pato_sim_bridge::ObservationSlice { name: "cube".into(), start: 2, size: 1 },
    ];
    s.observation_names = vec!["pos.x".into(), "pos.y".into(), "cube".into()];
    s.robot_state_size = Some(2);
    s
}

fn write_all(root: &std::path::Path, spec: &EnvSpec, episodes: &[Episode]) {
    let mut w = DatasetWriter::open(root, spec, DatasetKind::Session, false).unwrap();
    for e in episodes {
        w.append(e).unwrap();
    }
}

#[test]
fn the_robots_state_is_stored_apart_from_the_scenes_and_read_back_whole() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let written = vec![episode("left", 5, 0.0), episode("right", 3, 10.0)];
    write_all(&root, &split_spec(), &written);
    let info = json(&root.join("meta/info.json"));
    let (state, scene) = (&info["features"]["observation.state"], &info["features"]["observation.environment_state"]);
    assert_eq!((state["shape"][0].as_u64(), state["names"].clone()), (Some(2), serde_json::json!(["pos.x", "pos.y"])), "{info}");
    assert_eq!((scene["shape"][0].as_u64(), scene["names"].clone()), (Some(1), serde_json::json!(["cube"])), "{info}");
    let df = parquet(&root.join("data/chunk-000/file-000.parquet"));
    let scene_values: Vec<f32> = df.column("observation.environment_state").unwrap().list().unwrap().get_as_series(0).unwrap().f32().unwrap().into_no_null_iter().collect();
    assert_eq!(scene_values, vec![1.0 / 3.0], "the scene's values, not the robot's");
    // LeRobot's policies normalise each by its own statistics.
    let stats = json(&root.join("meta/stats.json"));
    assert_eq!(stats["observation.state"]["mean"].as_array().map(Vec::len), Some(2), "{stats}");
    assert_eq!(stats["observation.environment_state"]["mean"].as_array().map(Vec::len), Some(1), "{stats}");
    // PATO's models read the observation whole, as before.
    assert_eq!(Dataset::open(&root).unwrap().load_episodes().unwrap(), written);
    // The README beside the data says so, with the names, and which checker warnings to expect.
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    for words in ["`observation.state` (2 values): the robot's own state: pos.x, pos.y.", "`observation.environment_state` (1 values)", "## What a dataset checker warns about, by design", "an assisted-collection session"] {
        assert!(readme.contains(words), "{words:?} not in:\n{readme}");
    }
}

#[test]
fn a_dataset_from_before_the_split_is_read_and_resumed_as_it_is_and_migrated_to_a_new_folder() {
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("old");
    let mut before_split = split_spec();
    before_split.robot_state_size = None;
    write_all(&old, &before_split, &[episode("left", 4, 0.0)]);
    // The environment now says where the robot's state ends; the old dataset keeps its layout.
    let mut w = DatasetWriter::open(&old, &split_spec(), DatasetKind::Session, false).unwrap();
    w.append(&episode("right", 6, 5.0)).unwrap();
    let info = json(&old.join("meta/info.json"));
    assert_eq!(info["features"]["observation.state"]["shape"][0], 3, "{info}");
    assert!(info["features"].get("observation.environment_state").is_none(), "{info}");
    let episodes = Dataset::open(&old).unwrap().load_episodes().unwrap();
    assert_eq!(episodes.len(), 2);

    let untouched = std::fs::read_dir(old.join("meta")).unwrap().map(|e| std::fs::read(e.unwrap().path()).unwrap_or_default()).collect::<Vec<_>>();
    let new = dir.path().join("new");
    let done = pato_core::data::migrate(&old, &new, 2).unwrap();
    assert_eq!((done.episodes, done.frames, done.robot, done.scene), (2, 10, 2, 1));
    let migrated = Dataset::open(&new).unwrap();
    assert_eq!(migrated.load_episodes().unwrap(), episodes, "every episode, label and operator column carried over");
    assert_eq!(migrated.spec().robot_state_size, Some(2));
    assert_eq!(json(&new.join("meta/info.json"))["features"]["observation.environment_state"]["shape"][0], 1);
    let after = std::fs::read_dir(old.join("meta")).unwrap().map(|e| std::fs::read(e.unwrap().path()).unwrap_or_default()).collect::<Vec<_>>();
    assert_eq!(after, untouched, "the original is only read");
    assert!(!dir.path().join("new.partial").exists());

    // Never over a folder that exists, and never a dataset already split.
    let err = pato_core::data::migrate(&old, &new, 2).unwrap_err().to_string();
    assert!(err.contains("exists") && err.contains("never replaces"), "{err}");
    let err = pato_core::data::migrate(&new, &dir.path().join("again"), 2).unwrap_err().to_string();
    assert!(err.contains("needs no migration"), "{err}");
    // The split must end a slice of the observation.
    let err = pato_core::data::migrate(&old, &dir.path().join("odd"), 1).unwrap_err().to_string();
    assert!(err.contains("robot_state_size 1 must end a slice"), "{err}");
}
