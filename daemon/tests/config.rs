//! configs/daemon.toml loads and matches the defaults; bad values and models are named.

use kairos_daemon::DaemonConfig;
use kairos_daemon::config::{ConfigError, check_model, repo_root};

#[test]
fn shipped_config_is_the_defaults_and_the_urdf_loads() {
    let cfg = DaemonConfig::from_file(&repo_root().join("configs/daemon.toml")).unwrap();
    let mut d = DaemonConfig::default();
    // The shipped file asks for memory locking (degrades with a warning unprivileged).
    d.rt.lock_memory = true;
    assert_eq!(cfg, d);
    let m = cfg.load_model().unwrap();
    assert_eq!((m.nq, m.nv), (19, 18));
    assert_eq!(cfg.period_ns(), 2_500_000);
    assert_eq!(cfg.budget_ns(), 2_500_000);
}

#[test]
fn bad_values_name_the_field() {
    let field = |text: &str| match DaemonConfig::from_toml_str(text, "t") {
        Err(ConfigError::Invalid { field, .. }) => field,
        other => panic!("{text}: {other:?}"),
    };
    assert_eq!(field("rate_hz = 10.0"), "rate_hz");
    assert_eq!(field("[failsafe]\nhold_ms = -1.0"), "failsafe.hold_ms");
    assert_eq!(field("[stand]\nkp = -3.0"), "stand.kp");
    assert_eq!(field("[rt]\nfifo_priority = 120"), "rt");
    assert!(matches!(
        DaemonConfig::from_toml_str("bogus = 1", "t"),
        Err(ConfigError::Parse { .. })
    ));
    assert!(matches!(
        DaemonConfig::from_toml_str("mode = \"fast\"", "t"),
        Err(ConfigError::Parse { .. })
    ));
}

#[test]
fn missing_urdf_and_wrong_joint_order_are_reported() {
    let cfg = DaemonConfig {
        urdf: "/nonexistent/a1.urdf".into(),
        ..Default::default()
    };
    let e = cfg.load_model().unwrap_err().to_string();
    assert!(e.contains("/nonexistent/a1.urdf"), "{e}");
    // The A1 with its FL and FR legs' joint names swapped (FL leg now sorts after FR).
    let text = std::fs::read_to_string(repo_root().join("configs/a1/a1.urdf")).unwrap();
    let swapped = text.replace("FL_hip_joint", "ZZ_hip_joint");
    let m = kairos_rbd::Model::from_urdf_str(&swapped, kairos_rbd::RootJoint::FreeFlyer).unwrap();
    let e = check_model(&m, "swapped.urdf").unwrap_err().to_string();
    assert!(e.contains("FL_hip_joint"), "{e}");
}

#[test]
fn mpc_settings_follow_the_daemon_config() {
    let mut cfg = DaemonConfig {
        rate_hz: 500.0,
        ..Default::default()
    };
    cfg.stand.pose[1] = 0.7;
    cfg.pool.n_threads = 2;
    let s = kairos_daemon::mpc::mpc_settings(&cfg).unwrap();
    assert_eq!(s.sample_period, 0.002);
    assert_eq!(s.stand_joints, cfg.stand.pose);
    assert_eq!(s.n_threads, 2);
    let bad = DaemonConfig {
        mpc_config: Some("/nonexistent/mpc.toml".into()),
        ..Default::default()
    };
    let e = kairos_daemon::mpc::mpc_settings(&bad).unwrap_err();
    assert!(e.contains("/nonexistent/mpc.toml"), "{e}");
}
