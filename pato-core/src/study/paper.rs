//! The paper's numbers, printed beside ours (Dass et al., PATO, CoRL 2022: Table "side tasks
//! and teleoperation time", the text of the ThriftyDAgger comparison, Figure "ablation study",
//! Table "BC on single- vs multi-robot data").

use crate::config::Method;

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

/// BC on collected data: (trajectories collected, success rate in percent).
pub fn bc(method: Method, robots: usize, minutes: f64) -> Option<(usize, PaperValue)> {
    match (method, robots, minutes.round() as i64) {
        (Method::Unassisted, 1, 4) => Some((11, PaperValue::new(34.6, Some(8.3)))),
        (Method::Unassisted, 1, 10) => Some((28, PaperValue::new(61.0, Some(9.3)))),
        (Method::Pato, 4, 4) => Some((28, PaperValue::new(56.8, Some(13.0)))),
        _ => None,
    }
}
