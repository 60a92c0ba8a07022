//! Crash-and-resume tests of the real `pato-train` binary (real MuJoCo) on tiny configs: each long
//! stage is SIGKILLed (no cleanup runs) or interrupted with Ctrl-C after it has written at least
//! one unit, then run again. Each checks that the rerun completes, that what was written before
//! the kill is kept, that nothing partial is read as complete, that the final outputs are an
//! uninterrupted run's (wall-clock fields aside), and that no simulator worker outlives the binary.
//! The sweep's own test is in `cli.rs`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::os::unix::process::CommandExt;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use pato_core::data::Dataset;

mod common;
use common::{TINY_GATE, copy_dir, pato_train, text};

/// Every file under `root` by path relative to it, leaving out the temporary files an atomic
/// write uses (hidden `.tmp*`), which a kill may leave and no reader looks at, and the stages'
/// footprint records.
fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries.flatten() {
            let path = entry.path();
            if entry.file_name().to_string_lossy().starts_with(".tmp") {
                continue;
            }
            // A stage's measured time and memory differ from run to run, as wall times do.
            if path.is_dir() && entry.file_name() == "footprint" {
                continue;
            }
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.insert(path.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

/// The files that differ between two snapshots, for failure messages.
fn differing(a: &BTreeMap<PathBuf, Vec<u8>>, b: &BTreeMap<PathBuf, Vec<u8>>) -> Vec<PathBuf> {
    a.keys().chain(b.keys()).filter(|k| a.get(*k) != b.get(*k)).cloned().collect::<std::collections::BTreeSet<_>>().into_iter().collect()
}

/// The simulator workers `parent` started (their pids), read from /proc.
fn workers_of(parent: u32) -> Vec<u32> {
    let mut pids = vec![];
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        // "pid (comm) state ppid ...": comm may hold spaces, so fields are counted after ')'.
        let ppid = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1)).and_then(|p| p.parse::<u32>().ok());
        let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
        if ppid == Some(parent) && String::from_utf8_lossy(&cmdline).contains("pato_sim.worker") {
            pids.push(pid);
        }
    }
    pids
}

/// Whether a process with `pid` is running (a zombie is not).
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| !stat.rsplit_once(')').is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')))
}

/// Orphans: every worker of a binary that is gone must end on its own (its stdin closed).
fn assert_workers_end(pids: &[u32], stage: &str) {
    let start = Instant::now();
    while pids.iter().any(|&p| running(p)) {
        assert!(start.elapsed() < Duration::from_secs(30), "{stage}: workers {:?} outlived the binary by 30 s", pids.iter().filter(|&&p| running(p)).collect::<Vec<_>>());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs `args`, waits until `ready()`, SIGKILLs the binary and returns its workers' pids (taken
/// just before the kill). Fails if the stage ends before it is killed.
fn kill_when(args: &[&str], stage: &str, ready: impl Fn() -> bool) -> Vec<u32> {
    let child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    kill_child_when(child, stage, ready)
}

/// As `kill_when`, for a stage already started.
fn kill_child_when(mut child: std::process::Child, stage: &str, ready: impl Fn() -> bool) -> Vec<u32> {
    let start = Instant::now();
    while !ready() {
        assert!(child.try_wait().unwrap().is_none(), "{stage} ended before it was killed");
        assert!(start.elapsed() < Duration::from_secs(300), "{stage}: not ready to be killed within 5 minutes");
        std::thread::sleep(Duration::from_millis(10));
    }
    let workers = workers_of(child.id());
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    workers
}

/// As `kill_when`, with `ready` given the stage's pid (to wait for its workers, say).
fn kill_when_started(args: &[&str], stage: &str, ready: impl Fn(u32) -> bool) -> Vec<u32> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    while !ready(child.id()) {
        assert!(child.try_wait().unwrap().is_none(), "{stage} ended before it was killed");
        std::thread::sleep(Duration::from_millis(10));
    }
    let workers = workers_of(child.id());
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    workers
}

/// The simulator workers `generate` starts: one per core.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

/// A blocks config with `episodes` demonstrations.
fn generate_config(dir: &Path, episodes: usize) -> PathBuf {
    let path = dir.join("generate.toml");
    let text = format!("name = \"gen\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = {episodes}\ntasks = [\"stack_left\", \"stack_right\"]\nexpert_noise = 0.1\n");
    std::fs::write(&path, text).unwrap();
    path
}

fn episode_table(dataset: &Path) -> PathBuf {
    dataset.join("meta/episodes/chunk-000/file-000.parquet")
}

/// The files of `generate_config(_, 6)`'s dataset generated without interruption, made once.
fn generated_six() -> &'static BTreeMap<PathBuf, Vec<u8>> {
    static FILES: OnceLock<BTreeMap<PathBuf, Vec<u8>>> = OnceLock::new();
    FILES.get_or_init(|| {
        let whole = tempfile::tempdir().unwrap();
        let config = generate_config(whole.path(), 6);
        let out = pato_train(&["generate", config.to_str().unwrap()]);
        assert!(out.status.success(), "{}", text(&out));
        files(&whole.path().join("data"))
    })
}

#[test]
fn generate_killed_after_an_episode_resumes_and_ends_with_the_uninterrupted_dataset() {
    let expected = generated_six();

    let killed = tempfile::tempdir().unwrap();
    let config = generate_config(killed.path(), 6);
    let c = config.to_str().unwrap();
    let root = killed.path().join("data");
    let workers = kill_when(&["generate", c], "generate", || episode_table(&root).exists());
    assert_eq!(workers.len(), cores(), "generate runs one worker per core");
    assert_workers_end(&workers, "generate");
    // What a reader sees after the kill: whole episodes only.
    let before = Dataset::open(&root).unwrap().load_episodes().unwrap();
    assert!((1..6).contains(&before.len()), "killed inside the run: {} of 6 episodes", before.len());

    let out = pato_train(&["generate", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!("6 episodes ({} new)", 6 - before.len())), "{}", text(&out));
    let after = Dataset::open(&root).unwrap().load_episodes().unwrap();
    assert_eq!(&after[..before.len()], &before[..], "the episodes written before the kill are kept");
    // Episodes share a data file, which each commit rewrites; the resumed dataset is still the
    // uninterrupted one byte for byte, every file.
    let got = files(&root);
    assert_eq!(got.keys().collect::<Vec<_>>(), expected.keys().collect::<Vec<_>>());
    assert!(differing(&got, expected).is_empty(), "differ from an uninterrupted run: {:?}", differing(&got, expected));
}

