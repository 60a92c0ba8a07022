//! The paper's results beside ours, each with the verdict of the stated rule.

use super::*;

/// A result of the paper next to ours.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub result: String,
    pub paper: String,
    /// Ours: each side's mean with its 95 % bootstrap interval.
    pub ours: String,
    /// Whether ours points the paper's way, by the rule of `report::verdict`; None where the
    /// paper makes no directional claim.
    pub verdict: Option<Verdict>,
    /// The paired test the verdict rests on.
    pub judgement: Option<Judgement>,
}

impl Comparison {
    fn verdict_text(&self) -> &'static str {
        self.verdict.map_or("–", Verdict::text)
    }

    fn evidence(&self) -> String {
        self.judgement.as_ref().map_or_else(String::new, Judgement::evidence)
    }
}

/// Paired values of two cells, by operator (a pair needs both).
pub(super) fn pairs(a: &BTreeMap<usize, f64>, b: &BTreeMap<usize, f64>) -> Vec<(f64, f64)> {
    a.iter().filter_map(|(k, x)| b.get(k).map(|y| (*x, *y))).collect()
}

/// "15.2 [12.1, 18.0]": the mean and its 95 % bootstrap interval.
pub(in crate::study) fn with_interval(values: &BTreeMap<usize, f64>) -> String {
    let s = summarize(&values.values().copied().collect::<Vec<_>>());
    if s.n == 0 { "–".into() } else { format!("{} [{}, {}]", fmt_value(s.mean), fmt_value(s.ci_low), fmt_value(s.ci_high)) }
}

/// The paper's claim that `a` lies `expected` of `b`, judged on our paired values.
pub(super) fn claim(result: String, paper: String, a: (&str, &BTreeMap<usize, f64>), b: (&str, &BTreeMap<usize, f64>), expected: Direction) -> Comparison {
    let j = judge(&pairs(a.1, b.1), expected);
    Comparison { result, paper, ours: format!("{} {} vs {} {}", a.0, with_interval(a.1), b.0, with_interval(b.1)), verdict: Some(j.verdict), judgement: Some(j) }
}

/// A claim the paper makes with numbers: its direction is the order of the paper's means.
pub(super) fn numeric_claim(result: String, a: (&str, &BTreeMap<usize, f64>, Option<PaperValue>), b: (&str, &BTreeMap<usize, f64>, Option<PaperValue>)) -> Option<Comparison> {
    let (pa, pb) = (a.2?, b.2?);
    let expected = Direction::of(pa.mean, pb.mean)?;
    let paper = format!("{} {} {} {} {}", a.0, pa.text(), expected.symbol(), b.0, pb.text());
    Some(claim(result, paper, (a.0, a.1), (b.0, b.1), expected))
}

/// A claim the paper makes in words or by a figure.
pub(super) fn stated_claim(result: String, statement: paper::Statement, a: (&str, &BTreeMap<usize, f64>), b: (&str, &BTreeMap<usize, f64>)) -> Comparison {
    let paper = format!("{} {} {}: \"{}\"", a.0, statement.direction.symbol(), b.0, statement.quote);
    claim(result, paper, a, b, statement.direction)
}

/// How "same direction" is decided, as every report states it.
pub const VERDICT_RULE: &str = "Same direction: the paired two-sided Wilcoxon signed-rank test (paired by operator) on the two measurements the paper compares; p < 0.05 with the mean difference the paper's way is \"yes\", p < 0.05 the other way is \"no\", p >= 0.05 is \"not resolved\". Ours: mean [95 % bootstrap interval].";

/// The comparisons as a Markdown table.
pub(super) fn comparison_table(comparisons: &[Comparison]) -> String {
    let mut s = "| result | paper | ours | paired test | same direction |\n| --- | --- | --- | --- | --- |\n".to_string();
    for c in comparisons {
        s.push_str(&format!("| {} | {} | {} | {} | {} |\n", c.result, c.paper, c.ours, c.evidence(), c.verdict_text()));
    }
    s
}
