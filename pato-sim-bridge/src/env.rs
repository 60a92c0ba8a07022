//! The environment interface the rest of PATO programs against.

use crate::BridgeError;
use crate::protocol::{EnvSpec, ExpertQuery, Transition};

/// A full simulator state, opaque to Rust: what `get_state` returned, to give back to `set_state`.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvState(pub serde_json::Value);

/// A simulated robot: the spec, episodes, the scripted expert, and saving/restoring state.
pub trait Env {
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode. `task` decides what counts as success (any task when `None`);
    /// `perturb` places objects off the training distribution; `expert` also returns the
    /// expert's action in the new state (in `Transition::expert_action`).
    fn reset_with(&mut self, seed: Option<u64>, task: Option<&str>, perturb: bool, expert: Option<ExpertQuery<'_>>) -> Result<Transition, BridgeError>;

    fn reset(&mut self, seed: Option<u64>, task: Option<&str>) -> Result<Transition, BridgeError> {
        self.reset_with(seed, task, false, None)
    }

    /// Applies one control step's action (checked for size and finiteness before it is sent),
    /// optionally returning the expert's action in the new state.
    fn step_with(&mut self, action: &[f32], expert: Option<ExpertQuery<'_>>) -> Result<Transition, BridgeError>;

    fn step(&mut self, action: &[f32]) -> Result<Transition, BridgeError> {
        self.step_with(action, None)
    }

    /// The scripted expert's action toward `task` from the current state.
    fn expert_action(&mut self, task: &str, noise: f32) -> Result<Vec<f32>, BridgeError>;

    fn get_state(&mut self) -> Result<EnvState, BridgeError>;

    fn set_state(&mut self, state: &EnvState) -> Result<Transition, BridgeError>;
}

/// An environment that answers later: `send_step` or `send_reset` starts a request and `receive`
/// reads its answer, so that several simulate at once while one thread decides for all (the
/// fleet session's robots, the evaluation's workers). A [`Worker`](crate::Worker) is one; a
/// scripted stand-in is another, for unit tests of what a session keeps track of.
pub trait PipelinedEnv {
    fn spec(&self) -> &EnvSpec;

    /// Starts one control step (see [`Env::step_with`]). One request may be in flight.
    fn send_step(&mut self, action: &[f32], expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError>;

    /// Starts an episode (see [`Env::reset_with`]).
    fn send_reset(&mut self, seed: Option<u64>, task: Option<&str>, perturb: bool, expert: Option<ExpertQuery<'_>>) -> Result<(), BridgeError>;

    /// The transition answering the request sent last.
    fn receive(&mut self) -> Result<Transition, BridgeError>;

    /// The scripted expert's action toward `task` from the current state, at once.
    fn expert_action(&mut self, task: &str, noise: f32) -> Result<Vec<f32>, BridgeError>;
}
