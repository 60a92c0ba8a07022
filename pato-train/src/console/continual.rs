//! `console --continual`: the assistant retrains in a background thread while the robots keep
//! collecting. Every `[continual] minutes` of the session that brought new demonstrations, the
//! thread writes the training set (D_pre's demonstrations and the session's so far), continues
//! the models in use on it, recalibrates the gate and hands the new models to the session,
//! where each robot takes them at its next episode, never in the middle of one
//! ([`Generations`]).

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use anyhow::{Context, Result};
use pato_core::agent::{Agent, Generations, ModelsLabel, NewModels};
use pato_core::config::{ContinualConfig, ExperimentConfig, Method};
use pato_core::data::Episode;
use pato_core::fleet::SessionHooks;
use pato_core::study::Retraining;

use crate::stages;

/// What the session tells the retraining thread.
enum Seen {
    /// The session's simulated time.
    Time(f64),
    /// A successful episode, as recorded.
    Demonstration(Box<Episode>),
}

pub struct Retrainer {
    to_thread: Sender<Seen>,
    /// The new models' channel, until the session's agent takes it.
    models: Mutex<Option<Receiver<NewModels>>>,
    thread: JoinHandle<()>,
    pub root: PathBuf,
}

impl Retrainer {
    /// Checks that the session can retrain (`[continual]`, PATO) and starts the thread; its
    /// rounds go beside the session folder `dir`, in `<dir>-continual/round-NN/`.
    pub fn start(config: &ExperimentConfig, dir: &Path) -> Result<Self> {
        let Some(c) = config.continual.clone() else {
            return Err(crate::exit_code::bad_input(format!("--continual: {} has no [continual] section: set its minutes (how often the assistant retrains) and what each retraining starts from (README, \"Continual PATO\")", config.source.display())));
        };
        if config.fleet.method != Method::Pato {
            return Err(crate::exit_code::bad_input(format!("--continual retrains PATO's assistant, so the session's method must be pato (--method pato), not {}", config.fleet.method)));
        }
        let name = dir.file_name().map_or_else(|| "console".into(), |n| n.to_string_lossy().into_owned());
        let root = (0..).map(|n| dir.with_file_name(if n == 0 { format!("{name}-continual") } else { format!("{name}-continual-{n}") })).find(|d| !d.exists()).expect("a free folder name");
        let retrainings = c.rounds.saturating_sub(1);
        println!(
            "console: --continual: every {} min of the session that brought demonstrations (at most {retrainings} times, [continual] rounds = {}), the assistant retrains in the background on D_pre plus them, {}; each robot takes the new models at its next episode; the rounds go to {}",
            c.minutes,
            c.rounds,
            match c.start {
                pato_core::config::RetrainStart::Previous => format!("continuing the models in use for {} steps each", c.warm_steps),
                pato_core::config::RetrainStart::Scratch => "from fresh weights".to_string(),
            },
            root.display()
        );
        let (to_thread, seen) = channel();
        let (new_models, models) = channel();
        let (config, at) = (config.clone(), root.clone());
        let thread = std::thread::Builder::new().name("retraining".into()).spawn(move || retrain_as_the_session_goes(&config, &c, &at, &seen, &new_models)).context("starting the retraining thread")?;
        Ok(Self { to_thread, models: Mutex::new(Some(models)), thread, root })
    }

    /// The session's hooks (its agent becomes generations of models, each demonstration goes
    /// to the thread) and what it calls at each tick.
    pub fn hooks(&self) -> (SessionHooks<'static>, Box<dyn FnMut(f64)>) {
        let models = self.models.lock().expect("not poisoned").take().expect("one session per retrainer");
        let (demonstrations, ticks) = (self.to_thread.clone(), self.to_thread.clone());
        let hooks = SessionHooks {
            agent: Box::new(move |first: Box<dyn Agent>| Box::new(Generations::new("D_pre", first, models)) as Box<dyn Agent>),
            on_episode: Box::new(move |e: &Episode| {
                if e.success {
                    // A closed channel is a thread that stopped on an error it printed.
                    let _ = demonstrations.send(Seen::Demonstration(Box::new(e.clone())));
                }
            }),
        };
        (hooks, Box::new(move |t| drop(ticks.send(Seen::Time(t)))))
    }

    /// After the session: a retraining in flight finishes (its models are kept for a look).
    pub fn finish(self) {
        drop(self.to_thread);
        if !self.thread.is_finished() {
            println!("console: waiting for the retraining in flight to finish ({})", self.root.display());
        }
        if self.thread.join().is_err() {
            eprintln!("console: the retraining thread panicked; the session's recording is not touched");
        }
    }
}

fn retrain_as_the_session_goes(config: &ExperimentConfig, c: &ContinualConfig, root: &Path, seen: &Receiver<Seen>, new_models: &Sender<NewModels>) {
    let device = stages::device(config.train.backend);
    let every = c.minutes * 60.0;
    let (mut previous, mut demonstrations, mut used) = (config.clone(), vec![], 0);
    let (mut round, mut due) = (1, every);
    while let Ok(s) = seen.recv() {
        let now = match s {
            Seen::Demonstration(e) => {
                demonstrations.push(*e);
                continue;
            }
            Seen::Time(t) => t,
        };
        if now < due || round >= c.rounds {
            continue;
        }
        due = now + every;
        if demonstrations.len() == used {
            println!("console: {:.1} min: no demonstration since the last retraining, so nothing new to learn from: the models in use stay", now / 60.0);
            continue;
        }
        println!("console: round {round}: retraining in the background on D_pre and the session's {} demonstrations; the robots keep collecting", demonstrations.len());
        match pato_core::study::retrain_session(config, &previous, &root.join(format!("round-{round:02}")), &demonstrations, &device) {
            Ok((next, Retraining::Retrained { train_seconds, calibrate_seconds, thresholds: t, calibrated_omega, calibrated_gamma, .. })) => {
                let beside = |v: f32, c: f32| if v == c { String::new() } else { format!(" (recalibrated {c:.3e})") };
                println!(
                    "console: round {round}: retrained in {train_seconds:.1} s and recalibrated in {calibrate_seconds:.1} s: omega {:.3e} [{}]{}, gamma {:.3e} [{}]{}; each robot takes these models at its next episode",
                    t.omega,
                    t.omega_source,
                    beside(t.omega, calibrated_omega),
                    t.gamma,
                    t.gamma_source,
                    beside(t.gamma, calibrated_gamma)
                );
                let (models, device) = (next.clone(), device.clone());
                let build = Box::new(move || pato_core::agent::build(Method::Pato, &models, &device).map(|(agent, _)| agent));
                if new_models.send(NewModels { label: ModelsLabel { label: format!("round {round}"), thresholds: Some((t.omega, t.gamma)) }, build }).is_err() {
                    return;
                }
                (previous, used, round) = (next, demonstrations.len(), round + 1);
            }
            Ok((_, Retraining::Skipped { reason } | Retraining::Failed { reason })) => println!("console: round {round}: no new models: {reason}"),
            Ok((_, Retraining::Last)) => {}
            Err(e) => eprintln!("console: round {round}: the retraining failed: {e}; the models in use stay, and what the session recorded is not touched"),
        }
    }
}