/// The commits a run of `args` makes, in order (number, path), from `PATO_TRACE_WRITES`; and
/// the run's output.
fn traced_writes(args: &[&str]) -> (Vec<(usize, PathBuf)>, Output) {
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).env("PATO_TRACE_WRITES", "1").output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let writes = String::from_utf8_lossy(&out.stderr)
        .lines()
        .filter_map(|l| l.strip_prefix("pato write ")?.split_once(": ").map(|(n, p)| (n.parse().unwrap(), PathBuf::from(p))))
        .collect();
    (writes, out)
}

/// Runs `args` killed (SIGKILL) right after its `n`-th commit; the kill must land.
fn killed_after_write(args: &[&str], n: usize) {
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).env("PATO_KILL_AFTER_WRITE", n.to_string()).output().unwrap();
    assert_eq!(std::os::unix::process::ExitStatusExt::signal(&out.status), Some(libc::SIGKILL), "killed after write {n}: {}", text(&out));
}

#[test]
fn generate_killed_between_the_writes_of_an_episodes_commit_resumes_to_the_uninterrupted_dataset() {
    let whole = tempfile::tempdir().unwrap();
    let config = generate_config(whole.path(), 4);
    let (writes, _) = traced_writes(&["generate", config.to_str().unwrap()]);
    let expected = files(&whole.path().join("data"));
    // The second episode's commit: its data file, the episode table (the commit itself), then
    // the files derived from the table. A kill after each, and the first episode's alone.
    let table = |p: &Path| p.ends_with("meta/episodes/chunk-000/file-000.parquet");
    let data = |p: &Path| p.ends_with("data/chunk-000/file-000.parquet");
    let tables: Vec<usize> = writes.iter().filter(|(_, p)| table(p)).map(|(n, _)| *n).collect();
    assert!(tables.len() == 4, "one table commit per episode: {writes:?}");
    let second: Vec<&(usize, PathBuf)> = writes.iter().filter(|(n, _)| *n > tables[0] && *n < tables[2]).collect();
    let start = second.iter().position(|(_, p)| data(p)).expect("the second episode's data file");
    let end = second.iter().rposition(|(_, p)| data(p)).expect("the third's");
    let points: Vec<usize> = second[start..end].iter().map(|(n, _)| *n).collect();
    assert!(points.len() >= 3, "data file, table and what derives from it: {second:?}");
    for n in points {
        let killed = tempfile::tempdir().unwrap();
        let config = generate_config(killed.path(), 4);
        let c = config.to_str().unwrap();
        killed_after_write(&["generate", c], n);
        let root = killed.path().join("data");
        // What a reader sees after the kill: whole episodes only, one or two.
        let before = Dataset::open(&root).unwrap().load_episodes().unwrap();
        assert!((1..=2).contains(&before.len()), "killed after write {n}: {} episodes", before.len());
        let out = pato_train(&["generate", c]);
        assert!(out.status.success(), "{}", text(&out));
        let got = files(&root);
        assert!(got.len() == expected.len() && differing(&got, &expected).is_empty(), "killed after write {n} and resumed: differs from an uninterrupted run: {:?}", differing(&got, &expected));
    }
}

/// Tiny training budgets (as the CLI test's): this checks resuming, not model quality.
fn tiny_config(dir: &Path) -> PathBuf {
    let path = dir.join("tiny.toml");
    let text = common::tiny_config("tiny", "", &format!("{TINY_GATE}[fleet]\noutput_dir = \"collected\"\nq_rollouts = 2\n"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A folder with the tiny config and its generated dataset, made once for the tests here.
fn generated() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = pato_train(&["generate", tiny_config(dir.path()).to_str().unwrap()]);
        assert!(out.status.success(), "{}", text(&out));
        dir
    })
    .path()
}

/// The same, trained without interruption.
fn trained() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        copy_dir(generated(), dir.path());
        let out = pato_train(&["train", dir.path().join("tiny.toml").to_str().unwrap()]);
        assert!(out.status.success(), "{}", text(&out));
        dir
    })
    .path()
}

/// The manifest without the models' training wall times, which a rerun measures anew.
fn manifest_without_wall_time(run: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("manifest.json")).unwrap()).unwrap();
    for entry in v["models"].as_object_mut().unwrap().values_mut() {
        entry.as_object_mut().unwrap().remove("seconds");
    }
    v
}

#[test]
fn train_killed_after_a_checkpoint_resumes_reusing_it_and_ends_with_the_uninterrupted_models() {
    let killed = tempfile::tempdir().unwrap();
    copy_dir(generated(), killed.path());
    let c = killed.path().join("tiny.toml");
    let c = c.to_str().unwrap();
    let run = killed.path().join("run");
    // The manifest is written after each checkpoint: once it exists, a model is committed.
    let workers = kill_when(&["train", c], "train", || run.join("manifest.json").exists());
    assert_workers_end(&workers, "train");
    let models = files(&run.join("models"));
    assert!(!models.is_empty() && !run.join("thriftydagger.toml").exists(), "killed inside training: {:?}", models.keys().collect::<Vec<_>>());

    let out = pato_train(&["train", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).matches("reused").count() >= models.len(), "the checkpoints written before the kill are reused: {}", text(&out));
    let after = files(&run.join("models"));
    for (path, bytes) in &models {
        assert_eq!(after.get(path), Some(bytes), "{} was rewritten", path.display());
    }
    assert_trained_as_uninterrupted(killed.path(), "killed after a checkpoint");
}

