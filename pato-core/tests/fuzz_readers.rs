//! Fuzz-style property tests of the readers of user and stored input: the experiment config, the
//! dataset (`meta/info.json`, the episode table, the data files) and every file a stage stores for
//! a later one (event logs, results, session records, calibration signals and thresholds,
//! ThriftyDAgger++'s preparation and Q rows, evaluations, checkpoints). Random bytes and random
//! edits of valid files, a bounded number of seeded cases (a few seconds): no reader panics, and
//! every refusal is a typed error that names the file. Only the public reader API is used
//! (`ExperimentConfig::parse`/`load`, `Dataset::open`, `load_episodes`, `DatasetWriter::open`).
//!
//! `PATO_FUZZ_CASES` (cases per test) and `PATO_FUZZ_SEED` run it longer or elsewhere; a failure
//! names the seed and case, so it can be replayed.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use pato_core::config::{ConfigError, ExperimentConfig};
use pato_core::data::{Dataset, DatasetKind, DatasetWriter, Episode, Frame};
use pato_sim_bridge::EnvSpec;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

mod common;

fn cases(default: usize) -> usize {
    std::env::var("PATO_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn seed() -> u64 {
    std::env::var("PATO_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(16)
}

/// Values a hostile or careless edit puts where a value was.
const VALUES: &[&str] = &[
    "0", "-1", "1", "2", "0.0", "-0.5", "0.5", "1.5", "1e300", "-1e300", "nan", "inf", "-inf", "18446744073709551616",
    "-9223372036854775808", "9223372036854775807", "\"\"", "\"x\"", "\"pato\"", "true", "false", "[]", "[0]", "[1, 1]",
    "[-1.0, 2.0]", "[\"pato\", \"pato\"]", "{}", "{ a = 1 }", "{ catch_rate = 2.0 }", "1979-05-27", "'''", "\"\\u0000\"",
];

/// Fragments inserted anywhere.
const TOKENS: &[&str] = &["=", "[", "]", "[[", "]]", "\"", "'", "{", "}", ",", ".", "#", "\n", "\r", "\t", "\\", "\u{feff}", "\u{0}", "é", "[studies.bc]", "[model.q]", "[studies]\n", "x = 1\n", "[fleet]\n"];

/// One random edit of `text`: a line's value replaced, a key renamed, a line deleted or
/// duplicated, a fragment inserted, bytes flipped, the text cut short.
fn edit_toml(text: &str, rng: &mut StdRng) -> Vec<u8> {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let n = lines.len().max(1);
    match rng.random_range(0..8) {
        0 | 1 => {
            // A value replaced (the most common hand edit).
            let settings: Vec<usize> = (0..lines.len()).filter(|&i| lines[i].contains(" = ") && !lines[i].trim_start().starts_with('#')).collect();
            if let Some(&i) = settings.get(rng.random_range(0..settings.len().max(1))) {
                let key = lines[i].split(" = ").next().unwrap().to_string();
                lines[i] = format!("{key} = {}", VALUES[rng.random_range(0..VALUES.len())]);
            }
        }
        2 => {
            let i = rng.random_range(0..n);
            if let Some(line) = lines.get_mut(i)
                && let Some((key, value)) = line.split_once(" = ")
            {
                *line = format!("{key}{} = {value}", ["x", "s", "_", ".a"][rng.random_range(0..4)]);
            }
        }
        3 => {
            let i = rng.random_range(0..n);
            if i < lines.len() {
                lines.remove(i);
            }
        }
        4 => {
            let i = rng.random_range(0..n);
            if let Some(line) = lines.get(i).cloned() {
                lines.insert(rng.random_range(0..n), line);
            }
        }
        5 => {
            let mut s = lines.join("\n");
            let mut at = rng.random_range(0..=s.len());
            while !s.is_char_boundary(at) {
                at -= 1;
            }
            s.insert_str(at, TOKENS[rng.random_range(0..TOKENS.len())]);
            return s.into_bytes();
        }
        6 => {
            let mut bytes = lines.join("\n").into_bytes();
            for _ in 0..rng.random_range(1..8) {
                if !bytes.is_empty() {
                    let i = rng.random_range(0..bytes.len());
                    bytes[i] ^= 1 << rng.random_range(0..8);
                }
            }
            return bytes;
        }
        _ => {
            let mut bytes = lines.join("\n").into_bytes();
            bytes.truncate(rng.random_range(0..=bytes.len()));
            return bytes;
        }
    }
    lines.join("\n").into_bytes()
}

fn random_bytes(rng: &mut StdRng, max: usize) -> Vec<u8> {
    let len = rng.random_range(0..=max);
    (0..len).map(|_| rng.random()).collect()
}

/// Runs `f`, failing the test with the case's description if it panics.
fn no_panic<T>(what: &str, f: impl FnOnce() -> T) -> T {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => v,
        Err(panic) => {
            let message = panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            panic!("{what}: the reader panicked: {message}");
        }
    }
}

fn check_config_error(err: &ConfigError, path: &Path, what: &str) {
    let text = err.to_string();
    assert!(text.contains(&path.display().to_string()), "{what}: the error does not name the file: {text}");
    match err {
        ConfigError::Parse { message, .. } => assert!(!message.trim().is_empty(), "{what}: a parse error says nothing"),
        ConfigError::Invalid { key, problem, .. } => assert!(!key.is_empty() && !problem.is_empty(), "{what}: {text}"),
        ConfigError::Read { .. } => {}
    }
}

#[test]
fn the_config_reader_never_panics_and_names_the_file_on_random_bytes_and_random_edits() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let valid: Vec<String> = ["blocks.toml", "kitchen.toml"].iter().map(|f| std::fs::read_to_string(dir.join(f)).unwrap()).collect();
    let path = Path::new("/fuzz/experiments/fuzz.toml");
    let mut rng = StdRng::seed_from_u64(seed());
    let (mut refused, mut accepted) = (0, 0);
    for case in 0..cases(600) {
        let what = format!("config case {case} (PATO_FUZZ_SEED={})", seed());
        let bytes = if case % 10 == 0 {
            random_bytes(&mut rng, 400)
        } else {
            // One to three edits of a committed config.
            let mut bytes = edit_toml(&valid[case % valid.len()], &mut rng);
            for _ in 1..rng.random_range(1..=3) {
                bytes = edit_toml(&String::from_utf8_lossy(&bytes), &mut rng);
            }
            bytes
        };
        let text = String::from_utf8_lossy(&bytes);
        match no_panic(&what, || ExperimentConfig::parse(&text, path)) {
            Err(e) => {
                check_config_error(&e, path, &what);
                refused += 1;
            }
            Ok(c) => {
                // What is accepted is within range (a few of the invariants later code relies on).
                assert!(c.dataset.episodes >= 1 && !c.dataset.tasks.is_empty() && c.model.ensemble_size >= 2, "{what}: accepted out of range");
                assert!(c.fleet.minutes.is_finite() && c.train.learning_rate.is_finite(), "{what}: accepted a non-finite value");
                accepted += 1;
            }
        }
    }
    // Bytes that are not UTF-8 are a read error naming the file, from a real file.
    let tmp = tempfile::tempdir().unwrap();
    for case in 0..20 {
        let file = tmp.path().join("bytes.toml");
        let mut bytes = random_bytes(&mut rng, 200);
        bytes.push(0xff);
        std::fs::write(&file, &bytes).unwrap();
        let err = no_panic(&format!("file case {case}"), || ExperimentConfig::load(&file)).expect_err("0xff is not UTF-8");
        check_config_error(&err, &file, &format!("file case {case}"));
    }
    // The edits are not all refused (then the valid paths would go untested) nor all accepted.
    assert!(refused > 0 && accepted > 0, "refused {refused}, accepted {accepted}");
}

