//! What continual collections bought, round by round: a table and curves per collection, and
//! each collection against a reference one (frozen PATO, or unassisted) over the same operators
//! and rounds, by the paired test of `report::verdict`.

use std::path::{Path, PathBuf};

use super::continual::{OperatorSession, Retraining, RoundRecord};
use crate::Error;
use crate::report::{LineChart, draw_stacked, judge, Direction};

/// One collection: its label (`continual`, `frozen`, ...) and its rounds, those of several
/// training seeds pooled round by round (each seed with operators of its own).
pub struct Collection {
    pub label: String,
    pub rounds: Vec<RoundRecord>,
    /// Per round, what came after it on each seed.
    retrainings: Vec<Vec<Retraining>>,
}

impl Collection {
    /// One collection of rounds.
    pub fn new(label: impl Into<String>, rounds: Vec<RoundRecord>) -> Self {
        Self::pooled(label, vec![rounds])
    }

    /// The collections of several training seeds as one: round `r` holds every seed's
    /// operators of its round `r` (a round some seed has not committed yet ends the list).
    pub fn pooled(label: impl Into<String>, seeds: Vec<Vec<RoundRecord>>) -> Self {
        let n = seeds.iter().map(Vec::len).min().unwrap_or(0);
        let mut rounds = vec![];
        let mut retrainings = vec![];
        for i in 0..n {
            let mut merged = seeds[0][i].clone();
            merged.sessions = seeds.iter().flat_map(|s| s[i].sessions.clone()).collect();
            merged.sessions.sort_by_key(|s| s.operator);
            retrainings.push(seeds.iter().map(|s| s[i].retraining.clone()).collect());
            rounds.push(merged);
        }
        Self { label: label.into(), rounds, retrainings }
    }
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

/// The goal for continual PATO, set by how a round's sessions end: a session of fixed
/// minutes (blocks) shows a better assistant as more demonstrations, so its goal is round 4's
/// throughput at least 1.5 times round 1's; a session of a fixed set of tasks (the kitchen's
/// user-study draw) collects the same demonstrations however good the assistant is, so its goal
/// is the operator-driven share falling round by round.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    Throughput,
    FallingShare,
}

