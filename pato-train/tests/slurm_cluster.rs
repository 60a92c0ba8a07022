//! A small experiment through a real one-node Slurm cluster (Debian's `slurm-wlm` and `munge`,
//! installed by the test where missing): slurmctld, slurmd and munged started on this machine
//! with their files in a temporary folder, stopped afterwards. The experiment's whole export is
//! submitted from another folder than the project's; one study task's process is killed
//! mid-run, and the check job must retry it. Every phase must have run after the one before,
//! and the tables, loss curves, thresholds and session results must equal a local run's.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{ensure_debian_packages, pato_train, text};

/// Two training seeds, so the train and calibrate phases are arrays of several tasks; a study
/// of 8 sessions, PATO's among them.
const CONFIG: &str = "name = \"tiny\"\nreports_dir = \"../reports\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"../data\"\nepisodes = 4\ntasks = [\"stack_left\", \"stack_right\"]\n\
    [model.subgoal]\nsteps = 20\n[model.skill]\nsteps = 10\n[model.flat]\nsteps = 10\n[model.q]\nsteps = 10\n\
    [train]\nrun_dir = \"../run\"\neval_every = 5\nvalidation_fraction = 0.25\nseeds = 2\n\
    [gate]\nsubgoal_samples = 64\nheld_out_episodes = 2\nperturbed_episodes = 1\nrollout_episodes = 1\n\
    [fleet]\nintended_tasks = [\"stack_left\"]\n[studies]\nresults_dir = \"../results\"\nparallel = 1\n\
    [studies.fleet_scaling]\noperators = 1\nrobots = [1, 2]\nmethods = [\"unassisted\", \"pato\"]\nminutes = 0.5\n";

fn project() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("experiments")).unwrap();
    std::fs::write(dir.path().join("experiments/tiny.toml"), CONFIG).unwrap();
    dir
}

/// A free TCP port on this machine (free when asked; the cluster takes it right after).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// slurmctld, slurmd and munged with their configuration, keys, state and logs in one folder;
/// stopped (jobs cancelled first) when dropped.
struct Cluster {
    dir: tempfile::TempDir,
}

impl Cluster {
    fn start() -> Self {
        ensure_debian_packages(&[("slurmctld", "slurm-wlm"), ("slurmd", "slurm-wlm"), ("munged", "munge")]).unwrap();
        let root = Command::new("id").arg("-u").output().is_ok_and(|o| o.stdout.trim_ascii() == b"0");
        assert!(root, "a one-node Slurm cluster needs root here (slurmd starts the jobs as their users)");
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for sub in ["munge", "state", "spool", "log"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        let key = d.join("munge/munge.key");
        std::fs::write(&key, (0..1024).map(|i| (i * 7919 % 251) as u8).collect::<Vec<u8>>()).unwrap();
        let mode = |p: &Path, m: u32| std::fs::set_permissions(p, std::os::unix::fs::PermissionsExt::from_mode(m)).unwrap();
        mode(&d.join("munge"), 0o700);
        mode(&key, 0o400);
        let socket = d.join("munge/munge.socket");
        let run = |c: &mut Command, what: &str| {
            let out = c.output().unwrap_or_else(|e| panic!("cannot run {what}: {e}"));
            assert!(out.status.success(), "{what}: {}", text(&out));
        };
        run(
            Command::new("munged").arg(format!("--key-file={}", key.display())).arg(format!("--socket={}", socket.display())).arg(format!("--pid-file={}", d.join("munge/munged.pid").display())).arg(format!("--log-file={}", d.join("log/munged.log").display())).arg(format!("--seed-file={}", d.join("munge/seed").display())).arg("--force"),
            "munged",
        );
        let host = String::from_utf8(Command::new("hostname").output().unwrap().stdout).unwrap().trim().to_string();
        let cpus = std::thread::available_parallelism().map_or(2, |n| n.get());
        let conf = format!(
            "ClusterName=pato-test\nSlurmctldHost={host}\nSlurmctldPort={}\nSlurmdPort={}\nAuthType=auth/munge\nAuthInfo=socket={sock}\nCredType=cred/munge\n\
             StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\nSlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\nSlurmUser=root\nProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_Core_Memory\nReturnToService=2\nMpiDefault=none\nJobAcctGatherType=jobacct_gather/none\n\
             SchedulerType=sched/backfill\nMinJobAge=3600\nNodeName={host} CPUs={cpus} RealMemory=16000 State=UNKNOWN\nPartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            free_port(),
            free_port(),
            sock = socket.display(),
            d = d.display(),
        );
        std::fs::write(d.join("slurm.conf"), conf).unwrap();
        let cluster = Self { dir };
        run(&mut cluster.command("slurmctld"), "slurmctld");
        run(&mut cluster.command("slurmd"), "slurmd");
        let start = Instant::now();
        loop {
            let out = cluster.command("sinfo").args(["-h", "-o", "%t"]).output().unwrap();
            if String::from_utf8_lossy(&out.stdout).trim() == "idle" {
                break;
            }
            assert!(start.elapsed() < Duration::from_secs(60), "the node never came up: {}\n{}", text(&out), std::fs::read_to_string(cluster.dir.path().join("log/slurmctld.log")).unwrap_or_default());
            std::thread::sleep(Duration::from_millis(200));
        }
        cluster
    }

    /// A Slurm command talking to this cluster.
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", self.dir.path().join("slurm.conf"));
        c
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.command("scancel").arg("--full").arg("--user=root").output();
        for pid in ["slurmd.pid", "slurmctld.pid", "munge/munged.pid"] {
            if let Ok(p) = std::fs::read_to_string(self.dir.path().join(pid))
                && let Ok(p) = p.trim().parse::<i32>()
            {
                // SAFETY: a plain signal to a daemon this test started.
                unsafe { libc::kill(p, libc::SIGTERM) };
            }
        }
    }
}

