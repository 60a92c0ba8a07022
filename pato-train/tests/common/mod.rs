//! What the binary's end-to-end tests share: running it, and the tiny experiment they train.
// Each test crate uses its own part of this.
#![allow(dead_code)]

use std::process::{Command, Output};

pub fn pato_train(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pato-train")).args(args).output().expect("pato-train runs")
}

/// What the binary printed, both streams.
pub fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// A blocks experiment named `name` with training budgets small enough for a test of the
/// stages' plumbing (model quality is tested in pato-core). Everything it writes stays beside
/// the config: D_pre in `data/`, the run in `run/`, reports in `reports/`. `train` adds keys to
/// `[train]`; `rest` follows it (further sections, such as `TINY_GATE`).
pub fn tiny_config(name: &str, train: &str, rest: &str) -> String {
    format!(
        "name = \"{name}\"\nreports_dir = \"reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"data\"\nepisodes = 4\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [model.subgoal]\nsteps = 20\n[model.skill]\nsteps = 10\n[model.flat]\nsteps = 10\n[model.q]\nsteps = 10\n\
        [train]\nrun_dir = \"run\"\neval_every = 5\nvalidation_fraction = 0.25\n{train}{rest}"
    )
}

/// The gate's calibration on a tiny experiment: few subgoals and trajectories.
pub const TINY_GATE: &str = "[gate]\nsubgoal_samples = 64\nheld_out_episodes = 2\nperturbed_episodes = 1\nrollout_episodes = 1\n";
