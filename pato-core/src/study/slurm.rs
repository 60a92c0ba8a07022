//! `pato-train sweep <config> --emit-slurm DIR`: the same sweep as Slurm job arrays, so a lab
//! runs it on its cluster. One job list per phase (phase 2 reads what phase 1 wrote), one array
//! task per line, each running `pato-train sweep <config> --job <id>`; `submit.sh` chains the
//! arrays with a dependency. The result files land in the config's results folder, and
//! `pato-train report` merges them from there (or from wherever they are copied).

use std::path::{Path, PathBuf};

use super::job::Job;
use crate::Error;

/// The files written.
#[derive(Debug, Clone)]
pub struct SlurmExport {
    pub job_lists: Vec<PathBuf>,
    pub script: PathBuf,
    pub submit: PathBuf,
}

/// Where the exported scripts run: every path absolute, so that `submit.sh` works from any
/// folder and the array tasks wherever Slurm starts them.
#[derive(Debug, Clone)]
pub struct SlurmPaths {
    /// The config, as the tasks pass it to `sweep --job`.
    pub config: PathBuf,
    /// The folder the tasks run in (`#SBATCH --chdir`): the project's, where the binary finds
    /// the simulator's Python package and the config's relative paths mean what they meant.
    pub workdir: PathBuf,
    /// The `pato-train` binary the tasks run (the one that wrote the export, by default).
    pub binary: PathBuf,
}

/// A path for a POSIX shell, single-quoted (a `'` inside closed, escaped and reopened).
fn quoted(path: &Path) -> String {
    format!("'{}'", path.display().to_string().replace('\'', "'\\''"))
}

/// Writes `phase<N>.txt` (one job id per line), `pato-sweep.sbatch` and `submit.sh` into `dir`.
/// The scripts name every file by its absolute path (`paths`, `dir` made absolute), so a lab
/// submits from anywhere: `sh <dir>/submit.sh`.
pub fn emit_slurm(jobs: &[Job], paths: &SlurmPaths, dir: &Path) -> Result<SlurmExport, Error> {
    crate::files::create_dir_all(dir)?;
    let dir = &std::path::absolute(dir).map_err(|source| crate::files::FileError::Read { path: dir.to_path_buf(), source })?;
    let mut phases: Vec<u8> = jobs.iter().map(|j| j.phase).collect();
    phases.sort();
    phases.dedup();
    let mut job_lists = vec![];
    let script = dir.join("pato-sweep.sbatch");
    let mut submit = String::from("#!/bin/sh\n# Submits the sweep's arrays in order; each phase waits for the one before. Runs from any folder.\nset -e\n");
    let mut previous: Option<String> = None;
    for phase in phases {
        let ids: Vec<&str> = jobs.iter().filter(|j| j.phase == phase).map(|j| j.id.as_str()).collect();
        let list = dir.join(format!("phase{phase}.txt"));
        crate::files::write_bytes(&list, format!("{}\n", ids.join("\n")).as_bytes())?;
        let var = format!("PHASE{phase}");
        let dependency = previous.as_ref().map_or(String::new(), |p| format!("--dependency=afterok:${p} "));
        submit.push_str(&format!("{var}=$(sbatch --parsable {dependency}--array=1-{} {} {})\necho \"phase {phase}: {} jobs, array ${var}\"\n", ids.len(), quoted(&script), quoted(&list), ids.len()));
        previous = Some(var);
        job_lists.push(list);
    }
    crate::files::write_bytes(
        &script,
        format!(
            "#!/bin/sh\n\
             #SBATCH --job-name=pato-sweep\n\
             #SBATCH --cpus-per-task=2\n\
             #SBATCH --mem=8G\n\
             #SBATCH --time=01:00:00\n\
             #SBATCH --chdir={workdir}\n\
             #SBATCH --output={dir}/pato-sweep-%A_%a.out\n\
             # One array task per line of the job list given as the first argument (an absolute path).\n\
             set -e\n\
             ID=$(sed -n \"${{SLURM_ARRAY_TASK_ID}}p\" \"$1\")\n\
             exec {binary} sweep {config} --job \"$ID\"\n",
            // #SBATCH lines are not parsed by a shell: no quotes there.
            workdir = paths.workdir.display(),
            dir = dir.display(),
            binary = quoted(&paths.binary),
            config = quoted(&paths.config),
        )
        .as_bytes(),
    )?;
    let submit_path = dir.join("submit.sh");
    crate::files::write_bytes(&submit_path, submit.as_bytes())?;
    Ok(SlurmExport { job_lists, script, submit: submit_path })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_export_lists_every_job_exactly_once_in_its_phase() {
        let config = crate::study::job::tests::config("[studies.user_study]\noperators = 3\n[studies.fleet_scaling]\noperators = 2\n[studies.sensitivity]\n[studies.bc]\nseeds = 2\n");
        let jobs = crate::study::plan(&config);
        let dir = tempfile::tempdir().unwrap();
        let paths = SlurmPaths { config: "/lab/pato/experiments/t.toml".into(), workdir: "/lab/pato".into(), binary: "/lab/pato/target/debug/pato-train".into() };
        let export = emit_slurm(&jobs, &paths, dir.path()).unwrap();
        let mut listed: Vec<(u8, String)> = vec![];
        for (i, list) in export.job_lists.iter().enumerate() {
            let phase = (i + 1) as u8;
            listed.extend(std::fs::read_to_string(list).unwrap().lines().map(|l| (phase, l.to_string())));
        }
        let mut expected: Vec<(u8, String)> = jobs.iter().map(|j| (j.phase, j.id.clone())).collect();
        let mut got = listed.clone();
        expected.sort();
        got.sort();
        assert_eq!(got, expected, "every job once, in its own phase");
        let submit = std::fs::read_to_string(&export.submit).unwrap();
        let phase2 = jobs.iter().filter(|j| j.phase == 2).count();
        let d = dir.path().display();
        assert!(submit.contains(&format!("--dependency=afterok:$PHASE1 --array=1-{phase2} '{d}/pato-sweep.sbatch' '{d}/phase2.txt'")), "{submit}");
        assert!(!submit.contains("cd "), "the job lists are named by absolute paths: {submit}");
        let script = std::fs::read_to_string(&export.script).unwrap();
        assert!(script.contains("exec '/lab/pato/target/debug/pato-train' sweep '/lab/pato/experiments/t.toml' --job \"$ID\""), "{script}");
        assert!(script.contains("#SBATCH --chdir=/lab/pato\n") && script.contains(&format!("#SBATCH --output={d}/pato-sweep-%A_%a.out")), "{script}");
        assert_eq!(quoted(Path::new("/a b/it's")), "'/a b/it'\\''s'");
    }
}
