//! Drives the real worker (real MuJoCo) through every message of the protocol, and checks that
//! each way a worker can misbehave becomes a typed error instead of a hang or a panic.

use std::process::Command;
use std::time::Duration;

use pato_sim_bridge::{BridgeError, Env, Worker, WorkerOptions};

fn blocks() -> Worker {
    Worker::spawn(&WorkerOptions::new("blocks", 0)).expect("the blocks worker starts")
}

#[test]
fn handshake_returns_a_consistent_spec() {
    let env = blocks();
    let spec = env.spec();
    assert_eq!(spec.name, "blocks");
    assert_eq!(spec.action_size, 4);
    assert_eq!(spec.control_hz, 10.0);
    assert_eq!(spec.tasks, ["stack_left", "stack_right"]);
    for s in ["reach", "grasp", "lift", "carry", "place", "release"] {
        assert!(spec.subtask_index(s).is_some(), "subtask {s} missing from {:?}", spec.subtasks);
    }
    for slice in ["eef_pos", "eef_vel", "gripper", "block_left_pos", "block_middle_pos", "block_right_quat"] {
        assert!(spec.slice(slice).is_some(), "slice {slice} missing");
    }
    assert_eq!(spec.slice("eef_pos").unwrap().size, 3);
}

#[test]
fn reset_step_expert_and_state_round_trip() {
    let mut env = blocks();
    let first = env.reset(Some(3), Some("stack_left")).unwrap();
    assert_eq!(first.step, 0);
    assert_eq!(first.subtask, "reach");
    assert!(!first.done && !first.success);
    let again = env.reset(Some(3), Some("stack_left")).unwrap();
    assert_eq!(first.observation, again.observation, "a seeded reset is reproducible");

    for _ in 0..5 {
        let a = env.expert_action("stack_left", 0.0).unwrap();
        env.step(&a).unwrap();
    }
    let saved = env.get_state().unwrap();
    let run = |env: &mut Worker| {
        (0..5)
            .map(|_| {
                let a = env.expert_action("stack_left", 0.0).unwrap();
                env.step(&a).unwrap().observation
            })
            .collect::<Vec<_>>()
    };
    let a = run(&mut env);
    let restored = env.set_state(&saved).unwrap();
    assert_eq!(restored.step, 5);
    let b = run(&mut env);
    assert_eq!(a, b, "set_state reproduces the same continuation");
}

#[test]
fn invalid_actions_are_rejected_before_they_reach_the_simulator() {
    let mut env = blocks();
    env.reset(Some(0), None).unwrap();
    match env.step(&[0.0, 0.0]) {
        Err(BridgeError::InvalidAction { reason, .. }) => assert!(reason.contains("2 values"), "{reason}"),
        other => panic!("expected InvalidAction, got {other:?}"),
    }
    match env.step(&[0.0, f32::NAN, 0.0, 0.0]) {
        Err(BridgeError::InvalidAction { reason, .. }) => assert!(reason.contains("NaN"), "{reason}"),
        other => panic!("expected InvalidAction, got {other:?}"),
    }
    match env.step(&[f32::INFINITY, 0.0, 0.0, 0.0]) {
        Err(BridgeError::InvalidAction { .. }) => {}
        other => panic!("expected InvalidAction, got {other:?}"),
    }
    // The worker is still fine afterwards.
    assert_eq!(env.step(&[0.0; 4]).unwrap().step, 1);
}

#[test]
fn refused_requests_name_the_problem_and_keep_the_worker() {
    let mut env = blocks();
    match env.reset(Some(0), Some("stack_sideways")) {
        Err(BridgeError::Refused { request, message, .. }) => {
            assert_eq!(request, "reset");
            assert!(message.contains("stack_sideways"), "{message}");
        }
        other => panic!("expected Refused, got {other:?}"),
    }
    assert!(env.reset(Some(0), Some("stack_right")).is_ok());
}

