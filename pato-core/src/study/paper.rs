//! The paper's numbers, printed beside ours (Dass et al., PATO, CoRL 2022: Table "side tasks
//! and teleoperation time", the text of the ThriftyDAgger comparison, Figure "ablation study",
//! Table "BC on single- vs multi-robot data").

use crate::config::Method;
use crate::report::Direction;

/// A value as the paper reports it: mean and, where given, the std.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperValue {
    pub mean: f64,
    pub std: Option<f64>,
}

impl PaperValue {
    const fn new(mean: f64, std: Option<f64>) -> Self {
        Self { mean, std }
    }

    pub fn text(&self) -> String {
        match self.std {
            Some(s) => format!("{} ± {}", self.mean, s),
            None => format!("{}", self.mean),
        }
    }
}

/// Kitchen user study: completed side tasks per demonstration.
pub fn side_tasks(method: Method) -> Option<PaperValue> {
    match method {
        Method::Unassisted => Some(PaperValue::new(0.25, Some(0.66))),
        Method::Thriftydagger => Some(PaperValue::new(13.06, Some(9.63))),
        Method::Pato => Some(PaperValue::new(15.88, Some(7.11))),
        _ => None,
    }
}

/// Kitchen user study: teleoperation time per demonstration, seconds.
pub fn time_per_demonstration(method: Method) -> Option<PaperValue> {
    match method {
        Method::Unassisted => Some(PaperValue::new(109.5, Some(31.4))),
        Method::Thriftydagger => Some(PaperValue::new(105.9, Some(29.5))),
        Method::Pato => Some(PaperValue::new(85.0, Some(18.2))),
        _ => None,
    }
}

/// Correct elicitation at decision points, percent (PATO only).
pub fn correct_elicitation(method: Method) -> Option<PaperValue> {
    (method == Method::Pato).then_some(PaperValue::new(82.0, None))
}

/// Erroneous skill executions at decision points, percent (ThriftyDAgger only).
pub fn wrong_branch_rate(method: Method) -> Option<PaperValue> {
    (method == Method::Thriftydagger).then_some(PaperValue::new(48.0, None))
}

/// Ablations, 4 robots: steps to task completion.
pub fn steps_to_completion(method: Method) -> Option<PaperValue> {
    match method {
        Method::Pato => Some(PaperValue::new(322.0, None)),
        Method::PatoFlat => Some(PaperValue::new(398.0, None)),
        Method::PatoNoUncertainty => Some(PaperValue::new(375.0, None)),
        _ => None,
    }
}

/// The BC table's row for one of our BC sessions: a count-matched unassisted session is the
/// paper's "1 robot, ~10 minutes, 28 trajectories" row, whatever its cap.
pub fn bc_row(method: Method, robots: usize, minutes: f64, count_matched: bool) -> Option<(usize, PaperValue)> {
    if count_matched && method == Method::Unassisted && robots == 1 { bc(method, robots, 10.0) } else { bc(method, robots, minutes) }
}

/// Which of our two counts of steps to completion the paper's 322 / 398 / 375 are, read from the
/// paper's own numbers before any run (our reading; the paper does not say): its PATO collected
/// 28 demonstrations with 4 robots in 4 minutes (the BC table), so a demonstration had 4 x 4 x
/// 60 / 28 seconds of one robot's time; at `control_hz` that is the steps returned here beside
/// the paper's 322, which fill most of it: the paper's count includes the steps a robot stood
/// waiting for its operator. The verdict on steps to completion is decided on that count.
pub fn steps_per_robot_demonstration(control_hz: f64) -> Option<(f64, f64, PaperValue)> {
    let (demos, _) = bc(Method::Pato, 4, 4.0)?;
    let seconds = 4.0 * 4.0 * 60.0 / demos as f64;
    Some((seconds, seconds * control_hz, steps_to_completion(Method::Pato)?))
}

/// BC on collected data: (trajectories collected, success rate in percent).
pub fn bc(method: Method, robots: usize, minutes: f64) -> Option<(usize, PaperValue)> {
    match (method, robots, minutes.round() as i64) {
        (Method::Unassisted, 1, 4) => Some((11, PaperValue::new(34.6, Some(8.3)))),
        (Method::Unassisted, 1, 10) => Some((28, PaperValue::new(61.0, Some(9.3)))),
        (Method::Pato, 4, 4) => Some((28, PaperValue::new(56.8, Some(13.0)))),
        _ => None,
    }
}

/// A comparison the paper states in words or shows only as a figure, with the direction it
/// gives the first of the two measurements against the second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Statement {
    /// The paper's words, quoted.
    pub quote: &'static str,
    pub direction: Direction,
}

/// Fleet scaling (Figure "scaling experiment"): PATO with the largest fleet against PATO with one robot.
pub const PATO_GROWS_WITH_THE_FLEET: Statement =
    Statement { quote: "PATO enables effective parallel teleoperation, leading to higher demonstration throughput with larger robot fleets", direction: Direction::Greater };

/// Fleet scaling: PATO with the largest fleet against unassisted teleoperation with as many robots.
pub const PATO_BEATS_UNASSISTED_WITH_A_FLEET: Statement =
    Statement { quote: "with the same amount of human time and effort, we can collect a larger number of demonstrations with multiple robots via our approach", direction: Direction::Greater };

/// Ablations (Figure "ablation study"): PATO's demonstrations against each ablation's.
pub const ABLATIONS_COLLECT_LESS: Statement = Statement { quote: "Both ablated methods show much smaller throughputs than PATO", direction: Direction::Greater };

/// Kitchen: PATO's share of decision points at which it asked about the task, against ThriftyDAgger++'s.
pub const THRIFTYDAGGER_RARELY_ASKS: Statement =
    Statement { quote: "ThriftyDAgger's risk-based objective is not sensitive to such decision points and thus, it rarely asks for user feedback", direction: Direction::Greater };

/// What the operator's teleoperation speed is calibrated against: the paper's unassisted
/// baseline, the one row of each study that no assistive policy touches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UnassistedBaseline {
    /// Kitchen user study: seconds per demonstration.
    SecondsPerDemonstration(PaperValue),
    /// One robot, the given minutes: demonstrations collected (the BC table's trajectories).
    Demonstrations { minutes: f64, value: PaperValue },
}

impl UnassistedBaseline {
    pub fn value(&self) -> PaperValue {
        match *self {
            Self::SecondsPerDemonstration(v) | Self::Demonstrations { value: v, .. } => v,
        }
    }
}

/// The unassisted seconds per demonstration of the user study.
pub fn unassisted_seconds_per_demonstration() -> UnassistedBaseline {
    UnassistedBaseline::SecondsPerDemonstration(time_per_demonstration(Method::Unassisted).expect("the paper reports unassisted teleoperation time"))
}

/// Unassisted demonstrations with one robot in `minutes`, where the paper reports them.
pub fn unassisted_demonstrations(minutes: f64) -> Option<UnassistedBaseline> {
    bc(Method::Unassisted, 1, minutes).map(|(n, _)| UnassistedBaseline::Demonstrations { minutes, value: PaperValue::new(n as f64, None) })
}
