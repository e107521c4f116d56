//! Config parsing: the committed file, defaults, and errors that name the field.

use kairos_a1_bridge::config::{BridgeConfig, ConfigError, LoopMode};

#[test]
fn committed_config_is_the_defaults() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/bridge.toml");
    let cfg = BridgeConfig::from_file(std::path::Path::new(path)).unwrap();
    assert_eq!(cfg, BridgeConfig::default());
    assert_eq!(cfg.robot.socket_addr().to_string(), "192.168.123.10:8007");
    assert_eq!(cfg.local.port, 8080);
    assert_eq!(cfg.period_ns(), 2_000_000);
}

#[test]
fn partial_config_keeps_defaults() {
    let cfg = BridgeConfig::from_toml_str(
        "mode = \"lockstep\"\nrate_hz = 1000\n[robot]\naddress = \"127.0.0.1\"\nport = 9007\n[safety]\nkp_max = 100.0\n",
        "test",
    )
    .unwrap();
    assert_eq!(cfg.mode, LoopMode::Lockstep);
    assert_eq!(cfg.period_ns(), 1_000_000);
    assert_eq!(cfg.safety.kp_max, 100.0);
    assert_eq!(cfg.safety.kd_max, 20.0);
    assert_eq!(cfg.safety.limits.tau_max, [33.5; 3]);
}

fn err(text: &str) -> String {
    BridgeConfig::from_toml_str(text, "bridge.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn errors_name_the_field() {
    assert!(err("rate_hz = 2000.0").contains("rate_hz"));
    assert!(err("rate_hz = 100.0").contains("[500, 1000]"));
    let e = err("[safety]\nkp_max = 5000.0");
    assert!(e.contains("safety.kp_max"), "{e}");
    let e = err("[safety.limits]\ntau_max = [33.5, 33.5, 130.0]");
    assert!(e.contains("safety.limits.tau_max[2] (calf)"), "{e}");
    let e = err("[robot]\naddress = \"0.0.0.0\"\nport = 8007");
    assert!(e.contains("robot.address"), "{e}");
    let e = err("[lockstep]\nmax_command_age_ms = 50.0");
    assert!(e.contains("lockstep.max_command_age_ms"), "{e}");
    // Shorter than two send periods (2 ms at 500 Hz).
    let e = err("link_timeout_ms = 3.0");
    assert!(e.starts_with("link_timeout_ms"), "{e}");
    let e = err("[lockstep]\nlink_timeout_ms = 0.0");
    assert!(e.contains("lockstep.link_timeout_ms"), "{e}");
    let e = err("[ipc]\niox_prefix = \"a/b\"");
    assert!(e.contains("iox_prefix"), "{e}");
    let e = err("[rt]\nfifo_priority = 99");
    assert!(e.contains("rt.fifo_priority"), "{e}");
    // Unknown keys and wrong types: the parser names them.
    let e = err("[safety]\nkp_maxx = 1.0");
    assert!(e.contains("kp_maxx") && e.contains("bridge.toml"), "{e}");
    let e = err("mode = \"fast\"");
    assert!(e.contains("mode") || e.contains("fast"), "{e}");
    let e = err("[robot]\naddress = \"not-an-ip\"\nport = 1");
    assert!(e.contains("address") || e.contains("invalid"), "{e}");
    let e = BridgeConfig::from_file(std::path::Path::new("/nonexistent/bridge.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Read { .. }));
    assert!(e.to_string().contains("/nonexistent/bridge.toml"));
}