#[test]
fn a_killed_worker_is_reported_with_its_stderr_not_waited_on() {
    let mut env = blocks();
    env.reset(Some(0), None).unwrap();
    let status = Command::new("kill").args(["-9", &env.pid().to_string()]).status().unwrap();
    assert!(status.success());
    std::thread::sleep(Duration::from_millis(100));
    // A client that waited for an answer would end in Timeout; a dead worker must be reported
    // as exited straight away.
    env.set_timeout(Duration::from_secs(120));
    match env.step(&[0.0; 4]) {
        Err(BridgeError::WorkerExited { status, .. }) => assert!(status.contains("signal") || status.contains('9'), "{status}"),
        other => panic!("expected WorkerExited, got {other:?}"),
    }
    // Later calls keep reporting the same cause.
    assert!(matches!(env.step(&[0.0; 4]), Err(BridgeError::WorkerExited { .. })));
}

#[test]
fn a_worker_that_dies_on_start_shows_why() {
    match Worker::spawn(&WorkerOptions::new("no_such_env", 0)) {
        Err(BridgeError::WorkerExited { stderr, .. }) => assert!(stderr.contains("no_such_env"), "stderr: {stderr}"),
        Err(other) => panic!("expected WorkerExited, got {other}"),
        Ok(_) => panic!("an unknown environment started"),
    }
}

#[test]
fn a_silent_worker_times_out() {
    let mut options = WorkerOptions::new("silent", 0);
    options.startup_timeout = Duration::from_millis(500);
    let mut cmd = Command::new("sleep");
    cmd.arg("30");
    match Worker::spawn_command(cmd, &options) {
        Err(BridgeError::Timeout { request, .. }) => assert_eq!(request, "hello"),
        Err(other) => panic!("expected Timeout, got {other}"),
        Ok(_) => panic!("sleep answered the handshake"),
    }
}

#[test]
fn nonsense_is_a_protocol_violation() {
    let mut cmd = Command::new("sh");
    cmd.args(["-c", "read line; echo 'this is not json'; sleep 30"]);
    match Worker::spawn_command(cmd, &WorkerOptions::new("nonsense", 0)) {
        Err(BridgeError::Protocol { line, .. }) => assert!(line.contains("not json"), "{line}"),
        Err(other) => panic!("expected Protocol, got {other}"),
        Ok(_) => panic!("nonsense passed the handshake"),
    }
}

#[test]
fn dropping_a_worker_ends_its_process() {
    let env = blocks();
    let proc_dir = format!("/proc/{}", env.pid());
    assert!(std::path::Path::new(&proc_dir).exists());
    drop(env);
    assert!(!std::path::Path::new(&proc_dir).exists(), "the worker outlived its owner");
}

#[test]
fn a_fleet_is_several_independent_workers() {
    let mut fleet = pato_sim_bridge::spawn_fleet("blocks", 10, 2).unwrap();
    let a = fleet[0].reset(Some(1), None).unwrap();
    let b = fleet[1].reset(Some(2), None).unwrap();
    assert_ne!(a.observation, b.observation, "different seeds place the blocks differently");
    fleet[0].step(&[0.02, 0.0, 0.0, -1.0]).unwrap();
    assert_eq!(fleet[1].step(&[0.0; 4]).unwrap().step, 1);
}

#[test]
fn a_step_can_carry_the_experts_next_action() {
    use pato_sim_bridge::ExpertQuery;
    let mut env = blocks();
    let query = Some(ExpertQuery { task: "stack_right", noise: 0.0 });
    let fused = env.reset_with(Some(4), Some("stack_right"), false, query).unwrap();
    let separate = env.expert_action("stack_right", 0.0).unwrap();
    assert_eq!(fused.expert_action.as_deref(), Some(separate.as_slice()), "same state, same noise-free expert");
    let next = env.step_with(&separate, query).unwrap();
    assert_eq!(next.expert_action.as_ref().map(Vec::len), Some(4));
    assert!(env.step(&separate).unwrap().expert_action.is_none(), "only when asked");
    match env.step_with(&separate, Some(ExpertQuery { task: "stack_up", noise: 0.0 })) {
        Err(BridgeError::Refused { message, .. }) => assert!(message.contains("stack_up"), "{message}"),
        other => panic!("expected Refused, got {other:?}"),
    }
}

