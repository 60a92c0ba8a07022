//! The threshold rules: from should-ask and should-not-ask values to one threshold.

use super::*;

/// A chosen threshold and how it does on the calibration steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThresholdChoice {
    pub value: f32,
    /// Should-ask steps above the threshold, of all should-ask steps.
    pub caught: usize,
    pub should_ask: usize,
    /// Should-not-ask steps above the threshold, of all such steps.
    pub false_asks: usize,
    pub should_not_ask: usize,
    /// Whether some threshold separates the two sets completely.
    pub separable: bool,
}

impl ThresholdChoice {
    fn evaluate(value: f32, positives: &[f32], negatives: &[f32], separable: bool) -> Self {
        let above = |v: &[f32]| v.iter().filter(|x| !(**x <= value)).count();
        Self { value, caught: above(positives), should_ask: positives.len(), false_asks: above(negatives), should_not_ask: negatives.len(), separable }
    }

    /// How `value`, chosen by hand, does on the labelled values.
    pub fn at(value: f32, positives: &[f32], negatives: &[f32]) -> Self {
        Self::evaluate(value, positives, negatives, max_margin(positives, negatives).separable)
    }

    pub fn catch_rate(&self) -> f64 {
        self.caught as f64 / self.should_ask.max(1) as f64
    }

    pub fn false_ask_rate(&self) -> f64 {
        self.false_asks as f64 / self.should_not_ask.max(1) as f64
    }
}

impl ThresholdChoice {
    /// The choice in words, naming what its should-ask values are ("should-ask steps", or
    /// "unseen stretches" when each stretch counts once).
    pub fn describe(&self, should_ask: &str) -> String {
        format!(
            "{:.3e}: catches {}/{} {should_ask} ({:.0} %), false asks {}/{} steps ({:.1} %){}",
            self.value,
            self.caught,
            self.should_ask,
            100.0 * self.catch_rate(),
            self.false_asks,
            self.should_not_ask,
            100.0 * self.false_ask_rate(),
            if self.separable { ", fully separable" } else { "" }
        )
    }
}

impl std::fmt::Display for ThresholdChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe("should-ask steps"))
    }
}

/// The paper's rule, automated: among thresholds between consecutive observed values (in log
/// space), the one with the best catch rate minus false-ask rate, ties going to the widest gap.
/// When the sets separate, that is the geometric midpoint of the gap between them.
pub fn max_margin(positives: &[f32], negatives: &[f32]) -> ThresholdChoice {
    let floor = 1e-12f64;
    let mut all: Vec<(f64, bool)> = positives.iter().map(|v| (*v as f64, true)).chain(negatives.iter().map(|v| (*v as f64, false))).filter(|p| p.0.is_finite()).collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    if all.is_empty() || positives.is_empty() || negatives.is_empty() {
        let value = all.last().map_or(0.0, |p| p.0) as f32;
        return ThresholdChoice::evaluate(value, positives, negatives, false);
    }
    let (np, nn) = (positives.len() as f64, negatives.len() as f64);
    // Counts above a split after index i (exclusive).
    let mut pos_above = all.iter().filter(|p| p.1).count() as f64;
    let mut neg_above = all.iter().filter(|p| !p.1).count() as f64;
    let mut best: Option<(f64, f64, f64)> = None; // (score, gap, threshold)
    for i in 0..all.len() {
        if all[i].1 {
            pos_above -= 1.0;
        } else {
            neg_above -= 1.0;
        }
        let lo = all[i].0.max(floor);
        let hi = all.get(i + 1).map_or(lo * 10.0, |p| p.0.max(floor));
        if hi <= lo {
            continue;
        }
        let score = pos_above / np - neg_above / nn;
        let gap = hi.ln() - lo.ln();
        let t = (lo.ln() + 0.5 * gap).exp();
        if best.is_none_or(|(s, g, _)| score > s + 1e-12 || ((score - s).abs() <= 1e-12 && gap > g)) {
            best = Some((score, gap, t));
        }
    }
    let (score, _, t) = best.unwrap_or((0.0, 0.0, all.last().unwrap().0));
    ThresholdChoice::evaluate(t as f32, positives, negatives, (score - 1.0).abs() < 1e-12)
}

/// ThriftyDAgger's rule: the threshold above which `rate` of all steps lie.
pub fn target_rate(positives: &[f32], negatives: &[f32], rate: f64) -> ThresholdChoice {
    let mut all: Vec<f32> = positives.iter().chain(negatives).copied().filter(|v| v.is_finite()).collect();
    all.sort_by(f32::total_cmp);
    // The largest value that must not ask: the `asks` values above it are the target share.
    let asks = ((rate * all.len() as f64).round() as usize).min(all.len());
    let value = match all.len().checked_sub(asks + 1) {
        Some(i) => all[i],
        None => all.first().map_or(0.0, |v| v - v.abs().max(f32::MIN_POSITIVE)),
    };
    let sep = max_margin(positives, negatives).separable;
    ThresholdChoice::evaluate(value, positives, negatives, sep)
}

/// The highest threshold that still catches `rate` of the positives: just below the positive
/// that has to be caught last, in the middle (log space) of the gap to the next lower value.
/// Separable sets get the max-margin split, which catches them all with no false ask.
pub fn catch_rate(positives: &[f32], negatives: &[f32], rate: f64) -> ThresholdChoice {
    let mut pos: Vec<f64> = positives.iter().map(|v| *v as f64).filter(|v| v.is_finite()).collect();
    pos.sort_by(f64::total_cmp);
    // Separable sets: the max-margin split already catches every positive with no false ask.
    let margin = max_margin(positives, negatives);
    let Some(&top) = pos.last().filter(|_| !margin.separable) else {
        return margin;
    };
    let need = ((rate * pos.len() as f64).ceil() as usize).clamp(1, pos.len());
    let last_caught = pos[pos.len() - need];
    let below = positives.iter().chain(negatives).map(|v| *v as f64).filter(|v| v.is_finite() && *v < last_caught).fold(f64::NEG_INFINITY, f64::max);
    let floor = 1e-12f64;
    let hi = last_caught.max(floor);
    let lo = if below.is_finite() { below.max(floor).min(hi) } else { hi / 10.0 };
    let t = if lo < hi { (lo * hi).sqrt() } else { hi * (1.0 - 1e-6) };
    debug_assert!(t <= top);
    ThresholdChoice::evaluate(t as f32, positives, negatives, false)
}
