//! Several processes preparing the simulator's Python at once, as the array tasks of a Slurm
//! phase do on a node whose cache has no venv yet: one creates it, the others wait on its lock
//! and use it. The base interpreter is a stand-in script (creating a real venv downloads
//! MuJoCo), which logs each creation; what is tested is the lock and the completion marker.

use std::path::Path;
use std::process::{Command, Stdio};

/// Set in the child processes: the path of the cache they prepare the venv in.
const CHILD: &str = "PATO_VENV_LOCK_TEST_CHILD";

/// A base `python3` whose `-m venv DIR` takes a while and logs its start and end, and whose
/// venv interpreter accepts the installs and the import check.
fn stand_in(dir: &Path) -> std::path::PathBuf {
    let log = dir.join("creations.log");
    let script = dir.join("python3");
    let venv_python = "#!/bin/sh\nexit 0\n";
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'Python 3 (stand-in)'; exit 0; fi\n\
             if [ \"$1\" = -m ] && [ \"$2\" = venv ]; then\n\
               echo \"start $$\" >> '{log}'\n\
               sleep 1\n\
               mkdir -p \"$3/bin\"\n\
               printf '{venv_python}' > \"$3/bin/python\"\n\
               chmod +x \"$3/bin/python\"\n\
               echo \"end $$\" >> '{log}'\n\
               exit 0\n\
             fi\n\
             exit 1\n",
            log = log.display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    script
}

/// Each child runs this same test again with `CHILD` set: it prepares the venv and prints the
/// interpreter (no other test binary to build, and no ignored test).
#[test]
fn processes_preparing_the_venv_at_once_create_it_once_and_all_use_it() {
    if std::env::var_os(CHILD).is_some() {
        let python = pato_sim_bridge::python_env::python().expect("the venv is prepared");
        println!("python: {}", python.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let base = stand_in(dir.path());
    let cache = dir.path().join("cache");
    let children: Vec<_> = (0..4)
        .map(|_| {
            Command::new(std::env::current_exe().unwrap())
                .args(["--exact", "processes_preparing_the_venv_at_once_create_it_once_and_all_use_it", "--nocapture", "--test-threads=1"])
                .env(CHILD, &cache)
                .env("PATO_CACHE_DIR", &cache)
                .env("PATO_BASE_PYTHON", &base)
                .env_remove("PATO_PYTHON")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut pythons = vec![];
    for child in children {
        let out = child.wait_with_output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "a child failed: {stdout}{}", String::from_utf8_lossy(&out.stderr));
        let python = stdout.lines().find_map(|l| l.split_once("python: ").map(|(_, p)| p)).unwrap_or_else(|| panic!("no interpreter printed: {stdout}")).to_string();
        pythons.push(python);
    }
    let log = std::fs::read_to_string(dir.path().join("creations.log")).unwrap();
    let starts = log.lines().filter(|l| l.starts_with("start")).count();
    assert_eq!(starts, 1, "one process created the venv, the others waited for it: {log}");
    assert!(pythons.windows(2).all(|w| w[0] == w[1]), "all use the same venv: {pythons:?}");
    assert!(Path::new(&pythons[0]).is_file(), "{} exists", pythons[0]);
}
