//! The report's tables, comparisons and README on hand-made results.

use super::*;

#[test]
fn a_study_reused_from_earlier_sweeps_shows_its_jobs_run_times_not_a_wall_time_of_zero() {
    let full = StudyTiming { jobs: 4, reused: 0, ran: 4, failed: 0, wall_seconds: 120.0 };
    let timing = BTreeMap::from([(StudyKind::FleetScaling, full.clone()), (StudyKind::Bc, StudyTiming { jobs: 6, ..full.clone() })]);
    let jobs = BTreeMap::from([(StudyKind::FleetScaling, (4, 200.0)), (StudyKind::Bc, (3, 90.0))]);
    let line = study_times(&timing, &jobs);
    assert!(line.contains("fleet_scaling 2.0 min (4 jobs)"), "{line}");
    // BC's timed run had another job count (the config changed since): not this study's.
    assert!(line.contains("bc: no sweep ran all 3 jobs, whose own run times sum to 1.5 min"), "{line}");
    assert!(line.ends_with("2.0 min in all for the studies timed whole"), "{line}");
    let none = study_times(&BTreeMap::new(), &BTreeMap::from([(StudyKind::Bc, (3, 90.0))]));
    assert!(none.ends_with("sum to 1.5 min (none timed whole)"), "{none}");
    let whole = study_times(&timing, &BTreeMap::from([(StudyKind::FleetScaling, (4, 200.0))]));
    assert!(whole.ends_with("— 2.0 min in all"), "{whole}");
    assert!(!StudyTiming { reused: 1, ran: 3, ..full.clone() }.is_full_run() && !StudyTiming { failed: 1, ran: 3, ..full.clone() }.is_full_run() && full.is_full_run());
}

#[test]
fn every_model_set_shows_its_own_calibration_with_a_persons_value_marked() {
    use crate::assist::{InEffect, ThresholdChoice, ThresholdSource, Thresholds};
    let choice = |value, caught, should_ask, false_asks, should_not_ask| ThresholdChoice { value, caught, should_ask, false_asks, should_not_ask, separable: false };
    let set = |omega: ThresholdChoice, gamma: ThresholdChoice, omega_source| {
        let own = InEffect { omega: omega.value, gamma: gamma.value, omega_source, gamma_source: ThresholdSource::Calibrated };
        Thresholds { method: Method::Pato, gamma: gamma.value, omega: omega.value, gamma_source: ThresholdSource::Calibrated, omega_source, calibrated_gamma: gamma, calibrated_omega: omega, rule: crate::config::ThresholdRule::MaxMargin, data: Default::default(), own }
    };
    let sets = vec![
        ("training seed 0".to_string(), set(choice(1.186e-4, 668, 680, 13989, 16997), choice(3.5e-6, 8, 8, 454, 6877), ThresholdSource::Calibrated)),
        ("training seed 1".to_string(), set(choice(2.0e-4, 600, 680, 5000, 16000), choice(4.0e-6, 7, 8, 100, 6877), ThresholdSource::ByHand)),
    ];
    let table = model_sets_calibration(&sets, "unseen stretches");
    assert!(table.contains("| training seed 0 | 1.186e-4 | 668/680 (98 %) | 13989/16997 (82.3 %) | 3.500e-6 | 8/8 (100 %) | 454/6877 (6.6 %) |"), "{table}");
    assert!(table.contains("| training seed 1 | 2.000e-4 (by hand) | 600/680 (88 %) | 5000/16000 (31.2 %) |"), "{table}");
    assert!(table.contains("gamma catches (unseen stretches)"), "{table}");
}

#[test]
fn the_sensitivity_reads_each_variant_against_the_same_operators_unscaled() {
    let m = crate::fleet::Metrics::from_log(&crate::fleet::EventLog::default(), 240.0, 1, 10.0);
    let key = |method: &str, robots, variant: &str| (method.to_string(), robots, variant.to_string());
    // The study ran operators 0..4; the variants ran 0 and 2.
    let base: Cells<'_> = BTreeMap::from([(key("pato", 4, "base"), (0..4).map(|op| (op, &m)).collect()), (key("unassisted", 1, "base"), (0..4).map(|op| (op, &m)).collect())]);
    let scaled: Cells<'_> = BTreeMap::from([(key("pato", 4, "reset_seconds-x2"), vec![(0, &m), (2, &m)])]);
    let same = same_operators(&base, &scaled, "same");
    let ops = |k: &(String, usize, String)| same.get(k).map(|v| v.iter().map(|(op, _)| *op).collect::<Vec<_>>());
    assert_eq!(ops(&key("pato", 4, "same")), Some(vec![0, 2]));
    assert_eq!(ops(&key("unassisted", 1, "same")), Some(vec![0, 2]));
    assert_eq!(same.len(), 2, "only the base's cells, under the new key: {:?}", same.keys().collect::<Vec<_>>());
}
