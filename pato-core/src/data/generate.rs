//! Generating D_pre with the environment's scripted expert.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use pato_sim_bridge::{Env, ExpertQuery, Transition};

use super::{DatasetKind, DatasetWriter, Episode, Frame};
use crate::config::{DatasetConfig, ExperimentConfig};
use crate::{Error, progress};
use crate::seeds::{self, Stream};

/// What a `generate` run did, for the closing summary line.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateSummary {
    pub episodes: usize,
    /// Episodes written by this run (0 when a complete dataset was reused).
    pub new_episodes: usize,
    pub frames: usize,
    /// Per task: (task, episodes in the dataset, expert attempts this run, expert successes this run).
    pub per_task: Vec<(String, usize, usize, usize)>,
    pub seconds: f64,
    /// Simulator workers that recorded the new episodes.
    pub workers: usize,
    /// What recording the cameras cost, where D_pre records them.
    pub camera_cost: Option<super::RecordingCost>,
}

impl std::fmt::Display for GenerateSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.new_episodes == 0 {
            write!(f, "dataset complete: {} episodes, {} frames (reused)", self.episodes, self.frames)?;
        } else {
            let plural = if self.workers == 1 { "" } else { "s" };
            write!(f, "{} episodes ({} new), {} frames in {:.1} s on {} simulator worker{plural}", self.episodes, self.new_episodes, self.frames, self.seconds, self.workers)?;
        }
        for (task, episodes, attempts, successes) in &self.per_task {
            write!(f, "; {task}: {episodes} episodes")?;
            if *attempts > 0 {
                write!(f, ", expert success {successes}/{attempts}")?;
            }
        }
        Ok(())
    }
}

/// How the scripted expert drives when it records: its action noise, the fraction of its own
/// speed (scaling the continuous actions, as the simulated operator's `teleop_speed` does) and
/// the episode's step cap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertPace {
    pub noise: f32,
    pub speed: f32,
    pub max_steps: usize,
    /// No episode runs longer than a session's may (`[fleet] max_episode_steps`).
    pub session_cap: usize,
}

impl ExpertPace {
    /// The environment's own noise and step cap, at the expert's full speed.
    pub fn default_for(spec: &pato_sim_bridge::EnvSpec) -> Self {
        Self { noise: spec.default_expert_noise, speed: 1.0, max_steps: spec.max_episode_steps, session_cap: usize::MAX }
    }

    /// The pace D_pre is recorded at (`[dataset] expert_noise` and `expert_speed`).
    pub fn of_dataset(config: &ExperimentConfig, spec: &pato_sim_bridge::EnvSpec) -> Self {
        let ds = &config.dataset;
        Self { noise: ds.expert_noise.unwrap_or(spec.default_expert_noise), speed: ds.expert_speed, max_steps: spec.max_episode_steps, session_cap: config.fleet.max_episode_steps }
    }

    /// An episode's step cap at this pace: the environment's divided by the speed, so that a
    /// slowed expert (and a policy trained on its data) gets as much more time and the cap
    /// means the same distance of motion at every pace; never past the sessions' cap. The
    /// blocks' environment caps at the script's speed (120 steps, 546 at the operator's pace),
    /// the kitchen's at a human's (3600): divided by the pace alone, a kitchen rollout that
    /// stalled ran 25714 steps.
    pub fn step_cap(&self) -> usize {
        ((self.max_steps as f64 / f64::from(self.speed.min(1.0))).ceil() as usize).min(self.session_cap)
    }

    /// Whether `t` ends an episode at this pace: success, failure or [`Self::step_cap`]. The
    /// worker's own `done` includes the environment's cap, which a slowed episode outlives; at
    /// full speed the two agree.
    pub fn ends_episode(&self, t: &Transition) -> bool {
        t.success || t.failed || t.step >= self.step_cap()
    }
}

