//! `pato-train`: the command line over pato-core. Each stage reads and writes files, so each can
//! run alone; given just a config, every stage that exists runs in order.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

mod bench;
mod cluster;
mod console;
mod exit_code;
mod footprint;
mod interrupt;
mod stages;

#[derive(Parser)]
#[command(name = "pato-train", version, about = "PATO: assisted teleoperation with a learned assistive policy")]
#[command(args_conflicts_with_subcommands = true, arg_required_else_help = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Run every stage of this experiment config in order (generate, train, calibrate, and the
    /// studies with their reports when the config has a [studies] section).
    config: Option<PathBuf>,
    /// With a config alone: write the reports although the code has uncommitted changes.
    #[arg(long)]
    allow_dirty: bool,
    /// With a config alone: calibrate although the stored calibration is of the same inputs.
    #[arg(long)]
    recalibrate: bool,
    /// With a config alone: instead of running, write every stage as Slurm job arrays into DIR
    /// (generate, train, calibrate and evaluate, the studies, the report), each phase after the
    /// one before, a failed task retried once.
    #[arg(long, value_name = "DIR")]
    emit_slurm: Option<PathBuf>,
    /// With --emit-slurm: the pato-train binary the tasks run (default: this one), e.g. one on
    /// a shared file system.
    #[arg(long, requires = "emit_slurm")]
    binary: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Generate the pre-training dataset D_pre with the scripted expert.
    Generate {
        config: PathBuf,
        /// Delete an existing dataset and generate it again.
        #[arg(long)]
        force: bool,
    },
    /// Train the subgoal CVAE, skill ensemble, flat ensemble and Q-function into the run folder.
    Train {
        config: PathBuf,
        /// Train again even where the checkpoint matches the config.
        #[arg(long)]
        retrain: bool,
        /// Only this model set (0: the config's own; then its other training seeds, then its
        /// study variants), as a Slurm task runs it.
        #[arg(long, value_name = "N")]
        model_set: Option<usize>,
    },
    /// Compute both uncertainty signals along labelled trajectories, choose gamma and omega, plot
    /// them; reused when the models, dataset, settings and simulator are those of the last run.
    /// Thresholds a person set (edited in thresholds.toml, or saved on the tune page) stay in
    /// effect, the new calibrated values printed beside them.
    Calibrate {
        config: PathBuf,
        /// Calibrate although the stored calibration is of the same inputs.
        #[arg(long)]
        recalibrate: bool,
        /// Put the calibrated thresholds back in effect (PATO's and the flat ablation's),
        /// over values set by hand; the files before go to thresholds.history/.
        #[arg(long)]
        use_calibrated: bool,
        /// Only this model set (0: the config's own; then its other training seeds, then its
        /// study variants), as a Slurm task runs it.
        #[arg(long, value_name = "N")]
        model_set: Option<usize>,
    },
    /// Roll the trained hierarchical policy out alone (no operator, no gate) and count the tasks
    /// it achieves; writes evaluation.json into the run folder (reused when it is of the same
    /// models and episodes).
    Evaluate {
        config: PathBuf,
        /// Episodes, from evaluation seeds no dataset or study uses.
        #[arg(long, default_value_t = pato_core::evaluate::EPISODES)]
        episodes: usize,
        /// Simulator workers stepping in parallel.
        #[arg(long, default_value_t = pato_core::evaluate::WORKERS)]
        workers: usize,
        /// Only this model set (0: the config's own; then its other training seeds, then its
        /// study variants), as a Slurm task runs it.
        #[arg(long, value_name = "N")]
        model_set: Option<usize>,
    },
    /// Run one assisted-collection session with the simulated operator and write its dataset,
    /// event log and metrics.
    Collect {
        config: PathBuf,
        #[command(flatten)]
        session: stages::SessionFlags,
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Operate the session's robots yourself from a browser: starts the robots and a web
    /// console on 127.0.0.1 and prints its address; records what `collect` records.
    /// The page's End button ends a session before its minutes.
    Console {
        config: PathBuf,
        #[command(flatten)]
        session: stages::SessionFlags,
        /// Port to serve on (0: any free port).
        #[arg(long, default_value_t = 8080)]
        port: u16,
        /// Address to serve on; anything but loopback lets other machines drive the robots.
        #[arg(long, default_value = "127.0.0.1")]
        bind: std::net::IpAddr,
        /// The share of the action bound a full stick or a held key moves per step.
        #[arg(long, default_value_t = 0.5)]
        teleop_scale: f32,
        /// Instead of a session, the calibration page: drag the two thresholds over the stored
        /// calibration signals and save them (`--method pato_flat` for the ablation's).
        #[arg(long)]
        tune: bool,
        /// Retrain the assistant in the background while the robots collect ([continual]): every
        /// `[continual] minutes` of the session, on D_pre plus the session's demonstrations so
        /// far; each robot takes the new models at its next episode. The page shows which
        /// models each robot runs.
        #[arg(long)]
        continual: bool,
    },
    /// Collect in rounds ([continual]): after each round's session the assistant retrains on
    /// D_pre plus every demonstration collected so far, and the gate recalibrates, for the next
    /// round. One folder per round; a rerun resumes where it stopped.
    Continual {
        config: PathBuf,
        /// Another continual collection's config (e.g. the same with `[continual] retrain =
        /// false`) whose rounds the report puts beside this one's; repeatable. Its rounds are
        /// read, never run.
        #[arg(long = "compare", value_name = "CONFIG")]
        compare: Vec<PathBuf>,
        /// With --compare: the collection each other is tested against (the file name of its
        /// config without `.toml`; default: the first --compare).
        #[arg(long, value_name = "LABEL", requires = "compare")]
        against: Option<String>,
    },
    /// Run the config's studies: every job without an up-to-date result file, in parallel;
    /// an interrupted sweep resumes where it stopped.
    Sweep {
        config: PathBuf,
        /// Run only these jobs (ids as in the Slurm job lists); repeatable.
        #[arg(long = "job")]
        jobs: Vec<String>,
        /// Write a Slurm array script and job lists into DIR instead of running.
        #[arg(long, value_name = "DIR")]
        emit_slurm: Option<PathBuf>,
        /// The pato-train binary the Slurm tasks run (default: this one), e.g. one on a shared
        /// file system.
        #[arg(long, requires = "emit_slurm")]
        binary: Option<PathBuf>,
    },
    /// Merge the studies' result files into reports/<experiment>/ (tables, plots, summary.json).
    Report {
        config: PathBuf,
        /// Folders to read result files from (default: the config's results folder); repeatable.
        #[arg(long = "results", value_name = "DIR")]
        results: Vec<PathBuf>,
        /// Write the reports although the code has uncommitted changes (reports that will not
        /// be committed); otherwise they are refused, so committed reports name a commit.
        #[arg(long)]
        allow_dirty: bool,
    },
    /// What a Slurm export's tasks have done, phase by phase, from the files they record.
    Status {
        config: PathBuf,
        /// The export's folder (default: the config's last export).
        #[arg(long, value_name = "DIR")]
        slurm: Option<PathBuf>,
    },
    /// Print a session's event log (`events.parquet` in a collect folder, or the journal a
    /// killed session left in its `.partial` folder), optionally one robot's.
    Events {
        dir: PathBuf,
        #[arg(long)]
        robot: Option<usize>,
    },
    /// Write a dataset recorded before the robot's state was stored apart from the scene's in
    /// the new layout (`observation.state` and `observation.environment_state`), to a new
    /// folder; the original is only read.
    Migrate {
        dataset: PathBuf,
        /// Where to write it (default: beside it, `<name>-split`).
        #[arg(long, value_name = "DIR")]
        to: Option<PathBuf>,
        /// How many leading observation values are the robot's own (default: what the
        /// environment's simulator says now, for a built-in environment).
        #[arg(long, value_name = "N")]
        robot_state_size: Option<usize>,
    },
    /// Benchmarks that print rates and ratios against a reference measured in the same run.
    Bench {
        #[command(subcommand)]
        which: bench::Bench,
    },
}