impl Goal {
    pub fn of(rounds: &crate::config::ContinualConfig) -> Self {
        if rounds.tasks_per_operator.is_some() { Self::FallingShare } else { Self::Throughput }
    }
}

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
/// `(collection, reference)` of `comparisons` tested (by their labels). Returns the files.
pub fn write_continual_report(dir: &Path, collections: &[Collection], comparisons: &[(String, String)], goal: Goal, command: &str) -> Result<Vec<PathBuf>, Error> {
    crate::files::create_dir_all(dir)?;
    let mut md = String::from("# Continual collection, round by round\n\n");
    md.push_str(&format!("Made by `{command}`. Every value is a mean over the round's operators; each operator's session in a round runs on the same scenes in every collection, so collections pair by operator and round.\n\n"));
    let by_label = |l: &str| collections.iter().find(|c| c.label == l);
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
        for (r, after) in c.rounds.iter().zip(&c.retrainings) {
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
            md.push_str(&format!(" {} |\n", retraining_cell(after)));
        }
        if let (Some(first), Some(last)) = (c.rounds.first(), c.rounds.last())
            && c.rounds.len() > 1
        {
            let rate = |r: &RoundRecord| mean(&values(r, MEASURES[0].3).into_iter().map(|(_, v)| v).collect::<Vec<_>>());
            md.push_str(&format!("\nRound {} against round {}: {} demonstrations per operator-minute against {}, {} times.\n", last.round, first.round, cell(rate(last)), cell(rate(first)), cell(rate(last) / rate(first))));
        }
        // A collection from nothing: no assistant in its first round, one after.
        let assisted_later = c.rounds.iter().any(|r| r.models != super::continual::ModelsInUse::None);
        if c.rounds.first().is_some_and(|r| r.models == super::continual::ModelsInUse::None)
            && assisted_later
            && let Some(unassisted) = by_label("unassisted")
        {
            md.push_str(&format!("\n{}\n", passes_unassisted(c, unassisted)));
        }
        md.push('\n');
    }
    let mut references: Vec<&str> = vec![];
    for (_, r) in comparisons {
        if !references.contains(&r.as_str()) {
            references.push(r);
        }
    }
    for reference in references.into_iter().filter_map(|l| by_label(l)) {
        md.push_str(&format!("## Against {}\n\n", reference.label));
        md.push_str("Paired over every operator and round after the first (the first is before any retraining) that both collections ran: the two-sided Wilcoxon signed-rank test at the 5 % level; *better* where p < 0.05 and the mean difference points the better way, *worse* where it points the other, *not resolved* otherwise.\n\n");
        md.push_str("| collection | measure | mean difference | test | verdict |\n| --- | --- | --- | --- | --- |\n");
        let against: Vec<&Collection> = comparisons.iter().filter(|(_, r)| *r == reference.label).filter_map(|(c, _)| by_label(c)).collect();
        for c in against {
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
    let png = dir.join("continual.png");
    draw_curves(&png, collections)?;
    md.push_str(&goals(collections, goal));
    md.push_str("![Each measure by round, one line per collection](continual.png)\n");
    let path = dir.join("continual.md");
    crate::files::write_bytes(&path, md.as_bytes())?;
    Ok(vec![path, png])
}

/// Each measure by round, one line per collection (the mean over its round's operators).
fn draw_curves(png: &Path, collections: &[Collection]) -> Result<(), Error> {
    let charts: Vec<LineChart> = MEASURES
        .iter()
        .map(|(name, unit, _, m)| {
            collections.iter().fold(LineChart::new(format!("{name} ({unit})"), "round", *name), |chart, c| {
                let points = c.rounds.iter().map(|r| (r.round as f64, mean(&values(r, *m).into_iter().map(|(_, v)| v).collect::<Vec<_>>()))).filter(|p| p.1.is_finite()).collect();
                chart.series(c.label.clone(), points)
            })
        })
        .collect();
    Ok(draw_stacked(png, &charts, 300)?)
}

/// The continual study's report in `dir` (`continual.md`, `continual.png`), from its jobs'
/// results: one collection per arm, its training seeds pooled, and each arm tested against
/// the ones it should beat. Nothing when the study has no result yet.
pub fn write_study_report(config: &crate::config::ExperimentConfig, results: &[&super::sweep::JobResult], dir: &Path) -> Result<Vec<PathBuf>, Error> {
    use crate::config::ContinualArm::{self, *};
    let mut by_arm: std::collections::BTreeMap<ContinualArm, Vec<(u64, Vec<RoundRecord>)>> = Default::default();
    for r in results {
        if let (super::job::Work::Continual(k), Some(rounds)) = (&r.job.work, &r.continual) {
            by_arm.entry(k.arm).or_default().push((r.job.training_seed(config), rounds.clone()));
        }
    }
    if by_arm.is_empty() {
        return Ok(vec![]);
    }
    for seeds in by_arm.values_mut() {
        seeds.sort_by_key(|(seed, _)| *seed);
    }
    let by_seed = by_arm;
    let collections: Vec<Collection> = by_seed.iter().map(|(arm, seeds)| Collection::pooled(arm.as_str(), seeds.iter().map(|(_, r)| r.clone()).collect())).collect();
    let tests = [(Pato, Frozen), (Hysteresis, Frozen), (AutoTune, Frozen), (Hysteresis, Pato), (AutoTune, Pato), (Pato, Unassisted), (Frozen, Unassisted), (FromNothing, Unassisted)];
    let present = |a: ContinualArm| collections.iter().any(|c| c.label == a.as_str());
    let comparisons: Vec<(String, String)> = tests.iter().filter(|(a, b)| present(*a) && present(*b)).map(|(a, b)| (a.to_string(), b.to_string())).collect();
    let goal = config.continual.as_ref().map_or(Goal::Throughput, Goal::of);
    let mut files = write_continual_report(dir, &collections, &comparisons, goal, &format!("pato-train {}", config.source.display()))?;
    // Arms on the first seed alone beside arms on every seed: the curves above mix operator
    // sets, so every arm's first-seed rounds are drawn again on that seed's operators alone.
    let seeds_of = |arm: &ContinualArm| by_seed.get(arm).map_or(0, Vec::len);
    // The seed every arm ran on: the first seed's arms ran there alone.
    let common = by_seed.values().next().expect("an arm").iter().map(|(s, _)| *s).find(|s| by_seed.values().all(|seeds| seeds.iter().any(|(t, _)| t == s)));
    if let Some(first_seed) = common
        && by_seed.keys().any(|a| seeds_of(a) != seeds_of(by_seed.keys().next().expect("an arm")))
    {
        let first: Vec<Collection> = by_seed.iter().map(|(arm, seeds)| Collection::new(arm.as_str(), seeds.iter().find(|(s, _)| *s == first_seed).expect("every arm ran there").1.clone())).collect();
        let png = dir.join("continual_first_seed.png");
        draw_curves(&png, &first)?;
        let operators: Vec<usize> = first.iter().flat_map(|c| c.rounds.first().map(|r| r.sessions.iter().map(|s| s.operator).collect::<Vec<_>>())).next().unwrap_or_default();
        let line = format!("\nEvery arm on training seed {first_seed} alone, on that seed's {} operators (the curves above pool every seed's operators for the arms run on every seed):\n\n![Each measure by round on training seed {first_seed}](continual_first_seed.png)\n", operators.len());
        let mut md = crate::files::read_to_string(&files[0])?;
        md.push_str(&line);
        crate::files::write_bytes(&files[0], md.as_bytes())?;
        files.push(png);
    }
    Ok(files)
}

/// The experiment's goal for continual PATO (the collection labelled `pato`), said met or
/// missed, with frozen PATO's figures beside where there are some: the same models on the same
/// scenes show how much of a change the rounds' scenes make by themselves.
fn goals(collections: &[Collection], goal: Goal) -> String {
    let Some(pato) = collections.iter().find(|c| c.label == "pato") else { return String::new() };
    let (Some(first), Some(last)) = (pato.rounds.first(), pato.rounds.last()) else { return String::new() };
    if pato.rounds.len() < 2 {
        return String::new();
    }
    let rate = |r: &RoundRecord| mean(&values(r, MEASURES[0].3).into_iter().map(|(_, v)| v).collect::<Vec<_>>());
    let share = |r: &RoundRecord| mean(&values(r, MEASURES[2].3).into_iter().map(|(_, v)| v).collect::<Vec<_>>());
    let frozen = collections.iter().find(|c| c.label == "frozen");
    let mut md = String::from("## Goal\n\n");
    match goal {
        Goal::Throughput => {
            let ratio = rate(last) / rate(first);
            let beside = frozen.and_then(|f| Some(rate(f.rounds.iter().find(|r| r.round == last.round)?) / rate(f.rounds.iter().find(|r| r.round == first.round)?)));
            md.push_str(&format!(
                "Rounds of fixed minutes: throughput in round {} at least 1.5 times round {}'s: **{}** ({} times{}).\n\n",
                last.round,
                first.round,
                if ratio >= 1.5 { "met" } else { "missed" },
                cell(ratio),
                beside.map_or(String::new(), |b| format!("; frozen PATO, the same models every round on the same scenes, {} times", cell(b)))
            ));
        }
        Goal::FallingShare => {
            let shares: Vec<f64> = pato.rounds.iter().map(share).collect();
            let falling = shares.windows(2).all(|w| w[1] < w[0]);
            md.push_str(&format!(
                "Rounds of a fixed set of tasks: the operator-driven share falling round by round: **{}** ({} % by round{}).\n\n",
                if falling { "met" } else { "missed" },
                shares.iter().map(|&v| cell(v)).collect::<Vec<_>>().join(", "),
                frozen.map_or(String::new(), |f| format!("; frozen PATO {} %", f.rounds.iter().map(|r| cell(share(r))).collect::<Vec<_>>().join(", ")))
            ));
        }
    }
    md
}

/// The first round whose throughput passes the unassisted collection's, by the rule stated
/// in the sentence: the mean over the collection's operators above the unassisted
/// collection's mean over the same operators in the same round (past its last round, its
/// mean over all its rounds).
fn passes_unassisted(c: &Collection, unassisted: &Collection) -> String {
    let rate = |r: &RoundRecord, ops: &[usize]| mean(&values(r, MEASURES[0].3).into_iter().filter(|(o, _)| ops.contains(o)).map(|(_, v)| v).collect::<Vec<_>>());
    let rule = "(rule: its mean demonstrations per operator-minute above the unassisted collection's over the same operators in the same round; past the unassisted collection's last round, above its mean over all its rounds)";
    for r in c.rounds.iter().filter(|r| r.models != super::continual::ModelsInUse::None) {
        let ops: Vec<usize> = r.sessions.iter().map(|s| s.operator).collect();
        let theirs = match unassisted.rounds.iter().find(|u| u.round == r.round) {
            Some(u) => rate(u, &ops),
            None => mean(&unassisted.rounds.iter().map(|u| rate(u, &ops)).collect::<Vec<_>>()),
        };
        if rate(r, &ops) > theirs {
            return format!("From nothing, PATO's throughput passes unassisted teleoperation in round {}: {} demonstrations per operator-minute against {} {rule}.", r.round, cell(rate(r, &ops)), cell(theirs));
        }
    }
    format!("From nothing, PATO's throughput does not pass unassisted teleoperation in the {} rounds run {rule}.", c.rounds.len())
}

/// What came after a round, on one seed or several (their range and mean).
fn retraining_cell(after: &[Retraining]) -> String {
    let retrained: Vec<(bool, usize, f64, f64)> = after
        .iter()
        .filter_map(|r| match r {
            Retraining::Retrained { warm, episodes, train_seconds, calibrate_seconds, .. } => Some((*warm, *episodes, *train_seconds, *calibrate_seconds)),
            _ => None,
        })
        .collect();
    if after.len() <= 1 || retrained.len() != after.len() {
        // The seeds' own cells, each different one once.
        let mut cells: Vec<String> = vec![];
        for cell in after.iter().map(retraining_of_one) {
            if !cells.contains(&cell) {
                cells.push(cell);
            }
        }
        return cells.join("; ");
    }
    let episodes = (retrained.iter().map(|r| r.1).min().unwrap_or(0), retrained.iter().map(|r| r.1).max().unwrap_or(0));
    let n = retrained.len() as f64;
    let (train, calibrate) = (retrained.iter().map(|r| r.2).sum::<f64>() / n, retrained.iter().map(|r| r.3).sum::<f64>() / n);
    let warm = if retrained.iter().all(|r| r.0) { "warm" } else if retrained.iter().all(|r| !r.0) { "from scratch" } else { "warm or from scratch" };
    format!("{warm} on {}–{} episodes: {train:.0} s training, {calibrate:.0} s calibration (means of {} seeds)", episodes.0, episodes.1, after.len())
}

fn retraining_of_one(r: &Retraining) -> String {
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
        let continual = Collection::new("continual", (1..=4).map(|r| round(r, if r == 1 { [8, 9, 10] } else { [12, 13, 14] })).collect());
        let frozen = Collection::new("frozen", (1..=4).map(|r| round(r, [8, 9, 10])).collect());
        let files = write_continual_report(dir.path(), &[continual, frozen], &[("continual".into(), "frozen".into())], Goal::Throughput, "pato-train continual x.toml --compare frozen.toml").unwrap();
        assert!(files[1].exists(), "the curves");
        let md = std::fs::read_to_string(&files[0]).unwrap();
        assert!(md.contains("## continual") && md.contains("## frozen") && md.contains("## Against frozen"), "{md}");
        // 9 pairs (3 operators x rounds 2-4), each +1 demonstration per minute: all 9 ranks
        // positive, which the signed-rank test resolves.
        let row = md.lines().find(|l| l.starts_with("| continual | demonstrations per minute")).unwrap();
        assert!(row.contains("| 1.00 |") && row.contains("n = 9 pairs") && row.contains("better"), "{row}");
        assert!(md.contains("Round 4 against round 1: 3.25 demonstrations per operator-minute against 2.25, 1.44 times."), "{md}");
        assert!(md.contains("pato-train continual x.toml --compare frozen.toml"));
        assert!(!md.contains("## Goal"));
        // Labelled as the study labels its arms: continual PATO's goals, frozen's beside them.
        let pato = Collection::new("pato", (1..=4).map(|r| round(r, if r == 1 { [8, 9, 10] } else { [12, 13, 14] })).collect());
        let frozen = Collection::new("frozen", (1..=4).map(|r| round(r, [8, 9, 10])).collect());
        let files = write_continual_report(dir.path(), &[pato, frozen], &[], Goal::Throughput, "pato-train x.toml").unwrap();
        let md = std::fs::read_to_string(&files[0]).unwrap();
        assert!(md.contains("at least 1.5 times round 1's: **missed** (1.44 times; frozen PATO, the same models every round on the same scenes, 1.00 times)"), "{md}");
        assert!(!md.contains("falling round by round"), "a goal of rounds of fixed tasks: {md}");
        // Rounds of fixed tasks: the share's goal alone. Continual PATO's share falls by a step
        // of operator-driven steps per round; frozen's stays.
        let falling = |r: usize| {
            let mut rec = round(r, [8, 9, 10]);
            for s in &mut rec.sessions {
                s.operator_steps = 12 - 2 * r;
            }
            rec
        };
        let pato = Collection::new("pato", (1..=4).map(falling).collect());
        let frozen = Collection::new("frozen", (1..=4).map(|r| round(r, [8, 9, 10])).collect());
        let files = write_continual_report(dir.path(), &[pato, frozen], &[], Goal::FallingShare, "pato-train x.toml").unwrap();
        let md = std::fs::read_to_string(&files[0]).unwrap();
        assert!(md.contains("falling round by round: **met** (10.00, 8.00, 6.00, 4.00 % by round; frozen PATO 10.00, 10.00, 10.00, 10.00 %)"), "{md}");
        assert!(!md.contains("at least 1.5 times"), "{md}");
    }

    #[test]
    fn seeds_pool_round_by_round_and_from_nothing_says_when_it_passes_unassisted() {
        let dir = tempfile::tempdir().unwrap();
        // Two seeds, each with operators of its own (0-2 and 3-5).
        let seed = |offset: usize, demos: [usize; 3], rounds: usize| -> Vec<RoundRecord> {
            (1..=rounds)
                .map(|r| {
                    let mut rec = round(r, demos);
                    for s in &mut rec.sessions {
                        s.operator += offset;
                    }
                    rec
                })
                .collect()
        };
        let unassisted = Collection::pooled("unassisted", vec![seed(0, [8, 8, 8], 3), seed(3, [8, 8, 8], 3)]);
        assert_eq!(unassisted.rounds[0].sessions.iter().map(|s| s.operator).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4, 5]);
        // From nothing: round 1 unassisted (as slow), then faster from round 3 on.
        let mut nothing = seed(0, [8, 8, 8], 4);
        nothing[0].models = ModelsInUse::None;
        for r in &mut nothing[2..] {
            for s in &mut r.sessions {
                s.demonstrations = 12;
            }
        }
        let nothing = Collection::new("from_nothing", nothing);
        let files = write_continual_report(dir.path(), &[nothing, unassisted], &[("from_nothing".into(), "unassisted".into())], Goal::Throughput, "pato-train x.toml").unwrap();
        let md = std::fs::read_to_string(&files[0]).unwrap();
        assert!(md.contains("passes unassisted teleoperation in round 3: 3.00 demonstrations per operator-minute against 2.00"), "{md}");
        // Rounds 2-3 pair with the unassisted rounds on operators 0-2; round 4 has no partner.
        let row = md.lines().find(|l| l.starts_with("| from_nothing | demonstrations per minute")).unwrap();
        assert!(row.contains("n = 6 pairs"), "{row}");
        assert!(!md.contains("## Goal"), "the goals are continual PATO's, which this report lacks");
        assert_eq!(md.matches("passes unassisted").count(), 1, "said of the collection from nothing alone: {md}");
        // Two seeds' alike cells once: the unassisted rounds' last.
        assert!(md.lines().any(|l| l.starts_with("| 3 | D_pre's | 6 | 48 |") && l.ends_with("| – |")), "{md}");
    }

    #[test]
    fn arms_of_the_first_seed_alone_get_curves_on_that_seeds_operators() {
        use crate::config::ContinualArm;
        use crate::study::job::{ContinualJob, Job, StudyKind, Work};
        use crate::study::sweep::JobResult;
        let dir = tempfile::tempdir().unwrap();
        let config = crate::study::job::tests::config("");
        let result = |arm: ContinualArm, seed: u64, offset: usize| {
            let job = Job { id: format!("continual/seed{seed}/{arm}"), study: StudyKind::Continual, phase: 1, work: Work::Continual(ContinualJob { arm, training_seed: Some(seed), first_operator: offset, operators: 3, rounds: 2, hysteresis: None, practice_minutes: None, practice_tasks: 0 }) };
            let rounds = (1..=2)
                .map(|r| {
                    let mut rec = round(r, [8, 9, 10]);
                    for s in &mut rec.sessions {
                        s.operator += offset;
                    }
                    rec
                })
                .collect();
            JobResult { job, fingerprint: String::new(), code_version: String::new(), wall_seconds: 0.0, intended_tasks: vec![], metrics: None, session_dir: None, bc: None, learning: None, thresholds: None, continual: Some(rounds) }
        };
        let (a, b, c) = (result(ContinualArm::Pato, 0, 0), result(ContinualArm::Pato, 1, 3), result(ContinualArm::Hysteresis, 0, 0));
        let files = write_study_report(&config, &[&a, &b, &c], dir.path()).unwrap();
        assert!(files.iter().any(|f| f.ends_with("continual_first_seed.png") && f.exists()), "{files:?}");
        let md = std::fs::read_to_string(&files[0]).unwrap();
        assert!(md.contains("Every arm on training seed 0 alone, on that seed's 3 operators"), "{md}");
        // Every arm on every seed: one set of curves.
        let files = write_study_report(&config, &[&a, &b], dir.path()).unwrap();
        assert!(!files.iter().any(|f| f.ends_with("continual_first_seed.png")), "{files:?}");
    }
}
