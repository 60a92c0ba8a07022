//! The web console end to end: the real binary serves the real blocks simulator to headless
//! Chromium, driven through WebDriver (`chromedriver`, Debian's `chromium-driver`; the test
//! installs both where they are missing). The browser does what a person does (waits for a red indicator, takes over,
//! holds keys, hands back, plays the side task, ends the session) and the test then reads the
//! session folder the binary wrote.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use pato_core::data::Dataset;
use pato_core::fleet::{EventKind, EventLog};
use serde_json::{Value, json};

/// Long enough for a loaded CI machine; a wait that runs out fails the test with what the page
/// showed, it is no measurement.
const PATIENCE: Duration = Duration::from_secs(120);

mod common;
use common::{TINY_GATE, pato_train, tiny_config};

/// A process ended when the test ends, however it ends.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A WebDriver session in headless Chromium.
struct Browser {
    port: u16,
    session: String,
    _driver: Reaped,
}

impl Browser {
    fn start() -> Self {
        let driver = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| {
            common::ensure_debian_packages(&[("chromium", "chromium"), ("chromedriver", "chromium-driver")]).unwrap_or_else(|why| panic!("the browser test needs Chromium: {why}"));
            "chromedriver".into()
        });
        let port = free_port();
        let child = Command::new(&driver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start `{driver}` ({e}): install Debian's chromium and chromium-driver, or set CHROMEDRIVER"));
        let driver = Reaped(child);
        let start = Instant::now();
        while http(port, "GET", "/status", None).is_err() {
            assert!(start.elapsed() < PATIENCE, "chromedriver did not come up on port {port}");
            std::thread::sleep(Duration::from_millis(100));
        }
        // `rebind.test` resolves to this machine, as a DNS-rebinding attacker's name would.
        let args = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1500,1050", "--host-resolver-rules=MAP rebind.test 127.0.0.1"];
        let mut options = json!({ "args": args });
        if let Ok(binary) = std::env::var("CHROMIUM") {
            options["binary"] = json!(binary);
        }
        let caps = json!({ "capabilities": { "alwaysMatch": { "browserName": "chrome", "goog:chromeOptions": options } } });
        let value = http(port, "POST", "/session", Some(caps)).expect("a WebDriver session");
        let session = value["value"]["sessionId"].as_str().unwrap_or_else(|| panic!("no session id: {value}")).to_string();
        Self { port, session, _driver: driver }
    }

    fn call(&self, method: &str, path: &str, body: Value) -> Value {
        let body = (method != "GET").then_some(body);
        let value = http(self.port, method, &format!("/session/{}{path}", self.session), body).unwrap_or_else(|e| panic!("WebDriver {method} {path}: {e}"));
        if value["value"].get("error").is_some() {
            panic!("WebDriver {method} {path}: {value}");
        }
        value["value"].clone()
    }

    fn open(&self, url: &str) {
        self.call("POST", "/url", json!({ "url": url }));
    }

    fn script(&self, script: &str) -> Value {
        self.call("POST", "/execute/sync", json!({ "script": script, "args": [] }))
    }

    /// Waits until `condition` (a JavaScript expression) is true on the page.
    fn wait_for(&self, what: &str, condition: &str) {
        let start = Instant::now();
        loop {
            // The page may not have drawn the element yet.
            if self.script(&format!("try {{ return !!({condition}); }} catch (e) {{ return false; }}")) == json!(true) {
                return;
            }
            if start.elapsed() > PATIENCE {
                let notices = self.script("return document.getElementById('notices').innerText;");
                panic!("waited in vain for {what} ({condition}); the page's messages: {notices}");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Presses `keys` (WebDriver key values) together, holds them for `hold`, releases them.
    fn hold(&self, keys: &[&str], hold: Duration) {
        let mut actions: Vec<Value> = keys.iter().map(|k| json!({ "type": "keyDown", "value": k })).collect();
        actions.push(json!({ "type": "pause", "duration": hold.as_millis() as u64 }));
        actions.extend(keys.iter().map(|k| json!({ "type": "keyUp", "value": k })));
        self.call("POST", "/actions", json!({ "actions": [{ "type": "key", "id": "keyboard", "actions": actions }] }));
    }

    fn press(&self, key: &str) {
        self.hold(&[key], Duration::from_millis(50));
    }

    fn click(&self, css: &str) {
        let found = self.call("POST", "/element", json!({ "using": "css selector", "value": css }));
        let id = found.as_object().and_then(|o| o.values().next()).and_then(|v| v.as_str()).unwrap_or_else(|| panic!("no element {css}: {found}")).to_string();
        self.call("POST", &format!("/element/{id}/click"), json!({}));
    }

    fn screenshot(&self, path: &Path) {
        let png = self.call("GET", "/screenshot", json!({}));
        let bytes = decode_base64(png.as_str().expect("base64"));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, bytes).unwrap();
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = http(self.port, "DELETE", &format!("/session/{}", self.session), None);
    }
}

/// One HTTP/1.1 exchange with chromedriver on 127.0.0.1 (JSON in, JSON out): the WebDriver
/// wire protocol needs no more. The body is read by its length: chromedriver keeps the
/// connection open.
fn http(port: u16, method: &str, path: &str, body: Option<Value>) -> Result<Value, String> {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(("127.0.0.1", port)).map_err(|e| e.to_string())?;
    stream.set_read_timeout(Some(PATIENCE)).map_err(|e| e.to_string())?;
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let request = format!("{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len());
    stream.write_all(request.as_bytes()).map_err(|e| e.to_string())?;
    let mut reader = BufReader::new(stream);
    let mut head = String::new();
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).map_err(|e| e.to_string())? == 0 || line == "\r\n" {
            break;
        }
        head.push_str(&line);
    }
    let header = |name: &str| head.lines().find_map(|l| l.split_once(':').filter(|(k, _)| k.trim().eq_ignore_ascii_case(name)).map(|(_, v)| v.trim().to_string()));
    let mut content = vec![];
    if let Some(n) = header("content-length") {
        content.resize(n.parse::<usize>().map_err(|e| e.to_string())?, 0);
        reader.read_exact(&mut content).map_err(|e| e.to_string())?;
    } else if header("transfer-encoding").is_some_and(|v| v.eq_ignore_ascii_case("chunked")) {
        loop {
            let mut size = String::new();
            reader.read_line(&mut size).map_err(|e| e.to_string())?;
            let n = usize::from_str_radix(size.trim(), 16).map_err(|e| format!("{e}: {size:?}"))?;
            let mut chunk = vec![0u8; n + 2];
            reader.read_exact(&mut chunk).map_err(|e| e.to_string())?;
            if n == 0 {
                break;
            }
            content.extend_from_slice(&chunk[..n]);
        }
    } else {
        reader.read_to_end(&mut content).map_err(|e| e.to_string())?;
    }
    let content = String::from_utf8_lossy(&content);
    serde_json::from_str(&content).map_err(|e| format!("{e}: {head} {content}"))
}

fn decode_base64(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let digits: Vec<u8> = text.bytes().filter(|c| !c.is_ascii_whitespace() && *c != b'=').map(value).collect();
    let mut out = Vec::with_capacity(digits.len() * 3 / 4);
    for chunk in digits.chunks(4) {
        let n = chunk.iter().enumerate().fold(0u32, |acc, (k, &d)| acc | (u32::from(d) << (18 - 6 * k)));
        out.extend(n.to_be_bytes()[1..chunk.len()].iter());
    }
    out
}

/// `pato-train console` running, and the lines it prints.
struct Console {
    process: Reaped,
    lines: Receiver<String>,
    printed: Vec<String>,
}

impl Console {
    fn start(config: &Path, method: &str, robots: usize) -> (Self, String) {
        Self::start_with(config, method, robots, &[])
    }