/// Records one expert episode from a reset with `seed`, until [`ExpertPace::ends_episode`].
pub fn record_expert_episode(env: &mut dyn Env, task: &str, seed: u64, pace: ExpertPace) -> Result<Episode, Error> {
    let limit = pace.step_cap() + 1;
    let continuous = super::continuous_actions(env.spec());
    // Each answer carries the expert's next action: one round trip per control step.
    let query = Some(ExpertQuery { task, noise: pace.noise });
    let mut state: Transition = env.reset_with(Some(seed), Some(task), false, query)?;
    let mut frames = Vec::with_capacity(limit);
    while frames.len() < limit {
        let mut action = state.expert_action.take().expect("the reset/step asked for the expert's action");
        for a in action.iter_mut().take(continuous) {
            *a *= pace.speed;
        }
        let next = env.step_with(&action, query)?;
        frames.push(Frame::step(&mut state, action, &next));
        state = next;
        if pace.ends_episode(&state) {
            break;
        }
    }
    Ok(Episode { task: task.to_string(), seed: Some(seed), success: state.success, frames })
}

/// Writes the config's D_pre, resuming an incomplete dataset and reusing a complete one
/// (`force` starts over). Failed expert episodes are discarded and retried with the next seed.
///
/// The `envs` (at least one) record episodes in turn, and the writer appends them in order, so an interrupted run leaves a prefix to resume
/// from. An episode depends on its own reset seeds only (the tasks reset the whole simulation
/// and the expert), so D_pre is the same for any number of workers.
pub fn generate_dataset<E: Env + Send>(config: &ExperimentConfig, envs: &mut [E], force: bool) -> Result<GenerateSummary, Error> {
    generate_dataset_with(config, envs, force, |_| Ok(()))
}

/// [`generate_dataset`], with `prepare` given the writer before the first episode (to record
/// cameras with it, say).
pub fn generate_dataset_with<E: Env + Send>(config: &ExperimentConfig, envs: &mut [E], force: bool, prepare: impl FnOnce(&mut DatasetWriter) -> Result<(), Error>) -> Result<GenerateSummary, Error> {
    if config.is_lab_dataset() {
        return Err(Error::GenerateLabDataset(config.dataset_dir()));
    }
    let start = Instant::now();
    let spec = envs.first().expect("D_pre is recorded by at least one simulator worker").spec().clone();
    config.check_tasks(&spec.tasks)?;
    let dir = config.dataset_dir();
    let mut writer = DatasetWriter::open(&dir, &spec, DatasetKind::Demonstrations, force)?;
    prepare(&mut writer)?;
    let ds = &config.dataset;
    let pace = ExpertPace::of_dataset(config, &spec);
    writer.ensure_recording(serde_json::json!({ "tasks": ds.tasks, "seed": ds.seed, "expert_noise": pace.noise, "expert_speed": pace.speed, "step_cap": pace.step_cap() }))?;
    let mut attempts = vec![0usize; ds.tasks.len()];
    let mut successes = vec![0usize; ds.tasks.len()];
    let existing = writer.episodes().len();

    let bar = progress::stage_bar(ds.episodes as u64, "episodes", "generate");
    bar.set_position(existing.min(ds.episodes) as u64);
    let stop = AtomicBool::new(false);
    let (sender, recorded) = std::sync::mpsc::channel::<(usize, Result<(Episode, usize), Error>)>();
    let workers = envs.len();
    std::thread::scope(|scope| {
        // Worker w records episodes w, w + workers, ...: which worker recorded an episode is
        // fixed too, for reading a worker's log.
        for (w, env) in envs.iter_mut().enumerate() {
            let (sender, stop) = (sender.clone(), &stop);
            scope.spawn(move || {
                for i in (existing + w..ds.episodes).step_by(workers) {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let outcome = record_dataset_episode(env, ds, i, pace);
                    let failed = outcome.is_err();
                    if sender.send((i, outcome)).is_err() || failed {
                        break;
                    }
                }
            });
        }
        drop(sender);
        // In episode order: an episode waits here until those before it are written.
        let mut ready = BTreeMap::new();
        let mut write_in_order = || -> Result<(), Error> {
            let mut due = existing;
            for (i, outcome) in recorded.iter() {
                ready.insert(i, outcome);
                while let Some(outcome) = ready.remove(&due) {
                    let (episode, tries) = outcome?;
                    let t = due % ds.tasks.len();
                    attempts[t] += tries;
                    successes[t] += 1;
                    writer.append(&episode)?;
                    bar.set_message(format!("{}, {} frames", episode.task, episode.len()));
                    bar.inc(1);
                    due += 1;
                }
            }
            Ok(())
        };
        let written = write_in_order();
        // The workers finish the episode they are recording and stop.
        stop.store(true, Ordering::Relaxed);
        written
    })?;
    bar.finish_and_clear();

    let metas = writer.episodes();
    let per_task = ds
        .tasks
        .iter()
        .enumerate()
        .map(|(t, task)| (task.clone(), metas.iter().filter(|m| &m.task == task).count(), attempts[t], successes[t]))
        .collect();
    Ok(GenerateSummary {
        episodes: metas.len(),
        new_episodes: metas.len() - existing.min(metas.len()),
        frames: metas.last().map_or(0, |m| m.to_index),
        per_task,
        seconds: start.elapsed().as_secs_f64(),
        workers: envs.len(),
        camera_cost: writer.camera_cost(),
    })
}

