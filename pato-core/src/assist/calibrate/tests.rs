//! Calibration's rules, rates and plots on hand-made signals.

use super::*;

#[test]
fn gate_rates_count_decision_steps_and_false_asks_of_one_kind() {
    let step = |task_uncertainty: f32, policy_uncertainty: f32, decision_point: bool, unseen: bool| StepSignals { step: 0, task_uncertainty, policy_uncertainty, decision_point, unseen, subtask: None };
    let held_out = CalibrationTrajectory {
        name: "h".into(),
        kind: TrajectoryKind::HeldOut,
        success: true,
        // Asked at 1 of 2 decision steps; of 3 other steps, one ask for the task and one
        // for the state; the unseen step counts in neither.
        steps: vec![step(2.0, 0.0, true, false), step(0.5, 0.0, true, false), step(2.0, 0.0, false, false), step(0.0, 2.0, false, false), step(0.0, 0.0, false, false), step(0.0, 2.0, false, true)],
    };
    let rollout = CalibrationTrajectory { name: "r".into(), kind: TrajectoryKind::Rollout, success: true, steps: vec![step(2.0, 2.0, false, false)] };
    let gate = Gate { gamma: 1.0, omega: 1.0 };
    let r = GateRates::measure(&gate, &[held_out, rollout], TrajectoryKind::HeldOut);
    assert_eq!(r, GateRates { asked_at_decisions: 1, decisions: 2, asked_elsewhere: 2, elsewhere: 3, elsewhere_for_the_task: 1 });
    assert_eq!(r.to_string(), "asks at 1/2 decision-point steps (50 %) and at 2/3 other steps (66.7 %)");
}

#[test]
fn each_unseen_stretch_is_one_should_ask_value_its_highest() {
    let step = |i: usize, policy_uncertainty: f32, unseen: bool| StepSignals { step: i, task_uncertainty: 0.0, policy_uncertainty, decision_point: false, unseen, subtask: None };
    let perturbed = CalibrationTrajectory {
        name: "p".into(),
        kind: TrajectoryKind::Perturbed,
        success: true,
        steps: vec![step(0, 9.0, false), step(1, 2.0, true), step(2, 5.0, true), step(3, 1.0, false), step(4, 3.0, true)],
    };
    let held_out = CalibrationTrajectory { name: "h".into(), kind: TrajectoryKind::HeldOut, success: true, steps: vec![step(0, 1.0, false), step(1, 2.0, false)] };
    let both = [perturbed, held_out];
    let (_, (pos, neg)) = labelled_values(&both, true);
    assert_eq!(pos, vec![5.0, 3.0], "one value per stretch, the stretch's highest");
    assert_eq!(neg, vec![1.0, 2.0]);
    let (_, (pos, _)) = labelled_values(&both, false);
    assert_eq!(pos, vec![2.0, 5.0, 3.0], "every unseen step");
}

#[test]
fn separable_sets_get_the_geometric_midpoint_of_the_gap() {
    let c = max_margin(&[1e-2, 5e-2], &[1e-5, 1e-4]);
    assert!(c.separable);
    assert!((c.value - 1e-3).abs() < 1e-6, "{c}");
    assert_eq!((c.caught, c.false_asks), (2, 0));
}

#[test]
fn overlapping_sets_get_the_best_catch_minus_false_split() {
    let pos = [1.0, 2.0, 3.0, 0.05];
    let neg = [0.01, 0.02, 0.03, 1.5];
    let c = max_margin(&pos, &neg);
    assert!(!c.separable);
    // Best split catches 3 of 4 with 0 or 1 false asks.
    assert!(c.caught >= 3 && c.false_asks <= 1, "{c}");
}

