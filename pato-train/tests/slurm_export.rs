//! The Slurm export run the way a lab submits it: from another folder than the one it was
//! written in, with every task started in a folder of Slurm's choosing. A stand-in `sbatch` on
//! PATH runs each array task at once, as Slurm would start it: in the script's `--chdir` (or, if
//! it names none, the folder Slurm happened to start in, here `/`), with `SLURM_ARRAY_TASK_ID`
//! set. The real one-node cluster is the Slurm issue's test; this one checks the paths.

use std::path::Path;
use std::process::Command;

mod common;
use common::{pato_train, text};

/// Unassisted sessions (no models needed), four jobs in one phase.
fn sweep_config(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("experiments/sweep.toml");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let text = "name = \"sweep\"\nreports_dir = \"../reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"../data\"\nepisodes = 2\ntasks = [\"stack_left\", \"stack_right\"]\n\
        [train]\nrun_dir = \"../run\"\n[fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"../results\"\nparallel = 1\n\
        [studies.fleet_scaling]\noperators = 2\nrobots = [1, 2]\nmethods = [\"unassisted\"]\nminutes = 0.5\n";
    std::fs::write(&path, text).unwrap();
    path
}

/// `sbatch --parsable [--dependency=...] --array=1-N SCRIPT LIST`, run at once.
const STAND_IN_SBATCH: &str = r#"#!/bin/sh
set -e
for a in "$@"; do
  case "$a" in
    --array=1-*) n="${a#--array=1-}" ;;
    --*) ;;
    *) if [ -z "$script" ]; then script="$a"; else list="$a"; fi ;;
  esac
done
dir=$(sed -n 's/^#SBATCH --chdir=//p' "$script")
cd "${dir:-/}"
i=1
while [ "$i" -le "$n" ]; do
  SLURM_ARRAY_TASK_ID=$i sh "$script" "$list" > "$STAND_IN_LOG.$i" 2>&1 || { cat "$STAND_IN_LOG.$i" >&2; exit 1; }
  i=$((i + 1))
done
echo 4242
"#;

#[test]
fn the_exported_arrays_run_from_another_folder_and_their_results_merge() {
    let project = tempfile::tempdir().unwrap();
    let config = sweep_config(project.path());
    let export = project.path().join("slurm");
    // Written from the project's folder with a relative config path, as the README shows.
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).current_dir(project.path()).args(["sweep", "experiments/sweep.toml", "--emit-slurm", "slurm"]).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains(&format!("tasks run {}", env!("CARGO_BIN_EXE_pato-train"))), "{}", text(&out));

    let bin = tempfile::tempdir().unwrap();
    let sbatch = bin.path().join("sbatch");
    std::fs::write(&sbatch, STAND_IN_SBATCH).unwrap();
    std::fs::set_permissions(&sbatch, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    let path = format!("{}:{}", bin.path().display(), std::env::var("PATH").unwrap_or_default());
    let submit = Command::new("sh").arg(export.join("submit.sh")).current_dir(elsewhere.path()).env("PATH", path).env("STAND_IN_LOG", elsewhere.path().join("task")).output().unwrap();
    assert!(submit.status.success(), "submit.sh from another folder: {}", text(&submit));
    assert!(text(&submit).contains("phase 1: 4 jobs, array 4242"), "{}", text(&submit));

    let out = pato_train(&["report", config.to_str().unwrap(), "--allow-dirty"]);
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(project.path().join("reports/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["jobs"]["found"], 4, "every task's result merged: {summary}");
}
