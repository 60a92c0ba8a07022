//! Finding or creating the Python interpreter that runs the simulator.
//!
//! On first use we create a virtual environment in a per-user cache, keyed by a hash of the pinned
//! requirements, so every clone of the project (and CI on the same machine) reuses it. The
//! `pato_sim` package itself is not installed: the worker runs it from this crate's `python/`
//! folder through `PYTHONPATH`, so edits to the simulator take effect without a reinstall.

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::Duration;

use sha2::{Digest, Sha256};

use crate::BridgeError;

/// The pinned requirements the venv is built from (also listed in `python/pyproject.toml`).
const REQUIREMENTS: &str = include_str!("../python/requirements.txt");

/// The folder that holds the `pato_sim` package: `$PATO_SIM_PATH`, else the checkout this
/// process runs in (found from cargo's `CARGO_MANIFEST_DIR` at run time, or the working
/// folder), else the one this crate was compiled in. The compile-time path alone is not enough:
/// a build shared between clones (one `CARGO_TARGET_DIR`) can carry another clone's path.
pub fn package_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("PATO_SIM_PATH") {
        return PathBuf::from(p);
    }
    let starts = [std::env::var_os("CARGO_MANIFEST_DIR").map(PathBuf::from), std::env::current_dir().ok()];
    for start in starts.into_iter().flatten() {
        for dir in start.ancestors() {
            let candidate = dir.join("pato-sim-bridge").join("python");
            if candidate.join("pato_sim").is_dir() {
                return candidate;
            }
        }
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python")
}

/// Where per-user caches live: `$PATO_CACHE_DIR`, else `$XDG_CACHE_HOME/pato`, else `~/.cache/pato`.
pub fn cache_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("PATO_CACHE_DIR") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(p).join("pato");
    }
    let home = std::env::var_os("HOME").map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    home.join(".cache").join("pato")
}