/// The pids of `pato-train` processes whose command line holds `needle`.
fn processes_with(needle: &str) -> Vec<i32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<i32>().ok())
        .filter(|pid| std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| {
            let args: Vec<String> = c.split(|b| *b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
            args.first().is_some_and(|a| a.ends_with("pato-train")) && args.iter().any(|a| a == needle)
        }))
        .collect()
}

/// What a run must reproduce, by path under the project: the report's tables, each model set's
/// loss curves, thresholds and evaluation, and every job result, apart from times, with the
/// project's folder written as `<root>`.
fn outcome(project: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let root = project.display().to_string();
    let mut add = |path: PathBuf| {
        let rel = path.strip_prefix(project).unwrap().display().to_string();
        let mut text = std::fs::read_to_string(&path).unwrap().replace(&root, "<root>");
        // A job's wall time; an evaluation's fingerprint of its run's manifest, which holds
        // the models' training times.
        for (file, key) in [("results/", "wall_seconds"), ("evaluation.json", "models")] {
            if rel.starts_with(file) || rel.ends_with(file) {
                let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
                v.as_object_mut().unwrap().remove(key);
                text = v.to_string();
            }
        }
        out.insert(rel, text);
    };
    for f in ["fleet_scaling.csv", "fleet_scaling_by_seed.csv"] {
        add(project.join("reports").join(f));
    }
    for run in ["run", "run-seed1"] {
        let r = project.join(run);
        for f in ["thresholds.toml", "thresholds_pato_flat.toml", "thriftydagger.toml", "evaluation.json"] {
            add(r.join(f));
        }
        for e in std::fs::read_dir(r.join("losses")).unwrap().flatten().filter(|e| e.path().extension().is_some_and(|x| x == "csv")) {
            add(e.path());
        }
    }
    for e in std::fs::read_dir(project.join("results/fleet_scaling")).unwrap().flatten().filter(|e| e.path().extension().is_some_and(|x| x == "json") && e.file_name() != "timing.json") {
        add(e.path());
    }
    out
}

/// `(start, end)` of each task that recorded its end as done, by task name.
fn done_times(export: &Path) -> BTreeMap<String, (f64, f64)> {
    std::fs::read_dir(export.join("state"))
        .unwrap()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().strip_suffix(".done")?.to_string();
            let f: Vec<f64> = std::fs::read_to_string(e.path()).ok()?.split_whitespace().skip(1).filter_map(|x| x.parse().ok()).collect();
            Some((name, (f[0], f[1])))
        })
        .collect()
}

