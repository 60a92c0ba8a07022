//! The dataset format: what is written is exactly what is read, commits are per episode, and bad
//! values are named.

use pato_core::data::{Dataset, DatasetError, DatasetWriter, Episode, Frame};
use pato_sim_bridge::{EnvSpec, ObservationSlice};

fn spec() -> EnvSpec {
    EnvSpec {
        name: "toy".into(),
        observation_size: 3,
        observation_slices: vec![ObservationSlice { name: "pos".into(), start: 0, size: 3 }],
        observation_names: vec!["pos.x".into(), "pos.y".into(), "pos.z".into()],
        action_size: 2,
        action_low: vec![-1.0; 2],
        action_high: vec![1.0; 2],
        action_names: vec!["dx".into(), "gripper".into()],
        control_hz: 10.0,
        max_episode_steps: 50,
        tasks: vec!["left".into(), "right".into()],
        subtasks: vec!["reach".into(), "lift".into()],
        default_expert_noise: 0.1,
    }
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
        })
        .collect();
    Episode { task: task.into(), seed: Some(7 + n as u64), success: task == "left", frames }
}

#[test]
fn reading_back_yields_exactly_what_was_written() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let written = vec![episode("left", 5, 0.0), episode("right", 8, 10.0), episode("left", 1, -3.0)];
    let mut w = DatasetWriter::open(&root, &spec(), false).unwrap();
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
    let info: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(root.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(info["fps"], 10.0);
    assert_eq!(info["total_episodes"], 3);
    assert_eq!(info["features"]["observation.state"]["names"][1], "pos.y");
    assert_eq!(info["features"]["action"]["shape"][0], 2);
}

#[test]
fn appending_after_reopening_continues_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), false).unwrap();
    w.append(&episode("left", 4, 0.0)).unwrap();
    drop(w);
    let mut w = DatasetWriter::open(&root, &spec(), false).unwrap();
    assert_eq!(w.episodes().len(), 1);
    w.append(&episode("right", 6, 1.0)).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let eps = ds.load_episodes().unwrap();
    assert_eq!(eps, vec![episode("left", 4, 0.0), episode("right", 6, 1.0)]);
    assert_eq!(ds.episodes[1].from_index, 4);

    // force starts over
    let w = DatasetWriter::open(&root, &spec(), true).unwrap();
    assert!(w.episodes().is_empty());
}

#[test]
fn a_different_environment_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    DatasetWriter::open(&root, &spec(), false).unwrap().append(&episode("left", 3, 0.0)).unwrap();
    let mut other = spec();
    other.action_size = 3;
    other.action_low.push(-1.0);
    other.action_high.push(1.0);
    other.action_names.push("dz".into());
    match DatasetWriter::open(&root, &other, false) {
        Err(DatasetError::SpecMismatch { .. }) => {}
        other => panic!("expected SpecMismatch, got {:?}", other.err()),
    }
}

#[test]
fn a_dataset_recorded_otherwise_is_refused_and_kept() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let recording = |speed: f32| serde_json::json!({ "tasks": ["left"], "seed": 0, "expert_noise": 0.1, "expert_speed": speed });
    let mut w = DatasetWriter::open(&root, &spec(), false).unwrap();
    w.ensure_recording(recording(1.0)).unwrap();
    w.append(&episode("left", 3, 0.0)).unwrap();
    let mut again = DatasetWriter::open(&root, &spec(), false).unwrap();
    again.ensure_recording(recording(1.0)).unwrap();
    match DatasetWriter::open(&root, &spec(), false).unwrap().ensure_recording(recording(0.1)) {
        Err(e @ DatasetError::RecordingMismatch { .. }) => {
            let text = e.to_string();
            assert!(text.contains("expert_speed: 1.0 recorded, 0.10000000149011612 now"), "{text}");
            assert!(text.contains(&root.display().to_string()), "{text}");
        }
        other => panic!("expected RecordingMismatch, got {other:?}"),
    }
    assert_eq!(Dataset::open(&root).unwrap().load_episodes().unwrap().len(), 1, "nothing recorded is lost");
}

#[test]
fn bad_episodes_are_refused_and_nothing_written_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), false).unwrap();
    w.append(&episode("left", 3, 0.0)).unwrap();
    let mut nan = episode("right", 3, 0.0);
    nan.frames[2].observation[1] = f32::NAN;
    let err = w.append(&nan).unwrap_err().to_string();
    assert!(err.contains("frame 2") && err.contains("NaN"), "{err}");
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
    let mut w = DatasetWriter::open(&root, &spec(), false).unwrap();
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
