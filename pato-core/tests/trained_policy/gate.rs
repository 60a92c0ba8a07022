//! The gate and its calibration, on the trained run of `main.rs`.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use pato_core::assist::{CalibrationTrajectory, TrajectoryKind};
use pato_sim_bridge::{Worker, WorkerOptions};

use super::{held_out_episodes, policy, trained};


/// Calibration once per test binary (it is deterministic, see the test below).
pub fn calibrated() -> &'static (pato_core::assist::Thresholds, Vec<CalibrationTrajectory>, Vec<PathBuf>) {
    static CAL: OnceLock<(pato_core::assist::Thresholds, Vec<CalibrationTrajectory>, Vec<PathBuf>)> = OnceLock::new();
    CAL.get_or_init(|| {
        let mut env = Worker::spawn(&WorkerOptions::new("blocks", 3)).unwrap();
        let policy = Arc::new(policy());
        let mut actor = pato_core::agent::autonomous_actor(&policy);
        let c = pato_core::assist::calibrate(trained(), &policy, &mut env, &mut actor, &burn::prelude::Device::flex()).unwrap();
        (c.pato, c.trajectories, c.plots)
    })
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn task_uncertainty_peaks_at_the_decision_point() {
    let (_, trajectories, _) = calibrated();
    let held_out: Vec<_> = trajectories.iter().filter(|t| t.kind == TrajectoryKind::HeldOut).collect();
    assert!(held_out.len() >= 4, "{} held-out trajectories", held_out.len());
    let ratios: Vec<f32> = held_out
        .iter()
        .map(|t| {
            let at: Vec<f32> = t.steps.iter().filter(|s| s.decision_point).map(|s| s.task_uncertainty).collect();
            let other: Vec<f32> = t.steps.iter().filter(|s| !s.decision_point).map(|s| s.task_uncertainty).collect();
            median(at) / median(other)
        })
        .collect();
    println!("MEASURED task uncertainty ratio: min {:.1} over {} trajectories ({ratios:?})", ratios.iter().copied().fold(f32::INFINITY, f32::min), ratios.len());
    // Measured over fixture seeds 0, 1, 2 (PATO_FIXTURE_SEED): the median ratio 16.7, 12.9, 15.1
    // (mean 14.9, SD 1.9); the least 3.6, 6.7, 9.0 (mean 6.4, SD 2.7). A bound of 3 on every
    // trajectory sat near the least; these are more than 2 SD below.
    let mut sorted = ratios.clone();
    sorted.sort_by(f32::total_cmp);
    assert!(sorted[sorted.len() / 2] >= 8.0, "task uncertainty at the decision point over elsewhere, median {:.1}: {ratios:?}", sorted[sorted.len() / 2]);
    for (t, ratio) in held_out.iter().zip(&ratios) {
        assert!(*ratio > 1.0, "{}: task uncertainty at the decision point is not above elsewhere ({ratio:.2}x)", t.name);
    }
}

#[test]
fn calibrated_thresholds_ask_at_decision_points_and_rarely_elsewhere() {
    let (th, trajectories, plots) = calibrated();
    let rates = pato_core::assist::GateRates::measure(&th.gate(), trajectories, TrajectoryKind::HeldOut);
    println!("gamma {}\nomega {}", th.calibrated_gamma, th.calibrated_omega);
    println!("whole gate on held-out episodes: {rates}");
    println!("MEASURED gate: asked at {} of {} decisions, {} of {} elsewhere", rates.asked_at_decisions, rates.decisions, rates.asked_elsewhere, rates.elsewhere);
    assert!(rates.decisions > 0 && rates.elsewhere > 0, "{rates}");
    // Measured over fixture seeds 0, 1, 2 (PATO_FIXTURE_SEED): asked at 43/52, 54/56, 49/54
    // decisions (mean 89.9 %, SD 6.9) and at 15/160, 25/160, 23/163 other steps (mean 13.0 %,
    // SD 3.2, binomial SE 2.7). The bounds are 2 SD clear: 75 % and 20 %. (The earlier 10 %
    // false-ask bound failed on seeds 1 and 2.)
    assert!(rates.asked_at_decisions * 100 >= 75 * rates.decisions, "{rates}");
    assert!(rates.asked_elsewhere * 100 <= 20 * rates.elsewhere, "{rates}, {} of them for the task", rates.elsewhere_for_the_task);
    // One readable plot per trajectory, and the threshold sweep beside them.
    assert_eq!(plots.len(), trajectories.len());
    let sweep = std::fs::read(pato_core::assist::threshold_sweep_path(trained())).unwrap();
    assert!(sweep.starts_with(b"\x89PNG") && sweep.len() > 20_000);
    for p in plots {
        let bytes = std::fs::read(p).unwrap();
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000, "{} looks empty", p.display());
    }
}

