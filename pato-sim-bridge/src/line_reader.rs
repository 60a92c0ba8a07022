//! Reading the worker's answers in the calling thread, with a deadline: non-blocking reads,
//! a very short spin, then `poll(2)`. A reader thread plus a channel would cost two extra thread hand-offs per
//! message, which on two cores is most of a control step's budget.

use std::io::Read;
use std::os::fd::AsRawFd;
use std::process::ChildStdout;
use std::time::{Duration, Instant};

pub enum ReadOutcome {
    Line(String),
    /// The worker closed its stdout (it exited), `unfinished` bytes into a line it never ended.
    Eof { unfinished: usize },
    TimedOut,
}

pub struct LineReader {
    stdout: ChildStdout,
    buf: Vec<u8>,
    start: usize,
    /// What one read fills; kept, since zeroing a fresh one on every try of the spin took 17-28 %
    /// of the samples of a process waiting on its worker (perf, the kitchen's generation and
    /// calibration).
    chunk: Box<[u8]>,
}

/// How long to spin on a non-blocking read before sleeping in `poll`. Short: a sweep runs jobs on
/// every core and an evaluation runs a worker per core, so a spinning reader takes the CPU its
/// workers need. `pato-train bench fleet` (blocks, PATO) with both cores busy measured 2.98-3.08
/// ms per robot-step with one robot and 1.58-1.61 ms with four at a 2 ms spin, against 1.40-1.75
/// and 0.97-1.06 ms at this one, and 1.44-1.54 and 1.12-1.22 ms without any.
const SPIN: Duration = Duration::from_micros(100);

impl LineReader {
    pub fn new(stdout: ChildStdout) -> Self {
        // SAFETY: fcntl on a file descriptor we own.
        unsafe {
            let fd = stdout.as_raw_fd();
            let flags = libc::fcntl(fd, libc::F_GETFL);
            libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK);
        }
        Self { stdout, buf: Vec::with_capacity(1 << 16), start: 0, chunk: vec![0; 1 << 14].into_boxed_slice() }
    }

    /// The next line (without its newline), waiting at most `timeout` for it.
    pub fn read_line(&mut self, timeout: Duration) -> std::io::Result<ReadOutcome> {
        let now = Instant::now();
        let deadline = now + timeout;
        let spin_until = now + SPIN.min(timeout);
        let mut scanned = self.start;
        loop {
            if let Some(pos) = self.buf[scanned..].iter().position(|&b| b == b'\n') {
                let end = scanned + pos;
                let line = String::from_utf8_lossy(&self.buf[self.start..end]).into_owned();
                self.start = end + 1;
                if self.start == self.buf.len() {
                    self.buf.clear();
                    self.start = 0;
                }
                return Ok(ReadOutcome::Line(line));
            }
            scanned = self.buf.len();
            let n = match self.stdout.read(&mut self.chunk) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    let now = Instant::now();
                    if now >= deadline {
                        return Ok(ReadOutcome::TimedOut);
                    }
                    if now < spin_until {
                        std::hint::spin_loop();
                        continue;
                    }
                    let mut fd = libc::pollfd { fd: self.stdout.as_raw_fd(), events: libc::POLLIN, revents: 0 };
                    let ms = (deadline - now).as_millis().clamp(1, i32::MAX as u128) as i32;
                    // SAFETY: one valid pollfd for the duration of the call.
                    if unsafe { libc::poll(&mut fd, 1, ms) } < 0 {
                        let err = std::io::Error::last_os_error();
                        if err.kind() != std::io::ErrorKind::Interrupted {
                            return Err(err);
                        }
                    }
                    continue;
                }
                Err(e) => return Err(e),
            };
            if n == 0 {
                return Ok(ReadOutcome::Eof { unfinished: self.buf.len() - self.start });
            }
            if self.start > 0 && self.start == self.buf.len() {
                self.buf.clear();
                self.start = 0;
                scanned = 0;
            }
            self.buf.extend_from_slice(&self.chunk[..n]);
        }
    }
}
