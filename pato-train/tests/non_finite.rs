//! A simulation that blows up (an observation with NaN, or a value beyond f32 that arrives as
//! infinity) is a typed error naming the episode and the step, never a NaN that flows into a
//! dataset or a loss. The worker is made to blow up at a given step with `PATO_SIM_NONFINITE`
//! (tests only), in the real simulator through the real binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pato_core::data::Dataset;

fn pato_train(args: &[&str], nonfinite: &str) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).env("PATO_SIM_NONFINITE", nonfinite).output().expect("pato-train runs")
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn generate_config(dir: &Path) -> PathBuf {
    let path = dir.join("generate.toml");
    std::fs::write(&path, "name = \"gen\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 4\ntasks = [\"stack_left\", \"stack_right\"]\n").unwrap();
    path
}

#[test]
fn a_nan_observation_stops_generate_naming_the_episode_and_step_and_keeps_the_episodes_before() {
    let dir = tempfile::tempdir().unwrap();
    let config = generate_config(dir.path());
    // The first worker (seed 0, the dataset's) answers its 40th step with a NaN in the
    // observation: past its first episode (blocks demonstrations take about 36 steps; on two
    // cores it records episodes 0, 2, ...).
    let out = pato_train(&["generate", config.to_str().unwrap()], "0:40");
    let msg = text(&out);
    assert!(!out.status.success(), "{msg}");
    assert!(msg.contains("dataset episode ") && msg.contains("reset seed"), "names the episode: {msg}");
    assert!(msg.contains("non-finite observation") && msg.contains("is nan") && msg.contains("(dimension 0)"), "names the value: {msg}");
    let step = msg.split("refused `step`: step ").nth(1).and_then(|s| s.split(':').next()).and_then(|s| s.parse::<usize>().ok());
    assert!(step.is_some_and(|s| (1..=40).contains(&s)), "names the step within its episode: {msg}");
    // What was committed before is whole and free of the value.
    let episodes = Dataset::open(&dir.path().join("data")).unwrap().load_episodes().unwrap();
    assert!(!episodes.is_empty() && episodes.len() < 4, "{} episodes", episodes.len());
    assert!(episodes.iter().flat_map(|e| &e.frames).all(|f| f.observation.iter().all(|v| v.is_finite())));
}

#[test]
fn a_value_beyond_f32_is_refused_by_the_client_naming_the_episode_and_step() {
    // 1e39 is finite in the worker (float64), so only the client can see it arrive as infinity.
    let dir = tempfile::tempdir().unwrap();
    let config = generate_config(dir.path());
    let out = pato_train(&["generate", config.to_str().unwrap()], "0:5:1e39");
    let msg = text(&out);
    assert!(!out.status.success(), "{msg}");
    assert!(msg.contains("dataset episode 0 (task `stack_left`"), "{msg}");
    assert!(msg.contains("answered `step` at step 5 of its episode with a non-finite value: observation[0]") && msg.contains("is inf"), "{msg}");
    assert!(Dataset::open(&dir.path().join("data")).unwrap().episodes.is_empty(), "nothing was committed");
}

#[test]
fn a_robot_whose_simulation_blows_up_is_marked_failed_at_its_episode_and_step_and_the_session_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("session.toml");
    std::fs::write(
        &config,
        "name = \"session\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
         [train]\nrun_dir = \"run\"\n[fleet]\noutput_dir = \"collected\"\nintended_tasks = [\"stack_left\"]\n",
    )
    .unwrap();
    // Robot 1 (worker seed 1) blows up at its 40th step.
    let out = pato_train(&["collect", config.to_str().unwrap(), "--method", "unassisted", "--robots", "2", "--minutes", "2"], "1:40");
    assert!(out.status.success(), "{}", text(&out));
    let session = dir.path().join("collected/unassisted-r2-m2-s0");
    let log = pato_core::fleet::EventLog::read(&session.join("events.parquet")).unwrap();
    let errors: Vec<_> = log.events.iter().filter(|e| e.kind.as_str() == "error").collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    let e = errors[0];
    assert_eq!(e.robot, Some(1));
    assert!(e.episode.is_some() && e.step.is_some(), "the event names the episode and step: {e:?}");
    let detail = e.detail.as_deref().unwrap_or_default();
    assert!(detail.contains("non-finite observation") && detail.contains("is nan"), "{e:?}");
    assert!(log.events.iter().filter(|x| x.robot == Some(0)).any(|x| x.time > e.time), "robot 0 goes on");
    // The session's dataset holds no non-finite value.
    let episodes = Dataset::open(&session.join("dataset")).unwrap().load_episodes().unwrap();
    assert!(episodes.iter().flat_map(|e| &e.frames).all(|f| f.observation.iter().all(|v| v.is_finite())));
}
