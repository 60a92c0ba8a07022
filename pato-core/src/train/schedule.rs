//! The learning rate over a model's step budget: the arithmetic behind
//! `[model.*] learning_rate_schedule`.

use crate::config::LearningRateSchedule;

impl LearningRateSchedule {
    /// The rate for step `step` (1-based) of `steps`.
    pub fn rate(self, learning_rate: f64, step: usize, steps: usize) -> f64 {
        match self {
            Self::Constant => learning_rate,
            Self::Cosine => {
                let progress = step.saturating_sub(1) as f64 / steps.max(1) as f64;
                learning_rate * (0.02 + 0.98 * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cosine_schedule_starts_at_the_rate_and_decays_to_two_percent() {
        let (lr, steps) = (1e-3, 3000);
        let cosine = |step| LearningRateSchedule::Cosine.rate(lr, step, steps);
        assert_eq!(cosine(1), lr);
        assert!((cosine(steps / 2 + 1) - 0.51 * lr).abs() < 1e-9, "halfway: {}", cosine(steps / 2 + 1));
        assert!((cosine(steps) - 0.02 * lr).abs() < 1e-4 * lr, "last step: {}", cosine(steps));
        assert!((1..steps).all(|s| cosine(s + 1) <= cosine(s)), "never rises");
        assert_eq!(LearningRateSchedule::Constant.rate(lr, steps, steps), lr);
    }
}