#[test]
fn a_worker_that_hangs_mid_episode_times_out_is_killed_and_the_error_names_the_request() {
    // The real worker, told (by a variable it honours only for tests) to stop answering at its
    // third step.
    let mut cmd = pato_sim_bridge::python_env::python_command().unwrap();
    cmd.args(["-m", "pato_sim.worker", "--env", "blocks", "--seed", "7"]).env("PATO_SIM_HANG", "7:3");
    let options = WorkerOptions { timeout: Duration::from_millis(1500), ..WorkerOptions::new("blocks", 7) };
    let mut env = Worker::spawn_command(cmd, &options).unwrap();
    let pid = env.pid();
    env.reset(Some(1), Some("stack_left")).unwrap();
    let action = vec![0.0; env.spec().action_size];
    env.step(&action).unwrap();
    env.step(&action).unwrap();
    let err = env.step(&action).unwrap_err();
    assert!(matches!(&err, BridgeError::Timeout { request, .. } if request == "step"), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("`step`") && msg.contains("1.5s") && msg.contains("hanging at step 3"), "{msg}");
    // Killed and reaped: no process with its pid is left running.
    let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    assert!(state.is_empty() || state.rsplit(')').next().unwrap().trim_start().starts_with('Z'), "worker {pid} still runs: {state}");
    // Every later request reports the same cause instead of waiting again.
    let again = env.step(&action).unwrap_err().to_string();
    assert!(again.contains("no answer within"), "{again}");
}

#[test]
fn the_answer_timeout_defaults_to_thirty_seconds() {
    // Documented in WorkerOptions; PATO_WORKER_TIMEOUT overrides it.
    if std::env::var_os("PATO_WORKER_TIMEOUT").is_none() {
        assert_eq!(WorkerOptions::new("blocks", 0).timeout, pato_sim_bridge::DEFAULT_TIMEOUT);
    }
    assert_eq!(pato_sim_bridge::DEFAULT_TIMEOUT, Duration::from_secs(30));
}

