//! The numbers behind the report tables: mean and spread over seeds, and the paired test of
//! whether two methods differ on the same seeds. Written out here, with no statistics crate, so
//! every number can be checked against a hand derivation (see the tests).

use std::f64::consts::{PI, SQRT_2};

use serde::{Deserialize, Serialize};

/// Mean, sample standard deviation and a 95 % bootstrap interval of the mean of the finite
/// values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub mean: f64,
    /// Sample standard deviation (n - 1 denominator); 0 for one value.
    pub std: f64,
    /// How many finite values were summarised.
    pub n: usize,
    /// The 95 % percentile-bootstrap interval of the mean (`BOOTSTRAP_RESAMPLES` resamples);
    /// NaN with no values, the value itself with one.
    pub ci_low: f64,
    pub ci_high: f64,
}

/// Resamples of the bootstrap interval: enough that its ends move by well under the std / 10
/// between seeds of the resampling.
pub const BOOTSTRAP_RESAMPLES: usize = 4000;

/// Summarises `values`, skipping non-finite ones (a failed run's NaN must not poison a mean).
/// With no finite values, mean and std are NaN and n is 0.
pub fn summarize(values: &[f64]) -> Summary {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let n = finite.len();
    if n == 0 {
        return Summary { mean: f64::NAN, std: f64::NAN, n, ci_low: f64::NAN, ci_high: f64::NAN };
    }
    let mean = finite.iter().sum::<f64>() / n as f64;
    let std = if n == 1 { 0.0 } else { (finite.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() };
    let (ci_low, ci_high) = bootstrap_interval(&finite, 0.95);
    Summary { mean, std, n, ci_low, ci_high }
}

/// The percentile-bootstrap interval of the mean of `values` (all finite) at `level`: the mean
/// of `BOOTSTRAP_RESAMPLES` resamples with replacement, cut at the two tails. The resampling
/// stream is fixed, so a report is reproducible; with fewer than two values the interval is
/// the value itself.
pub fn bootstrap_interval(values: &[f64], level: f64) -> (f64, f64) {
    let n = values.len();
    match n {
        0 => return (f64::NAN, f64::NAN),
        1 => return (values[0], values[0]),
        _ => {}
    }
    // A fixed, dependency-free stream (SplitMix64): the interval must not change with the
    // version of a random-number crate.
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15 ^ n as u64;
    let mut next = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let mut means: Vec<f64> = (0..BOOTSTRAP_RESAMPLES)
        .map(|_| (0..n).map(|_| values[(next() % n as u64) as usize]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let tail = (1.0 - level) / 2.0;
    let at = |q: f64| means[((q * (BOOTSTRAP_RESAMPLES - 1) as f64).round() as usize).min(BOOTSTRAP_RESAMPLES - 1)];
    (at(tail), at(1.0 - tail))
}

/// Result of the paired two-sided Wilcoxon signed-rank test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wilcoxon {
    /// min(W+, W-), the smaller of the rank sums of the positive and the negative differences.
    pub statistic: f64,
    /// Non-zero differences the test used.
    pub n: usize,
    /// Two-sided p-value, at most 1.
    pub p_value: f64,
    /// Whether `p_value` comes from the exact null distribution (else the normal approximation).
    pub exact: bool,
}

/// Up to this many differences the p-value is exact; the null distribution has at most
/// n(n+1) + 1 doubled rank sums and 2^n assignments, which still fits a u64 and an f64 exactly.
const EXACT_MAX_N: usize = 50;

/// The paired two-sided Wilcoxon signed-rank test on the differences `x[i] - y[i]`.
///
/// Paired because the methods are compared seed by seed; rank-based because a handful of seeds
/// says nothing about normality. Pairs with a non-finite value are dropped, and so are zero
/// differences (Wilcoxon's convention); tied |differences| (exact equality) get average ranks.
/// The p-value is exact for n <= 50 (the null distribution of the rank sum by dynamic
/// programming, on doubled ranks so that average ranks stay integers), otherwise the normal
/// approximation with tie and continuity correction. None when the lengths differ or no
/// non-zero difference is left.
pub fn wilcoxon_signed_rank(x: &[f64], y: &[f64]) -> Option<Wilcoxon> {
    if x.len() != y.len() {
        return None;
    }
    let d: Vec<f64> = x.iter().zip(y).filter(|(a, b)| a.is_finite() && b.is_finite()).map(|(a, b)| a - b).filter(|d| *d != 0.0).collect();
    let n = d.len();
    if n == 0 {
        return None;
    }
    let (rank2, tie_term) = doubled_ranks(&d);
    let total2 = (n * (n + 1)) as u64;
    let plus2: u64 = d.iter().zip(&rank2).filter(|(d, _)| **d > 0.0).map(|(_, r)| r).sum();
    let stat2 = plus2.min(total2 - plus2);
    let statistic = stat2 as f64 / 2.0;
    let exact = n <= EXACT_MAX_N;
    let p_value = if exact { exact_p(&rank2, stat2) } else { normal_p(n, statistic, tie_term) };
    Some(Wilcoxon { statistic, n, p_value: p_value.min(1.0), exact })
}

/// Twice the average rank of each |d| (so ties stay integers), and the tie term sum(t^3 - t)
/// over groups of t tied values.
fn doubled_ranks(d: &[f64]) -> (Vec<u64>, f64) {
    let n = d.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()));
    let mut rank2 = vec![0u64; n];
    let mut tie_term = 0.0;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && d[order[j + 1]].abs() == d[order[i]].abs() {
            j += 1;
        }
        // Sorted positions i..=j hold ranks i+1..=j+1, whose average doubled is i + j + 2.
        for &k in &order[i..=j] {
            rank2[k] = (i + j + 2) as u64;
        }
        let t = (j - i + 1) as f64;
        tie_term += t * t * t - t;
        i = j + 1;
    }
    (rank2, tie_term)
}

