//! `[continual]`: collection in rounds, the assistant retrained between them on D_pre plus every
//! demonstration collected so far (`pato-train continual`).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// What each retraining starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RetrainStart {
    /// The previous round's weights, trained on for `warm_steps` more steps per model (on the
    /// new training set's normalisation): what a lab can afford between rounds.
    Previous,
    /// Fresh weights, each model's full step budget of `[model]`.
    Scratch,
}

impl RetrainStart {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Previous => "previous",
            Self::Scratch => "scratch",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContinualConfig {
    /// Collection rounds; the models retrain after each one but the last.
    pub rounds: usize,
    /// Each round's session, in simulated minutes, with `[fleet]`'s method, robots and operator.
    pub minutes: f64,
    pub start: RetrainStart,
    /// With `start = "previous"`: gradient steps per model for each retraining (the subgoal
    /// CVAE, the skill ensemble and the flat ensemble alike).
    pub warm_steps: usize,
    /// With `start = "previous"`: the learning rate each model's schedule starts from in a warm
    /// retraining (default `train.learning_rate`, the first training's).
    pub warm_learning_rate: Option<f64>,
    /// Each operator's session of a round collects this many tasks of `fleet.intended_tasks`
    /// (its own draw, as the user study's; each retried until it succeeds), `minutes` capping
    /// it; none: it collects for `minutes`.
    pub tasks_per_operator: Option<usize>,
    /// With `tasks_per_operator`: each assisted session first practises this many unscored
    /// tasks of the operator's draw (the user study's practice), `minutes` capping it, whose
    /// learning carries into the session. Rounds of minutes practise by `fleet.practice_minutes`.
    #[serde(skip_serializing_if = "is_zero")]
    pub practice_tasks: usize,
    /// Operators sharing the assistant (a lab's): each round runs a session per operator, the
    /// studies' operators 0, 1, ... with their own constants around `[operator]`'s medians, and
    /// the retraining pools their demonstrations.
    pub operators: usize,
    /// The studies' index of the first of them (the continual study's operators of a later
    /// training seed start after the earlier seeds' ones).
    #[serde(skip_serializing_if = "is_zero")]
    pub first_operator: usize,
    /// false: no retraining, the same models every round (frozen PATO, or with `fleet.method =
    /// "unassisted"` no models): the baseline a continual collection is measured against.
    pub retrain: bool,
    /// false: begin from nothing. The first round is unassisted teleoperation (there is no
    /// assistant yet), and the first retraining trains from scratch on its demonstrations.
    pub d_pre: bool,
    /// Where the rounds are written (default `../continual/<name>`), one folder per round.
    pub output_dir: Option<PathBuf>,
}

impl Default for ContinualConfig {
    fn default() -> Self {
        Self { rounds: 4, minutes: 4.0, start: RetrainStart::Previous, warm_steps: 500, warm_learning_rate: None, tasks_per_operator: None, practice_tasks: 0, operators: 1, first_operator: 0, retrain: true, d_pre: true, output_dir: None }
    }
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}
