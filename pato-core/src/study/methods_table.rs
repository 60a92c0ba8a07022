//! The report's side-by-side table of how each method decides to ask: its signals, thresholds,
//! the rule that chose them and the data they were chosen on, as `calibrate` and `train` wrote
//! them into the run folder. An ablation differs from PATO in one thing only; this table is
//! where a reader checks that.

use crate::assist::Thresholds;
use crate::assist::thrifty::ThriftyPreparation;
use crate::Error;
use crate::config::{ExperimentConfig, Method};

/// Every method the config's studies run.
fn methods(config: &ExperimentConfig) -> Vec<Method> {
    let s = &config.studies;
    let mut out: Vec<Method> = vec![];
    let lists = [s.user_study.as_ref().map(|u| u.methods.clone()), s.fleet_scaling.as_ref().map(|f| f.methods.clone()), s.ablations.as_ref().map(|a| a.methods.clone())];
    for m in lists.into_iter().flatten().flatten() {
        if !out.contains(&m) {
            out.push(m);
        }
    }
    out
}

fn gated(t: &Thresholds) -> [String; 3] {
    let d = &t.data;
    [
        format!("task uncertainty > omega {:.3e} ({}), policy uncertainty > gamma {:.3e} ({})", t.omega, t.omega_source, t.gamma, t.gamma_source),
        format!("{}", t.rule),
        format!("{} held-out D_pre and {} perturbed expert episodes, {} rollouts of its own ({}) policy ({} achieved a task), seed {}", d.held_out, d.perturbed, d.rollouts, d.rollout_policy, d.rollout_successes, d.seed),
    ]
}

/// The table as Markdown, or None when the config runs no assisted method; a damaged thresholds
/// file is an error.
pub fn markdown(config: &ExperimentConfig) -> Result<Option<String>, Error> {
    let mut rows = vec![];
    for m in methods(config) {
        let cells = match m {
            Method::Unassisted => continue,
            Method::Pato | Method::PatoFlat => match Thresholds::load_method_if_calibrated(config, m)? {
                Some(t) => gated(&t),
                None => ["– (not calibrated: run `pato-train calibrate`)".into(), String::new(), String::new()],
            },
            Method::PatoNoUncertainty => ["never asks (the operator overrides what it sees going wrong)".into(), "–".into(), "–".into()],
            Method::Thriftydagger => match ThriftyPreparation::load(config) {
                Ok(p) => {
                    let t = &config.thriftydagger;
                    [
                        format!(
                            "novelty (ensemble action variance) above its (1 - alpha) quantile (first {:.3e}), risk 1 - min(Q1, Q2) above its own (first {}); back to the robot when the action gap is under {:.4} and risk under its median-based threshold (first {})",
                            p.initial_novelty, t.initial_risk, p.switch_back_discrepancy, t.initial_handback_risk
                        ),
                        format!("target rate alpha {}, quantiles recomputed after every episode over the states seen so far (once more than {})", p.target_rate, t.min_states),
                        format!("Q on {} D_pre and {} rollout transitions ({} rollouts, {} achieved a task); first novelty threshold on {} held-out D_pre states", p.d_pre_transitions, p.rollout_transitions, p.rollouts, p.rollout_successes, p.held_out_states),
                    ]
                }
                Err(_) => ["– (not prepared: run `pato-train train`)".into(), String::new(), String::new()],
            },
        };
        rows.push(format!("| {m} | {} | {} | {} |", cells[0], cells[1], cells[2]));
    }
    if rows.is_empty() {
        return Ok(None);
    }
    Ok(Some(format!("| method | asks when | rule | calibration data |\n| --- | --- | --- | --- |\n{}\n", rows.join("\n"))))
}