/// Exact two-sided p: 2 P(W+ <= stat) under the 2^n equally likely sign assignments, all in
/// doubled ranks. Not capped.
fn exact_p(rank2: &[u64], stat2: u64) -> f64 {
    let total2: u64 = rank2.iter().sum();
    // counts[s]: sign assignments whose doubled W+ is s.
    let mut counts = vec![0u64; total2 as usize + 1];
    counts[0] = 1;
    let mut reach = 0usize;
    for &r in rank2 {
        let r = r as usize;
        reach += r;
        for s in (r..=reach).rev() {
            counts[s] += counts[s - r];
        }
    }
    let tail: u64 = counts[..=stat2 as usize].iter().sum();
    2.0 * tail as f64 / 2f64.powi(rank2.len() as i32)
}

/// Normal approximation of the two-sided p, with tie correction of the variance and a
/// continuity correction of 0.5 towards the mean. Not capped.
fn normal_p(n: usize, statistic: f64, tie_term: f64) -> f64 {
    let nf = n as f64;
    let mean = nf * (nf + 1.0) / 4.0;
    let var = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - tie_term / 48.0;
    let diff = statistic - mean;
    let z = (diff - 0.5 * diff.signum() * f64::from(diff != 0.0)) / var.sqrt();
    erfc(z.abs() / SQRT_2)
}