#[test]
fn the_whole_experiment_runs_through_a_one_node_slurm_in_order_retrying_a_killed_task() {
    let local = project();
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).current_dir(local.path()).args(["experiments/tiny.toml", "--allow-dirty"]).output().unwrap();
    assert!(out.status.success(), "the local run: {}", text(&out));
    // The local run recorded each stage's peak memory; an export from it asks for that.
    let peak = |path: PathBuf| -> f64 {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap();
        v["peak_tree_mib"].as_f64().unwrap()
    };
    let l = local.path();
    let train_peak = peak(l.join("run/footprint/train.json")).max(peak(l.join("run-seed1/footprint/train.json")));
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).current_dir(l).args(["experiments/tiny.toml", "--emit-slurm", "measured", "--allow-dirty"]).output().unwrap();
    let printed = text(&out);
    let train_line = printed.lines().find(|line| line.trim_start().starts_with("train ")).unwrap_or_else(|| panic!("{printed}"));
    let want = pato_core::study::Resources::mem_for(train_peak);
    assert!(train_line.contains(&format!(" {want} MiB")) && train_line.contains("memory and time from the last run's"), "training's peak {train_peak:.0} MiB asks for {want} MiB: {train_line}");
    assert!(train_peak > 100.0, "a training's tree holds its models and simulator workers: {train_peak:.0} MiB");
    let studies_line = printed.lines().find(|line| line.trim_start().starts_with("studies1 ")).unwrap_or_else(|| panic!("{printed}"));
    let want = pato_core::study::Resources::mem_for(peak(l.join("results/footprint/sweep.json")));
    assert!(studies_line.contains(&format!(" {want} MiB")), "the local sweep's peak bounds a study job's: {studies_line}");

    let cluster = Cluster::start();
    let on_slurm = project();
    let p = on_slurm.path();
    let out = Command::new(env!("CARGO_BIN_EXE_pato-train")).current_dir(p).args(["experiments/tiny.toml", "--emit-slurm", "slurm", "--allow-dirty"]).output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let export = p.join("slurm");
    let elsewhere = tempfile::tempdir().unwrap();
    let submit = cluster.command("sh").arg(export.join("submit.sh")).current_dir(elsewhere.path()).output().unwrap();
    assert!(submit.status.success(), "submit.sh from another folder: {}", text(&submit));

    // The first study task seen running is killed (its pato-train process, SIGKILL), once.
    let tasks = std::fs::read_to_string(export.join("tasks/04-studies1.txt")).unwrap();
    let study_tasks: Vec<(String, String)> = tasks.lines().map(|l| (l.split('\t').next().unwrap().to_string(), l.rsplit('\t').next().unwrap().to_string())).collect();
    let (mut killed, start) = (None, Instant::now());
    let (complete, failed) = (export.join("state/COMPLETE"), export.join("state/FAILED"));
    while !complete.exists() && !failed.exists() {
        assert!(start.elapsed() < Duration::from_secs(900), "the chain did not end in 15 min: {}", text(&pato_train(&["status", p.join("experiments/tiny.toml").to_str().unwrap()])));
        if killed.is_none()
            && let Some((name, id)) = study_tasks.iter().find(|(name, _)| export.join(format!("state/{name}.running")).exists())
        {
            let pids = processes_with(id);
            if let Some(&pid) = pids.first() {
                // SAFETY: a signal to a pato-train process this test's cluster started.
                unsafe { libc::kill(pid, libc::SIGKILL) };
                killed = Some(name.clone());
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = pato_train(&["status", p.join("experiments/tiny.toml").to_str().unwrap()]);
    assert!(complete.exists(), "the chain failed: {}\n{}", std::fs::read_to_string(&failed).unwrap_or_default(), text(&status));
    assert!(text(&status).contains("complete: every phase done") && text(&status).contains("8 done, 0 running, 0 failed, 0 not started, of 8"), "{}", text(&status));
    let killed = killed.expect("a study task was seen running and killed");
    let line = 1 + study_tasks.iter().position(|(n, _)| *n == killed).unwrap();
    let runs = std::fs::read_dir(export.join("logs")).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("pato-studies1-") && e.file_name().to_string_lossy().ends_with(&format!("_{line}.out"))).count();
    assert_eq!(runs, 2, "the killed task {killed} ran again (once)");
    let checks: String = std::fs::read_dir(export.join("logs")).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("pato-check-studies1-")).map(|e| std::fs::read_to_string(e.path()).unwrap()).collect();
    assert!(checks.contains(&format!("retrying once: {killed}")), "{checks}");

    // Each phase started after the one before had ended.
    let times = done_times(&export);
    let lists: Vec<PathBuf> = {
        let mut l: Vec<PathBuf> = std::fs::read_dir(export.join("tasks")).unwrap().flatten().map(|e| e.path()).collect();
        l.sort();
        l
    };
    assert_eq!(lists.len(), 5, "generate, train, calibrate, studies, report: {lists:?}");
    let names = |list: &Path| -> Vec<String> { std::fs::read_to_string(list).unwrap().lines().map(|l| l.split('\t').next().unwrap().to_string()).collect() };
    for pair in lists.windows(2) {
        let ended = names(&pair[0]).iter().map(|n| times[n].1).fold(f64::MIN, f64::max);
        let began = names(&pair[1]).iter().map(|n| times[n].0).fold(f64::MAX, f64::min);
        assert!(began >= ended, "{} began at {began} before {} ended at {ended}", pair[1].display(), pair[0].display());
    }

    // Each study task, a process of its own on the cluster, recorded its own need.
    for (name, _) in &study_tasks {
        assert!(peak(p.join(format!("results/footprint/job.{name}.json"))) > 0.0, "{name}");
    }

    let (want, got) = (outcome(local.path()), outcome(p));
    assert_eq!(want.keys().collect::<Vec<_>>(), got.keys().collect::<Vec<_>>());
    for (path, text) in &want {
        assert_eq!(&got[path], text, "{path}: the Slurm run differs from the local one");
    }
    drop(cluster);
}
