//! `--emit-slurm DIR`: work in phases as Slurm job arrays, so a lab runs it on its cluster.
//!
//! Each phase is one array, a task per line of its task list; a task runs one `pato-train`
//! command and records its start and its end (done, or failed with the exit status) in
//! `DIR/state/`. Slurm's own dependencies cannot carry a retry: a failed array task leaves an
//! `afterok` dependent waiting for ever, and `--requeue` does not bring back a cancelled task.
//! So a small check job waits for each phase with `afterany`, reads which tasks recorded an
//! end as done, resubmits the others once, and only then submits the next phase; after a
//! failed retry it stops the chain and names the tasks in `DIR/state/FAILED`. `submit.sh`
//! starts at the first phase with a task not done, so resubmitting after a node failure runs
//! only what is missing (and each `pato-train` stage reuses whatever outputs are current).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::job::Job;
use crate::Error;
use crate::config::SlurmConfig;

/// One array task: a `pato-train` command (the arguments after the binary) under a name that
/// is unique in the export (the name of its state files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlurmTask {
    pub name: String,
    pub args: Vec<String>,
}

/// What one task of a phase asks the cluster for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Resources {
    pub cpus: usize,
    pub mem_mib: usize,
    pub minutes: usize,
    /// Whether `minutes` comes from a measured run (else it is the phase's stated default).
    pub measured: bool,
    /// Whether `mem_mib` comes from a measured run's footprint (else the stated default).
    pub mem_measured: bool,
}

impl Resources {
    /// The `[slurm]` section's values, where it sets them, over these.
    pub fn overridden_by(self, section: &SlurmConfig) -> Self {
        Self { cpus: section.cpus_per_task.unwrap_or(self.cpus), mem_mib: section.mem_mib.unwrap_or(self.mem_mib), minutes: section.time_minutes.unwrap_or(self.minutes), measured: self.measured && section.time_minutes.is_none(), mem_measured: self.mem_measured && section.mem_mib.is_none() }
    }

    /// A memory request from a measured peak (the task's process tree): half again over it,
    /// and 256 MiB, rounded up to a multiple of 256 MiB.
    pub fn mem_for(peak_mib: f64) -> usize {
        (((peak_mib * 1.5 + 256.0) / 256.0).ceil() as usize) * 256
    }

    /// A time limit from a measured wall time: half again, and ten minutes, over it.
    pub fn minutes_for(seconds: f64) -> usize {
        ((seconds * 1.5) / 60.0).ceil() as usize + 10
    }
}

/// Tasks that may run at once; the phase after waits for all of them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlurmPhase {
    pub name: String,
    pub tasks: Vec<SlurmTask>,
    pub resources: Resources,
}

/// The files written.
#[derive(Debug, Clone)]
pub struct SlurmExport {
    pub dir: PathBuf,
    pub task_lists: Vec<PathBuf>,
    pub submit: PathBuf,
}

/// Where the exported scripts run: every path absolute, so that `submit.sh` works from any
/// folder and the array tasks wherever Slurm starts them.
#[derive(Debug, Clone)]
pub struct SlurmPaths {
    /// The config, as the tasks pass it.
    pub config: PathBuf,
    /// The folder the tasks run in (`#SBATCH --chdir`): the project's, where the binary finds
    /// the simulator's Python package and the config's relative paths mean what they meant.
    pub workdir: PathBuf,
    /// The `pato-train` binary the tasks run (the one that wrote the export, by default).
    pub binary: PathBuf,
}

/// What `phases.json` in an export holds: what `pato-train status` reads back.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ExportPlan {
    pub config: PathBuf,
    pub phases: Vec<SlurmPhase>,
}

impl ExportPlan {
    pub fn path(dir: &Path) -> PathBuf {
        dir.join("phases.json")
    }

    pub fn read(dir: &Path) -> Result<Self, Error> {
        let path = Self::path(dir);
        let text = crate::files::read_to_string(&path)?;
        serde_json::from_str(&text).map_err(|e| crate::stored::StoredFileError::Decode { path, kind: "Slurm export plan", remedy: "export it again with --emit-slurm", message: e.to_string() }.into())
    }
}

