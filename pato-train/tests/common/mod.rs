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

/// Makes sure each `(command, Debian package)` is installed, installing the missing packages
/// with apt-get (as root, or through `sudo -n`) and saying so in a line, so that the README's
/// bare `cargo test --workspace` sets up a fresh Debian machine as `.ci/run` does. Tests of one
/// binary run in threads and the installer runs one install at a time. Err: why
/// the packages could not be installed, with the command a person would run.
pub fn ensure_debian_packages(needs: &[(&str, &str)]) -> Result<(), String> {
    let present = |command: &str| Command::new("sh").args(["-c", &format!("command -v {command}")]).output().is_ok_and(|o| o.status.success());
    let mut missing: Vec<&str> = needs.iter().filter(|(command, _)| !present(command)).map(|&(_, package)| package).collect();
    missing.dedup();
    if missing.is_empty() {
        return Ok(());
    }
    pato_sim_bridge::system_packages::install_debian(&missing, "these tests need")
}

/// Copies the folder `from` to `to`, every file and subfolder.
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}
