//! The assisted-collection methods, one type each behind [`Agent`], chosen by [`Method`] name.
//!
//! An agent serves every robot of a fleet: the networks are shared, so the robots that need a
//! decision on the same tick are evaluated in one batch, while each robot keeps its own plan.

mod action_repeat;
mod generations;
mod pato;
mod pato_flat;
mod pato_no_uncertainty;
mod skill_runner;
mod thriftydagger;
mod unassisted;

pub use action_repeat::ActionRepeat;
pub use generations::{Generations, ModelsLabel, NewModels};
pub use pato::Pato;
pub use pato_flat::PatoFlat;
pub use pato_no_uncertainty::PatoNoUncertainty;
pub use thriftydagger::{OnlineQ, ThriftyDagger, ThriftyRules};
pub use unassisted::Unassisted;

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::assistive_policy::AssistivePolicy;
use crate::config::Method;
use crate::data::Episode;

/// Why a robot asks the operator for help.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RequestReason {
    /// Several tasks continue from here (task uncertainty above omega).
    UncertainTask,
    /// A state the policy has not seen (policy uncertainty / novelty above its threshold).
    UnseenState,
    /// ThriftyDAgger's risk: the Q-function doubts the task will succeed from here.
    Risk,
    /// No policy: the robot only moves when teleoperated.
    Teleoperation,
}

impl RequestReason {
    pub const ALL: [RequestReason; 4] = [RequestReason::UncertainTask, RequestReason::UnseenState, RequestReason::Risk, RequestReason::Teleoperation];

    pub fn as_str(self) -> &'static str {
        match self {
            RequestReason::UncertainTask => "uncertain_task",
            RequestReason::UnseenState => "unseen_state",
            RequestReason::Risk => "risk",
            RequestReason::Teleoperation => "teleoperation",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

/// What the gate says of a robot the operator holds: its signals, and whether it would take
/// control back there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandbackCheck {
    pub task_uncertainty: Option<f32>,
    pub policy_uncertainty: Option<f32>,
    pub accepted: bool,
}

/// What an agent does with one robot on one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentDecision {
    /// The action to execute; `None` when the robot asks and holds still.
    pub action: Option<Vec<f32>>,
    pub ask: Option<RequestReason>,
    /// The signals the decision rests on (the last computed ones while a plan runs).
    pub task_uncertainty: Option<f32>,
    pub policy_uncertainty: Option<f32>,
}

impl AgentDecision {
    pub fn act(action: Vec<f32>, task_uncertainty: Option<f32>, policy_uncertainty: Option<f32>) -> Self {
        Self { action: Some(action), ask: None, task_uncertainty, policy_uncertainty }
    }

    pub fn ask(reason: RequestReason, task_uncertainty: Option<f32>, policy_uncertainty: Option<f32>) -> Self {
        Self { action: None, ask: Some(reason), task_uncertainty, policy_uncertainty }
    }
}

/// What an agent learned during a session (ThriftyDAgger++'s between-episode Q updates), for
/// the session's summary. The simulated clock stands still while the agent learns: the wall
/// time is the machine's, not the operator's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionLearning {
    /// Retrainings of Q that ran (one per iteration of `thriftydagger.retrain_every_steps`),
    /// of this many gradient steps each.
    pub q_updates: usize,
    pub q_update_steps: usize,
    /// Wall seconds of all updates (pi(s') for the new rows, the steps, re-scoring the risk of
    /// the states seen), and of the longest.
    pub q_update_seconds: f64,
    pub q_update_max_seconds: f64,
    /// Rows Q learned from: prepared (D_pre and rollouts) and from the session's episodes.
    pub prepared_transitions: usize,
    pub session_transitions: usize,
    /// Mean TD loss over the last tenth of the last update.
    pub last_loss: Option<f32>,
}

/// One method's control of a fleet's robots.
pub trait Agent {
    fn method(&self) -> Method;

    /// A robot starts an episode, or gets control back from the operator: its plan restarts.
    fn restart(&mut self, robot: usize);

    /// The operator offers control back at `observation`: `true` takes it (the robot's next
    /// skill starts here), `false` declines because the robot would ask again at once.
    fn resume(&mut self, robot: usize, _observation: &[f32]) -> bool {
        self.restart(robot);
        true
    }

