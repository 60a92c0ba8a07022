//! Fixtures the dataset and training tests share (`mod common;` in each test file).
#![allow(dead_code)] // each test file uses some of them

use pato_core::data::Frame;
use pato_sim_bridge::{EnvSpec, ObservationSlice};

/// A toy environment: `observation` dimensions in one slice `pos` (`pos.x`, `pos.y`, ...), an
/// action `dx` and `gripper`, these tasks and subtasks.
pub fn toy_spec(observation: usize, tasks: &[&str], subtasks: &[&str]) -> EnvSpec {
    EnvSpec {
        name: "toy".into(),
        observation_size: observation,
        observation_slices: vec![ObservationSlice { name: "pos".into(), start: 0, size: observation }],
        observation_names: ["x", "y", "z", "w"].iter().take(observation).map(|a| format!("pos.{a}")).collect(),
        action_size: 2,
        action_low: vec![-1.0; 2],
        action_high: vec![1.0; 2],
        action_names: vec!["dx".into(), "gripper".into()],
        control_hz: 10.0,
        max_episode_steps: 50,
        tasks: tasks.iter().map(|t| t.to_string()).collect(),
        subtasks: subtasks.iter().map(|t| t.to_string()).collect(),
        default_expert_noise: 0.1,
        robot_state_size: None,
        gripper: true,
    }
}

/// A demonstration frame (no operator, no gate): `last` ends the episode with success.
pub fn demo_frame(observation: Vec<f32>, action: Vec<f32>, subtask: &str, last: bool) -> Frame {
    Frame::demonstration(observation, action, subtask.into(), last)
}
