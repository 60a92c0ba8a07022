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

/// `sbatch --parsable [options] SCRIPT ARGS...`, run at once: an array's tasks one after
/// another (a failed one stays failed), then any job submitted after it, whose dependency on
/// the array has then been met.
const STAND_IN_SBATCH: &str = r#"#!/bin/sh
array=""
while [ $# -gt 0 ]; do
  case "$1" in
    --array=*) array="${1#--array=}" ;;
    --*) ;;
    *) break ;;
  esac
  shift
done
script=$1
shift
dir=$(sed -n 's/^#SBATCH --chdir=//p' "$script")
id=$(($(cat "$STAND_IN_LOG.id" 2>/dev/null || echo 4241) + 1))
echo "$id" > "$STAND_IN_LOG.id"
(
  cd "${dir:-/}"
  if [ -n "$array" ]; then
    for range in $(echo "$array" | tr , ' '); do
      for i in $(seq "${range%-*}" "${range#*-}"); do
        SLURM_ARRAY_JOB_ID=$id SLURM_JOB_ID=$id SLURM_ARRAY_TASK_ID=$i sh "$script" "$@" > "$STAND_IN_LOG.$id.$i" 2>&1
      done
    done
  else
    SLURM_JOB_ID=$id sh "$script" "$@" > "$STAND_IN_LOG.$id" 2>&1
  fi
) >&2
echo "$id"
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
    let submit = Command::new("sh").arg(export.join("submit.sh")).current_dir(elsewhere.path()).env("PATH", &path).env("STAND_IN_LOG", elsewhere.path().join("task")).output().unwrap();
    assert!(submit.status.success(), "submit.sh from another folder: {}", text(&submit));
    assert!(text(&submit).contains("phase 1 (studies1): tasks 1-4 of 4 as array 4242"), "{}", text(&submit));
    assert!(export.join("state/COMPLETE").exists(), "the check job found every task done");
    // Resubmitted with one task's end lost (as with a node that stopped): only it runs again.
    let first = std::fs::read_to_string(export.join("tasks/01-studies1.txt")).unwrap().lines().next().unwrap().split('\t').next().unwrap().to_string();
    std::fs::remove_file(export.join(format!("state/{first}.done"))).unwrap();
    let again = Command::new("sh").arg(export.join("submit.sh")).current_dir(elsewhere.path()).env("PATH", &path).env("STAND_IN_LOG", elsewhere.path().join("task")).output().unwrap();
    assert!(again.status.success(), "{}", text(&again));
    assert!(text(&again).contains(&format!("resuming at phase 1 (studies1): {first}\n")) && text(&again).contains("tasks 1 of 4 as array"), "{}", text(&again));
    assert!(export.join(format!("state/{first}.done")).exists() && export.join("state/COMPLETE").exists());

    let out = pato_train(&["report", config.to_str().unwrap(), "--allow-dirty"]);
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(project.path().join("reports/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["jobs"]["found"], 4, "every task's result merged: {summary}");
}
