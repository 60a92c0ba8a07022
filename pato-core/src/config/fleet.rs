//! `[fleet]`: one assisted-collection session, and the methods it can run.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The assisted-collection methods, one agent type each; the names are shared by the config,
/// the command line and the code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The operator teleoperates everything; a robot nobody drives stands still.
    Unassisted,
    /// Hierarchical policy + the calibrated gate + human override.
    Pato,
    /// ThriftyDAgger++: the hierarchical policy, asking on novelty or risk (no task uncertainty).
    Thriftydagger,
    /// PATO without hierarchy: the flat-policy ensemble and its two signals.
    PatoFlat,
    /// PATO without uncertainty: the hierarchical policy that never asks.
    PatoNoUncertainty,
}

impl Method {
    pub const ALL: [Method; 5] = [Method::Unassisted, Method::Pato, Method::Thriftydagger, Method::PatoFlat, Method::PatoNoUncertainty];

    pub fn as_str(self) -> &'static str {
        match self {
            Method::Unassisted => "unassisted",
            Method::Pato => "pato",
            Method::Thriftydagger => "thriftydagger",
            Method::PatoFlat => "pato_flat",
            Method::PatoNoUncertainty => "pato_no_uncertainty",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| format!("unknown method `{s}` (one of: {})", Method::ALL.map(Method::as_str).join(", ")))
    }
}

/// One assisted-collection session (`pato-train collect`); the command line can override the
/// method, fleet size, length and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetConfig {
    pub method: Method,
    /// Robots, each with its own simulator worker and agent, all served by one operator.
    pub robots: usize,
    /// Session length in simulated minutes.
    pub minutes: f64,
    pub seed: u64,
    /// Simulated seconds a robot's scene takes to reset and settle after an episode ends
    /// (success, the step cap, or an operator's reset, whose own time is
    /// `operator.reset_seconds`).
    pub reset_seconds: f64,
    /// The session's step cap: an episode that has neither succeeded nor been reset by then
    /// ends with a `step_cap` event. The environment's own `max_episode_steps` (D_pre's cap)
    /// does not apply to sessions.
    pub max_episode_steps: usize,
    /// The operator's intended tasks; a robot's episodes cycle through them.
    pub intended_tasks: Vec<String>,
    /// Share of episodes reset with the objects moved off the training distribution.
    pub perturbed_fraction: f64,
    /// An episode also ends after this many simulated seconds, waiting included; by default
    /// only `max_episode_steps` applies (a waiting robot holds still, its steps do not run out).
    pub episode_seconds: Option<f64>,
    /// Autonomous episodes of the hierarchical policy that give the Q-function its failures
    /// before ThriftyDAgger++ runs.
    pub q_rollouts: usize,
    /// Where sessions are written; default `../collected/<name>`.
    pub output_dir: Option<PathBuf>,
    /// The session ends once this many demonstrations are collected (the user study's "collect
    /// these tasks"); `minutes` stays the cap.
    pub stop_after_demonstrations: Option<usize>,
    /// A robot retries a task until it succeeds instead of moving on to the next one.
    pub retry_failed: bool,
    /// Before the session, an unscored practice session of `practice_minutes` with the same
    /// operator and method on one robot: these tasks, each until collected, or, without tasks,
    /// the intended ones. What the simulated operator learns there (the situations it distrusts)
    /// carries over; the agent starts the session as loaded. Not for unassisted sessions: there
    /// is no policy to learn about. Unset: no practice.
    pub practice_minutes: Option<f64>,
    pub practice_tasks: Vec<String>,
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            method: Method::Pato,
            robots: 1,
            minutes: 4.0,
            seed: 0,
            reset_seconds: 1.0,
            max_episode_steps: 1000,
            intended_tasks: vec![],
            perturbed_fraction: 0.0,
            episode_seconds: None,
            q_rollouts: 20,
            output_dir: None,
            stop_after_demonstrations: None,
            retry_failed: false,
            practice_minutes: None,
            practice_tasks: vec![],
        }
    }
}
