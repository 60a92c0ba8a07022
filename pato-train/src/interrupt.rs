//! Ctrl-C (SIGINT) and SIGTERM (a scheduler's stop) end the binary at once with a message saying
//! what is kept and how to resume. Stopping at once is safe because every stored unit (episode,
//! checkpoint, result, session folder) is committed by a rename: the unit in progress exists only
//! in memory or in a temporary file that no reader looks at. The simulator workers end on their
//! own: they get the same Ctrl-C, and in any case their stdin closes with this process.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

/// Written by the handler, so formatted beforehand (a handler may not allocate).
static MESSAGE: OnceLock<Vec<u8>> = OnceLock::new();

/// Installs the handler; `command` is the command line to repeat to resume.
pub fn install(command: &str) {
    let message = format!(
        "\npato-train: interrupted. Finished units (episodes, checkpoints, results, sessions) are kept; the one in progress was discarded. Resume with: {command}\n"
    );
    let _ = MESSAGE.set(message.into_bytes());
    let handler = on_signal as extern "C" fn(libc::c_int);
    // SAFETY: the handler only calls async-signal-safe functions (write, _exit) on a buffer
    // that was complete before it was installed.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
}

extern "C" fn on_signal(signal: libc::c_int) {
    if let Some(message) = MESSAGE.get() {
        // SAFETY: write(2) and _exit(2) are async-signal-safe; the buffer lives for the process.
        unsafe {
            libc::write(libc::STDERR_FILENO, message.as_ptr().cast(), message.len());
        }
    }
    // The shell's convention for "ended by this signal".
    unsafe { libc::_exit(128 + signal) }
}

/// The flag the first signal sets instead of ending the process (a console session ends and
/// writes what the person collected); a second signal ends the process as usual.
static STOP: OnceLock<&'static AtomicBool> = OnceLock::new();

/// From now on the first Ctrl-C sets `flag` instead of ending the process.
pub fn stop_instead(flag: &'static AtomicBool) {
    let _ = STOP.set(flag);
    let handler = on_signal_stop as extern "C" fn(libc::c_int);
    // SAFETY: the handler only reads a set OnceLock, stores an atomic, or calls `on_signal`.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
}

extern "C" fn on_signal_stop(signal: libc::c_int) {
    match STOP.get() {
        Some(flag) if !flag.swap(true, Ordering::SeqCst) => {
            const NOTE: &[u8] = b"\npato-train: ending the session and writing it; press Ctrl-C again to abandon it\n";
            // SAFETY: write(2) is async-signal-safe.
            unsafe {
                libc::write(libc::STDERR_FILENO, NOTE.as_ptr().cast(), NOTE.len());
            }
        }
        _ => on_signal(signal),
    }
}