/// A short, stable key of the requirements, so a change of pins gets a fresh venv.
pub fn requirements_key() -> String {
    let digest = Sha256::digest(REQUIREMENTS.as_bytes());
    digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// A short key of the simulator this process runs: the pinned requirements and every source
/// file of the `pato_sim` package (its tests aside), so that a stage whose outputs came from
/// the simulator (calibration) sees when the physics, the tasks or the experts changed.
/// Files are hashed in path order, each with its path, so a rename counts as a change.
pub fn simulator_version() -> Result<String, BridgeError> {
    let package = package_dir();
    check_package(&package)?;
    let mut files = vec![];
    let mut folders = vec![package.join("pato_sim")];
    while let Some(dir) = folders.pop() {
        let entries = fs::read_dir(&dir).map_err(|e| BridgeError::Setup { dir: dir.clone(), step: "reading the simulator's sources".into(), output: e.to_string() })?;
        for entry in entries.flatten() {
            let path = entry.path();
            let name = entry.file_name();
            if path.is_dir() {
                if name != "tests" && name != "__pycache__" {
                    folders.push(path);
                }
            } else if path.extension().is_some_and(|e| e == "py" || e == "xml") {
                files.push(path);
            }
        }
    }
    files.sort();
    let mut hash = Sha256::new();
    hash.update(REQUIREMENTS.as_bytes());
    for path in &files {
        let bytes = fs::read(path).map_err(|e| BridgeError::Setup { dir: path.clone(), step: "reading the simulator's sources".into(), output: e.to_string() })?;
        hash.update(path.strip_prefix(&package).unwrap_or(path).to_string_lossy().as_bytes());
        hash.update((bytes.len() as u64).to_le_bytes());
        hash.update(&bytes);
    }
    Ok(hash.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect())
}

/// The interpreter to run workers with: `$PATO_PYTHON` if set, else the project's venv
/// (created on first call). The answer is computed once per process.
pub fn python() -> Result<PathBuf, BridgeError> {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    // The error is kept as text so every caller in this process sees the same failure.
    let resolved = PYTHON.get_or_init(|| resolve().map_err(|e| e.to_string()));
    resolved.clone().map_err(|message| BridgeError::Setup {
        dir: cache_dir(),
        step: "preparing Python".into(),
        output: message,
    })
}

/// A command running the project's Python with the `pato_sim` package importable.
pub fn python_command() -> Result<Command, BridgeError> {
    let package = package_dir();
    check_package(&package)?;
    let mut cmd = Command::new(python()?);
    let mut path = package.into_os_string();
    if let Some(old) = std::env::var_os("PYTHONPATH").filter(|p| !p.is_empty()) {
        path.push(":");
        path.push(old);
    }
    cmd.env("PYTHONPATH", path).env("PYTHONUNBUFFERED", "1");
    // numpy may round differently in its AVX-512 loops than in its AVX2 ones (its float64
    // exp, log, sin and more have AVX-512 versions). With them off, every x86-64 machine with
    // AVX2 runs the same loops. A guard, not a measured fix: D_pre of both environments came
    // out byte for byte the same with and without it, and under an emulated AVX2 CPU. Groups
    // a machine lacks are ignored. A caller's own choice stands.
    if std::env::var_os("NPY_DISABLE_CPU_FEATURES").is_none() {
        cmd.env("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL AVX512_SPR");
    }
    Ok(cmd)
}

/// Without this, a missing package shows only as the worker exiting at its handshake (and the
/// compile-time fallback of `package_dir` can name a clone that no longer exists).
fn check_package(dir: &Path) -> Result<(), BridgeError> {
    if dir.join("pato_sim").join("worker.py").is_file() { Ok(()) } else { Err(BridgeError::PackageNotFound(dir.to_path_buf())) }
}

fn resolve() -> Result<PathBuf, BridgeError> {
    if let Some(p) = std::env::var_os("PATO_PYTHON") {
        let p = PathBuf::from(p);
        check_runs(&p).map_err(|e| BridgeError::PythonNotFound(format!("PATO_PYTHON={}: {e}", p.display())))?;
        return Ok(p);
    }
    ensure_venv(&cache_dir().join("venvs").join(requirements_key()))
}

fn check_runs(python: &Path) -> Result<String, String> {
    let out = Command::new(python)
        .arg("--version")
        .stdin(Stdio::null())
        .output()
        .map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Creates the venv in `dir` unless a complete one is there. Safe against several processes
/// doing this at once (a file lock), and against a half-made venv from an interrupted run (a
/// marker written last).
fn ensure_venv(dir: &Path) -> Result<PathBuf, BridgeError> {
    let python = dir.join("bin").join("python");
    let marker = dir.join(".pato-complete");
    if marker.exists() {
        return Ok(python);
    }
    let parent = dir.parent().expect("venv dir has a parent");
    let setup_err = |step: &str, output: String| BridgeError::Setup {
        dir: dir.to_path_buf(),
        step: step.to_string(),
        output,
    };
    fs::create_dir_all(parent).map_err(|e| setup_err("creating the cache folder", e.to_string()))?;
    let lock = File::create(parent.join(format!("{}.lock", requirements_key())))
        .map_err(|e| setup_err("creating the lock file", e.to_string()))?;
    lock.lock().map_err(|e| setup_err("locking", e.to_string()))?;
    if marker.exists() {
        return Ok(python); // another process finished it while we waited
    }

    let base = std::env::var_os("PATO_BASE_PYTHON").unwrap_or_else(|| "python3".into());
    let version = check_runs(Path::new(&base)).map_err(|e| {
        BridgeError::PythonNotFound(format!("`{}`: {e}", Path::new(&base).display()))
    })?;
    if dir.exists() {
        fs::remove_dir_all(dir).map_err(|e| setup_err("removing an incomplete venv", e.to_string()))?;
    }
    let spinner = spinner(format!("creating the simulator's Python environment ({version}) in {}", dir.display()));
    run_logged(Command::new(&base).args(["-m", "venv"]).arg(dir))
        .map_err(|out| setup_err("creating the venv (on Debian: apt-get install python3-venv)", out))?;
    let requirements = dir.join("requirements.txt");
    fs::write(&requirements, REQUIREMENTS).map_err(|e| setup_err("writing requirements.txt", e.to_string()))?;
    spinner.set_message(format!("installing mujoco, dm-control, numpy, pyarrow and pandas into {}", dir.display()));
    run_logged(
        Command::new(&python)
            .args(["-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-r"])
            .arg(&requirements),
    )
    .map_err(|out| {
        let hint = if out.contains("NewConnectionError") || out.contains("No matching distribution") || out.contains("Could not find a version") {
            "installing the requirements: the package registry could not be reached or has no matching release"
        } else {
            "installing the requirements"
        };
        setup_err(hint, out)
    })?;
    spinner.set_message("checking that mujoco and dm_control import");
    run_logged(Command::new(&python).args(["-c", "import mujoco, dm_control.mjcf, numpy"]))
        .map_err(|out| setup_err("importing mujoco and dm_control", out))?;
    fs::write(&marker, REQUIREMENTS).map_err(|e| setup_err("writing the completion marker", e.to_string()))?;
    spinner.finish_with_message(format!("simulator Python environment ready in {}", dir.display()));
    Ok(python)
}

/// Runs a set-up command, returning its combined output as the error when it fails.
fn run_logged(cmd: &mut Command) -> Result<(), String> {
    let out = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .map_err(|e| format!("cannot run {cmd:?}: {e}"))?;
    if out.status.success() {
        return Ok(());
    }
    let mut text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.push_str(&String::from_utf8_lossy(&out.stderr));
    Err(tail(&text, 30))
}

/// The last `n` lines of `text`.
pub(crate) fn tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn spinner(message: String) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new_spinner();
    bar.enable_steady_tick(Duration::from_millis(120));
    bar.set_message(message);
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_package_is_found_in_the_checkout_and_a_folder_without_it_is_named() {
        check_package(&package_dir()).expect("this checkout has the package");
        let empty = tempfile::tempdir().unwrap();
        let err = check_package(empty.path()).unwrap_err();
        assert!(matches!(&err, BridgeError::PackageNotFound(dir) if dir == empty.path()), "{err}");
        assert!(err.to_string().contains("PATO_SIM_PATH"), "says how to fix it: {err}");
    }
}