fn spec() -> EnvSpec {
    common::toy_spec(3, &["left", "right"], &["reach", "lift"])
}

fn episode(task: &str, n: usize) -> Episode {
    let frames = (0..n)
        .map(|i| Frame {
            observation: vec![i as f32 * 0.1, -0.5, 1.0 / 3.0],
            action: vec![0.01 * i as f32, if i % 2 == 0 { 1.0 } else { -1.0 }],
            subtask: if i < n / 2 { "reach".into() } else { "lift".into() },
            decision_point: i == n / 2,
            unseen: i == 1,
            intervention: i % 3 == 0,
            task_uncertainty: (i % 2 == 0).then_some(0.25),
            policy_uncertainty: Some(1e-3 * i as f32),
            gate_reason: (i % 3 == 0).then(|| "uncertain_task".to_string()),
            done: i + 1 == n,
            success: i + 1 == n,
            pose: None,
        })
        .collect();
    Episode { task: task.into(), seed: Some(n as u64), success: true, frames }
}

/// Every file of the dataset by path relative to `root`.
fn dataset_files(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = vec![];
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                out.push((e.path().strip_prefix(root).unwrap().to_path_buf(), std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A random JSON value of the kinds a careless edit or other code leaves.
fn json_value(rng: &mut StdRng) -> serde_json::Value {
    use serde_json::json;
    match rng.random_range(0..12) {
        0 => json!(null),
        1 => json!(-1),
        2 => json!(0),
        3 => json!(u64::MAX),
        4 => json!(1e300),
        5 => json!("x"),
        6 => json!(true),
        7 => json!([]),
        8 => json!({}),
        9 => json!([1, 2, 3]),
        10 => json!(i64::MIN),
        _ => json!(0.5),
    }
}

/// Replaces (or removes) one random node of `v`.
fn edit_json(v: &mut serde_json::Value, rng: &mut StdRng) {
    use serde_json::Value;
    let descend = rng.random_bool(0.75);
    match v {
        Value::Object(map) if !map.is_empty() && descend => {
            let keys: Vec<String> = map.keys().cloned().collect();
            let key = &keys[rng.random_range(0..keys.len())];
            if rng.random_bool(0.15) {
                map.remove(key);
            } else {
                edit_json(map.get_mut(key).unwrap(), rng);
            }
        }
        Value::Array(items) if !items.is_empty() && descend => {
            let i = rng.random_range(0..items.len());
            if rng.random_bool(0.15) {
                items.remove(i);
            } else {
                edit_json(&mut items[i], rng);
            }
        }
        _ => *v = json_value(rng),
    }
}

/// One random edit of a binary file: cut short, bits flipped, a range zeroed or overwritten with
/// noise, emptied, or replaced by random bytes.
fn edit_bytes(bytes: &[u8], rng: &mut StdRng) -> Vec<u8> {
    let mut b = bytes.to_vec();
    match rng.random_range(0..6) {
        0 => b.truncate(rng.random_range(0..b.len().max(1))),
        1 => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        2 | 3 => {
            let start = rng.random_range(0..b.len());
            let end = (start + rng.random_range(1..64)).min(b.len());
            let zero = rng.random_bool(0.5);
            for x in &mut b[start..end] {
                *x = if zero { 0 } else { rng.random() };
            }
        }
        4 => b.clear(),
        _ => b = random_bytes(rng, 2 * bytes.len()),
    }
    b
}

/// One random change of a value in a Parquet table, keeping it valid Parquet: a cell of a
/// numeric column set to an edge value, a column dropped, or one cast to another type.
fn edit_table(bytes: &[u8], rng: &mut StdRng) -> Vec<u8> {
    use polars::prelude::*;
    let mut df = ParquetReader::new(std::io::Cursor::new(bytes.to_vec())).finish().unwrap();
    let names: Vec<String> = df.get_column_names().iter().map(|s| s.to_string()).collect();
    let name = names[rng.random_range(0..names.len())].clone();
    let column = df.column(&name).unwrap().clone();
    let height = df.height();
    match rng.random_range(0..4) {
        0 => {
            df.drop_in_place(&name).unwrap();
        }
        1 if column.dtype() == &DataType::Int64 => {
            let ca = column.i64().unwrap();
            let mut values: Vec<Option<i64>> = (0..ca.len()).map(|i| ca.get(i)).collect();
            let row = rng.random_range(0..height);
            values[row] = [Some(-1), Some(0), Some(i64::MAX), Some(i64::MIN), None, values[row].map(|v| v + 1), values[row].map(|v| v - 1), Some(1 << 40)][rng.random_range(0..8)];
            df.replace(&name, Column::new(name.as_str().into(), values)).unwrap();
        }
        2 if column.dtype() == &DataType::Boolean => {
            let ca = column.bool().unwrap();
            let mut values: Vec<Option<bool>> = (0..ca.len()).map(|i| ca.get(i)).collect();
            let row = rng.random_range(0..height);
            values[row] = None;
            df.replace(&name, Column::new(name.as_str().into(), values)).unwrap();
        }
        _ => {
            let to = [DataType::Float64, DataType::String, DataType::Int32, DataType::Boolean][rng.random_range(0..4)].clone();
            if let Ok(cast) = column.cast(&to) {
                df.replace(&name, cast).unwrap();
            }
        }
    }
    let mut out = vec![];
    ParquetWriter::new(&mut out).finish(&mut df).unwrap();
    out
}

/// Every reader on the (edited) dataset at `root`: each either succeeds or gives an error naming
/// a file of the dataset (or the dataset folder).
fn read_everything(root: &Path, what: &str) -> bool {
    let named = |e: &dyn std::fmt::Display| {
        let text = e.to_string();
        assert!(text.contains(&root.display().to_string()), "{what}: the error does not name the dataset's file: {text}");
        if text.contains("the Parquet decoder failed") || text.contains("columns differ in length") {
            // A case that would panic without the reader's guard: worth keeping in DECODER_PANICS.
            eprintln!("{what}: {text}");
        }
    };
    let mut all_ok = true;
    match no_panic(&format!("{what}: Dataset::open"), || Dataset::open(root)) {
        Ok(ds) => match no_panic(&format!("{what}: load_episodes"), || ds.load_episodes()) {
            Ok(episodes) => {
                // Whatever is read is whole: as many episodes as the table lists, each its length.
                assert_eq!(episodes.len(), ds.episodes.len(), "{what}");
                for (e, m) in episodes.iter().zip(&ds.episodes) {
                    assert_eq!(e.frames.len(), m.length, "{what}: episode {}", m.episode_index);
                    assert!(e.frames.iter().all(|f| f.observation.len() == ds.spec().observation_size && f.observation.iter().chain(&f.action).all(|v| v.is_finite())), "{what}");
                }
            }
            Err(e) => {
                named(&e);
                all_ok = false;
            }
        },
        Err(e) => {
            named(&e);
            all_ok = false;
        }
    }
    if let Err(e) = no_panic(&format!("{what}: DatasetWriter::open"), || DatasetWriter::open(root, &spec(), DatasetKind::Session, false)) {
        named(&e);
        all_ok = false;
    }
    all_ok
}

/// (seed, case) pairs whose damaged Parquet file made the decoder itself panic (a thrift field
/// of the wrong type, a bitmap longer than its buffer, columns of different lengths), before the
/// reader caught it: run every time, whatever the seed.
const DECODER_PANICS: &[(u64, usize)] = &[(16, 513), (16, 807), (16, 2051), (16, 2067)];

#[test]
fn the_dataset_readers_never_panic_and_name_the_file_on_damaged_or_edited_files() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut w = DatasetWriter::open(&root, &spec(), DatasetKind::Session, false).unwrap();
    for (task, n) in [("left", 5), ("right", 8), ("left", 1), ("right", 3)] {
        w.append(&episode(task, n)).unwrap();
    }
    drop(w);
    let original = dataset_files(&root);
    let (info_json, pato_json) = (PathBuf::from("meta/info.json"), PathBuf::from("meta/pato.json"));
    let table = PathBuf::from("meta/episodes/chunk-000/file-000.parquet");
    let data = PathBuf::from("data/chunk-000/file-000.parquet");
    let bytes_of = |p: &Path| original.iter().find(|(q, _)| q == p).unwrap().1.clone();
    let restore = || {
        let _ = std::fs::remove_dir_all(&root);
        for (p, b) in &original {
            std::fs::create_dir_all(root.join(p).parent().unwrap()).unwrap();
            std::fs::write(root.join(p), b).unwrap();
        }
    };
    restore();
    assert!(read_everything(&root, "the valid dataset"));

    let (mut refused, mut read) = (0, 0);
    let cases = (0..cases(300)).map(|case| (seed(), case)).chain(DECODER_PANICS.iter().copied());
    for (seed, case) in cases {
        restore();
        // Each case from its own stream, so that one can be replayed alone.
        let mut rng = StdRng::seed_from_u64(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ case as u64);
        let (file, edited, how) = match case % 6 {
            // LeRobot's metadata or PATO's own (the environment spec, the recording settings).
            0 => {
                let info = if rng.random::<bool>() { &info_json } else { &pato_json };
                let mut v: serde_json::Value = serde_json::from_slice(&bytes_of(info)).unwrap();
                for _ in 0..rng.random_range(1..=2) {
                    edit_json(&mut v, &mut rng);
                }
                (info, serde_json::to_vec_pretty(&v).unwrap(), "a value of info.json or pato.json")
            }
            1 => {
                let info = if rng.random::<bool>() { &info_json } else { &pato_json };
                (info, edit_bytes(&bytes_of(info), &mut rng), "the bytes of info.json or pato.json")
            }
            2 => (&table, edit_table(&bytes_of(&table), &mut rng), "a value of the episode table"),
            3 => (&table, edit_bytes(&bytes_of(&table), &mut rng), "the bytes of the episode table"),
            4 => (&data, edit_table(&bytes_of(&data), &mut rng), "a value of the data file"),
            _ => (&data, edit_bytes(&bytes_of(&data), &mut rng), "the bytes of the data file"),
        };
        std::fs::write(root.join(file), &edited).unwrap();
        let what = format!("dataset case {case} (PATO_FUZZ_SEED={seed}): {how}");
        if read_everything(&root, &what) {
            read += 1;
        } else {
            refused += 1;
        }
    }
    assert!(refused > 0, "refused {refused}, read {read}");
}

/// How a stored file is edited: by value (JSON, TOML, a Parquet table) or by its bytes.
#[derive(Clone, Copy)]
enum Form {
    Json,
    Toml,
    Parquet,
    Binary,
}

/// One stored file of a stage, with the reader a later stage reads it by.
struct Stored {
    name: &'static str,
    path: PathBuf,
    form: Form,
    read: Box<dyn Fn() -> Result<(), String>>,
}

/// Each stored file, edited `cases` times (by value and by bytes): no reader panics, every
/// refusal names the file, and some edits are refused (so the check is not vacuous).
fn fuzz_stored(files: &[Stored], cases: usize) {
    for f in files {
        let valid = std::fs::read(&f.path).unwrap();
        assert_eq!((f.read)(), Ok(()), "{}: the valid file reads", f.name);
        let file_name = f.path.file_name().unwrap().to_string_lossy().into_owned();
        let mut refused = 0;
        for case in 0..cases {
            let mut rng = StdRng::seed_from_u64(seed().wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (case as u64) ^ ((f.name.len() as u64) << 40));
            let by_value = rng.random_bool(0.5);
            let edited = match (f.form, by_value) {
                (Form::Json, true) => {
                    let mut v: serde_json::Value = serde_json::from_slice(&valid).unwrap();
                    edit_json(&mut v, &mut rng);
                    serde_json::to_vec_pretty(&v).unwrap()
                }
                (Form::Toml, true) => edit_toml(std::str::from_utf8(&valid).unwrap(), &mut rng),
                (Form::Parquet, true) => edit_table(&valid, &mut rng),
                _ => edit_bytes(&valid, &mut rng),
            };
            std::fs::write(&f.path, &edited).unwrap();
            let what = format!("{} case {case} (PATO_FUZZ_SEED={}): {}", f.name, seed(), if by_value { "a value edited" } else { "its bytes edited" });
            if let Err(text) = no_panic(&what, || (f.read)()) {
                assert!(text.contains(&file_name), "{what}: the error does not name the file: {text}");
                refused += 1;
            }
        }
        std::fs::write(&f.path, &valid).unwrap();
        assert!(refused > 0, "{}: no edit was refused in {cases}", f.name);
    }
}

#[test]
fn the_stages_stored_files_never_panic_their_readers_and_a_refusal_names_the_file() {
    use pato_core::assist::{CalibrationTrajectory, StepSignals, Thresholds, TrajectoryKind, read_calibration_signals};
    use pato_core::assist::thrifty::ThriftyPreparation;
    use pato_core::config::Method;
    use pato_core::data::Transitions;
    use pato_core::evaluate::Evaluation;
    use pato_core::fleet::{Event, EventKind, EventLog};
    use pato_core::study::{self, Fingerprints, JobResult};
    use pato_core::train::RunFolder;

    let dir = tempfile::tempdir().unwrap();
    let text = "name = \"c\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"left\"]\n[train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"left\"]\n\
        [studies]\nresults_dir = \"results\"\n[studies.fleet_scaling]\noperators = 1\nrobots = [1]\nmethods = [\"unassisted\"]\nminutes = 1.0\n";
    std::fs::write(dir.path().join("c.toml"), text).unwrap();
    let config = ExperimentConfig::load(&dir.path().join("c.toml")).unwrap();
    let run = RunFolder::new(config.run_dir());
    std::fs::create_dir_all(&run.root).unwrap();
    let spec = spec();
    let mut writer = DatasetWriter::open(&config.dataset_dir(), &spec, DatasetKind::Session, false).unwrap();
    writer.append(&episode("left", 6)).unwrap();
    drop(writer);
    let mut files = vec![];

    // The event log of a session.
    let events = dir.path().join("events.parquet");
    let mut log = EventLog::default();
    for (i, kind) in [EventKind::EpisodeStart, EventKind::Request, EventKind::Takeover, EventKind::Handback, EventKind::Success].into_iter().enumerate() {
        log.push(Event::new(i as f64 * 1.5, kind).robot(0, 0, i * 10).reason("uncertain_task").detail("meat/lift"));
    }
    log.write(&events).unwrap();
    let p = events.clone();
    files.push(Stored { name: "events.parquet", path: events, form: Form::Parquet, read: Box::new(move || EventLog::read(&p).map(|_| ()).map_err(|e| e.to_string())) });

    // A job's result and its session's record, as the report reads them.
    let plan = study::plan(&config);
    let results = study::results_root(&config);
    let result_path = study::result_path(&results, &plan[0].id);
    let fp = Fingerprints::of(&config).unwrap();
    let result = JobResult { job: plan[0].clone(), fingerprint: fp.for_job(&plan[0]).into(), code_version: "test".into(), wall_seconds: 1.0, intended_tasks: vec!["left".into()], metrics: None, session_dir: Some("sessions/s0".into()), bc: None, learning: None, thresholds: None, continual: None };
    std::fs::create_dir_all(result_path.parent().unwrap()).unwrap();
    std::fs::write(&result_path, serde_json::to_vec_pretty(&result).unwrap()).unwrap();
    let session_json = results.join("sessions/s0/session.json");
    let info = pato_core::fleet::SessionInfo {
        experiment: "c".into(),
        method: Method::Thriftydagger,
        robots: 1,
        minutes: 1.0,
        seed: 0,
        intended_tasks: vec!["left".into()],
        agent: "thriftydagger".into(),
        thresholds: None,
        wall_seconds: 2.0,
        speed: 30.0,
        episodes_recorded: 1,
        learning: Some(pato_core::agent::SessionLearning { q_updates: 1, q_update_steps: 10, q_update_seconds: 0.5, q_update_max_seconds: 0.5, prepared_transitions: 10, session_transitions: 5, last_loss: Some(0.25) }),
        tuned_thresholds: None,
        practice: None,
    };
    std::fs::create_dir_all(session_json.parent().unwrap()).unwrap();
    std::fs::write(&session_json, serde_json::to_vec_pretty(&info).unwrap()).unwrap();
    let load = {
        let (results, fp, plan) = (results.clone(), fp.clone(), plan.clone());
        move || study::load_results(std::slice::from_ref(&results), &fp, &plan).map(|_| ()).map_err(|e| e.to_string())
    };
    let read_result = load.clone();
    files.push(Stored { name: "a job's result", path: result_path, form: Form::Json, read: Box::new(read_result) });
    files.push(Stored { name: "session.json", path: session_json, form: Form::Json, read: Box::new(load) });

    // Calibration: its signals and the thresholds chosen on them.
    let signals = run.root.join("calibration_signals.json");
    let steps = (0..4).map(|step| StepSignals { step, task_uncertainty: 1e-3 * step as f32, policy_uncertainty: 2e-6, decision_point: step == 2, unseen: step == 3, subtask: None }).collect();
    std::fs::write(&signals, serde_json::to_vec_pretty(&vec![CalibrationTrajectory { name: "held_out_0".into(), kind: TrajectoryKind::HeldOut, success: true, steps }]).unwrap()).unwrap();
    let r = run.clone();
    files.push(Stored { name: "calibration_signals.json", path: signals, form: Form::Json, read: Box::new(move || read_calibration_signals(&r).map(|_| ()).map_err(|e| e.to_string())) });
    let thresholds = Thresholds::path(&run);
    let choice = |value: f64| format!("value = {value}\ncaught = 3\nshould_ask = 4\nfalse_asks = 2\nshould_not_ask = 40\nseparable = false\n");
    std::fs::write(
        &thresholds,
        format!(
            "method = \"pato\"\nomega = 0.001\ngamma = 2e-6\nomega_source = \"calibrated\"\ngamma_source = \"calibrated\"\nrule = \"max_margin\"\n\n[calibrated_omega]\n{}\n[calibrated_gamma]\n{}\n[written]\nomega = 0.001\ngamma = 2e-6\nomega_source = \"calibrated\"\ngamma_source = \"calibrated\"\n\n[data]\nheld_out = 1\nperturbed = 0\nrollouts = 0\nrollout_successes = 0\nrollout_policy = \"hierarchical\"\nseed = 0\n",
            choice(0.001),
            choice(2e-6)
        ),
    )
    .unwrap();
    let p = thresholds.clone();
    files.push(Stored { name: "thresholds.toml", path: thresholds, form: Form::Toml, read: Box::new(move || Thresholds::read(&p, Method::Pato).map(|_| ()).map_err(|e| e.to_string())) });

    // ThriftyDAgger++'s preparation and the rows its Q was trained on.
    let preparation = ThriftyPreparation::path(&run);
    std::fs::write(&preparation, "fingerprint = \"ab12\"\ntarget_rate = 0.01\nrollouts = 2\nrollout_successes = 1\nd_pre_transitions = 10\nrollout_transitions = 5\nswitch_back_discrepancy = 0.8\ndiscrepancy_states = 10\ninitial_novelty = 0.5\nheld_out_states = 4\n").unwrap();
    // Its fingerprint is of no models here, so the whole file is refused as stale (made for other
    // settings); an edit must be refused naming the file, or be taken as just as stale.
    let stale = ThriftyPreparation::load(&config).err().map(|e| e.to_string());
    assert!(stale.as_deref().is_some_and(|e| e.contains("pato-train train")), "{stale:?}");
    let c = config.clone();
    files.push(Stored {
        name: "thriftydagger.toml",
        path: preparation,
        form: Form::Toml,
        read: Box::new(move || match ThriftyPreparation::load(&c) {
            Err(e) if Some(e.to_string()) == stale => Ok(()),
            read => read.map(|_| ()).map_err(|e| e.to_string()),
        }),
    });
    let (d, a) = (spec.observation_size, spec.action_size);
    let rows = 5;
    let transitions = Transitions { len: rows, states: vec![0.5; rows * d], actions: vec![0.1; rows * a], rewards: vec![0.0; rows], next_states: vec![0.25; rows * d], next_actions: vec![0.2; rows * a], dones: vec![0.0; rows] };
    let q_rows = ThriftyPreparation::transitions_path(&run);
    std::fs::write(&q_rows, transitions.to_bytes()).unwrap();
    let c = config.clone();
    files.push(Stored { name: "q_transitions.bin", path: q_rows, form: Form::Binary, read: Box::new(move || ThriftyPreparation::q_transitions(&c).map(|_| ()).map_err(|e| e.to_string())) });

    // The policy's evaluation.
    let evaluation = Evaluation { episodes: 4, achieved: [("left".to_string(), 3)].into(), failed: 1, failed_in: [("reach".to_string(), 1)].into(), failed_seeds: vec![7], mean_steps: 40.5, first_seed: 1000, models: Some("ab".into()) };
    std::fs::write(run.evaluation_path(), serde_json::to_vec_pretty(&evaluation).unwrap()).unwrap();
    let r = run.clone();
    files.push(Stored { name: "evaluation.json", path: run.evaluation_path(), form: Form::Json, read: Box::new(move || Evaluation::read(&r).map(|_| ()).map_err(|e| e.to_string())) });

    // A checkpoint (burn's record of the Q-function).
    let device = burn::prelude::Device::flex();
    let q = pato_core::train::q_config(&config, &spec);
    let name = "q_function";
    std::fs::create_dir_all(run.model_path(name).parent().unwrap()).unwrap();
    burn::module::Module::save_file(q.init(&device), run.model_path(name)).unwrap();
    let r = run.clone();
    files.push(Stored { name: "a .bpk checkpoint", path: run.model_path(name), form: Form::Binary, read: Box::new(move || pato_core::train::load(|| q.init(&device), &r, name).map(|_| ()).map_err(|e| e.to_string())) });

    fuzz_stored(&files, cases(60));

    // Damage that parses: refused by name, never read as absent or as a huge index.
    let by_name = |name: &str| files.iter().find(|f| f.name == name).unwrap();
    let session = by_name("session.json");
    let whole = std::fs::read(&session.path).unwrap();
    std::fs::write(&session.path, &whole[..whole.len() / 2]).unwrap();
    let err = (session.read)().unwrap_err();
    assert!(err.contains("session.json") && err.contains("pato-train sweep"), "a damaged session record is not taken for absent: {err}");
    std::fs::write(&session.path, &whole).unwrap();
    let signals = by_name("calibration_signals.json");
    let whole = std::fs::read_to_string(&signals.path).unwrap();
    std::fs::write(&signals.path, whole.replacen("0.002", "1e300", 1)).unwrap();
    let err = (signals.read)().unwrap_err();
    assert!(err.contains("held_out_0: steps[2].task_uncertainty") && err.contains("inf"), "{err}");
    let events = by_name("events.parquet");
    {
        use polars::prelude::*;
        let mut df = ParquetReader::new(std::io::Cursor::new(std::fs::read(&events.path).unwrap())).finish().unwrap();
        let robots: Vec<Option<i64>> = vec![Some(-1); df.height()];
        df.replace("robot", Column::new("robot".into(), robots)).unwrap();
        let mut out = vec![];
        ParquetWriter::new(&mut out).finish(&mut df).unwrap();
        std::fs::write(&events.path, out).unwrap();
    }
    let err = (events.read)().unwrap_err();
    assert!(err.contains("events.parquet") && err.contains("`robot` is -1"), "{err}");
}
