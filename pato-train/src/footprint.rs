//! What a stage needed: its wall time and the peak resident memory of its whole process tree
//! (this process and its simulator workers, as a Slurm job's memory limit counts them). Each
//! stage that did work records it beside its outputs, and the Slurm export asks for memory from
//! these records.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// How often the tree is measured. A peak shorter than this can be missed; the export's margin
/// (half again) is meant to cover it.
const SAMPLE_EVERY: Duration = Duration::from_millis(250);

/// One stage's record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Footprint {
    /// The most resident memory this process and its descendants held at once, in MiB.
    pub peak_tree_mib: f64,
    pub seconds: f64,
}

/// Samples the process tree's resident memory on a thread until `finish`.
pub struct Meter {
    start: Instant,
    stop: Arc<AtomicBool>,
    peak_kib: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Meter {
    pub fn start() -> Self {
        let (stop, peak_kib) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
        let (s, p) = (stop.clone(), peak_kib.clone());
        let thread = std::thread::Builder::new()
            .name("footprint".into())
            .spawn(move || {
                while !s.load(Ordering::Relaxed) {
                    p.fetch_max(tree_rss_kib(std::process::id()), Ordering::Relaxed);
                    std::thread::sleep(SAMPLE_EVERY);
                }
            })
            .ok();
        Self { start: Instant::now(), stop, peak_kib, thread }
    }

    /// The record so far, measured once more now. None where /proc is not there to read.
    pub fn finish(mut self) -> Option<Footprint> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let peak = self.peak_kib.load(Ordering::Relaxed).max(tree_rss_kib(std::process::id()));
        (peak > 0).then(|| Footprint { peak_tree_mib: peak as f64 / 1024.0, seconds: self.start.elapsed().as_secs_f64() })
    }

    /// Stops measuring and records the footprint at `path`; a failure to record only warns, as
    /// the stage's own outputs are written already.
    pub fn record(self, path: &Path) {
        let Some(footprint) = self.finish() else { return };
        if let Err(e) = write(path, &footprint) {
            eprintln!("warning: the stage's memory record was not written: {e:#}");
        }
    }
}

impl Drop for Meter {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Where a stage records its footprint: `<dir>/footprint/<name>.json`.
pub fn path(dir: &Path, name: &str) -> PathBuf {
    dir.join("footprint").join(format!("{name}.json"))
}

fn write(path: &Path, footprint: &Footprint) -> Result<()> {
    let text = serde_json::to_string_pretty(footprint).context("serialising the footprint")?;
    pato_core::files::create_dir_all(path.parent().unwrap_or(Path::new(".")))?;
    Ok(pato_core::files::write_bytes(path, text.as_bytes())?)
}

/// A stored footprint, or None where there is none. A damaged one is skipped with a warning:
/// the export then falls back to the stated default, which it says.
pub fn read(path: &Path) -> Option<Footprint> {
    let text = std::fs::read_to_string(path).ok()?;
    match serde_json::from_str::<Footprint>(&text) {
        Ok(f) if f.peak_tree_mib.is_finite() && f.peak_tree_mib > 0.0 => Some(f),
        Ok(_) => {
            eprintln!("warning: {} holds no positive peak memory; ignored", path.display());
            None
        }
        Err(e) => {
            eprintln!("warning: {} is not a footprint record ({e}); ignored", path.display());
            None
        }
    }
}

/// The largest peak among these records, in MiB.
pub fn largest<'a>(paths: impl IntoIterator<Item = &'a PathBuf>) -> Option<f64> {
    paths.into_iter().filter_map(|p| read(p)).map(|f| f.peak_tree_mib).fold(None, |m, v| Some(m.map_or(v, |m: f64| m.max(v))))
}

/// Resident memory of `root` and every descendant, in KiB (0 where /proc cannot be read).
fn tree_rss_kib(root: u32) -> u64 {
    let Ok(entries) = std::fs::read_dir("/proc") else { return 0 };
    let mut parent_of = vec![];
    for entry in entries.flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else { continue };
        // The parent is the 4th field of `stat`, after the command, which is in parentheses
        // and may itself hold spaces or parentheses.
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        let Some(ppid) = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1)).and_then(|p| p.parse::<u32>().ok()) else { continue };
        parent_of.push((pid, ppid));
    }
    let mut tree = vec![root];
    let mut i = 0;
    while i < tree.len() {
        let p = tree[i];
        tree.extend(parent_of.iter().filter(|(_, pp)| *pp == p).map(|(c, _)| *c));
        i += 1;
    }
    tree.iter().map(|pid| rss_kib(*pid)).sum()
}

fn rss_kib(pid: u32) -> u64 {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else { return 0 };
    status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()).and_then(|v| v.parse().ok()).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tree_counts_a_child_s_memory() {
        let alone = tree_rss_kib(std::process::id());
        assert!(alone > 0, "this process's own memory is read from /proc");
        // A child holding 64 MiB resident: the tree grows by about that much.
        let mut child = std::process::Command::new("python3")
            .args(["-c", "import sys, time\nb = bytearray(64 << 20)\nfor i in range(0, len(b), 4096): b[i] = 1\nprint('ready', flush=True)\ntime.sleep(30)"])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("python3 runs");
        let mut line = String::new();
        std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stdout.as_mut().unwrap()), &mut line).unwrap();
        let with_child = tree_rss_kib(std::process::id());
        let _ = child.kill();
        let _ = child.wait();
        let grew = with_child.saturating_sub(alone) as f64 / 1024.0;
        assert!((64.0..200.0).contains(&grew), "the tree grew by {grew:.1} MiB with a 64 MiB child");
    }

    #[test]
    fn a_record_reads_back_and_a_damaged_one_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let good = path(dir.path(), "train");
        Meter::start().record(&good);
        let f = read(&good).expect("written");
        assert!(f.peak_tree_mib > 0.0 && f.seconds >= 0.0, "{f:?}");
        let bad = path(dir.path(), "bad");
        std::fs::write(&bad, "{\"peak_tree_mib\": \"lots\"}").unwrap();
        assert_eq!(read(&bad), None);
        std::fs::write(&bad, "{\"peak_tree_mib\": -1.0, \"seconds\": 1.0}").unwrap();
        assert_eq!(read(&bad), None);
        assert_eq!(largest([&good, &bad, &path(dir.path(), "missing")]), Some(f.peak_tree_mib));
    }
}
