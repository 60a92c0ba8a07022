//! Whether one of our results points the way the paper's does, decided by one stated rule
//! instead of by eye: the paired two-sided Wilcoxon signed-rank test on the paired values
//! (paired by training seed and operator), at the 5 % level.
//!
//! - **yes**: p < 0.05 and the mean paired difference points the paper's way;
//! - **no**: p < 0.05 and it points the other way;
//! - **not resolved**: p >= 0.05, or no non-zero difference, or fewer than two pairs.

use serde::{Deserialize, Serialize};

use super::stats::wilcoxon_signed_rank;

/// The significance level of the rule.
pub const ALPHA: f64 = 0.05;

/// Which way the paper says the first of two paired values lies from the second.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    Greater,
    Less,
}

impl Direction {
    /// The direction of `a` against `b`, as the paper's means order them (None when equal).
    pub fn of(a: f64, b: f64) -> Option<Self> {
        if a > b {
            Some(Direction::Greater)
        } else if a < b {
            Some(Direction::Less)
        } else {
            None
        }
    }

    pub fn symbol(self) -> &'static str {
        match self {
            Direction::Greater => ">",
            Direction::Less => "<",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Yes,
    NotResolved,
    No,
}

impl Verdict {
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Yes => "yes",
            Verdict::NotResolved => "not resolved",
            Verdict::No => "no",
        }
    }
}

/// The rule's verdict with the evidence it rests on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    pub verdict: Verdict,
    /// Pairs with both values finite.
    pub pairs: usize,
    /// Mean of first minus second over the pairs (NaN without pairs).
    pub mean_difference: f64,
    /// Two-sided p of the paired test; 1 when every difference is zero; NaN without pairs.
    pub p_value: f64,
}

impl Judgement {
    /// "p = 0.012, n = 10 pairs" for a table cell.
    pub fn evidence(&self) -> String {
        if self.pairs == 0 {
            return "no pairs".into();
        }
        let p = if self.p_value < 0.001 { "p < 0.001".to_string() } else { format!("p = {:.3}", self.p_value) };
        format!("{p}, n = {} pairs", self.pairs)
    }
}

/// Applies the rule to `pairs` of (first, second) values, where the paper has first `expected`
/// second. Pairs with a non-finite value are dropped.
pub fn judge(pairs: &[(f64, f64)], expected: Direction) -> Judgement {
    let (x, y): (Vec<f64>, Vec<f64>) = pairs.iter().copied().filter(|(a, b)| a.is_finite() && b.is_finite()).unzip();
    let n = x.len();
    if n == 0 {
        return Judgement { verdict: Verdict::NotResolved, pairs: 0, mean_difference: f64::NAN, p_value: f64::NAN };
    }
    let mean_difference = x.iter().zip(&y).map(|(a, b)| a - b).sum::<f64>() / n as f64;
    // All differences zero: no evidence either way.
    let p_value = wilcoxon_signed_rank(&x, &y).map_or(1.0, |w| w.p_value);
    let verdict = if n < 2 || p_value >= ALPHA {
        Verdict::NotResolved
    } else if Direction::of(mean_difference, 0.0) == Some(expected) {
        Verdict::Yes
    } else {
        Verdict::No
    };
    Judgement { verdict, pairs: n, mean_difference, p_value }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ten operators, the first method ahead of the second by `shift` plus a little per-operator noise.
    fn shifted(shift: f64) -> Vec<(f64, f64)> {
        (0..10).map(|k| (10.0 + shift + 0.1 * f64::from(k % 3), 10.0 + 0.05 * f64::from(k))).collect()
    }

    #[test]
    fn a_clear_difference_the_paper_s_way_is_yes() {
        let j = judge(&shifted(3.0), Direction::Greater);
        assert_eq!(j.verdict, Verdict::Yes);
        assert!(j.p_value < 0.01 && j.mean_difference > 2.0, "{j:?}");
    }

    #[test]
    fn a_clear_difference_the_other_way_is_no() {
        assert_eq!(judge(&shifted(3.0), Direction::Less).verdict, Verdict::No);
        assert_eq!(judge(&shifted(-3.0), Direction::Greater).verdict, Verdict::No);
    }

    #[test]
    fn a_difference_the_test_cannot_tell_from_noise_is_not_resolved() {
        // Differences +1, -1, +2, -2, +1: the mean points the paper's way, but p is far above 0.05.
        let pairs = [(6.0, 5.0), (4.0, 5.0), (7.0, 5.0), (3.0, 5.0), (6.0, 5.0)];
        let j = judge(&pairs, Direction::Greater);
        assert!(j.mean_difference > 0.0);
        assert_eq!(j.verdict, Verdict::NotResolved, "{j:?}");
        // No differences at all, or no pairs, settle nothing either.
        assert_eq!(judge(&[(1.0, 1.0), (2.0, 2.0)], Direction::Greater).verdict, Verdict::NotResolved);
        assert_eq!(judge(&[(f64::NAN, 1.0)], Direction::Greater).verdict, Verdict::NotResolved);
    }
}
