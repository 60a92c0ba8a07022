//! `[gate]`: when the uncertainty signals are computed and how their thresholds are chosen.

use serde::{Deserialize, Serialize};

/// How calibration picks a threshold from labelled steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThresholdRule {
    /// The paper's rule: the threshold that separates should-ask from should-not-ask steps
    /// with the largest margin (in log space; the best catch-minus-false-ask split if they overlap).
    MaxMargin,
    /// ThriftyDAgger's rule: the quantile that makes the gate ask at `target_rate` of the steps.
    TargetRate,
    /// `rule = { catch_rate = 0.8 }`: the highest threshold that still catches this share of the
    /// should-ask values, so as few false asks as that catch allows (max-margin where the
    /// values separate).
    CatchRate(f64),
    /// Set by a person on the console's tune page (`pato-train console --tune`); recorded in
    /// `thresholds.toml`, never a config's rule.
    ByHand,
}

impl std::fmt::Display for ThresholdRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::MaxMargin => write!(f, "max-margin"),
            Self::TargetRate => write!(f, "target-rate"),
            Self::CatchRate(rate) => write!(f, "catch-rate {:.0} %", 100.0 * rate),
            Self::ByHand => write!(f, "by hand"),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateConfig {
    /// N: subgoals sampled from the prior for the task uncertainty.
    pub subgoal_samples: usize,
    /// When the signals are computed: "every_skill" (a new subgoal every L steps, the paper) or "every_step".
    pub schedule: SignalSchedule,
    /// How a skill's subgoal follows the robot between boundaries.
    pub subgoal_tracking: SubgoalTracking,
    /// Plan steps the policy uncertainty averages the members' disagreement over (1..=L).
    pub disagreement_steps: usize,
    /// gamma (policy uncertainty, (m/step)^2): when set, it wins over the thresholds file.
    pub gamma: Option<f32>,
    /// omega (task uncertainty, m^2): when set, it wins over the thresholds file.
    pub omega: Option<f32>,
    pub rule: ThresholdRule,
    /// Ask rate the target-rate rule aims for.
    pub target_rate: f64,
    /// Held-out D_pre episodes (validation split) used for calibration.
    pub held_out_episodes: usize,
    /// Expert episodes with the objects moved off the training distribution (all steps unseen).
    pub perturbed_episodes: usize,
    /// Autonomous episodes of the policy itself (closed loop, never asking) from D_pre's start
    /// states: the states the gate will meet. Their decision points calibrate omega with the
    /// held-out ones; the steps of the successful ones are should-not-ask steps for gamma.
    pub rollout_episodes: usize,
    /// Calibrate gamma on one should-ask value per unseen stretch (its highest policy
    /// uncertainty: one ask covers it, the operator drives through the rest) instead of on
    /// every unseen step.
    pub unseen_per_segment: bool,
    pub seed: u64,
    /// Hysteresis (the paper's future work, after LazyDAgger): a robot the operator holds takes
    /// control back only once both uncertainties are below this share of their thresholds,
    /// lower than the ones that ask. None: at the thresholds themselves.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hysteresis: Option<f32>,
    /// Auto-tuned thresholds (the paper's future work, after ThriftyDAgger's alpha): after each
    /// episode the thresholds become the quantiles of each signal over the skill boundaries the
    /// robots drove in the session so far that ask at the rate the calibrated threshold asks at
    /// over the calibration's rollouts of the policy alone, so the gate holds that rate as the
    /// data change.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub auto_tune: bool,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            subgoal_samples: 1024,
            schedule: SignalSchedule::EverySkill,
            subgoal_tracking: SubgoalTracking::Latent,
            disagreement_steps: 1,
            gamma: None,
            omega: None,
            rule: ThresholdRule::MaxMargin,
            target_rate: 0.1,
            held_out_episodes: 6,
            perturbed_episodes: 4,
            rollout_episodes: 6,
            unseen_per_segment: true,
            seed: 0,
            hysteresis: None,
            auto_tune: false,
        }
    }
}

/// When the signals are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SignalSchedule {
    /// At every skill boundary, when a new subgoal is sampled (every L steps), as in the paper.
    #[default]
    EverySkill,
    /// At every control step (re-planning each step).
    EveryStep,
}

/// How the subgoal of a running skill follows the robot between boundaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SubgoalTracking {
    /// The skill keeps its latent z and decodes the subgoal again from the current state every
    /// step: the subgoal stays H steps ahead, as in every window the skill policy was trained
    /// on, and z keeps the intention (the branch) the boundary chose.
    #[default]
    Latent,
    /// The skill keeps the subgoal state decoded at the boundary, which comes nearer every step
    /// (a goal fewer than H steps ahead, which training never shows the skill policy).
    State,
}