/// Training is deterministic (README), so a resumed run's weights, loss curves and
/// ThriftyDAgger++ preparation are the uninterrupted run's exactly. The checkpoint files
/// themselves differ: burn stores random parameter ids in them. The manifest differs only in the
/// wall time of the models trained after the kill.
fn assert_trained_as_uninterrupted(dir: &Path, how: &str) {
    let run = dir.join("run");
    let reference = trained();
    let (got, expected) = (weights(dir), weights(reference));
    assert_eq!(got.keys().collect::<Vec<_>>(), ["flat_ensemble", "q_function", "skill_ensemble", "subgoal_cvae"]);
    for (model, params) in &expected {
        assert!(got[model] == *params, "{how}: {model}: the resumed run's weights differ from an uninterrupted run's");
    }
    let reference = reference.join("run");
    let (got, expected) = (files(&run.join("losses")), files(&reference.join("losses")));
    assert!(got.len() == expected.len() && differing(&got, &expected).is_empty(), "{how}: losses: differ from an uninterrupted run: {:?}", differing(&got, &expected));
    for file in ["thriftydagger.toml", "q_transitions.bin", "normalization.json", "config.toml"] {
        assert_eq!(std::fs::read(run.join(file)).unwrap(), std::fs::read(reference.join(file)).unwrap(), "{how}: {file}");
    }
    assert_eq!(manifest_without_wall_time(&run), manifest_without_wall_time(&reference), "{how}");
}

/// The first commit of each file `writes` lists, and every commit of the ones in `all`.
fn kill_points(writes: &[(usize, PathBuf)], all: &[&str]) -> Vec<usize> {
    let mut seen = std::collections::BTreeSet::new();
    writes.iter().filter(|(_, p)| seen.insert(p.clone()) || all.iter().any(|a| p.ends_with(a))).map(|(n, _)| *n).collect()
}

#[test]
fn train_killed_between_its_writes_resumes_to_the_uninterrupted_models() {
    // The tiny run's commits: the normalisation and config, then per model its checkpoint, loss
    // curve and plot and the manifest that commits it, then ThriftyDAgger++'s Q rows and
    // preparation. A kill after the first of each, and after every manifest write of the last
    // two models (a checkpoint the manifest does not list yet, the preparation's inputs).
    let traced = tempfile::tempdir().unwrap();
    copy_dir(generated(), traced.path());
    let (writes, _) = traced_writes(&["train", traced.path().join("tiny.toml").to_str().unwrap()]);
    let points = kill_points(&writes, &[]);
    assert!(points.len() >= 8, "{writes:?}");
    let last_manifest = writes.iter().rev().find(|(_, p)| p.ends_with("manifest.json")).map(|(n, _)| *n).unwrap();
    for n in points.into_iter().chain([last_manifest]) {
        let killed = tempfile::tempdir().unwrap();
        copy_dir(generated(), killed.path());
        let c = killed.path().join("tiny.toml");
        killed_after_write(&["train", c.to_str().unwrap()], n);
        let out = pato_train(&["train", c.to_str().unwrap()]);
        assert!(out.status.success(), "killed after write {n}: {}", text(&out));
        assert_trained_as_uninterrupted(killed.path(), &format!("killed after write {n} ({})", writes[n - 1].1.display()));
    }
}

#[test]
fn calibrate_killed_between_its_writes_reruns_to_the_uninterrupted_outputs() {
    let traced = tempfile::tempdir().unwrap();
    copy_dir(trained(), traced.path());
    let (writes, _) = traced_writes(&["calibrate", traced.path().join("tiny.toml").to_str().unwrap()]);
    // PATO's thresholds and signals, the flat ablation's, the plots, the stamp that marks the
    // calibration done (the last write): one kill after each kind.
    let plots = writes.iter().filter(|(_, p)| p.extension().is_some_and(|e| e == "png")).map(|(n, _)| *n).collect::<Vec<_>>();
    let points: Vec<usize> = writes.iter().map(|(n, _)| *n).filter(|n| !plots.contains(n) || Some(n) == plots.first()).collect();
    assert!(points.len() >= 6, "{writes:?}");
    for n in points {
        let killed = tempfile::tempdir().unwrap();
        copy_dir(trained(), killed.path());
        let c = killed.path().join("tiny.toml");
        killed_after_write(&["calibrate", c.to_str().unwrap()], n);
        let out = pato_train(&["calibrate", c.to_str().unwrap()]);
        assert!(out.status.success(), "killed after write {n}: {}", text(&out));
        assert_calibrated_as_uninterrupted(killed.path(), &format!("killed after write {n} ({})", writes[n - 1].1.display()));
    }
}

/// The trained weights in `dir`'s run folder, by model and parameter.
fn weights(dir: &Path) -> BTreeMap<String, BTreeMap<String, Vec<f32>>> {
    let config = pato_core::config::ExperimentConfig::load(&dir.join("tiny.toml")).unwrap();
    pato_core::train::checkpoint_parameters(&config, &burn::prelude::Device::flex()).unwrap()
}

