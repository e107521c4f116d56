//! Without a daemon the client fails clearly with exit code 3.

use std::process::Command;

#[test]
fn commands_fail_with_a_clear_message_when_the_daemon_is_not_running() {
    let prefix = format!("nodaemon{}_", std::process::id());
    for args in [
        &["status"][..],
        &["stand"],
        &["damp"],
        &["jump", "--length", "0.6"],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_kairos"))
            .args(["--iox-prefix", &prefix, "--timeout-ms", "300"])
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{args:?}: {err}");
        assert!(err.contains("kairosd is not running"), "{args:?}: {err}");
    }
    let s = kairos_ipc::IpcSettings {
        iox_prefix: prefix,
        ..Default::default()
    };
    kairos_ipc::remove_prefix_leftovers(&s);
}

#[test]
fn plot_of_a_missing_file_is_an_io_error() {
    let o = Command::new(env!("CARGO_BIN_EXE_kairos"))
        .args(["plot", "/nonexistent/log.csv"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(4));
}
