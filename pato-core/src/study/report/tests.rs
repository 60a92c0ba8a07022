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
