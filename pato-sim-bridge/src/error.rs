use std::path::PathBuf;
use std::time::Duration;

/// Everything that can go wrong between us and a simulator worker. Each variant names its cause;
/// the ones that involve the worker carry the tail of its stderr, which is where Python says why.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("cannot find python3 on PATH (install Python 3.9 or newer, or set PATO_PYTHON to an interpreter that has mujoco and dm-control): {0}")]
    PythonNotFound(String),

    #[error("setting up the simulator's Python environment in {dir} failed while {step}:\n{output}")]
    Setup { dir: PathBuf, step: String, output: String },

    #[error("the camera views cannot render: {cause}\n{hint}")]
    Renderer { cause: String, hint: String },

    #[error("cannot find the simulator package: {0} has no `pato_sim/worker.py`; run from inside the PATO checkout, or set PATO_SIM_PATH to its `pato-sim-bridge/python` folder")]
    PackageNotFound(PathBuf),

    #[error("cannot start the simulator worker `{command}`: {source}")]
    Spawn {
        command: String,
        #[source]
        source: std::io::Error,
    },

    #[error("simulator worker `{env}` exited ({status}) while answering `{request}`; its stderr ends with:\n{stderr}")]
    WorkerExited { env: String, request: String, status: String, stderr: String },

    #[error("simulator worker `{env}` gave no answer to `{request}` within {timeout:?}; it was stopped. Its stderr ends with:\n{stderr}")]
    Timeout { env: String, request: String, timeout: Duration, stderr: String },

    #[error("simulator worker `{env}` broke the protocol answering `{request}`: {detail}\n  line: {line}")]
    Protocol { env: String, request: String, detail: String, line: String },

    #[error("simulator worker `{env}` refused `{request}`: {message}")]
    Refused { env: String, request: String, message: String },

    /// A number the worker sent that is not finite where it arrives (a value beyond f32's range
    /// becomes infinite here): the simulation blew up, and nothing downstream may see it.
    #[error("simulator worker `{env}` answered `{request}`{} with a non-finite value: {detail}", step.map(|s| format!(" at step {s} of its episode")).unwrap_or_default())]
    NonFinite { env: String, request: String, step: Option<usize>, detail: String },

    #[error("invalid action for `{env}`: {reason}")]
    InvalidAction { env: String, reason: String },

    #[error("I/O with simulator worker `{env}` failed: {source}")]
    Io {
        env: String,
        #[source]
        source: std::io::Error,
    },
}
