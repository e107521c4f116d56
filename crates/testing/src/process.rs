//! Child processes for process-level tests: killed and reaped on drop (a failing test leaves no
//! orphan holding a port or shared memory), with SIGTERM and bounded waits.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, ChildStdout, Command, ExitStatus};
use std::time::{Duration, Instant};

/// A spawned child, SIGKILLed and reaped on drop if still running.
pub struct ChildGuard {
    name: String,
    child: Child,
    // Kept open so later writes to stdout do not hit a closed pipe.
    stdout: Option<BufReader<ChildStdout>>,
    done: Option<ExitStatus>,
}

impl ChildGuard {
    /// Spawns `cmd`; panics naming `name` if it cannot start.
    pub fn spawn(name: &str, cmd: &mut Command) -> Self {
        let mut child = cmd.spawn().unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        let stdout = child.stdout.take().map(BufReader::new);
        Self {
            name: name.into(),
            child,
            stdout,
            done: None,
        }
    }

    /// The child's stderr, if spawned with `Stdio::piped()` (read it after the child ended, or
    /// from a thread).
    pub fn take_stderr(&mut self) -> Option<std::process::ChildStderr> {
        self.child.stderr.take()
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Reads one line of the child's stdout (spawn it with `Stdio::piped()`).
    pub fn read_line(&mut self) -> String {
        let r = self
            .stdout
            .as_mut()
            .unwrap_or_else(|| panic!("{}: stdout not piped", self.name));
        let mut line = String::new();
        r.read_line(&mut line)
            .unwrap_or_else(|e| panic!("{}: read stdout: {e}", self.name));
        line
    }

    /// The first socket address on the child's first stdout line (a1-sim's banner
    /// `a1-sim: listening on 127.0.0.1:PORT ...`).
    pub fn banner_addr(&mut self) -> SocketAddr {
        let line = self.read_line();
        parse_first_addr(&line).unwrap_or_else(|| panic!("{}: no address in {line:?}", self.name))
    }

    /// Sends SIGTERM (no-op once reaped).
    pub fn sigterm(&self) {
        self.signal(libc::SIGTERM);
    }

    pub fn signal(&self, sig: i32) {
        if self.done.is_none() {
            // SAFETY: plain kill(2) on our own, not yet reaped, child.
            unsafe { libc::kill(self.child.id() as i32, sig) };
        }
    }

    /// Exit status if the child has ended (reaps it).
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        if self.done.is_none() {
            self.done = self.child.try_wait().expect("try_wait");
        }
        self.done
    }

    /// Waits at most `timeout`; `None` if still running.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.try_wait() {
                return Some(s);
            }
            if t0.elapsed() >= timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits at most `timeout`, panicking (the child is then killed by drop) if it does not end.
    pub fn wait_within(&mut self, timeout: Duration) -> ExitStatus {
        self.wait_timeout(timeout)
            .unwrap_or_else(|| panic!("{} still running after {timeout:?}", self.name))
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) -> ExitStatus {
        if let Some(s) = self.done {
            return s;
        }
        let _ = self.child.kill();
        let s = self.child.wait().expect("wait");
        self.done = Some(s);
        s
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if self.try_wait().is_none() {
            self.kill();
        }
    }
}

/// The first whitespace-separated word of `line` that parses as a socket address.
pub fn parse_first_addr(line: &str) -> Option<SocketAddr> {
    line.split_whitespace().find_map(|w| {
        w.trim_matches(|c| c == ',' || c == '(' || c == ')')
            .parse()
            .ok()
    })
}

/// A file removed on drop (configs written for one test).
pub struct TempFile(pub std::path::PathBuf);

impl TempFile {
    /// Writes `text` to a per-process, per-call file in the temp dir named after `tag`.
    pub fn new(tag: &str, ext: &str, text: &str) -> Self {
        use std::sync::atomic::{AtomicU64, Ordering};
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let p = std::env::temp_dir().join(format!(
            "kairos-test-{tag}-{}-{n}.{ext}",
            std::process::id()
        ));
        std::fs::write(&p, text).unwrap_or_else(|e| panic!("write {}: {e}", p.display()));
        Self(p)
    }

    pub fn path(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}