#[test]
fn training_twice_from_the_same_dataset_gives_identical_weights() {
    // The determinism the README claims, in a second process from scratch (not resumed).
    let again = tempfile::tempdir().unwrap();
    copy_dir(generated(), again.path());
    let out = pato_train(&["train", again.path().join("tiny.toml").to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let (first, second) = (weights(trained()), weights(again.path()));
    assert_eq!(first.len(), 4);
    for (model, params) in &first {
        assert_eq!(second[model].keys().collect::<Vec<_>>(), params.keys().collect::<Vec<_>>());
        for (name, values) in params {
            assert!(second[model][name] == *values, "{model}.{name} differs between two trainings");
        }
    }
    assert_eq!(files(&again.path().join("run/losses")), files(&trained().join("run/losses")), "the loss curves too");
}

#[test]
fn calibrate_killed_after_its_thresholds_reruns_to_the_uninterrupted_outputs() {
    let killed = tempfile::tempdir().unwrap();
    copy_dir(trained(), killed.path());
    let c = killed.path().join("tiny.toml");
    let c = c.to_str().unwrap();
    let run = killed.path().join("run");
    // PATO's thresholds are the first file calibrate writes; the flat ablation and the plots follow.
    let workers = kill_when(&["calibrate", c], "calibrate", || run.join("thresholds.toml").exists());
    assert_eq!(workers.len(), 1, "calibrate runs one worker");
    assert_workers_end(&workers, "calibrate");
    let thresholds = std::fs::read(run.join("thresholds.toml")).unwrap();

    // Calibration keeps no partial progress (it is one unit of a few minutes at full size): the
    // rerun records every trajectory again, and being deterministic writes the same bytes.
    let out = pato_train(&["calibrate", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(std::fs::read(run.join("thresholds.toml")).unwrap(), thresholds, "the thresholds written before the kill are the rerun's");
    assert_calibrated_as_uninterrupted(killed.path(), "killed after its thresholds");
}

/// Unassisted sessions need no models.
fn session_config(dir: &Path) -> PathBuf {
    let path = dir.join("session.toml");
    let text = "name = \"session\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\noutput_dir = \"collected\"\nintended_tasks = [\"stack_left\"]\n";
    std::fs::write(&path, text).unwrap();
    path
}

/// `session.json` without the wall time and the speed it implies.
fn session_without_wall_time(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("session.json")).unwrap()).unwrap();
    for key in ["wall_seconds", "speed"] {
        v.as_object_mut().unwrap().remove(key).unwrap_or_else(|| panic!("session.json has {key}"));
    }
    v
}

#[test]
fn collect_killed_mid_session_keeps_the_earlier_session_whole_and_reruns_to_the_same_session() {
    let dir = tempfile::tempdir().unwrap();
    let config = session_config(dir.path());
    let args = ["collect", config.to_str().unwrap(), "--method", "unassisted", "--robots", "2", "--minutes", "3"];
    let out = pato_train(&args);
    assert!(out.status.success(), "{}", text(&out));
    let session = dir.path().join("collected/unassisted-r2-m3-s0");
    let partial = session.with_extension("partial");
    let uninterrupted = files(&session);
    let uninterrupted_info = session_without_wall_time(&session);

    // The same session again, killed once its partial folder holds an episode.
    // The journal is flushed at the tick after an episode ends: wait for both.
    let recorded = || episode_table(&partial.join("dataset")).exists() && std::fs::read_to_string(partial.join("events.jsonl")).is_ok_and(|t| t.contains("\"success\""));
    let workers = kill_when(&args, "collect", recorded);
    assert_eq!(workers.len(), 2, "one worker per robot");
    assert_workers_end(&workers, "collect");
    assert!(partial.exists(), "killed inside the session");
    let kept = files(&session);
    assert!(differing(&kept, &uninterrupted).is_empty(), "the finished session is kept whole until a new one is complete: {:?}", differing(&kept, &uninterrupted));
    // What it recorded up to the kill is readable: the first events of the same session.
    let full = pato_core::fleet::EventLog::read(&session.join("events.parquet")).unwrap();
    let journal = pato_core::fleet::EventLog::read_journal(&partial.join("events.jsonl")).unwrap();
    assert!(journal.events.iter().any(|e| e.kind.as_str() == "success"), "the journal holds the finished episode: {:?}", journal.events.len());
    // Times through JSON may differ from Parquet's in the last bit.
    let same = |a: &pato_core::fleet::Event, b: &pato_core::fleet::Event| (a.time - b.time).abs() < 1e-9 && pato_core::fleet::Event { time: b.time, ..a.clone() } == *b;
    assert!(journal.events.len() <= full.events.len() && full.events.iter().zip(&journal.events).all(|(a, b)| same(a, b)), "the journal is the session's log up to the kill");

    // A session is one unit (its simulated clock cannot resume): the rerun keeps the killed
    // one's recording beside it and runs the session again, which records the same session,
    // wall time aside.
    let out = pato_train(&args);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!partial.exists(), "the partial session is moved aside");
    let interrupted = session.with_extension("interrupted");
    assert_eq!(pato_core::fleet::EventLog::read_journal(&interrupted.join("events.jsonl")).unwrap(), journal, "kept as it was");
    assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("kept in {}", interrupted.display())), "{}", text(&out));
    let mut got = files(&session);
    let mut expected = uninterrupted.clone();
    got.remove(Path::new("session.json"));
    expected.remove(Path::new("session.json"));
    assert!(got.len() == expected.len() && differing(&got, &expected).is_empty(), "differ from an uninterrupted session: {:?}", differing(&got, &expected));
    assert_eq!(session_without_wall_time(&session), uninterrupted_info);
}