/// D_pre's episode `i`: the expert on its task from the episode's reset seeds, attempt after
/// attempt until one succeeds, with the number of attempts it took.
fn record_dataset_episode(env: &mut dyn Env, ds: &DatasetConfig, i: usize, pace: ExpertPace) -> Result<(Episode, usize), Error> {
    let task = &ds.tasks[i % ds.tasks.len()];
    for attempt in 0..ds.max_attempts {
        let seed = seeds::derive(Stream::DatasetScene { dataset_seed: ds.seed, episode: i, attempt });
        let episode = record_expert_episode(env, task, seed, pace)
            .map_err(|e| Error::InEpisode { episode: format!("dataset episode {i} (task `{task}`, attempt {attempt}, reset seed {seed})"), source: Box::new(e) })?;
        if episode.success {
            return Ok((episode, attempt as usize + 1));
        }
    }
    Err(Error::ExpertFailed { task: task.clone(), episode: i, attempts: ds.max_attempts })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge::spawn_fleet;

    #[test]
    fn a_slowed_expert_gets_as_much_more_time_and_still_succeeds() {
        let mut env = spawn_fleet("blocks", 0, 1).unwrap().remove(0);
        let full = ExpertPace::default_for(env.spec());
        assert_eq!(full.step_cap(), full.max_steps, "at the script's speed the environment's cap");
        let slow = ExpertPace { speed: 0.25, ..full };
        assert_eq!(slow.step_cap(), 4 * full.max_steps);
        assert_eq!(ExpertPace { session_cap: 300, ..slow }.step_cap(), 300, "never past the sessions' cap");
        let (fast, paced) = (record_expert_episode(&mut env, "stack_left", 3, full).unwrap(), record_expert_episode(&mut env, "stack_left", 3, slow).unwrap());
        assert!(fast.success && paced.success, "both stack: {} and {} steps", fast.len(), paced.len());
        // Measured: 34 and 131 steps (reset seed 3): a quarter of the speed takes about four times as
        // long, past the environment's cap of 120.
        assert!(paced.len() > full.max_steps && paced.len() > 3 * fast.len(), "{} steps at a quarter of the speed, {} at full speed", paced.len(), fast.len());
    }

    #[test]
    fn d_pre_is_the_same_recorded_by_one_worker_or_two() {
        let dir = tempfile::tempdir().unwrap();
        let text = "name = \"generate\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 6\ntasks = [\"stack_left\", \"stack_right\"]\n";
        let path = dir.path().join("generate.toml");
        std::fs::write(&path, text).unwrap();
        let config = ExperimentConfig::load(&path).unwrap();
        let record = |workers: usize| {
            let mut envs = spawn_fleet("blocks", 0, workers).unwrap();
            let summary = generate_dataset(&config, &mut envs, true).unwrap();
            assert_eq!(summary.new_episodes, 6);
            (super::super::Dataset::open(&config.dataset_dir()).unwrap().load_episodes().unwrap(), summary.per_task)
        };
        let (one, two) = (record(1), record(2));
        assert_eq!(one.0.iter().map(|e| e.task.as_str()).collect::<Vec<_>>(), ["stack_left", "stack_right"].repeat(3));
        assert!(one == two, "two workers recorded other episodes or counts: {:?} against {:?}", two.1, one.1);
    }
}