/// The sweep's jobs as phases: one per job phase (phase 2 reads what phase 1 wrote).
pub fn study_phases(jobs: &[Job], config: &Path, resources: impl Fn(u8) -> Resources) -> Vec<SlurmPhase> {
    let mut phases: Vec<u8> = jobs.iter().map(|j| j.phase).collect();
    phases.sort();
    phases.dedup();
    phases
        .into_iter()
        .map(|phase| SlurmPhase {
            name: format!("studies{phase}"),
            tasks: jobs.iter().filter(|j| j.phase == phase).map(|j| SlurmTask { name: task_name(&j.id), args: vec!["sweep".into(), config.display().to_string(), "--job".into(), j.id.clone()] }).collect(),
            resources: resources(phase),
        })
        .collect()
}

/// A job id as a file name (`user_study/x` -> `user_study.x`).
pub fn task_name(id: &str) -> String {
    id.replace('/', ".")
}

/// A string for a POSIX shell, single-quoted (a `'` inside closed, escaped and reopened).
fn quoted(text: &str) -> String {
    format!("'{}'", text.replace('\'', "'\\''"))
}

fn quoted_path(path: &Path) -> String {
    quoted(&path.display().to_string())
}

/// Writes the export into `dir`: `tasks/<NN>-<phase>.txt`, `phases.json`, the task and check
/// job scripts, the phase table they share, and `submit.sh`. Every file is named by its
/// absolute path, so a lab submits from anywhere: `sh <dir>/submit.sh`. A previous export's
/// task states in `dir` are cleared: they were of that export's tasks.
pub fn emit_slurm(phases: &[SlurmPhase], paths: &SlurmPaths, cluster: &SlurmConfig, dir: &Path) -> Result<SlurmExport, Error> {
    crate::files::create_dir_all(dir)?;
    let dir = &std::path::absolute(dir).map_err(|source| crate::files::FileError::Read { path: dir.to_path_buf(), source })?;
    for task in phases.iter().flat_map(|p| &p.tasks) {
        if let Some(arg) = task.args.iter().chain([&task.name]).find(|a| a.contains(['\t', '\n'])) {
            return Err(super::SweepError::SlurmArgument { argument: arg.clone() }.into());
        }
    }
    let state = dir.join("state");
    if state.exists() {
        std::fs::remove_dir_all(&state).map_err(|source| crate::files::FileError::Remove { path: state.clone(), source })?;
    }
    crate::files::create_dir_all(&state)?;
    crate::files::create_dir_all(&dir.join("logs"))?;
    crate::files::create_dir_all(&dir.join("tasks"))?;

    let mut task_lists = vec![];
    let mut table = String::from("# The export's phases, for the scripts beside this one (sourced).\n");
    table.push_str(&format!("dir={}\nphases={}\n", quoted_path(dir), phases.len()));
    table.push_str("# Sets name, list, count, resources and next for phase $1.\nphase_info() {\n  case \"$1\" in\n");
    for (i, phase) in phases.iter().enumerate() {
        let n = i + 1;
        let list = dir.join("tasks").join(format!("{n:02}-{}.txt", phase.name));
        let lines: String = phase.tasks.iter().map(|t| format!("{}\t{}\n", t.name, t.args.join("\t"))).collect();
        crate::files::write_bytes(&list, lines.as_bytes())?;
        let r = phase.resources.overridden_by(cluster);
        let next = if n < phases.len() { (n + 1).to_string() } else { String::new() };
        table.push_str(&format!(
            "    {n}) name={}; list={}; count={}; resources=\"--cpus-per-task={} --mem={}M --time={}\"; next={next} ;;\n",
            quoted(&phase.name),
            quoted_path(&list),
            phase.tasks.len(),
            r.cpus,
            r.mem_mib,
            r.minutes
        ));
        task_lists.push(list);
    }
    table.push_str("    *) echo \"no phase $1 in $dir\" >&2; return 2 ;;\n  esac\n}\n");
    table.push_str(
        "# Sets missing (line numbers, comma-separated) and names to phase $1's tasks without a done record.\n\
         missing_of() {\n  phase_info \"$1\" || return 2\n  missing=\"\"; names=\"\"; i=0\n  while IFS= read -r line; do\n    i=$((i + 1)); task=${line%%\"$tab\"*}\n    if [ ! -f \"$dir/state/$task.done\" ]; then missing=\"$missing${missing:+,}$i\"; names=\"$names $task\"; fi\n  done < \"$list\"\n}\n\
         tab=$(printf '\\t')\n",
    );
    crate::files::write_bytes(&dir.join("pato-phases.sh"), table.as_bytes())?;

    let mut header = String::new();
    for (key, value) in [("partition", &cluster.partition), ("account", &cluster.account), ("qos", &cluster.qos)] {
        if let Some(v) = value {
            header.push_str(&format!("#SBATCH --{key}={v}\n"));
        }
    }
    for line in &cluster.extra_sbatch {
        header.push_str(&format!("#SBATCH {line}\n"));
    }
    // #SBATCH lines are not parsed by a shell: no quotes there.
    let sbatch_head = |job: &str, output: &str| format!("#!/bin/sh\n#SBATCH --job-name={job}\n#SBATCH --chdir={}\n#SBATCH --output={}/logs/{output}\n{header}", paths.workdir.display(), dir.display());
    let task_script = format!(
        "{}\
         # One task: line $SLURM_ARRAY_TASK_ID of the task list given as the first argument (its\n\
         # name, then the pato-train arguments, tab-separated). Its start and end go to state/.\n\
         . {phases}\n\
         line=$(sed -n \"${{SLURM_ARRAY_TASK_ID}}p\" \"$1\")\n\
         [ -n \"$line\" ] || {{ echo \"no task $SLURM_ARRAY_TASK_ID in $1\" >&2; exit 2; }}\n\
         set -f\n\
         IFS=$tab\n\
         set -- $line\n\
         unset IFS\n\
         task=$1\n\
         shift\n\
         rm -f \"$dir/state/$task.done\" \"$dir/state/$task.failed\"\n\
         start=$(date +%s.%N)\n\
         job=\"${{SLURM_ARRAY_JOB_ID:-$SLURM_JOB_ID}}_$SLURM_ARRAY_TASK_ID\"\n\
         echo \"$job $start\" > \"$dir/state/$task.running\"\n\
         {binary} \"$@\"\n\
         status=$?\n\
         if [ \"$status\" -eq 0 ]; then\n  echo \"$job $start $(date +%s.%N)\" > \"$dir/state/$task.done\"\n\
         else\n  echo \"$job $start $(date +%s.%N) $status\" > \"$dir/state/$task.failed\"\nfi\n\
         rm -f \"$dir/state/$task.running\"\n\
         exit \"$status\"\n",
        sbatch_head("pato-task", "%x-%A_%a.out"),
        phases = quoted_path(&dir.join("pato-phases.sh")),
        binary = quoted_path(&paths.binary),
    );
    crate::files::write_bytes(&dir.join("pato-task.sbatch"), task_script.as_bytes())?;

    let submit_phase = format!(
        "#!/bin/sh\n\
         # Submits phase $1 (attempt $2; only the task lines $3 if given) and its check job.\n\
         set -e\n\
         . {phases}\n\
         phase_info \"$1\"\n\
         tasks=${{3:-1-$count}}\n\
         array=$(sbatch --parsable --job-name=\"pato-$name\" --array=\"$tasks\" $resources \"$dir/pato-task.sbatch\" \"$list\")\n\
         array=${{array%%;*}}\n\
         check=$(sbatch --parsable --job-name=\"pato-check-$name\" --dependency=\"afterany:$array\" --cpus-per-task=1 --mem=256M --time=10 \"$dir/pato-check.sbatch\" \"$1\" \"$2\")\n\
         echo \"phase $1 ($name): tasks $tasks of $count as array ${{array}}, checked by job ${{check%%;*}} (attempt $2)\"\n",
        phases = quoted_path(&dir.join("pato-phases.sh")),
    );
    crate::files::write_bytes(&dir.join("pato-submit-phase.sh"), submit_phase.as_bytes())?;

    let check = format!(
        "{}\
         # After phase $1's array (attempt $2): the next phase if every task is done; else its\n\
         # missing tasks once more; after that the chain stops, naming them in state/FAILED.\n\
         . {phases}\n\
         missing_of \"$1\"\n\
         if [ -z \"$missing\" ]; then\n\
         \x20 echo \"phase $1 ($name): every task done\"\n\
         \x20 if [ -n \"$next\" ]; then exec sh \"$dir/pato-submit-phase.sh\" \"$next\" 1; fi\n\
         \x20 echo \"every phase done\" > \"$dir/state/COMPLETE\"\n\
         \x20 exit 0\n\
         fi\n\
         if [ \"$2\" -lt 2 ]; then\n\
         \x20 echo \"phase $1 ($name): retrying once:$names\"\n\
         \x20 exec sh \"$dir/pato-submit-phase.sh\" \"$1\" $(($2 + 1)) \"$missing\"\n\
         fi\n\
         echo \"phase $1 ($name) failed, after a retry:$names\" > \"$dir/state/FAILED\"\n\
         cat \"$dir/state/FAILED\" >&2\n\
         exit 1\n",
        sbatch_head("pato-check", "%x-%j.out"),
        phases = quoted_path(&dir.join("pato-phases.sh")),
    );
    crate::files::write_bytes(&dir.join("pato-check.sbatch"), check.as_bytes())?;

    let submit = format!(
        "#!/bin/sh\n\
         # Submits the export from its first phase with a task not done (all of them the first\n\
         # time; after a node failure or a failed chain, only what is missing). Runs from any folder.\n\
         set -e\n\
         . {phases}\n\
         rm -f \"$dir/state/FAILED\" \"$dir/state/COMPLETE\"\n\
         p=1\n\
         while [ \"$p\" -le \"$phases\" ]; do\n\
         \x20 missing_of \"$p\"\n\
         \x20 if [ -n \"$missing\" ]; then\n\
         \x20   all=$(seq -s, 1 \"$count\")\n\
         \x20   if [ \"$p\" -gt 1 ] || [ \"$missing\" != \"$all\" ]; then echo \"resuming at phase $p ($name):$names\"; fi\n\
         \x20   if [ \"$missing\" = \"$all\" ]; then exec sh \"$dir/pato-submit-phase.sh\" \"$p\" 1; fi\n\
         \x20   exec sh \"$dir/pato-submit-phase.sh\" \"$p\" 1 \"$missing\"\n\
         \x20 fi\n\
         \x20 p=$((p + 1))\n\
         done\n\
         echo \"every task of $dir is done\"\n",
        phases = quoted_path(&dir.join("pato-phases.sh")),
    );
    let submit_path = dir.join("submit.sh");
    crate::files::write_bytes(&submit_path, submit.as_bytes())?;
    let plan = ExportPlan { config: paths.config.clone(), phases: phases.to_vec() };
    crate::files::write_bytes(&ExportPlan::path(dir), serde_json::to_string_pretty(&plan).expect("serialises").as_bytes())?;
    Ok(SlurmExport { dir: dir.clone(), task_lists, submit: submit_path })
}