#[test]
fn ctrl_c_stops_generate_with_how_to_resume_and_its_workers_end() {
    let dir = tempfile::tempdir().unwrap();
    let config = generate_config(dir.path(), 6);
    let c = config.to_str().unwrap();
    let root = dir.path().join("data");
    // Its own process group, as a shell runs a command: Ctrl-C reaches the binary and its workers.
    let mut child = Command::new(env!("CARGO_BIN_EXE_pato-train"))
        .args(["generate", c, "--force"])
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !episode_table(&root).exists() {
        assert!(child.try_wait().unwrap().is_none(), "generate ended before Ctrl-C");
        assert!(start.elapsed() < Duration::from_secs(300));
        std::thread::sleep(Duration::from_millis(10));
    }
    let workers = workers_of(child.id());
    assert_eq!(workers.len(), cores(), "generate runs one worker per core");
    // SAFETY: a signal to the process group this test started.
    assert_eq!(unsafe { libc::kill(-(child.id() as i32), libc::SIGINT) }, 0);
    let out = child.wait_with_output().unwrap();
    let msg = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(130), "{msg}");
    // The resume command leaves out --force, which would start over.
    assert!(msg.contains("interrupted") && msg.contains(&format!("Resume with: pato-train generate {c}\n")), "{msg}");
    assert_workers_end(&workers, "generate after Ctrl-C");
    let before = Dataset::open(&root).unwrap().load_episodes().unwrap();
    assert!((1..6).contains(&before.len()), "{} episodes", before.len());

    let out = pato_train(&["generate", c]);
    assert!(out.status.success(), "{}", text(&out));
    let after = Dataset::open(&root).unwrap().load_episodes().unwrap();
    assert_eq!(after.len(), 6);
    assert_eq!(&after[..before.len()], &before[..], "the episodes before Ctrl-C are kept");
    let got = files(&root);
    assert!(got.len() == generated_six().len() && differing(&got, generated_six()).is_empty(), "after Ctrl-C and the rerun: differs from an uninterrupted run: {:?}", differing(&got, generated_six()));
}

#[test]
fn a_robot_whose_worker_hangs_mid_episode_is_marked_failed_and_the_session_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let config = session_config(dir.path());
    // Robot 1 (worker seed 1) stops answering at its 40th step; an answer is awaited 2 s.
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train"))
        .args(["collect", config.to_str().unwrap(), "--method", "unassisted", "--robots", "2", "--minutes", "2"])
        .env("PATO_SIM_HANG", "1:40")
        .env("PATO_WORKER_TIMEOUT", "2")
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let session = dir.path().join("collected/unassisted-r2-m2-s0");
    let log = pato_core::fleet::EventLog::read(&session.join("events.parquet")).unwrap();
    let errors: Vec<_> = log.events.iter().filter(|e| e.kind.as_str() == "error").collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    let error = errors[0];
    assert_eq!(error.robot, Some(1));
    let detail = error.detail.as_deref().or(error.reason.as_deref()).unwrap_or_default();
    assert!(detail.contains("`step`") && detail.contains("2s"), "the error names the request and the wait: {error:?}");
    // Robot 1 does nothing more; robot 0 goes on to the session's end.
    assert!(log.events.iter().all(|e| e.robot != Some(1) || e.time <= error.time), "robot 1 is out of the session");
    let last_of_robot_0 = log.events.iter().filter(|e| e.robot == Some(0)).map(|e| e.time).fold(0.0, f64::max);
    assert!(last_of_robot_0 > error.time + 30.0, "robot 0 goes on after robot 1 failed at {} s (last event {last_of_robot_0} s)", error.time);
}

#[test]
fn a_robot_whose_worker_lies_mid_episode_is_marked_failed_with_what_was_wrong_and_the_session_goes_on() {
    // Robot 1 (worker seed 1) answers its 40th step wrongly, in each way a worker can.
    for (lie, says) in [
        ("short_observation", "observation has"),
        ("unknown_subtask", "unknown subtask `no_such_subtask`"),
        ("expert_size", "the expert's action has"),
        ("stale", "an answer to another request"),
        ("exit_mid_reply", "partway through its answer"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let config = session_config(dir.path());
        let out = Command::new(env!("CARGO_BIN_EXE_pato-train"))
            .args(["collect", config.to_str().unwrap(), "--method", "unassisted", "--robots", "2", "--minutes", "2"])
            .env("PATO_SIM_LIE", format!("1:40:{lie}"))
            .output()
            .unwrap();
        assert!(out.status.success(), "{lie}: {}", text(&out));
        let log = pato_core::fleet::EventLog::read(&dir.path().join("collected/unassisted-r2-m2-s0/events.parquet")).unwrap();
        let errors: Vec<_> = log.events.iter().filter(|e| e.kind.as_str() == "error").collect();
        assert_eq!(errors.len(), 1, "{lie}: {errors:?}");
        let error = errors[0];
        assert_eq!(error.robot, Some(1), "{lie}");
        let detail = error.detail.as_deref().or(error.reason.as_deref()).unwrap_or_default();
        assert!(detail.contains(says) && detail.contains("`step`"), "{lie}: the error says what was wrong: {error:?}");
        assert!(log.events.iter().all(|e| e.robot != Some(1) || e.time <= error.time), "{lie}: robot 1 is out of the session");
        let last_of_robot_0 = log.events.iter().filter(|e| e.robot == Some(0)).map(|e| e.time).fold(0.0, f64::max);
        assert!(last_of_robot_0 > error.time + 30.0, "{lie}: robot 0 goes on after robot 1 failed at {} s (last event {last_of_robot_0} s)", error.time);
    }
}

/// Runs `args` in its own process group (as a shell runs a command), waits until `ready()`, sends
/// Ctrl-C (SIGINT to the group, so the workers get it too, as from a terminal) and returns the
/// binary's output and its workers' pids (taken just before). Fails if the stage ends first.
fn ctrl_c_when(args: &[&str], stage: &str, ready: impl Fn() -> bool) -> (Output, Vec<u32>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).process_group(0).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    while !ready() {
        assert!(child.try_wait().unwrap().is_none(), "{stage} ended before Ctrl-C");
        assert!(start.elapsed() < Duration::from_secs(300), "{stage}: not ready for Ctrl-C within 5 minutes");
        std::thread::sleep(Duration::from_millis(10));
    }
    let workers = workers_of(child.id());
    // SAFETY: a signal to the process group this test started.
    assert_eq!(unsafe { libc::kill(-(child.id() as i32), libc::SIGINT) }, 0);
    (child.wait_with_output().unwrap(), workers)
}

