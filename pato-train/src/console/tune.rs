//! `pato-train console <config> --tune`: the calibration page. It shows every calibration
//! trajectory's two uncertainties over time, with the decision-point and unseen stretches
//! shaded, and the two thresholds as sliders; as they move, the page marks where the gate would
//! ask and shows the catch and false-ask shares. Nothing but those comparisons is recomputed:
//! it reads the signals `calibrate` stored. Save sends the two values here, which computes the
//! shares again in Rust (the page shows both) and writes the values in effect by hand, the
//! calibrated section untouched and the file before kept in the history beside it; "restore
//! calibrated" puts the calibrated values back in effect. The page lists the history.

use std::io::Write;
use std::net::{IpAddr, SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use pato_core::assist::{CalibrationTrajectory, Thresholds};
use pato_core::config::{ExperimentConfig, Method};
use pato_core::train::RunFolder;
use serde_json::{Value, json};

use super::server::{Access, STYLE, asset, cross_origin, guard};
use crate::stages;

const PAGE: &str = include_str!("page/tune.html");
const SCRIPT: &str = include_str!("page/tune.js");
/// A save request is two numbers.
const MAX_BODY: usize = 4096;

/// The tune page's command-line settings.
#[derive(Debug, Clone)]
pub struct TuneArgs {
    pub config: PathBuf,
    pub method: Option<Method>,
    pub port: u16,
    pub bind: IpAddr,
}

struct Tune {
    config: ExperimentConfig,
    method: Method,
    trajectories: Vec<CalibrationTrajectory>,
    thresholds: Thresholds,
}

type Shared = Arc<Mutex<Tune>>;

pub fn run(args: &TuneArgs) -> Result<()> {
    let config = stages::load(&args.config)?;
    let method = args.method.unwrap_or(Method::Pato);
    if !matches!(method, Method::Pato | Method::PatoFlat) {
        return Err(crate::exit_code::bad_input(format!("--tune sets the two thresholds of `pato` or `pato_flat`; `{method}` has none")));
    }
    let run = RunFolder::new(config.run_dir());
    let path = pato_core::assist::signals_path_for(&run, method);
    let trajectories = pato_core::assist::read_calibration_signals_for(&run, method)?
        .with_context(|| format!("no calibration signals at {}: run `pato-train calibrate {}` first", path.display(), args.config.display()))?;
    let thresholds = Thresholds::load_method(&config, method)?;
    let count = trajectories.len();
    let tune: Shared = Arc::new(Mutex::new(Tune { config, method, trajectories, thresholds }));
    let address = SocketAddr::new(args.bind, args.port);
    let listener = TcpListener::bind(address).with_context(|| format!("binding the tune page to {address} (is the port in use? choose another with --port)"))?;
    let address = listener.local_addr()?;
    let access = Arc::new(Access::new(address.ip(), address.port()));
    let host = if args.bind.is_unspecified() { "127.0.0.1".to_string() } else { args.bind.to_string() };
    println!("tune: {} ({count} trajectories of `{method}`; Ctrl-C ends)", access.url(&host));
    if !args.bind.is_loopback() {
        println!("tune: served on {address} to every machine that can reach it; the token in the address above is its password");
    }
    let app = axum::Router::new()
        .route("/", axum::routing::get(|| async { asset("text/html; charset=utf-8", PAGE) }))
        .route("/index.html", axum::routing::get(|| async { asset("text/html; charset=utf-8", PAGE) }))
        .route("/tune.js", axum::routing::get(|| async { asset("text/javascript; charset=utf-8", SCRIPT) }))
        .route("/console.css", axum::routing::get(|| async { asset("text/css; charset=utf-8", STYLE) }))
        .route("/tune.json", axum::routing::get(|State(t): State<Shared>| async move { json_response(StatusCode::OK, &t.lock().expect("tune").state()) }))
        .route("/thresholds", axum::routing::post(|State(t): State<Shared>, headers: HeaderMap, body: Bytes| async move { write(&t, &headers, |tune| tune.save(&body)) }))
        .route("/restore", axum::routing::post(|State(t): State<Shared>, headers: HeaderMap| async move { write(&t, &headers, |tune| tune.restore()) }))
        .with_state(tune)
        .fallback(|| async { (StatusCode::NOT_FOUND, "not part of the tune page") })
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY))
        .layer(axum::middleware::from_fn_with_state(access, guard));
    // Requests are served concurrently; a save and a data request take the state in turn.
    super::server::serve_in_background(listener, app, "tune")?;
    loop {
        std::thread::park();
    }
}

