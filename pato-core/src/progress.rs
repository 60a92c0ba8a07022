//! Progress bars with one look across the project.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle, TermLike};

/// A bar over `len` items of `unit`, with rate, ETA and a message slot.
pub fn bar(len: u64, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let template = format!("{{spinner}} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {unit} ({{per_sec}}, ETA {{eta}}) {{msg}}");
    bar.set_style(ProgressStyle::with_template(&template).expect("valid template").progress_chars("=> "));
    bar
}

/// How often a stage without a terminal says where it is, and when first: a stage done sooner
/// (one that reuses what it would make) prints only its own summary.
pub const PLAIN_EVERY: Duration = Duration::from_secs(30);
pub const PLAIN_FIRST: Duration = Duration::from_secs(5);

/// `bar` for a long stage (generation, calibration, rollouts, evaluation): drawn on a terminal;
/// without one (a log file, nohup, a batch job), where indicatif draws nothing, a plain line to
/// stdout after `PLAIN_FIRST` and then at most every `PLAIN_EVERY`.
pub fn stage_bar(len: u64, unit: &str, stage: &str) -> ProgressBar {
    let bar = bar(len, unit);
    if bar.is_hidden() {
        let template = format!("{stage}: [{{elapsed_precise}}] {{pos}}/{{len}} {unit} ({{per_sec}}, ETA {{eta}}) {{msg}}");
        bar.set_style(ProgressStyle::with_template(&template).expect("valid template"));
        bar.set_draw_target(ProgressDrawTarget::term_like_with_hz(Box::new(PlainLines::new()), 1));
    }
    bar
}

/// A `TermLike` that prints the bar's line as a plain line, rate-limited, with no cursor moves.
#[derive(Debug)]
struct PlainLines {
    /// The line being drawn, and when the next one is due.
    state: Mutex<(String, Instant)>,
}

impl TermLike for PlainLines {
    fn width(&self) -> u16 {
        200
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        self.write_str(s)
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.state.lock().expect("not poisoned").0.push_str(s);
        Ok(())
    }
    fn clear_line(&self) -> std::io::Result<()> {
        self.state.lock().expect("not poisoned").0.clear();
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        if let Some(line) = self.due_line() {
            println!("{line}");
        }
        Ok(())
    }
}

impl PlainLines {
    fn new() -> Self {
        Self { state: Mutex::new((String::new(), Instant::now() + PLAIN_FIRST)) }
    }

    /// The line drawn since the last flush, if one is due.
    fn due_line(&self) -> Option<String> {
        let mut state = self.state.lock().expect("not poisoned");
        let line = state.0.trim().to_string();
        state.0.clear();
        let due = !line.is_empty() && Instant::now() >= state.1;
        due.then(|| {
            state.1 = Instant::now() + PLAIN_EVERY;
            line
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_terminal_a_line_shows_once_due_and_the_next_waits_its_turn() {
        let lines = PlainLines::new();
        lines.write_str("generate: 0/120 episodes").unwrap();
        assert_eq!(lines.due_line(), None, "a stage done within {PLAIN_FIRST:?} prints only its summary");
        lines.state.lock().unwrap().1 = Instant::now();
        lines.write_str("\r").unwrap();
        lines.clear_line().unwrap();
        lines.write_str("generate: 1/120 episodes").unwrap();
        assert_eq!(lines.due_line().as_deref(), Some("generate: 1/120 episodes"));
        lines.write_str("generate: 2/120 episodes").unwrap();
        assert_eq!(lines.due_line(), None, "not {PLAIN_EVERY:?} yet");
        lines.state.lock().unwrap().1 = Instant::now();
        lines.write_str("generate: 3/120 episodes").unwrap();
        assert_eq!(lines.due_line().as_deref(), Some("generate: 3/120 episodes"), "only the latest line, not the skipped one");
    }
}