/// The complementary error function to about 1e-15 relative: the series of erf below 1.5, the
/// continued fraction of erfc above (where 1 - erf would cancel and the fraction converges
/// within 120 terms).
fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    let x2 = x * x;
    if x < 1.5 {
        // erf(x) = 2/sqrt(pi) e^(-x^2) sum_k 2^k x^(2k+1) / (1 3 5 ... (2k+1)); all terms positive.
        let (mut term, mut sum) = (x, x);
        for k in 1..400 {
            term *= 2.0 * x2 / (2 * k + 1) as f64;
            sum += term;
            if term <= sum * 1e-17 {
                break;
            }
        }
        1.0 - 2.0 / PI.sqrt() * (-x2).exp() * sum
    } else {
        // erfc(x) = e^(-x^2) / sqrt(pi) / (x + (1/2) / (x + 1 / (x + (3/2) / (x + ...)))).
        let mut f = x;
        for k in (1..=120).rev() {
            f = x + (k as f64 / 2.0) / f;
        }
        (-x2).exp() / (PI.sqrt() * f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// p by brute force: every sign assignment of the |differences|, with average ranks in f64
    /// counted the naive way. Independent of the dynamic programme and of the doubled ranks.
    fn brute_force_p(d: &[f64]) -> (f64, f64) {
        let d: Vec<f64> = d.iter().copied().filter(|v| *v != 0.0).collect();
        let n = d.len();
        let rank = |i: usize| {
            let a = d[i].abs();
            let below = d.iter().filter(|v| v.abs() < a).count() as f64;
            let equal = d.iter().filter(|v| v.abs() == a).count() as f64;
            below + (equal + 1.0) / 2.0
        };
        let ranks: Vec<f64> = (0..n).map(rank).collect();
        let plus: f64 = (0..n).filter(|&i| d[i] > 0.0).map(|i| ranks[i]).sum();
        let total = (n * (n + 1)) as f64 / 2.0;
        let stat = plus.min(total - plus);
        let mut at_most = 0u64;
        for mask in 0u64..(1 << n) {
            let w: f64 = (0..n).filter(|&i| mask >> i & 1 == 1).map(|i| ranks[i]).sum();
            if w <= stat + 1e-9 {
                at_most += 1;
            }
        }
        (stat, (2.0 * at_most as f64 / (1u64 << n) as f64).min(1.0))
    }

    fn test_on_differences(d: &[f64]) -> Wilcoxon {
        wilcoxon_signed_rank(d, &vec![0.0; d.len()]).unwrap()
    }

    #[test]
    fn summary_skips_non_finite_and_uses_sample_std() {
        let s = summarize(&[2.0, 4.0, f64::NAN, 4.0, 4.0, 5.0, f64::INFINITY, 5.0, 7.0, 9.0]);
        assert_eq!(s.n, 8);
        assert!((s.mean - 5.0).abs() < 1e-12);
        // Squared deviations sum to 32; 32 / 7.
        assert!((s.std - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert_eq!(summarize(&[3.5]), Summary { mean: 3.5, std: 0.0, n: 1, ci_low: 3.5, ci_high: 3.5 });
        let empty = summarize(&[f64::NAN]);
        assert_eq!(empty.n, 0);
        assert!(empty.mean.is_nan() && empty.std.is_nan());
    }

    #[test]
    fn scipy_documentation_example() {
        // scipy.stats.wilcoxon's documented example (Fisher's "Design of Experiments"):
        // statistic 24, p = 0.041259765625 = 1352 / 32768. W- = ranks of -48 (10) and -67 (14).
        let d = [6.0, 8.0, 14.0, 16.0, 23.0, 24.0, 28.0, 29.0, 41.0, -48.0, 49.0, 56.0, 60.0, -67.0, 75.0];
        let w = test_on_differences(&d);
        assert_eq!(w.n, 15);
        assert_eq!(w.statistic, 24.0);
        assert!(w.exact);
        assert_eq!(w.p_value, 0.041259765625);
        assert_eq!(brute_force_p(&d), (24.0, 0.041259765625));
    }

    #[test]
    fn hand_derived_small_case() {
        // Differences 1, 2, -3: W+ = 3, W- = 3 -> statistic 3; of the 8 assignments, W+ <= 3 for
        // {}, {1}, {2}, {3}, {1,2}: 5, so p = 2 * 5/8 capped at 1.
        let w = test_on_differences(&[1.0, 2.0, -3.0]);
        assert_eq!((w.statistic, w.n, w.p_value), (3.0, 3, 1.0));
        // Differences 1, 2, 3, 4, -5: W- = 5; W+ <= 5 for {}, 1, 2, 3, 4, 5, {1,2}, {1,3}, {1,4},
        // {2,3}: 10 of 32 -> p = 20/32.
        let w = test_on_differences(&[1.0, 2.0, 3.0, 4.0, -5.0]);
        assert_eq!((w.statistic, w.p_value), (5.0, 0.625));
    }

    #[test]
    fn matches_brute_force_with_ties_and_zeros() {
        let cases: [&[f64]; 5] = [
            &[1.5, -1.5, 2.0, 2.0, 3.0, -0.5, 4.0, 4.0, 4.0, 0.0, 7.0],
            &[0.3, -0.3, 0.3, 1.0, -2.0, 2.0, 2.0, 0.0, 0.0, -5.0, 6.0, 6.0],
            &[-1.0, -2.0, -3.0, 1.0, 2.0, 3.0],
            &[2.0, 2.0, 2.0, 2.0, -2.0, 2.0, 2.0],
            &[10.0, 9.0, -8.0, 7.0, 6.0, -5.0, 4.0, 3.0, 2.0, 1.0, 11.0, 12.0, -13.0, 14.0, 15.0, 16.0],
        ];
        for d in cases {
            let w = test_on_differences(d);
            let (stat, p) = brute_force_p(d);
            assert_eq!(w.n, d.iter().filter(|v| **v != 0.0).count());
            assert_eq!(w.statistic, stat, "{d:?}");
            assert!((w.p_value - p).abs() < 1e-12, "{d:?}: {} vs {p}", w.p_value);
        }
    }

    #[test]
    fn shifted_sample_of_ten() {
        let x: Vec<f64> = (0..10).map(|i| 10.0 + i as f64 * 0.7).collect();
        let y: Vec<f64> = (0..10).map(|i| i as f64 * 0.3).collect();
        let w = wilcoxon_signed_rank(&x, &y).unwrap();
        assert_eq!((w.statistic, w.n, w.exact), (0.0, 10, true));
        assert_eq!(w.p_value, 2.0 / 1024.0);
        assert_eq!(w.p_value, 0.001953125);
        // Symmetric in which side is larger.
        assert_eq!(wilcoxon_signed_rank(&y, &x).unwrap(), w);
    }

    #[test]
    fn degenerate_inputs_give_none() {
        assert_eq!(wilcoxon_signed_rank(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]), None);
        assert_eq!(wilcoxon_signed_rank(&[1.0, 2.0], &[1.0]), None);
        assert_eq!(wilcoxon_signed_rank(&[], &[]), None);
        assert_eq!(wilcoxon_signed_rank(&[f64::NAN, 1.0], &[0.0, f64::INFINITY]), None);
    }

    #[test]
    fn non_finite_pairs_are_dropped() {
        let x = [1.0, 2.0, f64::NAN, 3.0, 4.0];
        let y = [0.0, 0.0, 5.0, f64::NEG_INFINITY, 0.0];
        let w = wilcoxon_signed_rank(&x, &y).unwrap();
        assert_eq!(w, wilcoxon_signed_rank(&[1.0, 2.0, 4.0], &[0.0; 3]).unwrap());
        assert_eq!((w.n, w.p_value), (3, 0.25));
    }

    #[test]
    fn erfc_matches_reference_values() {
        // Python's math.erfc.
        let reference = [
            (0.1, 0.8875370839817152),
            (0.5, 0.4795001221869535),
            (1.0, 0.15729920705028513),
            (1.4, 0.04771488023735121),
            (1.5, 0.033894853524689274),
            (2.0, 0.004677734981047265),
            (2.9, 4.109787809945886e-05),
            (3.0, 2.2090496998585438e-05),
            (3.5, 7.430983723414128e-07),
            (5.0, 1.5374597944280351e-12),
            (8.0, 1.1224297172982928e-29),
        ];
        for (x, want) in reference {
            assert!(((erfc(x) - want) / want).abs() < 1e-13, "erfc({x}) = {} vs {want}", erfc(x));
        }
        assert_eq!(erfc(0.0), 1.0);
        assert!((erfc(-1.0) - (2.0 - 0.15729920705028513)).abs() < 1e-15);
    }

    #[test]
    fn normal_approximation_above_fifty() {
        // n = 60: d_i = ceil(i/2) for i = 1..=60, negative when 3 divides i. Thirty tied pairs
        // (tie term 30 * (2^3 - 2) = 180); pair k has average rank 2k - 1/2, so the negatives
        // (i = 3, 6, ..., 60; ten odd i of rank i + 1/2, ten even of rank i - 1/2) give
        // W- = 3 (1 + ... + 20) = 630 = statistic. Mean 60*61/4 = 915, variance
        // 60*61*121/24 - 180/48 = 18448.75, z = (630 - 915 + 0.5) / sqrt(18448.75) = -2.09459,
        // p = erfc(|z| / sqrt 2) = 0.03620755273298141 (Python's math.erfc).
        let d: Vec<f64> = (1..=60u32).map(|i| if i % 3 == 0 { -(i.div_ceil(2) as f64) } else { i.div_ceil(2) as f64 }).collect();
        let w = test_on_differences(&d);
        assert_eq!((w.statistic, w.n, w.exact), (630.0, 60, false));
        assert!((w.p_value - 0.03620755273298141).abs() < 1e-14, "{}", w.p_value);
        // And it is close to the exact distribution, which is still computable at n = 60.
        let (rank2, tie_term) = doubled_ranks(&d);
        assert_eq!(tie_term, 180.0);
        let exact = exact_p(&rank2, 1260);
        assert!((w.p_value - exact).abs() < 1e-3, "{} vs exact {exact}", w.p_value);
    }

    #[test]
    fn normal_p_at_the_mean_is_one() {
        assert_eq!(normal_p(60, 915.0, 0.0), 1.0);
    }

    #[test]
    fn bootstrap_interval_brackets_the_mean_and_matches_the_normal_width() {
        // 40 evenly spread values: std 11.69, so the normal interval is mean ± 1.96 * 11.69 / sqrt(40) = ± 3.62.
        let values: Vec<f64> = (0..40).map(f64::from).collect();
        let s = summarize(&values);
        assert!(s.ci_low < s.mean && s.mean < s.ci_high);
        let half = (s.ci_high - s.ci_low) / 2.0;
        assert!((half - 3.62).abs() < 0.4, "half width {half}");
        // Reproducible: the same values give the same interval.
        assert_eq!(bootstrap_interval(&values, 0.95), bootstrap_interval(&values, 0.95));
        // A constant sample has no spread to resample.
        assert_eq!(bootstrap_interval(&[2.0; 5], 0.95), (2.0, 2.0));
    }
}
