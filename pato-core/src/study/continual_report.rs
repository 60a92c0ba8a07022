//! What continual collections bought, round by round: a table and curves per collection, and
//! each collection against a reference one (frozen PATO, or unassisted) over the same operators
//! and rounds, by the paired test of `report::verdict`.

use std::path::{Path, PathBuf};

use super::continual::{OperatorSession, Retraining, RoundRecord};
use crate::Error;
use crate::report::{LineChart, draw_stacked, judge, Direction};

/// One collection: its label (`continual`, `frozen`, ...) and its rounds.
pub struct Collection {
    pub label: String,
    pub rounds: Vec<RoundRecord>,
}

/// One operator's value in one round of a collection.
type PerOperator = fn(&OperatorSession, f64) -> Option<f64>;

/// The measures reported per round, each per operator and session: name, unit, which way is
/// better (for the comparison), the value.
const MEASURES: [(&str, &str, Direction, PerOperator); 4] = [
    ("demonstrations per minute", "per operator and simulated minute", Direction::Greater, |s, minutes| Some(s.demonstrations as f64 / minutes)),
    ("asks per demonstration", "requests of every reason", Direction::Less, |s, _| (s.demonstrations > 0).then(|| s.asks as f64 / s.demonstrations as f64)),
    ("operator-driven share", "of the recorded steps, %", Direction::Less, |s, _| (s.steps > 0).then(|| 100.0 * s.operator_steps as f64 / s.steps as f64)),
    ("seconds per demonstration", "from an episode's start to its success", Direction::Less, |s, _| s.seconds_per_demonstration),
];

/// The situations whose asks the kitchen's table shows (the vegetable's lift, a decision
/// point, and the unseen transition after placing the meat), by the metrics' situation names.
const SITUATIONS: [&str; 2] = ["veg@plate/lift", "veg@plate/transition"];

fn mean(values: &[f64]) -> f64 {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() { f64::NAN } else { finite.iter().sum::<f64>() / finite.len() as f64 }
}

fn cell(v: f64) -> String {
    if v.is_finite() { format!("{v:.2}") } else { "–".into() }
}

/// The per-operator values of measure `m` in round `r`, by operator.
fn values(r: &RoundRecord, m: PerOperator) -> Vec<(usize, f64)> {
    r.sessions.iter().map(|s| (s.operator, m(s, r.minutes).unwrap_or(f64::NAN))).collect()
}

/// The share of reached `situation`s (summed over the operators, and the layouts) where the
/// robot asked.
fn asked_at(r: &RoundRecord, situation: &str) -> (usize, usize) {
    let counts = r.sessions.iter().flat_map(|s| s.situations.iter()).filter(|(k, _)| k.ends_with(situation));
    counts.fold((0, 0), |(asked, reached), (_, c)| (asked + c.asked, reached + c.reached))
}

/// Writes `continual.md` and `continual.png` into `dir`: every collection's rounds, and each
/// against `reference` (the collection of that label) where given. Returns the files.
pub fn write_continual_report(dir: &Path, collections: &[Collection], reference: Option<&str>, command: &str) -> Result<Vec<PathBuf>, Error> {
    crate::files::create_dir_all(dir)?;
    let mut md = String::from("# Continual collection, round by round\n\n");
    md.push_str(&format!("Made by `{command}`. Every value is a mean over the round's operators; each operator's session in a round runs on the same scenes in every collection, so collections pair by operator and round.\n\n"));
    for c in collections {
        md.push_str(&format!("## {}\n\n", c.label));
        let situations = c.rounds.iter().any(|r| SITUATIONS.iter().any(|s| asked_at(r, s).1 > 0));
        md.push_str("| round | models | operators | demonstrations | ");
        md.push_str(&MEASURES.iter().map(|(name, ..)| *name).collect::<Vec<_>>().join(" | "));
        if situations {
            md.push_str(&SITUATIONS.iter().map(|s| format!(" | asked at {s}")).collect::<String>());
        }
        md.push_str(" | retraining after it |\n|");
        md.push_str(&" --- |".repeat(4 + MEASURES.len() + if situations { SITUATIONS.len() } else { 0 } + 1));
        md.push('\n');
        for r in &c.rounds {
            md.push_str(&format!("| {} | {} | {} | {} |", r.round, r.models.describe(), r.sessions.len(), r.demonstrations()));
            for (_, _, _, m) in MEASURES {
                let v: Vec<f64> = values(r, m).into_iter().map(|(_, v)| v).collect();
                md.push_str(&format!(" {} |", cell(mean(&v))));
            }
            if situations {
                for s in SITUATIONS {
                    let (asked, reached) = asked_at(r, s);
                    md.push_str(&format!(" {asked}/{reached} |"));
                }
            }
            md.push_str(&format!(" {} |\n", retraining_cell(&r.retraining)));
        }
        if let (Some(first), Some(last)) = (c.rounds.first(), c.rounds.last())
            && c.rounds.len() > 1
        {
            let rate = |r: &RoundRecord| mean(&values(r, MEASURES[0].3).into_iter().map(|(_, v)| v).collect::<Vec<_>>());
            md.push_str(&format!("\nRound {} against round {}: {} demonstrations per operator-minute against {}, {} times.\n", last.round, first.round, cell(rate(last)), cell(rate(first)), cell(rate(last) / rate(first))));
        }
        md.push('\n');
    }
    if let Some(reference) = reference.and_then(|l| collections.iter().find(|c| c.label == l)) {
        md.push_str(&format!("## Against {}\n\n", reference.label));
        md.push_str("Paired over every operator and round after the first (the first is before any retraining): the two-sided Wilcoxon signed-rank test at the 5 % level; *better* where p < 0.05 and the mean difference points the better way, *worse* where it points the other, *not resolved* otherwise.\n\n");
        md.push_str("| collection | measure | mean difference | test | verdict |\n| --- | --- | --- | --- | --- |\n");
        for c in collections.iter().filter(|c| c.label != reference.label) {
            for (name, _, better, m) in MEASURES {
                let mut pairs = vec![];
                for r in c.rounds.iter().skip(1) {
                    let Some(other) = reference.rounds.iter().find(|o| o.round == r.round) else { continue };
                    let theirs = values(other, m);
                    for (op, v) in values(r, m) {
                        if let Some((_, w)) = theirs.iter().find(|(o, _)| *o == op) {
                            pairs.push((v, *w));
                        }
                    }
                }
                let j = judge(&pairs, better);
                let verdict = match j.verdict {
                    crate::report::Verdict::Yes => "better",
                    crate::report::Verdict::No => "worse",
                    crate::report::Verdict::NotResolved => "not resolved",
                };
                md.push_str(&format!("| {} | {name} | {} | {} | {verdict} |\n", c.label, cell(j.mean_difference), j.evidence()));
            }
        }
        md.push('\n');
    }
    let charts: Vec<LineChart> = MEASURES
        .iter()
        .map(|(name, unit, _, m)| {
            collections.iter().fold(LineChart::new(format!("{name} ({unit})"), "round", *name), |chart, c| {
                let points = c.rounds.iter().map(|r| (r.round as f64, mean(&values(r, *m).into_iter().map(|(_, v)| v).collect::<Vec<_>>()))).filter(|p| p.1.is_finite()).collect();
                chart.series(c.label.clone(), points)
            })
        })
        .collect();
    let png = dir.join("continual.png");
    draw_stacked(&png, &charts, 300)?;
    md.push_str("![Each measure by round, one line per collection](continual.png)\n");
    let path = dir.join("continual.md");
    crate::files::write_bytes(&path, md.as_bytes())?;
    Ok(vec![path, png])
}

