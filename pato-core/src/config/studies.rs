//! `[studies]`: the paper's studies, each a sweep of sessions.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::Method;

/// The paper's studies (`pato-train sweep`, `pato-train report`). A study runs when its section
/// is present; every (study, variant, method, fleet size, operator, seed) cell is one job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudiesConfig {
    /// Where each job writes its result file; default `../results/<name>`.
    pub results_dir: Option<PathBuf>,
    /// Jobs run at once; default: the machine's cores.
    pub parallel: Option<usize>,
    /// Log-space spread of each simulated operator's own reaction, switch and side-task times
    /// around the `[operator]` medians: operators differ from one another, as people do.
    pub operator_spread: f64,
    pub user_study: Option<UserStudyConfig>,
    pub fleet_scaling: Option<FleetScalingConfig>,
    pub ablations: Option<AblationsConfig>,
    pub bc: Option<BcConfig>,
    pub sensitivity: Option<SensitivityConfig>,
    /// Log-space spread of each simulated operator's own teleoperation speed and noise around
    /// `[operator] teleop_speed` and `teleop_noise`.
    pub skill_spread: f64,
    pub operator_calibration: Option<OperatorCalibrationConfig>,
    pub recorder_pace: Option<RecorderPaceConfig>,
    pub time_scale: Option<TimeScaleConfig>,
    /// Before every session of the fleet studies (fleet scaling, ablations, sensitivity, BC)
    /// with an assisted method, an unscored practice session of this many minutes on one robot
    /// with the same operator and method (`fleet.practice_minutes`); unset: none.
    pub practice_minutes: Option<f64>,
    pub continual: Option<ContinualStudyConfig>,
}

impl Default for StudiesConfig {
    fn default() -> Self {
        Self {
            results_dir: None,
            parallel: None,
            operator_spread: 0.2,
            user_study: None,
            fleet_scaling: None,
            ablations: None,
            bc: None,
            sensitivity: None,
            skill_spread: 0.25,
            operator_calibration: None,
            recorder_pace: None,
            time_scale: None,
            practice_minutes: None,
            continual: None,
        }
    }
}

/// The operator's teleoperation speed against the paper's unassisted baseline: unassisted
/// sessions at each speed, designed as the experiment's main study runs them (the user study's
/// tasks, or one robot for the fleet-scaling study's minutes), and where they meet the paper's
/// figure. Only unassisted sessions: every assisted result stays a prediction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorCalibrationConfig {
    pub operators: usize,
    /// Median `[operator] teleop_speed` values to run, fractions of the scripted expert's speed.
    pub speeds: Vec<f64>,
}

impl Default for OperatorCalibrationConfig {
    fn default() -> Self {
        Self { operators: 10, speeds: vec![0.2, 0.3, 0.4, 0.5, 0.7] }
    }
}

/// How much the user study's verdicts hang on who recorded D_pre: the user study's assisted
/// sessions again, for the operators of the first training seed, with D_pre recorded at each of
/// `paces` times the median operator's `[operator] teleop_speed` instead of `[dataset]
/// expert_speed` (each pace its own D_pre and models, one training seed:
/// [`super::ExperimentConfig::for_variant`]). Unassisted sessions do not depend on D_pre;
/// the user study's are paired with them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderPaceConfig {
    pub paces: Vec<f64>,
}

impl Default for RecorderPaceConfig {
    fn default() -> Self {
        Self { paces: vec![1.0, 1.5] }
    }
}

/// How much the user study's verdicts hang on the models' time scale: the user study's assisted
/// sessions again, for the operators of the first training seed, with models of each other
/// subgoal horizon H and skill length L (in decisions; each its own models, one training seed,
/// on the experiment's D_pre: [`super::ExperimentConfig::for_variant`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeScaleConfig {
    pub scales: Vec<TimeScale>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeScale {
    pub goal_horizon: usize,
    pub skill_horizon: usize,
}

impl Default for TimeScaleConfig {
    fn default() -> Self {
        Self { scales: vec![] }
    }
}

/// A variant of the experiment that the user study's assisted sessions are rerun on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StudyVariant {
    /// D_pre recorded at this multiple of the median operator's speed.
    RecorderPace(f64),
    /// Models of another subgoal horizon and skill length.
    TimeScale(TimeScale),
}

impl StudyVariant {
    /// Its name in job ids and folder names: `pace1.5`, `h35l3`.
    pub fn label(&self) -> String {
        match self {
            Self::RecorderPace(p) => format!("pace{p}"),
            Self::TimeScale(t) => format!("h{}l{}", t.goal_horizon, t.skill_horizon),
        }
    }

    /// In words, for the stages' output and the reports: `D_pre at 1x the operator's pace`,
    /// `H = 35, L = 3 decisions`.
    pub fn describe(&self) -> String {
        match self {
            Self::RecorderPace(p) => format!("D_pre at {p}x the operator's pace"),
            Self::TimeScale(t) => format!("H = {}, L = {} decisions", t.goal_horizon, t.skill_horizon),
        }
    }
}

/// The kitchen user study: each operator collects `tasks_per_operator` tasks drawn from
/// `fleet.intended_tasks` with every method, one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UserStudyConfig {
    pub operators: usize,
    pub methods: Vec<Method>,
    pub tasks_per_operator: usize,
    /// A session that has not collected its tasks by then ends anyway (simulated minutes).
    pub max_minutes: f64,
    /// Before each assisted method's scored tasks, this many unscored practice tasks with it
    /// (the paper's "additional training task for each of the assisted methods"), drawn from
    /// `fleet.intended_tasks` beside the operator's scored ones, each capped at `max_minutes`.
    pub practice_tasks: usize,
}