/// Ctrl-C ended the stage with the shell's code for it and the command that resumes.
fn assert_interrupted(out: &Output, resume: &str, stage: &str) {
    let msg = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stage}: {msg}");
    assert!(msg.contains("interrupted") && msg.contains("the one in progress was discarded") && msg.contains(&format!("Resume with: {resume}\n")), "{stage}: {msg}");
}

#[test]
fn ctrl_c_stops_train_after_a_checkpoint_and_the_rerun_reuses_it() {
    let dir = tempfile::tempdir().unwrap();
    copy_dir(generated(), dir.path());
    let c = dir.path().join("tiny.toml");
    let c = c.to_str().unwrap();
    let run = dir.path().join("run");
    // --retrain is left out of the resume command: it would start over.
    let (out, workers) = ctrl_c_when(&["train", c, "--retrain"], "train", || run.join("manifest.json").exists());
    assert_interrupted(&out, &format!("pato-train train {c}"), "train");
    assert_workers_end(&workers, "train after Ctrl-C");
    let models = files(&run.join("models"));
    assert!(!run.join("thriftydagger.toml").exists(), "interrupted inside training");
    // Only committed checkpoints carry a model's name; the one in training is in memory.
    let manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(run.join("manifest.json")).unwrap()).unwrap();
    for path in models.keys() {
        let name = path.file_stem().unwrap().to_string_lossy();
        assert!(manifest["models"].get(name.as_ref()).is_some(), "{} is not in the manifest", path.display());
    }

    let out = pato_train(&["train", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).matches("reused").count() >= models.len(), "the checkpoints from before Ctrl-C are reused: {}", text(&out));
    for (path, bytes) in &models {
        assert_eq!(files(&run.join("models")).get(path), Some(bytes), "{} was rewritten", path.display());
    }
    assert_trained_as_uninterrupted(dir.path(), "after Ctrl-C");
}

#[test]
fn ctrl_c_stops_calibrate_its_worker_ends_and_the_rerun_calibrates() {
    let dir = tempfile::tempdir().unwrap();
    copy_dir(trained(), dir.path());
    let c = dir.path().join("tiny.toml");
    let c = c.to_str().unwrap();
    let run = dir.path().join("run");
    // PATO's thresholds are calibrate's first file; the flat ablation's and the plots follow.
    let (out, workers) = ctrl_c_when(&["calibrate", c], "calibrate", || run.join("thresholds.toml").exists());
    assert_interrupted(&out, &format!("pato-train calibrate {c}"), "calibrate");
    assert_eq!(workers.len(), 1, "calibrate runs one worker");
    assert_workers_end(&workers, "calibrate after Ctrl-C");
    let thresholds = std::fs::read(run.join("thresholds.toml")).unwrap();

    let out = pato_train(&["calibrate", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(std::fs::read(run.join("thresholds.toml")).unwrap(), thresholds, "calibration is deterministic");
    assert_calibrated_as_uninterrupted(dir.path(), "after Ctrl-C");
}

/// The trained tiny run, calibrated without interruption, made once.
fn calibrated() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        copy_dir(trained(), dir.path());
        let out = pato_train(&["calibrate", dir.path().join("tiny.toml").to_str().unwrap()]);
        assert!(out.status.success(), "{}", text(&out));
        dir
    })
    .path()
}

/// Calibration is deterministic: a rerun after an interruption writes what an uninterrupted
/// calibration writes, every file of the run folder and the reports.
fn assert_calibrated_as_uninterrupted(dir: &Path, how: &str) {
    for folder in ["run", "reports"] {
        let (got, expected) = (files(&dir.join(folder)), files(&calibrated().join(folder)));
        assert!(got.len() == expected.len() && differing(&got, &expected).is_empty(), "{how}: {folder}: differs from an uninterrupted run: {:?}", differing(&got, &expected));
    }
}

#[test]
fn ctrl_c_stops_collect_keeps_the_earlier_session_and_the_rerun_keeps_the_partial_one_beside() {
    let dir = tempfile::tempdir().unwrap();
    let config = session_config(dir.path());
    let c = config.to_str().unwrap();
    let args = ["collect", c, "--method", "unassisted", "--robots", "2", "--minutes", "2"];
    let out = pato_train(&args);
    assert!(out.status.success(), "{}", text(&out));
    let session = dir.path().join("collected/unassisted-r2-m2-s0");
    let partial = session.with_extension("partial");
    let finished = files(&session);
    let finished_info = session_without_wall_time(&session);

    let (out, workers) = ctrl_c_when(&args, "collect", || episode_table(&partial.join("dataset")).exists());
    assert_interrupted(&out, &args.iter().fold("pato-train".to_string(), |s, a| format!("{s} {a}")), "collect");
    assert_eq!(workers.len(), 2, "one worker per robot");
    assert_workers_end(&workers, "collect after Ctrl-C");
    assert!(differing(&files(&session), &finished).is_empty(), "the finished session is kept whole");
    // The session in progress never took the session's name; the rerun moves it aside.
    let out = pato_train(&args);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!partial.exists() && session.with_extension("interrupted").join("events.jsonl").exists(), "the partial session is kept beside");
    assert_eq!(session_without_wall_time(&session), finished_info, "the rerun records the same session");
    let (mut got, mut expected) = (files(&session), finished.clone());
    got.remove(Path::new("session.json"));
    expected.remove(Path::new("session.json"));
    assert!(got.len() == expected.len() && differing(&got, &expected).is_empty(), "after Ctrl-C and the rerun: differs from the uninterrupted session: {:?}", differing(&got, &expected));
}