/// A training step frees and reallocates the same multi-megabyte buffers (gradients, saved
/// activations) every step. By default glibc hands blocks that large back to the kernel, and the
/// next step pays a page fault per 4 KiB touching them again (a sixth of a skill-ensemble step
/// in a profile); kept in the heap they cost no more than the peak working set.
fn keep_freed_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

fn main() -> std::process::ExitCode {
    keep_freed_buffers();
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // As a `Result` returned from main prints it, with the exit status of its kind.
            eprintln!("Error: {e:?}");
            std::process::ExitCode::from(exit_code::Failure::of(&e).code())
        }
    }
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    // Resuming is the same command without the flags that start over.
    let command: Vec<String> = std::iter::once("pato-train".to_string()).chain(std::env::args().skip(1).filter(|a| a != "--force" && a != "--retrain" && a != "--recalibrate")).collect();
    interrupt::install(&command.join(" "));
    match (cli.command, cli.config) {
        (Some(Command::Generate { config, force }), _) => stages::generate(&config, force).map(|_| ()),
        (Some(Command::Train { config, retrain, model_set }), _) => stages::train(&config, retrain, model_set),
        (Some(Command::Calibrate { config, recalibrate, use_calibrated, model_set }), _) => stages::calibrate(&config, stages::CalibrateOptions { recalibrate, use_calibrated }, model_set),
        (Some(Command::Evaluate { config, episodes, workers, model_set }), _) => stages::evaluate(&config, episodes, workers, model_set).map(|_| ()),
        (Some(Command::Collect { config, session, seed }), _) => stages::collect(&config, stages::SessionOverrides { session, seed }).map(|_| ()),
        (Some(Command::Console { config, session, port, bind, tune: true, .. }), _) => console::tune::run(&console::tune::TuneArgs { config, method: session.method, port, bind }),
        (Some(Command::Console { config, session, port, bind, teleop_scale, tune: false, continual }), _) => console::run(&console::ConsoleArgs { config, session, port, bind, teleop_scale, continual }).map(|_| ()),
        (Some(Command::Continual { config, compare, against }), _) => stages::continual(&config, &compare, against.as_deref()),
        (Some(Command::Sweep { config, jobs, emit_slurm, binary }), _) => stages::sweep(&config, &jobs, emit_slurm.as_deref(), binary.as_deref()),
        (Some(Command::Report { config, results, allow_dirty }), _) => stages::report(&config, &results, allow_dirty),
        (Some(Command::Events { dir, robot }), _) => stages::events(&dir, robot),
        (Some(Command::Status { config, slurm }), _) => cluster::status(&config, slurm.as_deref()),
        (Some(Command::Migrate { dataset, to, robot_state_size }), _) => stages::migrate(&dataset, to.as_deref(), robot_state_size),
        (Some(Command::Bench { which }), _) => bench::run(which),
        (None, Some(config)) if cli.emit_slurm.is_some() => cluster::export_experiment(&config, cli.emit_slurm.as_deref().expect("checked"), cli.binary.as_deref(), cli.allow_dirty),
        (None, Some(config)) => stages::run_all(&config, cli.allow_dirty, stages::CalibrateOptions { recalibrate: cli.recalibrate, use_calibrated: false }),
        (None, None) => unreachable!("clap requires a config or a subcommand"),
    }
    .context("pato-train failed")
}
