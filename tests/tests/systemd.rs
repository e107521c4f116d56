//! The units parse cleanly with `systemd-analyze verify` (skipped with a message when the tool
//! is missing). ExecStart is pointed at an existing binary in a copy, since verify checks it.

use std::process::Command;

#[test]
fn units_pass_systemd_analyze_verify() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("SKIPPED: systemd-analyze not found");
        return;
    }
    let src = kairos_loopback::repo_root().join("systemd");
    let dir = std::env::temp_dir().join(format!("kairos-units-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut units = Vec::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if !(name.ends_with(".service") || name.ends_with(".target")) {
            continue;
        }
        let text = std::fs::read_to_string(&p).unwrap();
        let text: String = text
            .lines()
            .map(|l| {
                if l.starts_with("ExecStart=") {
                    "ExecStart=/bin/true".to_string()
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        std::fs::write(dir.join(&name), text + "\n").unwrap();
        units.push(name);
    }
    units.sort();
    for want in [
        "kairos-bridge.service",
        "kairos-daemon.service",
        "kairos-estimator.service",
        "kairos.target",
    ] {
        assert!(
            units.iter().any(|u| u == want),
            "{want} missing in systemd/"
        );
    }
    let o = Command::new("systemd-analyze")
        .arg("verify")
        .args(units.iter().map(|u| format!("./{u}")))
        .current_dir(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(o.status.success(), "systemd-analyze verify: {err}");
    // verify only warns (exit 0) on unknown keys and bad values: any output is a failure.
    let ours: Vec<&str> = err.lines().filter(|l| l.contains("kairos")).collect();
    assert!(
        ours.is_empty(),
        "systemd-analyze verify warnings:\n{}",
        ours.join("\n")
    );
    for unit in [
        "kairos-daemon.service",
        "kairos-bridge.service",
        "kairos-estimator.service",
    ] {
        let text = std::fs::read_to_string(src.join(unit)).unwrap();
        for key in [
            "Type=notify",
            "NotifyAccess=main",
            "WatchdogSec=",
            "LimitRTPRIO=",
            "LimitMEMLOCK=infinity",
            "CPUAffinity=",
            "Restart=",
        ] {
            assert!(text.contains(key), "{unit} lacks {key}");
        }
    }
}
