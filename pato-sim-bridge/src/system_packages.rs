//! Debian packages a command needs and installs itself where they are missing (the renderer's
//! OpenGL libraries; for the tests, Chromium and the others), saying so in a line. Without root
//! it tries `sudo -n`; where neither may install, the error is the one line to run by hand.

use std::process::Command;
use std::sync::Mutex;

/// Installs `packages` with apt-get, after printing `why` (what needs them). One install at a
/// time per process.
pub fn install_debian(packages: &[&str], why: &str) -> Result<(), String> {
    static INSTALLING: Mutex<()> = Mutex::new(());
    let _one_at_a_time = INSTALLING.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let by_hand = format!("apt-get update && apt-get install -y {}", packages.join(" "));
    let root = Command::new("id").arg("-u").output().is_ok_and(|o| o.stdout.trim_ascii() == b"0");
    let apt = |args: &[&str]| -> Result<(), String> {
        let mut command = if root { Command::new("apt-get") } else { Command::new("sudo") };
        if !root {
            command.args(["-n", "apt-get"]);
        }
        let out = command.args(args).env("DEBIAN_FRONTEND", "noninteractive").output().map_err(|e| format!("cannot run apt-get ({e}); install them by hand: {by_hand}"))?;
        let said = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        out.status.success().then_some(()).ok_or_else(|| format!("`apt-get {}` failed ({}); install them by hand: {by_hand}", args.join(" "), crate::python_env::tail(said.trim_end(), 5)))
    };
    // Straight to stderr, past a test harness's capture, so the line shows in a passing run too.
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "installing Debian's {} (apt-get), which {why}", packages.join(", "));
    apt(&["update"])?;
    apt(&[&["install", "-y"][..], packages].concat())
}

/// The Debian packages of Mesa's software OpenGL through EGL, which the simulator's renderer
/// uses without a display or a GPU.
pub const RENDERER_PACKAGES: [&str; 3] = ["libegl1", "libegl-mesa0", "libgl1-mesa-dri"];

/// A worker that renders `options`' environment, checked with one small frame; where the
/// renderer's libraries are missing they are installed (once) and the worker started again.
/// None when the environment has no cameras.
pub fn spawn_renderer(options: &crate::WorkerOptions) -> Result<Option<crate::Worker>, crate::BridgeError> {
    let options = options.clone().rendering();
    let probe = |worker: &mut crate::Worker| {
        let first = worker.views().cameras[..1].to_vec();
        worker.render(&first, 16, 16, None).map(|_| ())
    };
    let mut worker = crate::Worker::spawn(&options)?;
    if worker.views().cameras.is_empty() {
        return Ok(None);
    }
    let Err(e) = probe(&mut worker) else { return Ok(Some(worker)) };
    let missing_gl = matches!(&e, crate::BridgeError::Refused { message, .. } if message.contains("GL") || message.contains("egl"));
    if !missing_gl {
        return Err(e);
    }
    drop(worker);
    install_debian(&RENDERER_PACKAGES, "the camera views need (MuJoCo's offscreen renderer through Mesa's EGL)").map_err(|hint| crate::BridgeError::Renderer { cause: e.to_string(), hint })?;
    let mut worker = crate::Worker::spawn(&options)?;
    probe(&mut worker)?;
    Ok(Some(worker))
}