    /// Decides for each `(robot, observation)`, in one batch where the method allows.
    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision>;

    /// For robots the operator holds (waiting, or driven): the gate's signals there, and
    /// whether a hand-back there would be taken ([`Agent::resume`]'s answer), without changing
    /// any robot's plan. None per robot where the method has no gate to ask.
    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<HandbackCheck>> {
        vec![None; robots.len()]
    }

    /// While the operator drives `robot`: `Some(true)` takes control back now (ThriftyDAgger's
    /// robot-gated switch), `Some(false)` keeps waiting; `None` leaves the hand-back to the
    /// operator.
    fn takes_back(&mut self, _robot: usize, _observation: &[f32], _operator_action: &[f32]) -> Option<bool> {
        None
    }

    /// Whether `takes_back` decides the hand-back instead of the operator.
    fn robot_gated_handback(&self) -> bool {
        false
    }

    /// Whether the operator may hand control back at all (not when there is no policy).
    fn accepts_handback(&self) -> bool {
        true
    }

    /// `robot`'s episode ended (success, failure, reset, a cap; not a simulator's error), with
    /// its frames as recorded. ThriftyDAgger++ learns from it; the others ignore it.
    fn episode_ended(&mut self, _robot: usize, _episode: &Episode) -> Result<(), Error> {
        Ok(())
    }

    /// What the agent learned in the session so far, if it learns at all.
    fn session_learning(&self) -> Option<SessionLearning> {
        None
    }

    /// Which models `robot` runs, where they change during a session ([`Generations`]).
    fn models_label(&self, _robot: usize) -> Option<ModelsLabel> {
        None
    }

    /// With auto-tuned thresholds (`[gate] auto_tune`): the gate's thresholds now, and the
    /// robot-driven skill boundaries they were tuned over.
    fn tuned_thresholds(&self) -> Option<(crate::assist::Gate, usize)> {
        None
    }
}

/// The hierarchical policy alone as a calibration or rollout actor (it never asks): the next
/// action for a state, its plan restarting on the episode's first call.
pub fn autonomous_actor(policy: &Arc<AssistivePolicy>) -> impl FnMut(&[f32], bool) -> Vec<f32> + use<> {
    let mut agent = ActionRepeat::wrap(Box::new(PatoNoUncertainty::new(Arc::clone(policy))), policy.action_repeat, crate::data::continuous_actions(&policy.spec));
    move |observation: &[f32], restart: bool| {
        if restart {
            agent.restart(0);
        }
        agent.decide(&[(0, observation)]).swap_remove(0).action.expect("never asks")
    }
}

/// The hierarchical policy alone for several robots deciding together (ThriftyDAgger++'s
/// rollouts over several simulator workers), one batch per step; see
/// [`crate::assist::thrifty::FleetActor`].
pub fn autonomous_fleet_actor(policy: &Arc<AssistivePolicy>) -> impl FnMut(&[(usize, &[f32], bool)]) -> Vec<Vec<f32>> + use<> {
    let mut agent = ActionRepeat::wrap(Box::new(PatoNoUncertainty::new(Arc::clone(policy))), policy.action_repeat, crate::data::continuous_actions(&policy.spec));
    move |robots: &[(usize, &[f32], bool)]| {
        for &(robot, _, restart) in robots {
            if restart {
                agent.restart(robot);
            }
        }
        let observations: Vec<(usize, &[f32])> = robots.iter().map(|&(robot, observation, _)| (robot, observation)).collect();
        agent.decide(&observations).into_iter().map(|d| d.action.expect("never asks")).collect()
    }
}

/// What an agent runs with, for the session summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    /// In words (thresholds, the Q-function's data, ...).
    pub text: String,
    /// The gate's thresholds in effect and where each came from, for the methods with one.
    pub thresholds: Option<crate::assist::InEffect>,
}