impl Default for UserStudyConfig {
    fn default() -> Self {
        Self { operators: 16, methods: vec![Method::Unassisted, Method::Thriftydagger, Method::Pato], tasks_per_operator: 3, max_minutes: 15.0, practice_tasks: 1 }
    }
}

/// Demonstrations collected in `minutes` with each fleet size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetScalingConfig {
    pub operators: usize,
    pub robots: Vec<usize>,
    pub methods: Vec<Method>,
    pub minutes: f64,
}

impl Default for FleetScalingConfig {
    fn default() -> Self {
        Self { operators: 10, robots: vec![1, 2, 4], methods: vec![Method::Unassisted, Method::Pato], minutes: 4.0 }
    }
}

/// PATO against its ablations at one fleet size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AblationsConfig {
    pub operators: usize,
    pub robots: usize,
    pub methods: Vec<Method>,
    pub minutes: f64,
}

impl Default for AblationsConfig {
    fn default() -> Self {
        Self { operators: 10, robots: 4, methods: vec![Method::Pato, Method::PatoFlat, Method::PatoNoUncertainty], minutes: 4.0 }
    }
}

/// One collection session whose demonstrations a BC policy is trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BcSession {
    /// The method that collects the data.
    pub method: Method,
    pub robots: usize,
    /// The session's length; with `count_matched`, the longest it may run.
    pub minutes: f64,
    /// Collect until this operator has as many demonstrations as in session `count_matched`
    /// (an index into `sessions`): the paper's "same number of trajectories" row.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub count_matched: Option<usize>,
}

/// Behavioural cloning on collected data: a Gaussian MLP policy (the flat policy's network,
/// one member) trained on a session's demonstrations only, then rolled out alone; one session
/// per operator and row, `seeds` policies per session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// The paper's: unassisted with one robot for 4 minutes; unassisted with one robot until
    /// it has as many demonstrations as PATO with 4 robots; PATO with 4 robots for 4 minutes.
    pub sessions: Vec<BcSession>,
    /// Operators, each collecting every session; default: the fleet-scaling study's.
    pub operators: Option<usize>,
    /// Training seeds per session.
    pub seeds: usize,
    /// Passes over the session's frames (at `train.batch_size`): the budget scales with the data.
    pub epochs: usize,
    /// Evaluation rollouts per trained policy.
    pub rollouts: usize,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            sessions: vec![
                BcSession { method: Method::Unassisted, robots: 1, minutes: 4.0, count_matched: None },
                BcSession { method: Method::Unassisted, robots: 1, minutes: 20.0, count_matched: Some(2) },
                BcSession { method: Method::Pato, robots: 4, minutes: 4.0, count_matched: None },
            ],
            operators: None,
            seeds: 3,
            epochs: 12,
            rollouts: 100,
        }
    }
}

/// The fleet-scaling study again with one operator constant scaled at a time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensitivityConfig {
    /// `[operator]` keys to scale: `reaction_seconds`, `switch_seconds`.
    pub constants: Vec<String>,
    pub factors: Vec<f64>,
    /// Operators per variant; default: the fleet-scaling study's.
    pub operators: Option<usize>,
}

impl Default for SensitivityConfig {
    fn default() -> Self {
        Self { constants: vec!["reaction_seconds".into(), "switch_seconds".into()], factors: vec![0.5, 2.0], operators: None }
    }
}

/// One arm of the continual study: what its rounds run and whether it retrains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContinualArm {
    /// Continual PATO: retrained after every round, the gate as `[gate]` sets it.
    Pato,
    /// Continual PATO with the gate's hysteresis (`studies.continual.hysteresis`).
    Hysteresis,
    /// Continual PATO with auto-tuned thresholds (`gate.auto_tune`).
    AutoTune,
    /// PATO on D_pre's models every round.
    Frozen,
    /// No assistant.
    Unassisted,
    /// Continual PATO from an empty D_pre: unassisted until the first retraining.
    FromNothing,
}

impl ContinualArm {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pato => "pato",
            Self::Hysteresis => "hysteresis",
            Self::AutoTune => "auto_tune",
            Self::Frozen => "frozen",
            Self::Unassisted => "unassisted",
            Self::FromNothing => "from_nothing",
        }
    }

    /// Whether the arm retrains between rounds.
    pub fn retrains(self) -> bool {
        !matches!(self, Self::Frozen | Self::Unassisted)
    }
}

impl std::fmt::Display for ContinualArm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The continual study: `[continual]`'s rounds for each arm, the operators of each training
/// seed sharing one assistant (their demonstrations pooled in every retraining), so that a
/// round costs one retraining per seed and arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContinualStudyConfig {
    /// Operators per training seed (operator k of seed i is operator i * operators + k, as in
    /// the fleet studies).
    pub operators: usize,
    /// The arms run on every training seed's models.
    pub arms: Vec<ContinualArm>,
    /// The arms run on the first training seed's models alone (the gate's options, and from
    /// nothing): they ask how one choice moves the result, which one seed answers at a third
    /// of the cost, as the sensitivity study does.
    pub first_seed_arms: Vec<ContinualArm>,
    /// The hysteresis arm's `gate.hysteresis`.
    pub hysteresis: f32,
    /// Rounds of the from-nothing arm (it may need more than `[continual] rounds` to pass
    /// unassisted teleoperation); default `[continual] rounds`.
    pub from_nothing_rounds: Option<usize>,
}

impl Default for ContinualStudyConfig {
    fn default() -> Self {
        Self {
            operators: 2,
            arms: vec![ContinualArm::Pato, ContinualArm::Frozen, ContinualArm::Unassisted],
            first_seed_arms: vec![ContinualArm::Hysteresis, ContinualArm::AutoTune],
            hysteresis: 0.5,
            from_nothing_rounds: None,
        }
    }
}