fn json_response(status: StatusCode, value: &Value) -> Response {
    (status, [(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-store")], value.to_string()).into_response()
}

/// A save or a restore, from the tune page only.
fn write(tune: &Shared, headers: &HeaderMap, f: impl FnOnce(&mut Tune) -> Result<Value>) -> Response {
    if cross_origin(headers) {
        return (StatusCode::FORBIDDEN, "thresholds are saved from the tune page only").into_response();
    }
    match f(&mut tune.lock().expect("tune")) {
        Ok(v) => json_response(StatusCode::OK, &v),
        Err(e) => json_response(StatusCode::BAD_REQUEST, &json!({ "error": format!("{e:#}") })),
    }
}

impl Tune {
    fn history(&self) -> Value {
        let run = RunFolder::new(self.config.run_dir());
        let folder = pato_core::assist::history_dir(&Thresholds::path_for(&run, self.method));
        match pato_core::assist::history(&run, self.method) {
            Ok(entries) => json!({ "folder": folder.display().to_string(), "files": entries }),
            Err(e) => json!({ "folder": folder.display().to_string(), "files": [], "error": format!("{e:#}") }),
        }
    }

    fn state(&self) -> Value {
        let th = &self.thresholds;
        let run = RunFolder::new(self.config.run_dir());
        json!({
            "calibrated_omega": th.calibrated_omega.value,
            "calibrated_gamma": th.calibrated_gamma.value,
            "history": self.history(),
            "experiment": self.config.name,
            "method": self.method.as_str(),
            "file": Thresholds::path_for(&run, self.method).display().to_string(),
            "per_segment": self.config.gate.unseen_per_segment,
            "omega": th.omega,
            "gamma": th.gamma,
            "omega_source": th.omega_source,
            "gamma_source": th.gamma_source,
            "rule": th.rule.to_string(),
            "trajectories": self.trajectories,
        })
    }

    /// Writes `{ "omega": .., "gamma": .. }` from the page by hand; answers how each does.
    fn save(&mut self, body: &[u8]) -> Result<Value> {
        let v: Value = serde_json::from_slice(body).context("a save is a JSON object with omega and gamma")?;
        let number = |key: &str| -> Result<f32> {
            let x = v.get(key).and_then(Value::as_f64).with_context(|| format!("`{key}` is missing or not a number"))? as f32;
            if !(x.is_finite() && x > 0.0) {
                anyhow::bail!("`{key}` must be a positive number, got {x}");
            }
            Ok(x)
        };
        let (omega, gamma) = (number("omega")?, number("gamma")?);
        let (th, backup) = pato_core::assist::write_by_hand(&self.config, self.method, omega, gamma)?;
        self.answer(th, backup, "by hand")
    }

    /// Puts the calibrated values back in effect; answers as a save does.
    fn restore(&mut self) -> Result<Value> {
        let (th, backup) = pato_core::assist::restore_calibrated(&self.config, self.method)?;
        self.answer(th, backup, "calibrated")
    }

    /// What the page shows after a write: the values in effect now with how each does (computed
    /// here, as pato-core computes them), the file, its history.
    fn answer(&mut self, th: Thresholds, backup: Option<PathBuf>, what: &str) -> Result<Value> {
        let run = RunFolder::new(self.config.run_dir());
        let written = Thresholds::path_for(&run, self.method);
        let (omega, gamma) = th.in_effect_choices(&self.trajectories, self.config.gate.unseen_per_segment);
        let before = backup.as_ref().map_or("unchanged".to_string(), |b| format!("the file before -> {}", b.display()));
        // Whoever started this may have stopped reading its output; the save stands regardless.
        let _ = writeln!(std::io::stdout(), "tune: omega {:.3e}, gamma {:.3e} {what} -> {} ({before})", omega.value, gamma.value, written.display());
        let overridden: Vec<&str> = [("gate.omega", self.config.gate.omega), ("gate.gamma", self.config.gate.gamma)].into_iter().filter(|(_, v)| v.is_some() && self.method == Method::Pato).map(|(k, _)| k).collect();
        self.thresholds = th;
        let answer = json!({
            "omega": omega,
            "gamma": gamma,
            "source": what,
            "written": written.display().to_string(),
            "backup": backup.map(|b| b.display().to_string()),
            "overridden_by_config": overridden,
            "history": self.history(),
        });
        let _ = std::io::stdout().flush();
        Ok(answer)
    }
}