#[test]
fn catch_rate_takes_the_highest_threshold_that_catches_enough() {
    // Positives 1..=10, negatives 0.5 and 4.5: catching 80 % means keeping 3..=10.
    let pos: Vec<f32> = (1..=10).map(|i| i as f32).collect();
    let c = catch_rate(&pos, &[0.5, 4.5], 0.8);
    assert_eq!((c.caught, c.false_asks), (8, 1), "{c}");
    assert!(c.value > 2.0 && c.value < 3.0, "{c}");
    // Catching 60 % (5..=10) drops the false ask at 4.5.
    let c = catch_rate(&pos, &[0.5, 4.5], 0.6);
    assert_eq!((c.caught, c.false_asks), (6, 0), "{c}");
    assert!(c.value > 4.5 && c.value < 5.0, "{c}");
    // Separable sets: the max-margin split, every positive caught.
    let c = catch_rate(&pos, &[0.5], 0.8);
    assert!(c.separable && c.caught == 10 && c.false_asks == 0, "{c}");
}

#[test]
fn the_ablations_are_calibrated_by_patos_rule() {
    let step = |i: usize, tu: f32, pu: f32, decision_point: bool, unseen: bool| StepSignals { step: i, task_uncertainty: tu, policy_uncertainty: pu, decision_point, unseen, subtask: None };
    // Hand-made trajectories; the flat policy's signals are on another scale.
    let trajectories = |scale: f32| {
        vec![
            CalibrationTrajectory { name: "h".into(), kind: TrajectoryKind::HeldOut, success: true, steps: (0..20).map(|i| step(i, scale * (i % 7) as f32, scale * (i % 5) as f32 * 0.1, i % 7 == 6, false)).collect() },
            CalibrationTrajectory { name: "p".into(), kind: TrajectoryKind::Perturbed, success: true, steps: (0..10).map(|i| step(i, 0.0, scale * (0.3 + i as f32 * 0.05), false, i > 3)).collect() },
            CalibrationTrajectory { name: "r".into(), kind: TrajectoryKind::Rollout, success: true, steps: (0..10).map(|i| step(i, scale * 0.5 * i as f32, scale * 0.02, i == 9, false)).collect() },
        ]
    };
    let (pato_data, flat_data) = (trajectories(1.0), trajectories(1e-3));
    for rule in [ThresholdRule::MaxMargin, ThresholdRule::TargetRate, ThresholdRule::CatchRate(0.8)] {
        let text = "name = \"t\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"d\"\nepisodes = 4\ntasks = [\"stack_left\"]\n";
        let mut config = ExperimentConfig::parse(text, std::path::Path::new("t.toml")).unwrap();
        config.gate.rule = rule;
        // A PATO override must not leak into the ablation's thresholds.
        config.gate.gamma = Some(123.0);
        let pato = choose_for(&config, Method::Pato, &pato_data).unwrap();
        let flat = choose_for(&config, Method::PatoFlat, &flat_data).unwrap();
        assert_eq!((pato.rule, flat.rule), (rule, rule));
        assert_eq!((pato.gamma, pato.gamma_source.as_str()), (123.0, "config"));
        assert_eq!((flat.gamma, flat.gamma_source.as_str()), (flat.calibrated_gamma.value, "calibrated"));
        // The same rule on signals scaled by 1e-3 picks thresholds scaled by about 1e-3.
        let ratio = flat.calibrated_omega.value / pato.calibrated_omega.value;
        assert!((ratio - 1e-3).abs() < 1e-4, "{rule}: omega {} vs {}", flat.calibrated_omega.value, pato.calibrated_omega.value);
        assert_eq!((flat.calibrated_omega.caught, flat.calibrated_omega.false_asks), (pato.calibrated_omega.caught, pato.calibrated_omega.false_asks), "{rule}");
        assert_eq!(pato.data.rollouts, flat.data.rollouts);
        assert_eq!((pato.data.held_out, pato.data.perturbed), (flat.data.held_out, flat.data.perturbed));
        assert_eq!((pato.data.rollout_policy.as_str(), flat.data.rollout_policy.as_str()), ("hierarchical", "flat"));
        // Without uncertainty there is no gate to calibrate.
        assert!(choose_for(&config, Method::PatoNoUncertainty, &pato_data).is_none());
    }
}

#[test]
fn target_rate_asks_at_that_rate() {
    let values: Vec<f32> = (1..=100).map(|i| i as f32).collect();
    let c = target_rate(&values[90..], &values[..90], 0.1);
    assert_eq!(c.caught + c.false_asks, 10, "{c}");
}