/// Gymnasium's own MuJoCo Reacher through the adapter, as `[env] factory` loads it.
fn reacher(seed: u64) -> Result<Worker, BridgeError> {
    Worker::spawn(&WorkerOptions::new("reacher", seed).with_factory("pato_sim.adapters.gymnasium:make", r#"{"id": "Reacher-v5"}"#))
}

#[test]
fn a_gymnasium_environment_steps_resets_with_a_seed_and_restores_its_state() {
    let mut env = reacher(0).expect("the Gymnasium adapter starts");
    let spec = env.spec().clone();
    assert_eq!((spec.name.as_str(), spec.observation_size, spec.action_size), ("Reacher-v5", 10, 2));
    assert_eq!(spec.control_hz, 50.0);
    let first = env.reset(Some(4), None).unwrap();
    assert_eq!(first.observation, env.reset(Some(4), None).unwrap().observation, "a seeded reset repeats");
    assert_ne!(first.observation, env.reset(Some(5), None).unwrap().observation, "another seed differs");
    let actions: Vec<[f32; 2]> = (0..12).map(|i| [(i as f32 * 0.7).sin(), (i as f32 * 0.3).cos()]).collect();
    for a in &actions[..6] {
        env.step(a).unwrap();
    }
    let saved = env.get_state().unwrap();
    let run = |env: &mut Worker| actions[6..].iter().map(|a| env.step(a).unwrap().observation).collect::<Vec<_>>();
    let a = run(&mut env);
    assert_eq!(env.set_state(&saved).unwrap().step, 6);
    assert_eq!(a, run(&mut env), "set_state reproduces the same continuation");
    let err = env.expert_action("Reacher-v5", 0.0).unwrap_err().to_string();
    assert!(err.contains("no scripted expert"), "{err}");
}

#[test]
fn a_factory_that_cannot_be_loaded_is_an_error_naming_it() {
    match Worker::spawn(&WorkerOptions::new("mine", 0).with_factory("no_such_package_xyz.envs:make", "{}")) {
        Err(BridgeError::WorkerExited { stderr, .. }) => assert!(stderr.contains("no_such_package_xyz.envs:make") && stderr.contains("cannot import"), "stderr: {stderr}"),
        Err(other) => panic!("expected WorkerExited, got {other}"),
        Ok(_) => panic!("a missing package started"),
    }
}

/// The real worker, told (by a variable it honours only for tests) to lie in its third step's
/// answer in the way `lie` names; the error that lie gives, after two honest steps.
fn lying_at_step_3(lie: &str, expert: bool) -> BridgeError {
    let mut cmd = pato_sim_bridge::python_env::python_command().unwrap();
    cmd.args(["-m", "pato_sim.worker", "--env", "blocks", "--seed", "5"]).env("PATO_SIM_LIE", format!("5:3:{lie}"));
    let mut env = Worker::spawn_command(cmd, &WorkerOptions::new("blocks", 5)).unwrap();
    let query = expert.then_some(pato_sim_bridge::ExpertQuery { task: "stack_left", noise: 0.0 });
    env.reset_with(Some(1), Some("stack_left"), false, query).unwrap();
    let action = vec![0.0; env.spec().action_size];
    for _ in 0..2 {
        env.step_with(&action, query).unwrap();
    }
    let err = env.step_with(&action, query).unwrap_err();
    // Nothing it says afterwards is trusted: every later request reports the same cause.
    let again = env.step_with(&action, query).unwrap_err().to_string();
    assert!(again.contains("already failed"), "{lie}: {again}");
    err
}

#[test]
fn a_worker_that_lies_mid_episode_is_stopped_and_the_error_says_what_was_wrong() {
    let protocol = |lie: &str, expert: bool| match lying_at_step_3(lie, expert) {
        BridgeError::Protocol { request, detail, .. } => {
            assert_eq!(request, "step", "{lie}");
            detail
        }
        other => panic!("{lie}: expected Protocol, got {other:?}"),
    };
    let short = protocol("short_observation", false);
    assert!(short.contains("observation has") && short.contains("the spec says"), "{short}");
    let subtask = protocol("unknown_subtask", false);
    assert!(subtask.contains("unknown subtask `no_such_subtask`"), "{subtask}");
    let expert = protocol("expert_size", true);
    assert!(expert.contains("the expert's action has 5 values, the spec says 4"), "{expert}");
    let unasked = protocol("expert_size", false);
    assert!(unasked.contains("nobody asked for"), "{unasked}");
    let stale = protocol("stale", false);
    assert!(stale.contains("the answer is for step 2 of the episode, the request was for step 3"), "{stale}");
    match lying_at_step_3("exit_mid_reply", false) {
        BridgeError::WorkerExited { request, status, .. } => {
            assert_eq!(request, "step");
            assert!(status.contains("exit status: 3") && status.contains("partway through its answer"), "{status}");
        }
        other => panic!("exit_mid_reply: expected WorkerExited, got {other:?}"),
    }
}

#[test]
fn a_rendering_worker_shows_another_worker_s_pose_through_the_bridge() {
    let mut renderer = pato_sim_bridge::system_packages::spawn_renderer(&WorkerOptions::new("kitchen", 0)).expect("the renderer starts").expect("the kitchen has cameras");
    let cameras = renderer.views().cameras.clone();
    assert_eq!(cameras, ["front", "wrist"]);
    let mut robot = Worker::spawn(&WorkerOptions::new("kitchen", 0).sending_poses()).unwrap();
    let start = robot.reset(Some(1), None).unwrap();
    let pose = start.pose.clone().expect("a worker started with poses sends them");
    assert_eq!(pose.len(), renderer.views().pose_size);
    let before = renderer.render(&cameras, 224, 224, Some(&pose)).unwrap();
    assert_eq!(before.jpeg_base64.len(), 2);
    // JPEG's start-of-image marker (FF D8 FF) in base64.
    assert!(before.jpeg_base64.iter().all(|f| f.starts_with("/9j/")), "JPEG images");
    for _ in 0..8 {
        robot.step(&[0.0, 0.0, 0.02, 0.0]).unwrap();
    }
    let moved = robot.step(&[0.0, 0.0, 0.02, 0.0]).unwrap().pose.unwrap();
    let after = renderer.render(&cameras, 224, 224, Some(&moved)).unwrap();
    assert_ne!(before.jpeg_base64[0], after.jpeg_base64[0], "the front view follows the arm");
    // A worker without poses sends none, and one without a renderer refuses by name.
    let mut plain = Worker::spawn(&WorkerOptions::new("kitchen", 0)).unwrap();
    assert_eq!(plain.reset(Some(1), None).unwrap().pose, None);
    let err = plain.render(&cameras, 32, 32, None).unwrap_err();
    assert!(err.to_string().contains("MUJOCO_GL=egl"), "{err}");
    let err = renderer.render(&cameras, 32, 32, Some(&pose[1..])).unwrap_err();
    assert!(err.to_string().contains("'pose' has"), "{err}");
}
