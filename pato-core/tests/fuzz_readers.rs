//! Fuzz-style property tests of the readers of user and stored input: the experiment config and
//! the dataset (`meta/info.json`, the episode table, the data files). Random bytes and random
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