fn retraining_cell(r: &Retraining) -> String {
    match r {
        Retraining::Retrained { warm, episodes, train_seconds, calibrate_seconds, on_held_out_episodes, .. } => format!(
            "{} on {episodes} episodes: {train_seconds:.0} s training, {calibrate_seconds:.0} s calibration{}",
            if *warm { "warm" } else { "from scratch" },
            if *on_held_out_episodes { " (quantile rule, held-out collected episodes)" } else { "" }
        ),
        Retraining::Skipped { reason } | Retraining::Failed { reason } => format!("none: {reason}"),
        Retraining::Last => "–".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Method;
    use crate::study::continual::ModelsInUse;

    fn round(round: usize, demonstrations: [usize; 3]) -> RoundRecord {
        let sessions = demonstrations
            .iter()
            .enumerate()
            .map(|(operator, &d)| OperatorSession {
                operator,
                fleet_seed: 0,
                thresholds: None,
                tuned_thresholds: None,
                demonstrations: d,
                episodes: d,
                asks: d,
                operator_steps: 10,
                steps: 100,
                tasks: vec![],
                seconds_per_demonstration: Some(20.0),
                situations: Default::default(),
                wall_seconds: 1.0,
            })
            .collect();
        RoundRecord { round, models: ModelsInUse::DPre, model_fingerprints: Default::default(), method: Method::Pato, robots: 4, minutes: 4.0, sessions, retraining: Retraining::Last }
    }

    #[test]
    fn the_report_pairs_collections_by_operator_and_round_after_the_first() {
        let dir = tempfile::tempdir().unwrap();
        // The continual collection gains 4 demonstrations per operator from round 2 on; the
        // frozen one stays.
        let continual = Collection { label: "continual".into(), rounds: (1..=4).map(|r| round(r, if r == 1 { [8, 9, 10] } else { [12, 13, 14] })).collect() };
        let frozen = Collection { label: "frozen".into(), rounds: (1..=4).map(|r| round(r, [8, 9, 10])).collect() };
        let files = write_continual_report(dir.path(), &[continual, frozen], Some("frozen"), "pato-train continual x.toml --compare frozen.toml").unwrap();
        assert!(files[1].exists(), "the curves");
        let md = std::fs::read_to_string(&files[0]).unwrap();
        assert!(md.contains("## continual") && md.contains("## frozen") && md.contains("## Against frozen"), "{md}");
        // 9 pairs (3 operators x rounds 2-4), each +1 demonstration per minute: all 9 ranks
        // positive, which the signed-rank test resolves.
        let row = md.lines().find(|l| l.starts_with("| continual | demonstrations per minute")).unwrap();
        assert!(row.contains("| 1.00 |") && row.contains("n = 9 pairs") && row.contains("better"), "{row}");
        assert!(md.contains("Round 4 against round 1: 3.25 demonstrations per operator-minute against 2.25, 1.44 times."), "{md}");
        assert!(md.contains("pato-train continual x.toml --compare frozen.toml"));
    }
}
