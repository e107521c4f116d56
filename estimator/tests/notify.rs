//! Under systemd (`Type=notify`, `WatchdogSec=`) the estimator process says READY=1 once its
//! ports are open and pings WATCHDOG=1 while its loop runs; SIGTERM says STOPPING=1.

use std::os::unix::net::UnixDatagram;
use std::process::Command;
use std::time::{Duration, Instant};

use kairos_ipc::IpcSettings;

#[test]
fn ready_then_watchdog_pings_then_stopping() {
    let ipc = IpcSettings::unique_for_test("est_notify");
    let dir = std::env::temp_dir().join(format!("kairos-est-notify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sock_path = dir.join("notify.sock");
    let _ = std::fs::remove_file(&sock_path);
    let server = UnixDatagram::bind(&sock_path).unwrap();
    server
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let cfg = dir.join("estimator.toml");
    std::fs::write(
        &cfg,
        format!(
            "urdf = \"{}/../configs/a1/a1.urdf\"\n[ipc]\niox_prefix = \"{}\"\n",
            env!("CARGO_MANIFEST_DIR"),
            ipc.iox_prefix
        ),
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_kairos-estimator"))
        .arg("--config")
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "100000")
        .env("RUST_LOG", "warn")
        .spawn()
        .unwrap();
    let mut got = Vec::new();
    let t0 = Instant::now();
    let mut buf = [0u8; 256];
    while t0.elapsed() < Duration::from_secs(30) {
        if let Ok(n) = server.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
        if got.iter().filter(|m| *m == "WATCHDOG=1").count() >= 3 {
            break;
        }
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    while let Ok(n) = server.recv(&mut buf) {
        got.push(String::from_utf8_lossy(&buf[..n]).to_string());
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(status.success(), "{status}");
    assert!(got[0].starts_with("READY=1"), "{got:?}");
    assert!(
        got.iter().filter(|m| *m == "WATCHDOG=1").count() >= 3,
        "{got:?}"
    );
    assert_eq!(
        got.last().map(String::as_str),
        Some("STOPPING=1"),
        "{got:?}"
    );
}
