//! How well the hierarchical policy does alone: autonomous rollouts with no operator and no gate
//! (the `pato_no_uncertainty` agent), counting which task each rollout achieved. The workers
//! step in lockstep, so their simulations run in parallel while the policy decides for all.
//! The policy draws its prior samples from one seeded stream in the order the robots decide, so
//! a result is reproducible for a given number of workers, not across numbers of workers.

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::Error;
use crate::agent::PatoNoUncertainty;
use crate::assistive_policy::AssistivePolicy;
use crate::bridge::PipelinedEnv;
use crate::data::ExpertPace;
use crate::stored::{FileKind, StoredFileError, read_json};
use crate::train::{RunError, RunFolder};

const EVALUATION_FILE: FileKind = FileKind { name: "policy evaluation", remedy: "delete it and run `pato-train evaluate <config>` to measure again" };

/// Evaluation scenes start here ([`crate::seeds::EVALUATION_SCENES`]).
pub const EVALUATION_SEED: u64 = crate::seeds::EVALUATION_SCENES;

/// Rollouts of `pato-train evaluate` and of the all-stages command, and the simulator workers
/// stepping them (one per core of a 2-core machine).
pub const EPISODES: usize = 50;
pub const WORKERS: usize = 2;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub episodes: usize,
    /// Episodes that achieved each task.
    pub achieved: BTreeMap<String, usize>,
    /// Episodes that ended (time limit or a failure) without achieving any task.
    pub failed: usize,
    /// Failed episodes by the subtask they ended in: where the policy gets stuck.
    pub failed_in: BTreeMap<String, usize>,
    /// The reset seeds of the failed episodes, to replay them.
    pub failed_seeds: Vec<u64>,
    /// Control steps per episode, averaged.
    pub mean_steps: f64,
    pub first_seed: u64,
    /// The trained models it measured (`models_fingerprint` of the run folder), so an
    /// evaluation of the same models is reused.
    #[serde(default)]
    pub models: Option<String>,
}

impl Evaluation {
    pub fn successes(&self) -> usize {
        self.achieved.values().sum()
    }

    pub fn success_rate(&self) -> f64 {
        self.successes() as f64 / self.episodes.max(1) as f64
    }

    /// Writes `evaluation.json` into the run folder (atomically).
    pub fn write(&self, run: &RunFolder) -> Result<PathBuf, RunError> {
        let path = run.evaluation_path();
        crate::files::write_bytes(&path, serde_json::to_string_pretty(self).expect("evaluation serialises").as_bytes())?;
        Ok(path)
    }

    /// The run folder's evaluation; `None` before `pato-train evaluate` has run, an error when
    /// the file is damaged.
    pub fn read(run: &RunFolder) -> Result<Option<Self>, StoredFileError> {
        read_json(&run.evaluation_path(), EVALUATION_FILE)
    }
}

/// The fingerprint of the run folder's trained models (its training manifest, which holds every
/// model's settings and data fingerprint); `None` before training.
pub fn models_fingerprint(run: &RunFolder) -> Result<Option<String>, StoredFileError> {
    let manifest = crate::stored::read_bytes(&run.manifest_path())?;
    Ok(manifest.map(|b| crate::train::fingerprint(&serde_json::json!(String::from_utf8_lossy(&b)))))
}

impl fmt::Display for Evaluation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let list = |m: &BTreeMap<String, usize>| if m.is_empty() { "none".to_string() } else { m.iter().map(|(t, n)| format!("{t} {n}")).collect::<Vec<_>>().join(", ") };
        write!(
            f,
            "{}/{} achieved a task ({:.0} %): {}; {} failed (ended in: {}); {:.0} steps per episode",
            self.successes(),
            self.episodes,
            100.0 * self.success_rate(),
            list(&self.achieved),
            self.failed,
            list(&self.failed_in),
            self.mean_steps
        )
    }
}

/// `episodes` autonomous rollouts from seeds `first_seed..`, spread over `workers`, each until
/// success, failure or the step cap of D_pre's `pace` (the policy moves as D_pre did).
/// `on_episode` is called once per finished episode (for a progress bar).
pub fn evaluate<W: PipelinedEnv>(policy: Arc<AssistivePolicy>, workers: &mut [W], episodes: usize, first_seed: u64, pace: ExpertPace, mut on_episode: impl FnMut(&Evaluation)) -> Result<Evaluation, Error> {
    let (steps, continuous) = (policy.action_repeat, crate::data::continuous_actions(&policy.spec));
    let mut agent = crate::agent::ActionRepeat::wrap(Box::new(PatoNoUncertainty::new(policy)), steps, continuous);
    let mut eval = Evaluation { episodes: 0, achieved: BTreeMap::new(), failed: 0, failed_in: BTreeMap::new(), failed_seeds: vec![], mean_steps: 0.0, first_seed, models: None };
    // Steps of the finished episodes, and of each worker's running one.
    let mut finished_steps = 0usize;
    let mut running_steps = vec![0usize; workers.len()];
    let mut next = 0usize;
    // The observation each worker's running episode is at, or None when it has nothing to do.
    let mut current: Vec<Option<Vec<f32>>> = vec![None; workers.len()];
    let mut seeds = vec![0u64; workers.len()];
    let start = |w: &mut W, next: &mut usize, seed: &mut u64| -> Result<Option<Vec<f32>>, Error> {
        if *next >= episodes {
            return Ok(None);
        }
        *seed = first_seed + *next as u64;
        w.send_reset(Some(*seed), None, false, None)?;
        *next += 1;
        Ok(Some(w.receive()?.observation))
    };
    for (i, w) in workers.iter_mut().enumerate() {
        current[i] = start(w, &mut next, &mut seeds[i])?;
        agent.restart(i);
    }
    while current.iter().any(Option::is_some) {
        let robots: Vec<(usize, &[f32])> = current.iter().enumerate().filter_map(|(i, o)| o.as_deref().map(|o| (i, o))).collect();
        let decisions = agent.decide(&robots);
        let active: Vec<usize> = robots.iter().map(|&(i, _)| i).collect();
        for (&i, d) in active.iter().zip(&decisions) {
            workers[i].send_step(d.action.as_deref().expect("the autonomous agent never asks"), None)?;
        }
        for &i in &active {
            let t = workers[i].receive()?;
            running_steps[i] += 1;
            if pace.ends_episode(&t) || t.achieved.is_some() {
                eval.episodes += 1;
                match t.achieved {
                    Some(task) => *eval.achieved.entry(task).or_default() += 1,
                    None => {
                        eval.failed += 1;
                        *eval.failed_in.entry(t.subtask.clone()).or_default() += 1;
                        eval.failed_seeds.push(seeds[i]);
                    }
                }
                finished_steps += std::mem::take(&mut running_steps[i]);
                eval.mean_steps = finished_steps as f64 / eval.episodes as f64;
                on_episode(&eval);
                agent.restart(i);
                current[i] = start(&mut workers[i], &mut next, &mut seeds[i])?;
            } else {
                current[i] = Some(t.observation);
            }
        }
    }
    Ok(eval)
}
