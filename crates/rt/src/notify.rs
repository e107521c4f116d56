//! A minimal systemd notify client: `READY=1`, `WATCHDOG=1`, `STATUS=…` as datagrams to
//! `$NOTIFY_SOCKET` (a path or an `@abstract` name), std only. A no-op outside systemd.
//! Shared by kairosd, a1-bridge and kairos-estimator ([`Notifier`]).

use std::io;
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// A connection to the service manager's notify socket.
pub struct SdNotify {
    sock: UnixDatagram,
    addr: SocketAddr,
}

impl SdNotify {
    /// From `$NOTIFY_SOCKET`; `None` when unset (not started by systemd with `Type=notify`).
    pub fn from_env() -> io::Result<Option<Self>> {
        let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
            return Ok(None);
        };
        let bytes = path.as_encoded_bytes();
        let addr = if let Some(name) = bytes.strip_prefix(b"@") {
            SocketAddr::from_abstract_name(name)?
        } else {
            SocketAddr::from_pathname(std::path::Path::new(&path))?
        };
        Ok(Some(Self {
            sock: UnixDatagram::unbound()?,
            addr,
        }))
    }

    /// Sends one notification (newline-separated `KEY=value` assignments).
    pub fn send(&self, state: &str) -> io::Result<()> {
        self.sock
            .send_to_addr(state.as_bytes(), &self.addr)
            .map(|_| ())
    }
}

/// The watchdog interval systemd asks for (`WATCHDOG_USEC`, for this pid), if any.
pub fn watchdog_interval() -> Option<Duration> {
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    if let Ok(pid) = std::env::var("WATCHDOG_PID")
        && pid.parse::<u32>().ok() != Some(std::process::id())
    {
        return None;
    }
    (usec > 0).then(|| Duration::from_micros(usec))
}

/// Pings `WATCHDOG=1` every half interval from a plain (non-RT) thread, but only while the
/// control loop's `heartbeat` keeps advancing: a hung loop stops the pings and systemd
/// restarts the daemon.
pub fn spawn_watchdog(
    notify: Arc<SdNotify>,
    interval: Duration,
    heartbeat: Arc<AtomicU64>,
    stop: &'static AtomicBool,
) -> io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("sd-watchdog".into())
        .spawn(move || {
            let mut last = heartbeat.load(Ordering::Relaxed);
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(interval / 2);
                let now = heartbeat.load(Ordering::Relaxed);
                if now != last {
                    let _ = notify.send("WATCHDOG=1");
                    last = now;
                } else {
                    tracing::warn!("control loop heartbeat stalled; not pinging the watchdog");
                }
            }
        })
}

/// What a process needs: the notify socket (if started by systemd) and the heartbeat-gated
/// watchdog pinger (if `WatchdogSec=` is set). The loop calls [`Notifier::beat`] once per
/// iteration; everything is a no-op outside systemd.
pub struct Notifier {
    notify: Option<Arc<SdNotify>>,
    heartbeat: Arc<AtomicU64>,
    _watchdog: Option<std::thread::JoinHandle<()>>,
}

impl Notifier {
    pub fn from_env(stop: &'static AtomicBool) -> io::Result<Self> {
        let notify = SdNotify::from_env()?.map(Arc::new);
        let heartbeat = Arc::new(AtomicU64::new(0));
        let watchdog = match (&notify, watchdog_interval()) {
            (Some(n), Some(iv)) => Some(spawn_watchdog(n.clone(), iv, heartbeat.clone(), stop)?),
            _ => None,
        };
        Ok(Self {
            notify,
            heartbeat,
            _watchdog: watchdog,
        })
    }

    /// The loop's heartbeat (shared with the watchdog thread).
    pub fn heartbeat(&self) -> Arc<AtomicU64> {
        self.heartbeat.clone()
    }

    /// One loop iteration done.
    pub fn beat(&self) {
        self.heartbeat.fetch_add(1, Ordering::Relaxed);
    }

    /// Sends `state` if started by systemd (errors ignored: the manager may be gone).
    pub fn send(&self, state: &str) {
        if let Some(n) = &self.notify {
            let _ = n.send(state);
        }
    }

    pub fn under_systemd(&self) -> bool {
        self.notify.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sends_to_a_path_socket() {
        let dir = std::env::temp_dir().join(format!("kairosd-notify-{}", std::process::id()));
        let _ = std::fs::remove_file(&dir);
        let server = UnixDatagram::bind(&dir).unwrap();
        let n = SdNotify {
            sock: UnixDatagram::unbound().unwrap(),
            addr: SocketAddr::from_pathname(&dir).unwrap(),
        };
        n.send("READY=1\nSTATUS=ok").unwrap();
        let mut buf = [0u8; 64];
        let k = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"READY=1\nSTATUS=ok");
        let _ = std::fs::remove_file(&dir);
    }

    #[test]
    fn sends_to_an_abstract_socket() {
        let name = format!("kairosd-test-{}", std::process::id());
        let server =
            UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name.as_bytes()).unwrap())
                .unwrap();
        let n = SdNotify {
            sock: UnixDatagram::unbound().unwrap(),
            addr: SocketAddr::from_abstract_name(name.as_bytes()).unwrap(),
        };
        n.send("WATCHDOG=1").unwrap();
        let mut buf = [0u8; 64];
        let k = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..k], b"WATCHDOG=1");
    }
}