#[test]
fn policy_uncertainty_is_higher_off_the_training_distribution() {
    let policy = policy();
    let (spec, episodes) = held_out_episodes();
    let pos = spec.slice("block_middle_pos").unwrap().start;
    let quat = spec.slice("block_middle_quat").unwrap().start;
    // Pairs: a held-out state, and the same state with the middle block where D_pre never has
    // it (turned 30 degrees and moved 9 cm in y); the gripper and the other blocks stay put.
    let (mut higher, mut pairs) = (0, 0);
    for frame in episodes.iter().flat_map(|e| e.frames.iter()) {
        let mut off = frame.observation.clone();
        (off[quat], off[quat + 3]) = (0.966, 0.259);
        off[pos + 1] += 0.09;
        let seen = policy.signals(&frame.observation, 64).policy_uncertainty;
        let unseen = policy.signals(&off, 64).policy_uncertainty;
        higher += (unseen > seen) as usize;
        pairs += 1;
    }
    println!("MEASURED perturbed states: higher in {higher} of {pairs} pairs");
    // Measured over fixture seeds 0, 1, 2: 212/212, 215/216, 217/217.
    assert!(higher * 100 >= 90 * pairs, "perturbed higher in {higher} of {pairs} pairs");

    // Whole perturbed episodes (the scene moved consistently) are harder: the policy partly
    // generalises to them. Pairs of steps at the same position in the lists.
    let (_, trajectories, _) = calibrated();
    let seen: Vec<f32> = trajectories.iter().filter(|t| t.kind == TrajectoryKind::HeldOut).flat_map(|t| t.steps.iter().map(|s| s.policy_uncertainty)).collect();
    let unseen: Vec<f32> = trajectories.iter().filter(|t| t.kind == TrajectoryKind::Perturbed).flat_map(|t| t.steps.iter().map(|s| s.policy_uncertainty)).collect();
    let n = unseen.len().min(seen.len());
    let higher = (0..n).filter(|&i| unseen[i] > seen[i]).count();
    println!("MEASURED perturbed episodes: higher in {higher} of {n} step pairs");
    // Measured over fixture seeds 0, 1, 2: 146/155, 123/137, 160/164 (mean 93.9 %, SD 3.9).
    assert!(higher * 100 >= 65 * n, "perturbed episodes higher in {higher} of {n} pairs");
}

#[test]
fn calibration_is_deterministic_and_config_thresholds_win() {
    let (first, trajectories, _) = calibrated();
    let mut env = Worker::spawn(&WorkerOptions::new("blocks", 3)).unwrap();
    let policy = Arc::new(policy());
    let mut actor = pato_core::agent::autonomous_actor(&policy);
    let again = pato_core::assist::calibrate::collect(trained(), &policy, &mut env, &mut actor).unwrap();
    assert_eq!(&again, trajectories, "same seed, same signals");

    let mut config = trained().clone();
    config.gate.omega = Some(0.5);
    let th = pato_core::assist::calibrate::choose(&config, &again);
    assert_eq!((th.omega, th.omega_source.as_str()), (0.5, "config"));
    assert_eq!(th.calibrated_omega, first.calibrated_omega);
    assert_eq!((th.gamma, th.gamma_source.as_str()), (first.gamma, "calibrated"));
}

#[test]
fn with_hysteresis_a_held_robot_takes_control_back_only_below_the_lower_thresholds() {
    use pato_core::agent::Agent;
    let policy = Arc::new(policy());
    let episode = &held_out_episodes().1[0];
    let observation = &episode.frames[0].observation;
    // The same subgoal draws for every signal computed below.
    policy.reseed(0);
    let signals = policy.signals(observation, 64);
    // Thresholds 1.5 times this state's signals: it would not ask here, so a hand-back at the
    // thresholds is taken; below half of them (0.75 times its signals), declined.
    let gate = pato_core::assist::Gate { gamma: 1.5 * signals.policy_uncertainty, omega: 1.5 * signals.task_uncertainty };
    let plain = || pato_core::agent::Pato::new(Arc::clone(&policy), gate, 64, pato_core::assist::SignalSchedule::EverySkill);
    for (mut agent, takes_back) in [(plain(), true), (plain().with_hysteresis(0.5), false), (plain().with_hysteresis(0.9), true)] {
        policy.reseed(0);
        let check = agent.check_handbacks(&[(0, observation)]).swap_remove(0).unwrap();
        assert_eq!(check.accepted, takes_back, "signals {signals:?}, thresholds {gate:?}");
        policy.reseed(0);
        assert_eq!(agent.resume(0, observation), takes_back, "resume agrees with the check");
    }
}

#[test]
fn auto_tuned_thresholds_hold_the_rates_the_calibrated_gate_asks_at_on_the_policys_own_rollouts() {
    let (thresholds, trajectories, _) = calibrated();
    let tune = pato_core::assist::AutoTune::from_calibration(thresholds.gate(), trajectories).unwrap();
    // The calibrated gate asks at some of the rollouts' steps but far from all.
    println!("auto-tune rates on the rollouts: gamma {:.3}, omega {:.3}", tune.gamma_rate, tune.omega_rate);
    assert!(tune.omega_rate > 0.0 && tune.omega_rate < 0.5, "{tune:?}");
    assert!(tune.gamma_rate < 0.5, "{tune:?}");
}