/// A sweep of unassisted sessions (no models needed), one job at a time (as `cli.rs`'s).
fn sweep_config(dir: &Path) -> PathBuf {
    let path = dir.join("sweep.toml");
    let text = "name = \"sweep\"\nreports_dir = \"reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"results\"\nparallel = 1\n\
        [studies.fleet_scaling]\noperators = 2\nrobots = [1, 2]\nmethods = [\"unassisted\"]\nminutes = 1.0\n";
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn ctrl_c_stops_a_sweep_between_results_and_the_rerun_runs_only_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let config = sweep_config(dir.path());
    let c = config.to_str().unwrap();
    let results = dir.path().join("results/fleet_scaling");
    // The job result files (not the session folders beside them).
    let json = |dir: &Path| -> BTreeMap<PathBuf, Vec<u8>> {
        std::fs::read_dir(dir).map(|entries| entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "json")).map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect()).unwrap_or_default()
    };
    let (out, workers) = ctrl_c_when(&["sweep", c], "sweep", || !json(&results).is_empty());
    assert_interrupted(&out, &format!("pato-train sweep {c}"), "sweep");
    assert_workers_end(&workers, "sweep after Ctrl-C");
    let before = json(&results);
    assert!((1..4).contains(&before.len()), "interrupted inside the sweep: {} of 4 results", before.len());

    let out = pato_train(&["sweep", c]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!("{} with an up-to-date result, {} to run", before.len(), 4 - before.len())), "{}", text(&out));
    let after = json(&results);
    assert_eq!(after.len(), 4);
    for (path, bytes) in &before {
        assert_eq!(after.get(path), Some(bytes), "{} was rewritten", path.display());
    }
    // Every result is an uninterrupted sweep's, wall times aside.
    let whole = tempfile::tempdir().unwrap();
    let out = pato_train(&["sweep", sweep_config(whole.path()).to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let comparable = |bytes: &[u8]| {
        let mut v: serde_json::Value = serde_json::from_slice(bytes).unwrap();
        v.as_object_mut().unwrap().remove("wall_seconds");
        v
    };
    let expected = json(&whole.path().join("results/fleet_scaling"));
    assert_eq!(expected.len(), 4);
    for (path, bytes) in &after {
        let name = path.file_name().unwrap();
        assert_eq!(comparable(bytes), comparable(&expected[&whole.path().join("results/fleet_scaling").join(name)]), "{}: differs from an uninterrupted sweep's", name.to_string_lossy());
    }
}

/// A sweep of BC on collected sessions, one session count-matched to another: its three phases
/// (sessions, count-matched sessions, BC trainings), two jobs at a time.
fn bc_sweep_config(dir: &Path) -> PathBuf {
    let path = dir.join("bc.toml");
    let text = "name = \"bcsweep\"\nreports_dir = \"reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"results\"\nparallel = 2\n\
        [studies.bc]\noperators = 2\nseeds = 1\nepochs = 2\nrollouts = 3\nsessions = [\n  { method = \"unassisted\", robots = 1, minutes = 1.0 },\n  { method = \"unassisted\", robots = 1, minutes = 3.0, count_matched = 0 },\n]\n";
    std::fs::write(&path, text).unwrap();
    path
}

/// Every job result under `results`, by path below it, without its times (the job's, and a BC
/// result's training).
fn results_without_wall_time(results: &Path) -> BTreeMap<PathBuf, serde_json::Value> {
    files(results)
        .into_iter()
        .filter(|(p, _)| p.extension().is_some_and(|e| e == "json") && p.components().count() == 2)
        .filter_map(|(p, bytes)| {
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
            v.as_object_mut()?.remove("wall_seconds")?;
            if let Some(bc) = v.get_mut("bc").and_then(|b| b.as_object_mut()) {
                bc.remove("train_seconds");
            }
            Some((p, v))
        })
        .collect()
}

#[test]
fn a_sweep_killed_with_bc_and_count_matched_jobs_in_flight_reruns_to_the_uninterrupted_results() {
    let whole = tempfile::tempdir().unwrap();
    let (writes, _) = traced_writes(&["sweep", bc_sweep_config(whole.path()).to_str().unwrap()]);
    let expected = results_without_wall_time(&whole.path().join("results"));
    assert_eq!(expected.len(), 8, "per operator (2): a session, a count-matched one and a BC training on each: {:?}", expected.keys().collect::<Vec<_>>());
    // A kill right after the first result of each phase, with the phase's other job in flight.
    let first = |pick: &dyn Fn(&str) -> bool| writes.iter().find(|(_, p)| p.parent().is_some_and(|d| d.ends_with("results/bc")) && pick(&p.file_name().unwrap().to_string_lossy())).map(|(n, _)| *n).unwrap();
    let points = [
        first(&|f| f.ends_with(".json") && !f.contains("matched") && !f.contains("-bc-")),
        first(&|f| f.ends_with(".json") && f.contains("matched") && !f.contains("-bc-")),
        first(&|f| f.ends_with(".json") && f.contains("-bc-")),
    ];
    for n in points {
        let killed = tempfile::tempdir().unwrap();
        let c = bc_sweep_config(killed.path());
        let c = c.to_str().unwrap();
        killed_after_write(&["sweep", c], n);
        let out = pato_train(&["sweep", c]);
        assert!(out.status.success(), "killed after write {n}: {}", text(&out));
        let got = results_without_wall_time(&killed.path().join("results"));
        assert_eq!(got.keys().collect::<Vec<_>>(), expected.keys().collect::<Vec<_>>(), "killed after write {n}");
        for (path, v) in &got {
            assert_eq!(v, &expected[path], "killed after write {n} ({}): {} differs from an uninterrupted sweep's", writes[n - 1].1.display(), path.display());
        }
    }
}

#[test]
fn evaluate_killed_mid_run_reruns_to_the_uninterrupted_evaluation() {
    let args = |dir: &Path| vec!["evaluate".to_string(), dir.join("tiny.toml").display().to_string(), "--episodes".into(), "6".into()];
    let whole = tempfile::tempdir().unwrap();
    copy_dir(trained(), whole.path());
    let out = pato_train(&args(whole.path()).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.status.success(), "{}", text(&out));
    let expected = std::fs::read(whole.path().join("run/evaluation.json")).unwrap();

    let killed = tempfile::tempdir().unwrap();
    copy_dir(trained(), killed.path());
    let a = args(killed.path());
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    // Killed once its workers are up (it writes nothing before the end), whatever the machine's speed.
    let workers = kill_when_started(&a, "evaluate", |pid| !workers_of(pid).is_empty());
    assert!(!workers.is_empty(), "killed while its workers ran");
    assert_workers_end(&workers, "evaluate");
    assert!(!killed.path().join("run/evaluation.json").exists(), "killed inside the evaluation");
    let out = pato_train(&a);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(std::fs::read(killed.path().join("run/evaluation.json")).unwrap(), expected, "the rerun's evaluation is the uninterrupted one's");
}

#[test]
fn report_killed_between_its_writes_reruns_to_the_uninterrupted_report() {
    // A finished sweep of unassisted sessions, reported whole once (traced) and killed after
    // each of its first writes and its last.
    let whole = tempfile::tempdir().unwrap();
    let config = sweep_config(whole.path());
    let out = pato_train(&["sweep", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let swept = files(whole.path());
    let (writes, _) = traced_writes(&["report", config.to_str().unwrap(), "--allow-dirty"]);
    let expected = files(&whole.path().join("reports"));
    assert!(writes.len() >= 4, "{writes:?}");
    let points: Vec<usize> = [1, 2, writes.len() / 2, writes.len() - 1].into_iter().collect();
    for n in points {
        let killed = tempfile::tempdir().unwrap();
        for (path, bytes) in &swept {
            let to = killed.path().join(path);
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::write(to, bytes).unwrap();
        }
        let c = killed.path().join("sweep.toml");
        let c = c.to_str().unwrap();
        killed_after_write(&["report", c, "--allow-dirty"], n);
        let out = pato_train(&["report", c, "--allow-dirty"]);
        assert!(out.status.success(), "killed after write {n}: {}", text(&out));
        // The report names the files it read by path: the folders differ, the rest must not.
        let strip = |files: BTreeMap<PathBuf, Vec<u8>>, root: &Path| -> BTreeMap<PathBuf, Vec<u8>> {
            files.into_iter().map(|(p, b)| (p, String::from_utf8_lossy(&b).replace(&root.display().to_string(), "<root>").into_bytes())).collect()
        };
        let (got, want) = (strip(files(&killed.path().join("reports")), killed.path()), strip(expected.clone(), whole.path()));
        assert!(got.len() == want.len() && differing(&got, &want).is_empty(), "killed after write {n} ({}): differs from an uninterrupted report: {:?}", writes[n - 1].1.display(), differing(&got, &want));
    }
}

/// `pato-train console` started with a page connected (its WebSocket, which starts the session):
/// the process, and the socket to keep open.
fn console_with_a_page(args: &[&str]) -> (std::process::Child, std::net::TcpStream) {
    use std::io::{BufRead, Read, Write};
    let mut child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let mut lines = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    lines.read_line(&mut line).unwrap();
    let address = line.split_whitespace().find_map(|w| w.strip_prefix("http://")).map(|a| a.trim_end_matches('/').to_string()).unwrap_or_else(|| panic!("no address in {line:?}"));
    std::thread::spawn(move || lines.lines().map_while(Result::ok).for_each(drop));
    let mut socket = std::net::TcpStream::connect(&address).unwrap();
    write!(socket, "GET /ws HTTP/1.1\r\nHost: {address}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n").unwrap();
    let mut head = vec![];
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        socket.read_exact(&mut byte).unwrap();
        head.push(byte[0]);
    }
    assert!(head.starts_with(b"HTTP/1.1 101"), "{}", String::from_utf8_lossy(&head));
    // The state stream is not read: the console must not wait on a page that reads slowly.
    (child, socket)
}

#[test]
fn a_console_killed_mid_session_leaves_what_it_recorded_readable_and_the_next_session_beside_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = session_config(dir.path());
    let c = config.to_str().unwrap();
    // A real-time session with nobody at the page: both robots ask from the start.
    let args = |minutes: &str| ["console", c, "--method", "unassisted", "--robots", "2", "--port", "0", "--minutes", minutes].map(String::from);
    let partial = dir.path().join("collected/console-unassisted-r2-0.partial");
    let journal = partial.join("events.jsonl");
    // Each robot's episode start and its first request for the operator.
    let recorded = || std::fs::read_to_string(&journal).is_ok_and(|t| t.matches('\n').count() >= 4);
    let long = args("5");
    let (child, _page) = console_with_a_page(&long.iter().map(String::as_str).collect::<Vec<_>>());
    let workers = kill_child_when(child, "console", recorded);
    assert_eq!(workers.len(), 4, "one worker per robot, the camera views' renderer and the renderer recording the session's cameras");
    assert_workers_end(&workers, "console");
    let log = pato_core::fleet::EventLog::read_journal(&journal).unwrap();
    let requests = |robot| log.events.iter().any(|e| e.robot == Some(robot) && e.kind == pato_core::fleet::EventKind::Request);
    assert!(requests(0) && requests(1), "each robot's first request: {:?}", log.events);
    let kept = files(&partial);
    // `events` reads it as a person would, from the folder.
    let out = pato_train(&["events", partial.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("has no events.parquet (the session did not end)") && text(&out).matches(" request ").count() >= 2, "{}", text(&out));

    // The next session goes beside it and leaves it as it was.
    let short = args("0.1");
    let (mut child, _page) = console_with_a_page(&short.iter().map(String::as_str).collect::<Vec<_>>());
    let status = child.wait().unwrap();
    assert!(status.success(), "the next console session: {status}");
    assert!(dir.path().join("collected/console-unassisted-r2-1/events.parquet").exists(), "the next session's folder is the next number");
    let after = files(&partial);
    assert!(differing(&after, &kept).is_empty() && after.len() == kept.len(), "the killed session's folder changed: {:?}", differing(&after, &kept));
}