/// Builds the agent of `method` from the config's run folder, loading only what `pato-train
/// train` and `calibrate` prepared there, and says what it runs with.
pub fn build(method: Method, config: &crate::config::ExperimentConfig, device: &burn::prelude::Device) -> Result<(Box<dyn Agent>, Description), crate::Error> {
    use crate::assist::Thresholds;
    use crate::assist::thrifty::ThriftyPreparation;

    let policy = || -> Result<Arc<AssistivePolicy>, crate::Error> {
        let p = AssistivePolicy::load(config, device)?;
        p.reseed(config.fleet.seed);
        Ok(Arc::new(p))
    };
    let in_effect = |th: &Thresholds| Some(crate::assist::InEffect { omega: th.omega, gamma: th.gamma, omega_source: th.omega_source, gamma_source: th.gamma_source });
    let mut thresholds = None;
    let (agent, text): (Box<dyn Agent>, String) = match method {
        Method::Unassisted => (Box::new(Unassisted), "no policy: the operator drives every episode".into()),
        Method::Pato => {
            let th = Thresholds::load(config)?;
            thresholds = in_effect(&th);
            let g = &config.gate;
            let mut text = format!("gamma {:.3e} [{}], omega {:.3e} [{}], N = {}, {:?}", th.gamma, th.gamma_source, th.omega, th.omega_source, g.subgoal_samples, g.schedule);
            let mut pato = Pato::new(policy()?, th.gate(), g.subgoal_samples, g.schedule);
            if let Some(share) = g.hysteresis {
                text.push_str(&format!("; hysteresis: control returns below {share} of each threshold"));
                pato = pato.with_hysteresis(share);
            }
            if g.auto_tune {
                let run = crate::train::RunFolder::new(config.run_dir());
                let signals = crate::assist::read_calibration_signals(&run)?.ok_or_else(|| crate::train::RunError::NotCalibrated(run.root.clone()))?;
                let tuning = crate::assist::AutoTune::from_calibration(th.gate(), &signals).ok_or_else(|| crate::train::RunError::NotCalibrated(run.root.clone()))?;
                text.push_str(&format!(
                    "; auto-tuned: after each episode, past {} robot-driven boundaries, each threshold moves to ask at its calibrated rate on the policy's own calibration rollouts (gamma {:.1} %, omega {:.1} %; a rate of 0 keeps its threshold)",
                    crate::assist::MIN_BOUNDARIES,
                    100.0 * tuning.gamma_rate,
                    100.0 * tuning.omega_rate
                ));
                pato = pato.auto_tuned(tuning);
            }
            (Box::new(pato), text)
        }
        Method::PatoNoUncertainty => (Box::new(PatoNoUncertainty::new(policy()?)), "never asks".into()),
        Method::Thriftydagger => {
            let prep = ThriftyPreparation::load(config)?;
            let q = ThriftyPreparation::q_function(config, device)?;
            let online = OnlineQ::new(config, &q, ThriftyPreparation::q_transitions(config)?, device);
            let rules = ThriftyRules::new(&prep, &config.thriftydagger);
            let text = format!(
                "{rules}; Q-function on D_pre and {} rollouts ({} successful), retrained from fresh networks for {} steps every {} environment steps on them and the session's episodes",
                prep.rollouts, prep.rollout_successes, config.thriftydagger.q_update_steps, config.thriftydagger.retrain_every_steps
            );
            (Box::new(ThriftyDagger::new(policy()?, q, rules).learning(online)), text)
        }
        Method::PatoFlat => {
            let th = Thresholds::load_method(config, Method::PatoFlat)?;
            thresholds = in_effect(&th);
            let text = format!("flat gamma {:.3e} [{}], flat omega {:.3e} [{}] ({} rule)", th.gamma, th.gamma_source, th.omega, th.omega_source, th.rule);
            (Box::new(PatoFlat::load(config, th.gate(), device)?), text)
        }
    };
    let steps = config.model.action_repeat;
    if method == Method::Unassisted || steps == 1 {
        return Ok((agent, Description { text, thresholds }));
    }
    let continuous = crate::train::RunFolder::new(config.run_dir()).read_normalizer()?.continuous_actions();
    Ok((ActionRepeat::wrap(agent, steps, continuous), Description { text: format!("{text}; one decision per {steps} control steps"), thresholds }))
}