    fn start_with(config: &Path, method: &str, robots: usize, extra: &[&str]) -> (Self, String) {
        let child = Command::new(env!("CARGO_BIN_EXE_pato-train"))
            .args(["console", config.to_str().unwrap(), "--method", method, "--robots", &robots.to_string(), "--port", "0", "--minutes", "5"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("pato-train console starts");
        let mut process = Reaped(child);
        let (tx, lines) = channel();
        let stdout = process.0.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                println!("[console] {line}");
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut console = Self { process, lines, printed: vec![] };
        let line = console.line_with("http://");
        let url = line.split_whitespace().find(|w| w.starts_with("http://")).unwrap().to_string();
        (console, url)
    }

    fn line_with(&mut self, needle: &str) -> String {
        let start = Instant::now();
        loop {
            if let Some(l) = self.printed.iter().find(|l| l.contains(needle)) {
                return l.clone();
            }
            match self.lines.recv_timeout(Duration::from_millis(200)) {
                Ok(l) => self.printed.push(l),
                Err(_) if start.elapsed() > PATIENCE => panic!("the console never printed {needle:?}: {:?}", self.printed),
                Err(_) => {}
            }
            if let Ok(Some(status)) = self.process.0.try_wait()
                && !status.success()
            {
                while let Ok(l) = self.lines.try_recv() {
                    self.printed.push(l);
                }
                panic!("the console ended with {status}: {:?}", self.printed);
            }
        }
    }

    /// Waits for the process to end on its own; returns the session folder it printed.
    fn finish(mut self) -> PathBuf {
        let line = self.line_with(" -> ");
        let start = Instant::now();
        loop {
            match self.process.0.try_wait().unwrap() {
                Some(status) => {
                    assert!(status.success(), "{status}: {:?}", self.printed);
                    break;
                }
                None if start.elapsed() > PATIENCE => panic!("the console did not end: {:?}", self.printed),
                None => std::thread::sleep(Duration::from_millis(100)),
            }
        }
        PathBuf::from(line.rsplit(" -> ").next().unwrap().trim())
    }
}

const LAMP: &str = "document.querySelector('#robot-0 .lamp').dataset.state";

fn end_session(browser: &Browser) {
    browser.click("#end-session");
    browser.call("POST", "/alert/accept", json!({}));
    browser.wait_for("the session's end", "!document.getElementById('ended').hidden");
}

fn events(dir: &Path) -> EventLog {
    EventLog::read(&dir.join("events.parquet")).unwrap()
}

#[test]
fn a_person_at_the_browser_console_collects_and_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("console.toml");
    // Tiny budgets: the console's plumbing is under test, not the policy.
    let text = tiny_config("console", "", "[fleet]\noutput_dir = \"collected\"\nq_rollouts = 2\nintended_tasks = [\"stack_left\"]\n");
    std::fs::write(&config, text).unwrap();
    let browser = Browser::start();

    // Unassisted, two robots: both ask from the start (red), the person drives one.
    let (console, url) = Console::start(&config, "unassisted", 2);
    browser.open(&url);
    browser.wait_for("a red indicator", &format!("{LAMP} === 'asking'"));
    let reason = browser.script("return document.querySelector('#robot-0 .lamp').dataset.reason;");
    assert_eq!(reason, json!("teleoperation"));
    browser.press("t");
    browser.wait_for("the green indicator on robot 1", &format!("{LAMP} === 'driven'"));
    // The selected robot's cameras, large, from MuJoCo's renderer; the other's as a thumbnail.
    browser.wait_for("robot 1's camera views", "['front', 'wrist', 'top'].every(c => ((window.cameraFrames[0] || {})[c] || {}).thumbnail === false)");
    browser.wait_for("robot 2's thumbnail", "document.querySelector('#robot-1 .thumb').src.startsWith('data:image/jpeg')");
    let front = "return document.querySelector('#camera-views img[data-camera=\"front\"]').src;";
    let before = browser.script(front);
    // Away from the person (+y) and up, then close the gripper.
    browser.hold(&["w", "r"], Duration::from_millis(1500));
    browser.wait_for("a front view of the moved gripper", &format!("document.querySelector('#camera-views img[data-camera=\"front\"]').src !== {before}"));
    let shown = browser.script("return window.cameraFrames[0].front.count;").as_u64().unwrap();
    assert!(shown >= 5, "the front view kept coming while the arm moved: {shown} frames");
    browser.press("\u{E00D}");
    // No policy to hand back to: refused with a message, the session goes on.
    browser.press("h");
    browser.wait_for("the refusal", "document.getElementById('notices').innerText.includes('no policy')");
    browser.wait_for("robot 2 still asking", "document.querySelector('#robot-1 .lamp').dataset.state === 'asking'");
    let shot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("console/console.png");
    browser.screenshot(&shot);
    // The side task replaces the robot view; three right answers and one wrong.
    browser.press("v");
    browser.wait_for("the side task", "!document.getElementById('side-view').hidden && document.getElementById('robots-view').hidden");
    let odd = "const t = [...document.querySelectorAll('#item span')].map(s => s.textContent); return t.findIndex(c => t.filter(d => d === c).length === 1);";
    for k in 1..=3 {
        let at = browser.script(odd).as_i64().expect("an odd character");
        if k == 2 {
            browser.click(&format!("#item span[data-pos=\"{}\"]", (at + 1) % 14));
            browser.wait_for("the miss", "document.getElementById('side-misses').textContent === '1'");
        }
        browser.click(&format!("#item span[data-pos=\"{at}\"]"));
        browser.wait_for("the answer to count", &format!("document.getElementById('side-count').textContent === '{k}'"));
    }
    browser.press("v");
    browser.wait_for("the robot view", "!document.getElementById('robots-view').hidden");
    end_session(&browser);
    let session = console.finish();
    assert!(session.starts_with(dir.path().join("collected")) && session.file_name().unwrap().to_str().unwrap().starts_with("console-unassisted-r2"), "{}", session.display());

    let log = events(&session);
    let takeover = log.events.iter().find(|e| e.kind == EventKind::Takeover).expect("a takeover");
    assert_eq!((takeover.robot, takeover.reason.as_deref()), (Some(0), Some("teleoperation")));
    assert_eq!(log.count(EventKind::SideTaskAnswer), 3);
    assert_eq!(log.events.iter().filter(|e| e.kind == EventKind::ViewSwitch).map(|e| e.detail.clone().unwrap()).collect::<Vec<_>>(), ["side_task", "robots"]);
    let metrics: Value = serde_json::from_str(&std::fs::read_to_string(session.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["side_tasks"], 3, "{metrics}");
    assert_eq!(metrics["robots"], 2);
    let episodes = Dataset::open(&session.join("dataset")).unwrap().load_episodes().unwrap();
    let driven: Vec<_> = episodes.iter().flat_map(|e| &e.frames).filter(|f| f.intervention).collect();
    assert!(!driven.is_empty(), "frames with intervention = true");
    assert!(driven.iter().any(|f| f.action[1] > 0.0 && f.action[2] > 0.0), "the held keys moved the gripper +y and up");
    assert!(driven.iter().any(|f| f.action[3] > 0.0), "the space bar closed the gripper");
    // Nobody drove robot 2: it held still, nothing recorded.
    assert!(episodes.iter().all(|e| e.frames.iter().all(|f| f.intervention)), "under unassisted every recorded frame is the person's");

    // A policy that never asks: taking over is the override; the hand-back returns control.
    let out = pato_train(&["generate", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = pato_train(&["train", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (console, url) = Console::start(&config, "pato_no_uncertainty", 1);
    browser.open(&url);
    browser.wait_for("the robot working on its own", "document.getElementById('robot-0').dataset.status === 'autonomous'");
    browser.press("t");
    browser.wait_for("the override", &format!("{LAMP} === 'driven'"));
    browser.hold(&["a"], Duration::from_millis(1000));
    // A closed tab stops the robot under control; the reopened page takes it over again.
    browser.open("about:blank");
    std::thread::sleep(Duration::from_millis(500));
    browser.open(&url);
    browser.wait_for("the robot still under control, nobody driving", &format!("{LAMP} === 'controlled'"));
    browser.press("t");
    browser.wait_for("the robot driven again", &format!("{LAMP} === 'driven'"));
    browser.press("h");
    browser.wait_for("the hand-back", "document.getElementById('robot-0').dataset.status === 'autonomous'");
    end_session(&browser);
    let session = console.finish();
    let log = events(&session);
    assert_eq!(log.count(EventKind::Override), 1);
    let takeover = log.events.iter().find(|e| e.kind == EventKind::Takeover).expect("a takeover");
    assert_eq!(takeover.reason.as_deref(), Some("override"));
    let handback = log.events.iter().find(|e| e.kind == EventKind::Handback).expect("a hand-back");
    assert!(handback.time > takeover.time && handback.detail.as_deref() == Some("operator"), "{handback:?}");
    let episodes = Dataset::open(&session.join("dataset")).unwrap().load_episodes().unwrap();
    let frames: Vec<_> = episodes.iter().flat_map(|e| &e.frames).collect();
    assert!(frames.iter().any(|f| f.intervention && f.action[0] < 0.0), "the held key moved the gripper -x");
    assert!(frames.iter().any(|f| !f.intervention), "the policy drove before and after");
    assert!(shot.exists());
    println!("screenshot: {}", shot.display());
}

#[test]
fn the_tune_page_moves_a_threshold_and_saves_what_it_shows() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tune.toml");
    // Its own reports folder: calibration writes plots, which must stay in the test's folder.
    let text = tiny_config("tune", "", &format!("{TINY_GATE}[fleet]\nq_rollouts = 2\n"));
    std::fs::write(&config, text).unwrap();
    let c = config.to_str().unwrap();
    for stage in ["generate", "train", "calibrate"] {
        let out = pato_train(&[stage, c]);
        assert!(out.status.success(), "{stage}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let thresholds = dir.path().join("run/thresholds.toml");
    let original = std::fs::read(&thresholds).unwrap();

    let child = Command::new(env!("CARGO_BIN_EXE_pato-train")).args(["console", c, "--tune", "--port", "0"]).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().unwrap();
    let mut process = Reaped(child);
    let mut first = String::new();
    let mut stdout = BufReader::new(process.0.stdout.take().unwrap());
    stdout.read_line(&mut first).unwrap();
    // Keep reading what it prints, as a terminal would.
    std::thread::spawn(move || stdout.lines().map_while(Result::ok).for_each(|l| println!("[tune] {l}")));
    let url = first.split_whitespace().find(|w| w.starts_with("http://")).unwrap_or_else(|| panic!("no address in {first:?}")).to_string();
    // A connection that opens and says nothing holds nobody up: the data comes at once.
    let address = url.trim_start_matches("http://").trim_end_matches('/').to_string();
    let _idle = std::net::TcpStream::connect(&address).unwrap();
    let port: u16 = address.rsplit(':').next().unwrap().parse().unwrap();
    // A server serving one connection at a time would answer nothing until the idle one closed:
    // the request would run into its read timeout.
    let data = http(port, "GET", "/tune.json", None).expect("the tune data beside an idle connection");
    assert!(data["trajectories"].is_array(), "{data}");
    let browser = Browser::start();
    browser.open(&url);
    browser.wait_for("the signals", "document.body.dataset.ready === 'true'");
    let shown = |key: &str| browser.script(&format!("return Object.assign({{}}, document.getElementById('{key}-shares').dataset);"));
    let before = shown("omega");

    // Drag omega's slider a quarter of its width to the left: a lower threshold asks more.
    let slider = browser.call("POST", "/element", json!({ "using": "css selector", "value": "#omega-slider" }));
    let width = browser.script("return document.getElementById('omega-slider').getBoundingClientRect().width;").as_f64().unwrap();
    let pointer = json!([
        { "type": "pointerMove", "origin": slider, "x": 0, "y": 0 },
        { "type": "pointerDown", "button": 0 },
        { "type": "pointerMove", "origin": "pointer", "x": -(width / 4.0) as i64, "y": 0, "duration": 300 },
        { "type": "pointerUp", "button": 0 },
    ]);
    browser.call("POST", "/actions", json!({ "actions": [{ "type": "pointer", "id": "mouse", "parameters": { "pointerType": "mouse" }, "actions": pointer }] }));
    let after = shown("omega");
    let value = |v: &Value| v["value"].as_str().unwrap().parse::<f32>().unwrap();
    let count = |v: &Value, k: &str| v[k].as_str().unwrap().parse::<usize>().unwrap();
    assert!(value(&after) < value(&before), "dragged left: {before} -> {after}");
    assert!(count(&after, "falseAsks") >= count(&before, "falseAsks"), "{before} -> {after}");

    // The page's shares are pato-core's for the same value.
    let run = pato_core::train::RunFolder::new(dir.path().join("run"));
    let trajectories = pato_core::assist::read_calibration_signals(&run).unwrap().unwrap();
    let ((tp, tn), _) = pato_core::assist::labelled_values(&trajectories, true);
    let rust = pato_core::assist::ThresholdChoice::at(value(&after), &tp, &tn);
    assert_eq!((count(&after, "caught"), count(&after, "shouldAsk"), count(&after, "falseAsks"), count(&after, "shouldNotAsk")), (rust.caught, rust.should_ask, rust.false_asks, rust.should_not_ask));

    browser.click("#save");
    browser.wait_for("the save", "document.getElementById('saved').dataset.answer");
    let answer: Value = serde_json::from_str(browser.script("return document.getElementById('saved').dataset.answer;").as_str().unwrap()).unwrap();
    assert_eq!(answer["omega"]["caught"], json!(rust.caught), "{answer}");
    assert_eq!(answer["omega"]["false_asks"], json!(rust.false_asks), "{answer}");
    let written: toml::Value = toml::from_str(&std::fs::read_to_string(&thresholds).unwrap()).unwrap();
    assert_eq!(written["omega"].as_float().unwrap() as f32, value(&after), "{written}");
    assert_eq!((written["omega_source"].as_str(), written["rule"].as_str()), (Some("by hand"), Some("max_margin")), "the calibrated section stays: {written}");
    let history = dir.path().join("run/thresholds.history");
    let kept: Vec<_> = std::fs::read_dir(&history).unwrap().flatten().map(|e| e.path()).collect();
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert_eq!(std::fs::read(&kept[0]).unwrap(), original, "the file before is kept in the history");
    browser.wait_for("the history listed", "document.querySelectorAll('#history-list li').length === 1");
    // The gate loads what was saved.
    let loaded = pato_core::assist::Thresholds::load(&pato_core::config::ExperimentConfig::load(&config).unwrap()).unwrap();
    assert_eq!((loaded.omega, loaded.omega_source.as_str()), (value(&after), "by hand"));
    // "Restore calibrated" puts the calibration's values back, on the page and in the file.
    browser.script("document.getElementById('saved').dataset.answer = '';");
    browser.click("#restore");
    browser.wait_for("the restore", "document.getElementById('saved').dataset.answer");
    let restored = pato_core::assist::Thresholds::load(&pato_core::config::ExperimentConfig::load(&config).unwrap()).unwrap();
    assert_eq!((restored.omega, restored.omega_source.as_str()), (restored.calibrated_omega.value, "calibrated"));
    assert_eq!(value(&shown("omega")), restored.omega, "the page shows the restored value");
    browser.wait_for("both files listed", "document.querySelectorAll('#history-list li').length === 2");
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("tune.png");
    browser.screenshot(&shot);
    println!("screenshot: {}", shot.display());
}

#[test]
fn two_pages_hold_a_robot_each_a_closed_drivers_robot_stops_and_a_rebinding_host_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("console.toml");
    std::fs::write(&config, tiny_config("console", "", "[fleet]\noutput_dir = \"collected\"\nintended_tasks = [\"stack_left\"]\n")).unwrap();
    let (a, b) = (Browser::start(), Browser::start());
    let (console, url) = Console::start(&config, "unassisted", 2);
    a.open(&url);
    b.open(&url);
    a.wait_for("robot 1 asking", &format!("{LAMP} === 'asking'"));
    b.wait_for("robot 2 asking", "document.querySelector('#robot-1 .lamp').dataset.state === 'asking'");
    // Page A holds robot 1, page B robot 2: each page its own selection.
    a.press("t");
    a.wait_for("page A driving robot 1", &format!("{LAMP} === 'driven'"));
    b.press("2");
    b.press("t");
    b.wait_for("page B driving robot 2", "document.querySelector('#robot-1 .lamp').dataset.state === 'driven'");
    b.wait_for("robot 1 shown as another page's", "document.querySelector('#robot-0 .status').textContent === 'driven from another page'");
    b.script("send({ type: 'take_over', robot: 0 }); return true;");
    b.wait_for("page B refused robot 1", "document.getElementById('notices').innerText.includes('driven from another page')");
    // Page A holds D down (+x) and then closes mid-takeover; page B watches robot 1 stop.
    a.call("POST", "/actions", json!({ "actions": [{ "type": "key", "id": "keyboard", "actions": [{ "type": "keyDown", "value": "d" }] }] }));
    let x = |b: &Browser| b.script("return state.robots[0].eef[0];").as_f64().unwrap();
    let moving_from = x(&b);
    b.wait_for("robot 1 moving under page A's key", &format!("state.robots[0].eef[0] > {moving_from} + 0.01"));
    a.open("about:blank");
    let closed = Instant::now();
    let (mut last, mut last_change) = (x(&b), closed);
    while closed.elapsed() < Duration::from_secs(4) {
        let now = x(&b);
        if (now - last).abs() > 1e-4 {
            (last, last_change) = (now, Instant::now());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let stopped = last_change.duration_since(closed).as_secs_f64();
    // The console's heartbeat is 1.5 s (`console::server::HEARTBEAT`); a closed page stops its
    // robot at the next step.
    assert!(stopped <= 1.5 + 0.5, "robot 1 moved on for {stopped:.2} s after its page closed");
    println!("robot 1 stopped {stopped:.2} s after its driver's page closed");
    b.wait_for("robot 1 held by nobody", "document.querySelector('#robot-0 .status').textContent === 'teleoperated'");
    // A DNS-rebinding page: this machine's console under another name is refused.
    a.open(&url.replace("127.0.0.1", "rebind.test"));
    let body = a.script("return document.body.innerText;");
    assert!(body.as_str().is_some_and(|t| t.contains("answers to localhost")), "{body}");
    end_session(&b);
    console.finish();
}

/// An unassisted one-robot console on `config` (a config's text), its page open in a browser and
/// robot 1 taken over from it; the folder holds the config and what the session writes.
fn robot_1_taken_over(config: &str) -> (tempfile::TempDir, Browser, Console) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("console.toml");
    std::fs::write(&path, config).unwrap();
    let browser = Browser::start();
    let (console, url) = Console::start(&path, "unassisted", 1);
    browser.open(&url);
    browser.wait_for("robot 1 asking", &format!("{LAMP} === 'asking'"));
    browser.press("t");
    browser.wait_for("the person driving robot 1", &format!("{LAMP} === 'driven'"));
    (dir, browser, console)
}

/// A person at the page (a script reading what the page shows, 10 times a second) takes robot 1
/// over, grasps the middle block and carries it toward the right block while the task wants it
/// on the left: the page warns before the block gets there.
const CARRY_RIGHT: &str = r#"
const names = hello.objects, step = hello.max_step;
let phase = 0, count = 0;
window.carry = setInterval(() => {
  const r = state.robots[0];
  const eef = r.eef, mid = r.objects[names.indexOf("middle")], right = r.objects[names.indexOf("right")];
  let target = eef, grip = false;
  const near = (a, b, d) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]) < d;
  if (phase === 0) { target = [mid[0], mid[1], mid[2] + 0.07]; if (near(eef, target, 0.01)) phase = 1; }
  if (phase === 1) { target = [mid[0], mid[1], mid[2] + 0.01]; if (near(eef, target, 0.005)) phase = 2; }
  if (phase === 2) { grip = true; if (++count >= 5) phase = 3; }
  if (phase === 3) { grip = true; target = [eef[0], eef[1], 0.125]; if (eef[2] > 0.119) phase = 4; }
  if (phase === 4) { grip = true; target = [right[0] + eef[0] - mid[0], right[1] + eef[1] - mid[1], 0.125]; }
  const axes = [0, 1, 2].map((k) => Math.max(-1, Math.min(1, (0.5 * (target[k] - eef[k])) / step[k])));
  send({ type: "input", axes, gripper_closed: grip });
  window.carryPhase = phase;
}, 100);
return true;
"#;

#[test]
fn a_robot_heading_for_another_task_than_the_one_wanted_shows_a_warning() {
    let (_dir, browser, console) = robot_1_taken_over(&tiny_config("console", "", "[fleet]\noutput_dir = \"collected\"\nintended_tasks = [\"stack_left\"]\n"));
    assert_eq!(browser.script("return document.querySelector('#robot-0 .wrong-task').hidden;"), json!(true), "no warning before the carry");
    browser.script(CARRY_RIGHT);
    browser.wait_for("the middle block lifted", "window.carryPhase === 4");
    browser.wait_for("the wrong-task warning", "!document.querySelector('#robot-0 .wrong-task').hidden");
    let warning = browser.script("return document.querySelector('#robot-0 .wrong-task').textContent;");
    assert!(warning.as_str().is_some_and(|t| t.contains("stack_right") && t.contains("the task is stack_left")), "{warning}");
    let shot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("console/wrong-task.png");
    browser.screenshot(&shot);
    browser.script("clearInterval(window.carry); return true;");
    end_session(&browser);
    console.finish();
}

/// A person at the page, as a script that reads only what the page shows (the tile's gripper and
/// food positions, the fixtures the schematic draws, the task the robot wants) and presses the
/// page's keys, 10 times a second: W/A/S/D and R/F held toward the next waypoint, Q for slow
/// mode near it, Space to close or open. Each food in turn is reached, grasped, lifted over the
/// oven's walls, carried to its destination, lowered and let go, as the kitchen's scripted
/// expert does it.
const KITCHEN_DEMONSTRATION: &str = r#"
const step = hello.max_step;
const fixture = Object.fromEntries(hello.fixtures.map((f) => [f.name, f]));
const parts = state.robots[0].intended.split("_");
const dest = { meat: parts[1], vegetable: parts[3] };
const place = { meat: [0, -0.04], vegetable: [0, 0.04] };
const foods = ["meat", "vegetable"];
const axisKeys = [["KeyD", "KeyA"], ["KeyW", "KeyS"], ["KeyR", "KeyF"]];
const held = new Set();
const key = (code, down) => document.dispatchEvent(new KeyboardEvent(down ? "keydown" : "keyup", { code, bubbles: true }));
const hold = (code, down) => { if (down !== held.has(code)) { down ? held.add(code) : held.delete(code); key(code, down); } };
const tap = (code) => { key(code, true); key(code, false); };
let food = 0, phase = "approach", count = 0, tableZ = null;
window.demo = setInterval(() => {
  const r = state.robots[0];
  if (!r || food > 1) { axisKeys.flat().forEach((k) => hold(k, false)); return; }
  const name = foods[food], p = r.objects[hello.objects.indexOf(name)], eef = r.eef;
  const xy = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1]);
  const d = fixture[dest[name]].centre, goal = [d[0] + place[name][0], d[1] + place[name][1]];
  let wp = eef.slice(), grip = false;
  if (phase === "approach") {
    if (tableZ === null) tableZ = p[2];
    wp = [p[0], p[1], p[2] + 0.08];
    if (xy(eef, wp) < 0.006 && Math.abs(eef[2] - wp[2]) < 0.02) phase = "descend";
  }
  if (phase === "descend") {
    wp = [p[0], p[1], p[2]];
    if (xy(eef, wp) < 0.006 && Math.abs(eef[2] - wp[2]) < 0.006) { phase = "close"; count = 0; }
  }
  if (phase === "close") { grip = true; wp = eef.slice(); if (++count >= 8) phase = "lift"; }
  if (phase === "lift") { grip = true; wp = [eef[0], eef[1], 0.17]; if (eef[2] >= 0.16) phase = "carry"; }
  if (phase === "carry" || phase === "lower") {
    grip = true;
    const surface = dest[name] === "plate" ? 2 * fixture.plate.half[2] : 0;
    const rest = surface + tableZ + (eef[2] - p[2]);
    wp = [goal[0] + eef[0] - p[0], goal[1] + eef[1] - p[1], phase === "carry" ? 0.17 : rest];
    if (phase === "carry" && xy(p, goal) < 0.008) phase = "lower";
    else if (phase === "lower" && Math.abs(eef[2] - rest) < 0.006) { phase = "open"; count = 0; }
  }
  if (phase === "open") { wp = eef.slice(); if (++count >= 6) phase = "retreat"; }
  if (phase === "retreat") {
    wp = [eef[0], eef[1], p[2] + 0.1];
    if (eef[2] > p[2] + 0.08) { food += 1; phase = "approach"; tableZ = null; }
  }
  const error = [0, 1, 2].map((k) => wp[k] - eef[k]);
  // Slow mode for the last few centimetres, as a person places finely.
  const wantSlow = Math.max(...error.map(Math.abs)) < 0.03;
  if (slow !== wantSlow) tap("KeyQ");
  if (gripper[0] !== grip) tap("Space");
  error.forEach((e, k) => {
    const moves = (wantSlow ? 0.25 : 1) * step[k];
    hold(axisKeys[k][0], e > Math.max(0.003, 0.5 * moves));
    hold(axisKeys[k][1], e < -Math.max(0.003, 0.5 * moves));
  });
  window.demoPhase = `${name}: ${phase}`;
}, 100);
return true;
"#;

#[test]
fn a_person_drives_a_kitchen_demonstration_to_success_through_the_page() {
    let text = "name = \"kitchen-console\"\nreports_dir = \"reports\"\n[env]\nname = \"kitchen\"\n[dataset]\npath = \"data\"\nepisodes = 2\ntasks = [\"meat_plate_veg_oven_1\"]\n\
        [train]\nrun_dir = \"run\"\n[fleet]\noutput_dir = \"collected\"\nintended_tasks = [\"meat_plate_veg_oven_1\"]\n";
    let (_dir, browser, mut console) = robot_1_taken_over(text);
    browser.wait_for("the kitchen's two cameras", "['front', 'wrist'].every(c => ((window.cameraFrames[0] || {})[c] || {}).thumbnail === false)");
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("console");
    let front = "return document.querySelector('#camera-views img[data-camera=\"front\"]').src;";
    let at_start = browser.script(front);
    browser.screenshot(&shots.join("kitchen-start.png"));
    browser.script(KITCHEN_DEMONSTRATION);
    browser.wait_for("the meat carried", "window.demoPhase === 'meat: lower'");
    browser.screenshot(&shots.join("kitchen-carry.png"));
    assert_ne!(browser.script(front), at_start, "the front camera shows the arm where it went");
    let start = Instant::now();
    while browser.script("return document.getElementById('demos').textContent;") != json!("1") {
        let phase = browser.script("return window.demoPhase;");
        assert!(start.elapsed() < Duration::from_secs(150), "no demonstration after 150 s; the script was at {phase}");
        std::thread::sleep(Duration::from_millis(200));
    }
    browser.screenshot(&shots.join("kitchen-success.png"));
    browser.script("clearInterval(window.demo); return true;");
    end_session(&browser);
    // The session recorded its cameras as it went (the default for a console session).
    let cost = console.line_with("camera frames:");
    let session = console.finish();
    let episodes = Dataset::open(&session.join("dataset")).unwrap().load_episodes().unwrap();
    let successes: Vec<_> = episodes.iter().filter(|e| e.success).collect();
    assert_eq!(successes.len(), 1, "one successful demonstration in the session's dataset");
    assert_eq!(successes[0].task, "meat_plate_veg_oven_1");
    assert!(successes[0].frames.iter().all(|f| f.intervention), "every frame the person's");
    // What LeRobot's ACT needs of it: the robot's state apart from the food's, and both cameras
    // decodable, a frame for every step of every episode.
    let act = Path::new(env!("CARGO_MANIFEST_DIR")).join("../pato-core/tests/lerobot_act.py");
    let out = pato_sim_bridge::python_env::python_command().unwrap().arg(act).arg(session.join("dataset")).output().unwrap();
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success() && report.contains("cameras: observation.images.front, observation.images.wrist"), "{report}");
    println!("{cost}");
    // Kept beside the screenshots, for a look with LeRobot's own tools.
    let kept = shots.join("kitchen-session");
    if kept.exists() {
        std::fs::remove_dir_all(&kept).unwrap();
    }
    copy_tree(&session.join("dataset"), &kept);
    println!("the session's dataset: {}", kept.display());
    println!("screenshots: {}", shots.display());
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap().map(Result::unwrap) {
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() { copy_tree(&entry.path(), &target) } else { std::fs::copy(entry.path(), &target).map(|_| ()).unwrap() }
    }
}

/// A person at the page driving Gymnasium's Pusher by its first three joint torques, as someone
/// new to it does: keys held at random for a quarter of a second each, taking the robot over
/// whenever it asks. Whatever comes within the experiment's reach of the object is a
/// demonstration.
const PUSHER_BY_HAND: &str = r#"
const axisKeys = [["KeyD", "KeyA"], ["KeyW", "KeyS"], ["KeyR", "KeyF"]];
const key = (code, down) => document.dispatchEvent(new KeyboardEvent(down ? "keydown" : "keyup", { code, bubbles: true }));
let seed = 7;
const random = () => { seed = (seed * 1103515245 + 12345) % 2147483648; return seed / 2147483648; };
window.pusher = setInterval(() => {
  const r = state.robots[0];
  if (r.asking) send({ type: "take_over", robot: 0 });
  axisKeys.forEach(([up, down]) => {
    const u = random();
    key(up, u < 0.4); key(down, u > 0.6);
  });
}, 250);
return true;
"#;

#[test]
fn a_gymnasium_robot_gets_its_d_pre_from_a_person_at_the_console_and_then_the_gate_drives_it() {
    // Pusher-v5: a 7-joint arm acting by torques, no gripper, no scripted expert; its
    // fingertip's position is the end effector; success, as this experiment states it, is the
    // fingertip within 25 cm of the object (`info["reward_near"]`, its negative distance).
    let env = "[env]\nname = \"pusher\"\nfactory = \"pato_sim.adapters.gymnasium:make\"\n[env.options]\nid = \"Pusher-v5\"\n\
        observation_slices = [[\"joint_pos\", 7], [\"joint_vel\", 7], [\"eef_pos\", 3], [\"object_pos\", 3], [\"goal_pos\", 3]]\n\
        success_key = \"reward_near\"\nsuccess_at_least = -0.25\n";
    let budgets = "[model.subgoal]\nsteps = 20\n[model.skill]\nsteps = 10\n[model.flat]\nsteps = 10\n[model.q]\nsteps = 10\n[train]\nrun_dir = \"run\"\neval_every = 5\nvalidation_fraction = 0.34\n";
    let record = format!("name = \"pusher\"\nreports_dir = \"reports\"\n{env}[dataset]\npath = \"data\"\nepisodes = 1\ntasks = [\"Pusher-v5\"]\n{budgets}[fleet]\noutput_dir = \"collected\"\n");
    let (dir, browser, mut console) = robot_1_taken_over(&record);
    console.line_with("has no cameras");
    browser.script(PUSHER_BY_HAND);
    browser.wait_for("3 demonstrations", "Number(document.getElementById('demos').textContent) >= 3");
    browser.script("clearInterval(window.pusher); return true;");
    end_session(&browser);
    let session = console.finish().join("dataset");
    let recorded = Dataset::open(&session).unwrap();
    assert!(recorded.episodes.iter().filter(|e| e.success).count() >= 3);
    assert_eq!(recorded.spec().action_size, 7);
    assert!(!recorded.spec().gripper, "Gymnasium's robots act by torques");

    // The next experiment trains on that session and calibrates on its held-out episodes.
    let next = dir.path().join("next.toml");
    let thresholds = TINY_GATE.replace("held_out_episodes = 2", "held_out_episodes = 1");
    std::fs::write(&next, format!("name = \"pusher\"\nreports_dir = \"reports\"\n{env}[dataset]\npath = \"{}\"\nsource = \"session\"\n{budgets}{thresholds}[fleet]\noutput_dir = \"collected\"\nq_rollouts = 1\n", session.display())).unwrap();
    let c = next.to_str().unwrap();
    for stage in ["generate", "train", "calibrate"] {
        let out = pato_train(&[stage, c]);
        assert!(out.status.success(), "{stage}: {}", common::text(&out));
        if stage == "calibrate" {
            assert!(common::text(&out).contains("falling back from the max-margin rule to the quantile rule"), "{}", common::text(&out));
        }
    }
    // Assisted collection: the gate drives the robot and the page shows it.
    let (console, url) = Console::start(&next, "pato", 1);
    let browser = Browser::start();
    browser.open(&url);
    // It drives itself, or asks (the tiny models are unsure of much): 3 s of the gate's choices.
    browser.wait_for("the gate deciding for the robot", "state && (state.robots[0].status === 'autonomous' || !!state.robots[0].asking)");
    browser.wait_for("3 s of the session", "state.time >= 3");
    end_session(&browser);
    let assisted = console.finish();
    let metrics: Value = serde_json::from_str(&std::fs::read_to_string(assisted.join("metrics.json")).unwrap()).unwrap();
    assert!(metrics["session_seconds"].as_f64().unwrap() >= 3.0, "{metrics}");
    assert!(!events(&assisted).events.is_empty() && assisted.join("dataset/meta/info.json").exists());

    // With --continual the assistant retrains in the background every 6 s of the session that
    // brought demonstrations, and each robot takes the new models at its next episode.
    let continual = dir.path().join("continual.toml");
    std::fs::write(&continual, format!("{}[continual]\nminutes = 0.1\nrounds = 3\nwarm_steps = 5\n", std::fs::read_to_string(&next).unwrap())).unwrap();
    let (mut console, url) = Console::start_with(&continual, "pato", 1, &["--continual"]);
    let browser = Browser::start();
    browser.open(&url);
    browser.wait_for("D_pre's models on the page", "document.getElementById('robot-0').dataset.models === 'D_pre'");
    browser.script(PUSHER_BY_HAND);
    let retrained = console.line_with("round 1: retrained in");
    assert!(retrained.contains("each robot takes these models at its next episode"), "{retrained}");
    // Round 1's models, or round 2's where both were ready by the robot's next episode.
    browser.wait_for("the retrained models on the page", "document.getElementById('robot-0').dataset.models.startsWith('round ')");
    // Their recalibrated thresholds beside the uncertainty traces, not the session's first.
    browser.wait_for(
        "the retrained models' thresholds on the page",
        "state.robots[0].thresholds && document.querySelector('#robot-0 .tu').textContent.includes('ω ' + state.robots[0].thresholds.omega.toExponential(2))",
    );
    let shown = browser.script("return [state.robots[0].models, state.robots[0].thresholds.omega];");
    browser.script("clearInterval(window.pusher); return true;");
    end_session(&browser);
    let session = console.finish();
    let name = session.file_name().unwrap().to_str().unwrap().to_string();
    let round = session.with_file_name(format!("{name}-continual")).join("round-01");
    let set = Dataset::open(&round.join("dataset")).unwrap();
    let recorded = Dataset::open(&session.join("dataset")).unwrap();
    let d_pre = Dataset::open(&next_d_pre(&next)).unwrap().episodes.iter().filter(|e| e.success).count();
    assert!(set.episodes.len() > d_pre && set.episodes.len() <= d_pre + recorded.episodes.iter().filter(|e| e.success).count(), "D_pre's {d_pre} and some of the session's demonstrations: {}", set.episodes.len());
    let thresholds = std::fs::read_to_string(round.join("run/thresholds.toml")).unwrap();
    assert!(thresholds.contains("omega_source = \"continual\""), "{thresholds}");
    // The page's omega is the one the models it shows were recalibrated to.
    let label = shown[0].as_str().unwrap();
    let number: usize = label.strip_prefix("round ").unwrap().parse().unwrap();
    let file = session.with_file_name(format!("{name}-continual")).join(format!("round-{number:02}/run/thresholds.toml"));
    let written: toml::Value = toml::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let omega = written["omega"].as_float().unwrap();
    assert!((shown[1].as_f64().unwrap() - omega).abs() <= 1e-6 * omega.abs(), "the page shows omega {} for {label}; {} holds {omega}", shown[1], file.display());
}

/// The D_pre of an experiment on a recorded session: its `[dataset] path`.
fn next_d_pre(config: &Path) -> PathBuf {
    let text = std::fs::read_to_string(config).unwrap();
    let path = text.lines().find_map(|l| l.strip_prefix("path = \"")).unwrap().trim_end_matches('"');
    PathBuf::from(path)
}
