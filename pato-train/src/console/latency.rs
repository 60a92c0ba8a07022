//! `pato-train bench console`: how fast the console answers a page. It starts `pato-train
//! console` (unassisted, so no trained model is needed) with the session written to a temporary
//! folder, connects as a page over a WebSocket, and measures for a while: the interval between
//! state messages (the page's view of the robots), the round trip of a ping, which the
//! session answers at the robots' next step, the path every command takes, and the camera
//! views: frames per second per view, and a key press to a changed frame of the driven robot.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;

/// A process that ends with the bench, however the bench ends.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn bench(config: &Path, robots: &[usize], seconds: f64) -> Result<()> {
    with_temporary_output(config, |copy, _| robots.iter().try_for_each(|&r| measure(copy, r, seconds)))
}

/// Runs `f` on a copy of the config that writes its sessions to a temporary folder (also given
/// to `f`), removed after with the copy.
fn with_temporary_output(config: &Path, f: impl FnOnce(&Path, &Path) -> Result<()>) -> Result<()> {
    let text = std::fs::read_to_string(config).with_context(|| format!("reading {}", config.display()))?;
    let mut value: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", config.display()))?;
    let out = tempfile::tempdir()?;
    let fleet = value.entry("fleet").or_insert_with(|| toml::Value::Table(Default::default()));
    fleet.as_table_mut().context("[fleet] is not a table")?.insert("output_dir".into(), toml::Value::String(out.path().display().to_string()));
    // Beside the original, so its relative paths mean the same.
    let copy = config.with_file_name(format!(".bench-console-{}.toml", std::process::id()));
    std::fs::write(&copy, toml::to_string(&value)?)?;
    let result = f(&copy, out.path());
    let _ = std::fs::remove_file(&copy);
    result
}