/// A task's state as its files in `state/` record it.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskState {
    Done { job: String, seconds: f64 },
    Failed { job: String, status: String },
    /// Started, no end recorded: running, or stopped with its node.
    Started { job: String, since: f64 },
    Missing,
}

impl TaskState {
    pub fn of(dir: &Path, task: &str) -> Self {
        let read = |ext: &str| std::fs::read_to_string(dir.join("state").join(format!("{task}.{ext}"))).ok().map(|t| t.split_whitespace().map(str::to_string).collect::<Vec<_>>());
        let num = |s: Option<&String>| s.and_then(|s| s.parse::<f64>().ok()).unwrap_or(f64::NAN);
        if let Some(f) = read("done") {
            return Self::Done { job: f.first().cloned().unwrap_or_default(), seconds: num(f.get(2)) - num(f.get(1)) };
        }
        if let Some(f) = read("running") {
            return Self::Started { job: f.first().cloned().unwrap_or_default(), since: num(f.get(1)) };
        }
        if let Some(f) = read("failed") {
            return Self::Failed { job: f.first().cloned().unwrap_or_default(), status: f.get(3).cloned().unwrap_or_default() };
        }
        Self::Missing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_memory_request_leaves_room_over_the_measured_peak() {
        // 600 MiB measured: 900 + 256 = 1156, up to 1280.
        assert_eq!(Resources::mem_for(600.0), 1280);
        assert_eq!(Resources::mem_for(0.0), 256);
        for peak in [1.0, 199.9, 631.0, 4000.0] {
            let m = Resources::mem_for(peak);
            assert!(m as f64 >= peak * 1.5 + 256.0 && m % 256 == 0, "{peak} -> {m}");
        }
    }

    #[test]
    fn the_export_lists_every_job_exactly_once_in_its_phase() {
        let config = crate::study::job::tests::config("[studies.user_study]\noperators = 3\n[studies.fleet_scaling]\noperators = 2\n[studies.sensitivity]\n[studies.bc]\nseeds = 2\n");
        let jobs = crate::study::plan(&config);
        let dir = tempfile::tempdir().unwrap();
        let paths = SlurmPaths { config: "/lab/pato/experiments/t.toml".into(), workdir: "/lab/pato".into(), binary: "/lab/pato/target/debug/pato-train".into() };
        let r = Resources { cpus: 2, mem_mib: 4096, minutes: 60, measured: false, mem_measured: false };
        let phases = study_phases(&jobs, &paths.config, |_| r);
        let cluster = SlurmConfig { partition: Some("cpu".into()), extra_sbatch: vec!["--constraint=avx2".into()], mem_mib: Some(2048), ..Default::default() };
        let export = emit_slurm(&phases, &paths, &cluster, dir.path()).unwrap();
        let mut listed: Vec<(u8, String)> = vec![];
        for (i, list) in export.task_lists.iter().enumerate() {
            let phase = (i + 1) as u8;
            listed.extend(std::fs::read_to_string(list).unwrap().lines().map(|l| (phase, l.rsplit('\t').next().unwrap().to_string())));
        }
        let mut expected: Vec<(u8, String)> = jobs.iter().map(|j| (j.phase, j.id.clone())).collect();
        let mut got = listed.clone();
        expected.sort();
        got.sort();
        assert_eq!(got, expected, "every job once, in its own phase");
        let d = dir.path().display();
        let table = std::fs::read_to_string(dir.path().join("pato-phases.sh")).unwrap();
        assert!(table.contains("resources=\"--cpus-per-task=2 --mem=2048M --time=60\""), "the section's memory over the phase's: {table}");
        let script = std::fs::read_to_string(dir.path().join("pato-task.sbatch")).unwrap();
        assert!(script.contains("'/lab/pato/target/debug/pato-train' \"$@\""), "{script}");
        assert!(script.contains("#SBATCH --chdir=/lab/pato\n") && script.contains(&format!("#SBATCH --output={d}/logs/%x-%A_%a.out")), "{script}");
        assert!(script.contains("#SBATCH --partition=cpu\n") && script.contains("#SBATCH --constraint=avx2\n"), "{script}");
        let plan = ExportPlan::read(dir.path()).unwrap();
        assert_eq!(plan.phases, phases);
        assert_eq!(quoted("/a b/it's"), "'/a b/it'\\''s'");
    }

    #[test]
    fn a_task_argument_with_a_tab_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let paths = SlurmPaths { config: "/c.toml".into(), workdir: "/".into(), binary: "/b".into() };
        let phase = SlurmPhase { name: "x".into(), tasks: vec![SlurmTask { name: "t".into(), args: vec!["a\tb".into()] }], resources: Resources { cpus: 1, mem_mib: 1, minutes: 1, measured: false, mem_measured: false } };
        let e = emit_slurm(&[phase], &paths, &SlurmConfig::default(), dir.path()).unwrap_err();
        assert!(e.to_string().contains("a\\tb"), "{e}");
    }
}