/// `pato-train console` on `config` (unassisted, so no trained model is needed) for `minutes`,
/// and the address it serves.
fn start_console(config: &Path, robots: usize, minutes: f64) -> Result<(Reaped, String)> {
    let exe = std::env::current_exe()?;
    let child = Command::new(exe)
        .args(["console", &config.display().to_string(), "--method", "unassisted", "--robots", &robots.to_string(), "--port", "0", "--minutes", &minutes.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting `pato-train console`")?;
    let mut console = Reaped(child);
    let mut lines = BufReader::new(console.0.stdout.take().expect("piped"));
    let mut line = String::new();
    lines.read_line(&mut line)?;
    let address = line.split_whitespace().find_map(|w| w.strip_prefix("http://")).map(|a| a.trim_end_matches('/').to_string()).with_context(|| format!("the console printed no address: {line:?}"))?;
    std::thread::spawn(move || lines.lines().map_while(Result::ok).for_each(drop));
    Ok((console, address))
}

/// A page's WebSocket to the console at `address`, reading with a short timeout.
fn connect_page(address: &str) -> Result<TcpStream> {
    let mut socket = TcpStream::connect(address)?;
    write!(socket, "GET /ws HTTP/1.1\r\nHost: {address}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")?;
    let mut head = vec![];
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        socket.read_exact(&mut byte)?;
        head.push(byte[0]);
    }
    if !head.starts_with(b"HTTP/1.1 101") {
        bail!("the console refused the socket: {}", String::from_utf8_lossy(&head));
    }
    socket.set_read_timeout(Some(Duration::from_millis(50)))?;
    Ok(socket)
}

/// The soak bench's console half: `pages` pages connected to a real-time unassisted session for
/// `seconds`, the console's memory (the process and its workers) sampled every 10 s, every page's
/// state messages against the session's steps, and the session's journal against its final
/// Parquet log.
pub fn soak(config: &Path, robots: usize, pages: usize, seconds: f64) -> Result<()> {
    with_temporary_output(config, |copy, out| soak_in(copy, out, robots, pages, seconds))
}

fn soak_in(config: &Path, out: &Path, robots: usize, pages: usize, seconds: f64) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let (console, address) = start_console(config, robots, seconds / 60.0 + 1.0)?;
    let pid = console.0.id();
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let mut readers = vec![];
    for _ in 0..pages {
        let mut socket = connect_page(&address)?;
        let stop = stop.clone();
        readers.push(std::thread::spawn(move || -> Result<(usize, TcpStream)> {
            let (mut states, mut buffer) = (0usize, vec![]);
            let mut chunk = vec![0u8; 1 << 16];
            while !stop.load(Ordering::Relaxed) {
                match socket.read(&mut chunk) {
                    Ok(0) => bail!("the console closed a page's socket"),
                    Ok(n) => buffer.extend_from_slice(&chunk[..n]),
                    Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                    Err(e) => return Err(e.into()),
                }
                while let Some((text, used)) = server_frame(&buffer)? {
                    buffer.drain(..used);
                    if text.and_then(|t| serde_json::from_str::<Value>(&t).ok()).is_some_and(|m| m["type"] == "state") {
                        states += 1;
                    }
                }
            }
            Ok((states, socket))
        }));
    }
    let start = Instant::now();
    let mut samples = vec![];
    while start.elapsed().as_secs_f64() < seconds {
        samples.push(crate::bench::family_rss_mib(pid));
        std::thread::sleep(Duration::from_secs_f64(10.0_f64.min(seconds / 4.0)));
    }
    samples.push(crate::bench::family_rss_mib(pid));
    let journal = find(out, "events.jsonl").map(|p| pato_core::fleet::EventLog::read_journal(&p)).transpose()?;
    stop.store(true, Ordering::Relaxed);
    let mut states = vec![];
    let mut sockets = vec![];
    for r in readers {
        let (n, socket) = r.join().map_err(|_| anyhow::anyhow!("a page's reader panicked"))??;
        states.push(n);
        sockets.push(socket);
    }
    send_text(&mut sockets[0], r#"{"type":"end_session"}"#)?;
    let mut console = console;
    let status = console.0.wait()?;
    let log = find(out, "events.parquet").map(|p| pato_core::fleet::EventLog::read(&p)).transpose()?;
    println!("console soak: {robots} robot(s), unassisted, {pages} pages connected for {seconds} s of a real-time session (10 Hz); the console exited {status}");
    // The first sample is taken as the console starts its workers; memory is read against the
    // next one, with the session running.
    let (first, last) = (samples.get(1).copied().unwrap_or(samples[0]), *samples.last().expect("sampled"));
    println!("  memory [MiB]: once the session runs {:.0} (the console) + {:.0} (its workers), at the end {:.0} + {:.0}: {:.3}x", first.0, first.1, last.0, last.1, (last.0 + last.1) / (first.0 + first.1));
    println!("  state messages per page: {states:?} of about {:.0} steps", seconds * 10.0);
    match (journal, log) {
        (Some(j), Some(l)) => {
            let prefix = j.events.len() <= l.events.len() && j.events.iter().zip(&l.events).all(|(a, b)| a.kind == b.kind && a.robot == b.robot && a.step == b.step);
            println!("  events: {} in the journal read mid-session, {} in events.parquet at the end ({})", j.events.len(), l.events.len(), if prefix { "the journal's are its first" } else { "DIFFERENT" });
        }
        (j, l) => println!("  events: journal {}, events.parquet {} (one was not found)", j.map_or("none".into(), |j| j.events.len().to_string()), l.map_or("none".into(), |l| l.events.len().to_string())),
    }
    println!("  goals: memory flat within 10 %; every page sees every step's state; no event lost");
    Ok(())
}

/// The first file named `name` under `dir`.
fn find(dir: &Path, name: &str) -> Option<std::path::PathBuf> {
    for entry in std::fs::read_dir(dir).ok()?.flatten() {
        let path = entry.path();
        if path.is_dir() {
            if let Some(found) = find(&path, name) {
                return Some(found);
            }
        } else if path.file_name().is_some_and(|n| n == name) {
            return Some(path);
        }
    }
    None
}

/// A cycle of the bench's driving: the person's robot moves for [`MOVE`], holds still until
/// the cycle ends, and the next cycle's first input is a key press whose effect in the camera
/// view is timed.
const CYCLE: Duration = Duration::from_millis(3000);
const MOVE: Duration = Duration::from_millis(1200);

fn measure(config: &Path, robots: usize, seconds: f64) -> Result<()> {
    // Held to the end: dropping it stops the console.
    let (_console, address) = start_console(config, robots, 60.0)?;
    let mut socket = connect_page(&address)?;

    let (mut states, mut state_bytes, mut pongs) = (vec![], 0usize, vec![]);
    let mut sent: Vec<Instant> = vec![];
    let mut started: Option<Instant> = None;
    let mut next_ping = Instant::now();
    let mut buffer = vec![];
    let deadline = Instant::now() + Duration::from_secs(120);
    // The cameras: frames by (thumbnail, camera), render times, and the driven robot's views.
    let mut frames: std::collections::BTreeMap<(bool, String), usize> = Default::default();
    let (mut renders, mut frame_bytes) = (vec![], 0usize);
    let mut first_camera: Option<String> = None;
    // Arrival times of robot 1's large frames while it moves, by cycle; still frames that
    // differed from the one before (the robot settling), which would make a press look quicker.
    let mut moving: Vec<Vec<Instant>> = vec![];
    let (mut still_changes, mut still_frames) = (0usize, 0usize);
    // The still robot's last frame, and the cycle it was seen in.
    let mut last_still: Option<String> = None;
    let mut still_cycle = u32::MAX;
    let mut pressed: Option<Instant> = None;
    let mut key_to_frame = vec![];
    let mut cycle_start: Option<Instant> = None;
    let (mut cycles, mut released) = (0u32, true);
    let input = |socket: &mut TcpStream, x: f32| send_text(socket, &format!(r#"{{"type":"input","axes":[{x},0,0],"gripper_closed":false}}"#));
    loop {
        let now = Instant::now();
        if started.is_some_and(|s| now.duration_since(s).as_secs_f64() > seconds) {
            break;
        }
        if now > deadline {
            bail!("the session never started sending states");
        }
        if started.is_some() && now >= next_ping {
            send_text(&mut socket, &format!(r#"{{"type":"ping","id":{}}}"#, sent.len()))?;
            sent.push(now);
            // Spread over the step's phase: a command arrives at any moment of a step.
            next_ping = now + Duration::from_millis(200 + (sent.len() as u64 * 37) % 100);
        }
        if let Some(c) = cycle_start {
            let into = now.duration_since(c);
            if into >= CYCLE {
                // The key press: from still to moving, the other way each time.
                cycles += 1;
                (cycle_start, pressed, released) = (Some(now), Some(now), false);
                moving.push(vec![]);
                input(&mut socket, if cycles % 2 == 0 { 0.6 } else { -0.6 })?;
            } else if into >= MOVE && !released {
                input(&mut socket, 0.0)?;
                released = true;
            }
        }
        let mut chunk = [0u8; 65536];
        match socket.read(&mut chunk) {
            Ok(0) => bail!("the console closed the socket"),
            Ok(n) => buffer.extend_from_slice(&chunk[..n]),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => return Err(e.into()),
        }
        while let Some((text, used)) = server_frame(&buffer)? {
            buffer.drain(..used);
            let Some(text) = text else { continue };
            let arrived = Instant::now();
            let message: Value = serde_json::from_str(&text)?;
            match message["type"].as_str() {
                Some("hello") => first_camera = message["cameras"].get(0).and_then(Value::as_str).map(str::to_string),
                Some("state") => {
                    if started.is_none() {
                        // Robot 1 is the person's: taken over at once, then driven in cycles.
                        send_text(&mut socket, r#"{"type":"take_over","robot":0}"#)?;
                        cycle_start = Some(arrived);
                    }
                    started.get_or_insert(arrived);
                    states.push(arrived);
                    state_bytes += text.len();
                }
                Some("pong") => {
                    let id = message["id"].as_u64().unwrap_or(u64::MAX) as usize;
                    if let Some(at) = sent.get(id) {
                        pongs.push(arrived.duration_since(*at).as_secs_f64() * 1e3);
                    }
                }
                Some("frame") => {
                    let (camera, thumbnail) = (message["camera"].as_str().unwrap_or_default().to_string(), message["thumbnail"].as_bool().unwrap_or(true));
                    *frames.entry((thumbnail, camera.clone())).or_default() += 1;
                    frame_bytes += text.len();
                    let first = first_camera.as_deref() == Some(camera.as_str());
                    if first {
                        renders.push(message["render_seconds"].as_f64().unwrap_or(f64::NAN) * 1e3);
                    }
                    if thumbnail || !first || message["robot"].as_u64() != Some(0) {
                        continue;
                    }
                    let jpeg = message["jpeg"].as_str().unwrap_or_default().to_string();
                    let into = cycle_start.map(|c| arrived.duration_since(c));
                    if !released && into.is_some_and(|d| d < MOVE) && let Some(cycle) = moving.last_mut() {
                        cycle.push(arrived);
                    }
                    match pressed {
                        Some(at) if last_still.as_ref().is_some_and(|s| *s != jpeg) => {
                            key_to_frame.push(arrived.duration_since(at).as_secs_f64() * 1e3);
                            pressed = None;
                        }
                        Some(_) => {}
                        None if into.is_some_and(|d| d >= MOVE + Duration::from_millis(1200)) => {
                            still_frames += 1;
                            if still_cycle == cycles && last_still.as_ref().is_some_and(|s| *s != jpeg) {
                                still_changes += 1;
                            }
                            (last_still, still_cycle) = (Some(jpeg), cycles);
                        }
                        None => {}
                    }
                }
                _ => {}
            }
        }
    }
    let _ = send_text(&mut socket, r#"{"type":"end_session"}"#);
    let elapsed = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
    let mut intervals: Vec<f64> = states.windows(2).map(|w| w[1].duration_since(w[0]).as_secs_f64() * 1e3).collect();
    println!("console bench: {robots} robot(s), unassisted, {seconds} s of a real-time session (10 Hz); robot 1 taken over and driven in {:.1} s cycles ({:.1} s moving)", CYCLE.as_secs_f64(), MOVE.as_secs_f64());
    println!("  state messages: {} ({:.1} kB each on average); interval between them [ms]: {}", states.len(), state_bytes as f64 / states.len().max(1) as f64 / 1e3, summary(&mut intervals));
    println!("  a command to the robots' next step and back (ping -> pong) [ms]: {}", summary(&mut pongs));
    if frames.is_empty() {
        println!("  camera views: none (the environment has no cameras)");
    } else {
        let total: usize = frames.values().sum();
        println!("  camera frames: {total} ({:.1} kB each on average, base64 JPEG in JSON)", frame_bytes as f64 / total.max(1) as f64 / 1e3);
        for ((thumbnail, camera), n) in &frames {
            let what = if *thumbnail { format!("thumbnails ({}x{}, the {} other robot(s) in turn)", super::cameras::THUMBNAIL_SIDE, super::cameras::THUMBNAIL_SIDE, robots - 1) } else { format!("robot 1, large ({0}x{0})", super::cameras::LARGE_SIDE) };
            println!("    {camera:<6} {what}: {n} frames, {:.1} frames/s over the run", *n as f64 / elapsed.max(1e-9));
        }
        let mut gaps: Vec<f64> = moving.iter().flat_map(|c| c.windows(2).map(|w| w[1].duration_since(w[0]).as_secs_f64() * 1e3)).collect();
        let rate = if gaps.is_empty() { f64::NAN } else { 1e3 * gaps.len() as f64 / gaps.iter().sum::<f64>() };
        println!("  robot 1's {} view while it moves: {rate:.1} frames/s (goal >= 10); interval between frames [ms]: {}", first_camera.as_deref().unwrap_or("first"), summary(&mut gaps));
        println!("  key press to a changed camera frame [ms]: {} (goal p95 <= 150 with 4 robots); {still_changes} of {still_frames} frames of the still robot changed", summary(&mut key_to_frame));
        println!("  where the time goes: a key waits for the next control step (0-100 ms), the step runs, then the renderer draws every camera of the robot in one request [ms]: {}", summary(&mut renders));
    }
    println!("  (goals: a state on the page every 100 ms step; a command applied at the robots' next step, so its round trip within one step plus the transport)");
    Ok(())
}

fn summary(values: &mut [f64]) -> String {
    if values.is_empty() {
        return "none measured".into();
    }
    values.sort_by(f64::total_cmp);
    let q = |p: f64| values[((values.len() - 1) as f64 * p).round() as usize];
    format!("median {:.1}, p95 {:.1}, max {:.1} (n = {})", q(0.5), q(0.95), q(1.0), values.len())
}

/// A masked client text frame (RFC 6455: a client masks every frame).
fn send_text(socket: &mut TcpStream, text: &str) -> Result<()> {
    let payload = text.as_bytes();
    let mask = [0x37u8, 0xfa, 0x21, 0x3d];
    let mut frame = vec![0x81];
    match payload.len() {
        n if n < 126 => frame.push(0x80 | n as u8),
        n if n < 65536 => {
            frame.push(0x80 | 126);
            frame.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            frame.push(0x80 | 127);
            frame.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    frame.extend_from_slice(&mask);
    frame.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    socket.write_all(&frame)?;
    Ok(())
}

/// The first whole server frame in `buffer`: its text (None for other frames) and its length.
fn server_frame(buffer: &[u8]) -> Result<Option<(Option<String>, usize)>> {
    if buffer.len() < 2 {
        return Ok(None);
    }
    let opcode = buffer[0] & 0x0f;
    let (len, start) = match buffer[1] & 0x7f {
        126 if buffer.len() >= 4 => (u16::from_be_bytes([buffer[2], buffer[3]]) as usize, 4),
        127 if buffer.len() >= 10 => (u64::from_be_bytes(buffer[2..10].try_into().unwrap()) as usize, 10),
        126 | 127 => return Ok(None),
        n => (n as usize, 2),
    };
    if buffer.len() < start + len {
        return Ok(None);
    }
    let text = (opcode == 1).then(|| String::from_utf8_lossy(&buffer[start..start + len]).into_owned());
    Ok(Some((text, start + len)))
}

#[cfg(test)]
mod tests {
    use super::server_frame;

    #[test]
    fn server_frames_are_read_whole_or_not_at_all() {
        let frame = [0x81, 2, b'h', b'i', 0x8a, 0];
        assert_eq!(server_frame(&frame).unwrap(), Some((Some("hi".to_string()), 4)));
        assert_eq!(server_frame(&frame[..3]).unwrap(), None, "a frame cut short waits for its rest");
        assert_eq!(server_frame(&frame[4..]).unwrap(), Some((None, 2)), "a pong is no text");
        let mut long = vec![0x81, 126, 0x01, 0x00];
        long.extend(std::iter::repeat_n(b'x', 256));
        assert_eq!(server_frame(&long).unwrap().map(|(t, n)| (t.map(|t| t.len()), n)), Some((Some(256), 260)));
    }
}
