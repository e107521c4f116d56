//! Safety layer: watchdog, NaN rejection, clamps, power protection, mapping.

#![allow(clippy::field_reassign_with_default)] // fixtures read best field by field

use kairos_a1_bridge::order::{MODEL_TO_SDK, NUM_JOINTS};
use kairos_a1_bridge::safety::*;
use kairos_a1_bridge::wire::*;

const MS: u64 = 1_000_000;

fn stand() -> JointTargets {
    let mut t = JointTargets::default();
    for leg in 0..4 {
        t.q[3 * leg..3 * leg + 3].copy_from_slice(&[0.0, 0.67, -1.3]);
    }
    t.kp = [60.0; NUM_JOINTS];
    t.kd = [5.0; NUM_JOINTS];
    t
}

fn cmd(seq: u64, stamp_ns: u64, targets: JointTargets) -> TimedCommand {
    TimedCommand {
        seq,
        stamp_ns,
        targets,
    }
}

fn layer() -> SafetyLayer {
    SafetyLayer::new(SafetySettings::default()).unwrap()
}

fn is_damping(out: &LowCmd, kd: f32) -> bool {
    out.motors[..NUM_JOINTS]
        .iter()
        .all(|m| m.mode == MODE_SERVO && m.kp == 0.0 && m.tau == 0.0 && m.dq == 0.0 && m.kd == kd)
}

/// Every leg motor of `out` within the limits, and within the wire's fixed-point ranges.
fn assert_within_limits(out: &LowCmd, s: &SafetySettings) {
    let l = &s.limits;
    for (k, m) in out.motors[..NUM_JOINTS].iter().enumerate() {
        let j = k % 3;
        assert!(
            m.q == POS_STOP_F || (l.q_min[j] as f32 <= m.q && m.q <= l.q_max[j] as f32),
            "q {k}: {m:?}"
        );
        if m.q == POS_STOP_F {
            assert_eq!(m.kp, 0.0, "position loop off needs kp 0");
        }
        assert!(
            m.dq == VEL_STOP_F || m.dq.abs() <= l.dq_max[j] as f32,
            "dq {k}: {m:?}"
        );
        if m.dq == VEL_STOP_F {
            assert_eq!(m.kd, 0.0);
        }
        assert!(m.tau.abs() <= l.tau_max[j] as f32, "tau {k}: {m:?}");
        assert!((0.0..=s.kp_max as f32).contains(&m.kp), "kp {k}: {m:?}");
        assert!((0.0..=s.kd_max as f32).contains(&m.kd), "kd {k}: {m:?}");
    }
    // And after the wire: fixed point never wrapped.
    let mut buf = [0u8; LOW_CMD_LEN];
    out.encode(&mut buf);
    let back = LowCmd::decode(&buf).unwrap();
    for (a, b) in out.motors.iter().zip(back.motors.iter()) {
        assert!((a.tau - b.tau).abs() < 1.0 / 256.0 + 1e-6, "{a:?} vs {b:?}");
        assert!((a.kp - b.kp).abs() < 1.0 / 32.0 + 1e-6);
        assert!((a.kd - b.kd).abs() < 1.0 / 16.0 + 1e-6);
    }
}

#[test]
fn no_command_means_damping() {
    let mut s = layer();
    let mut out = LowCmd::default();
    assert_eq!(
        s.apply(0, None, None, &mut out),
        SafetyStatus::Damping(DampReason::NoCommand)
    );
    assert!(is_damping(&out, 4.0));
    // Slots 12..19 keep the SDK defaults.
    assert_eq!(out.motors[12], MotorCmd::default());
}

#[test]
fn watchdog_damps_after_timeout_and_recovers_on_fresh_command() {
    let mut s = layer();
    let mut out = LowCmd::default();
    let c = cmd(1, 100 * MS, stand());
    // Fresh for up to 10 ms.
    for dt in [0, 5, 10] {
        let st = s.apply(100 * MS + dt * MS, Some(&c), None, &mut out);
        assert_eq!(st, SafetyStatus::Applied { clamped: 0 }, "at +{dt} ms");
        assert!(!is_damping(&out, 4.0));
    }
    // The same command, now older than the limit: damping on every tick.
    for dt in [11, 50, 5000] {
        let st = s.apply(100 * MS + dt * MS, Some(&c), None, &mut out);
        assert_eq!(st, SafetyStatus::Damping(DampReason::StaleCommand));
        assert!(is_damping(&out, 4.0));
    }
    assert_eq!(s.counters().watchdog_trips, 1);
    assert_eq!(s.counters().damping_ticks, 3);
    let c2 = cmd(2, 5100 * MS, stand());
    assert!(matches!(
        s.apply(5101 * MS, Some(&c2), None, &mut out),
        SafetyStatus::Applied { .. }
    ));
    // Model joint 0 (FL hip) is SDK motor 3; FL thigh 0.67 lands in motor 4.
    assert_eq!(MODEL_TO_SDK[1], 4);
    assert_eq!(out.motors[4].q, 0.67);
    assert_eq!(out.motors[4].kp, 60.0);
    assert_eq!(out.motors[2].q, -1.3); // FR calf
}

#[test]
fn late_commands_are_counted_once() {
    let mut s = layer();
    let mut out = LowCmd::default();
    let c = cmd(7, 0, stand());
    s.apply(6 * MS, Some(&c), None, &mut out);
    s.apply(7 * MS, Some(&c), None, &mut out);
    assert_eq!(s.counters().late_commands, 1);
    let c = cmd(8, 7 * MS, stand());
    s.apply(8 * MS, Some(&c), None, &mut out);
    assert_eq!(s.counters().late_commands, 1);
}

#[test]
fn non_finite_anywhere_gives_damping() {
    let mut s = layer();
    let mut out = LowCmd::default();
    let mut seq = 0;
    for field in 0..5 {
        for j in 0..NUM_JOINTS {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                let mut t = stand();
                let arr = match field {
                    0 => &mut t.q,
                    1 => &mut t.dq,
                    2 => &mut t.tau,
                    3 => &mut t.kp,
                    _ => &mut t.kd,
                };
                arr[j] = bad;
                seq += 1;
                let st = s.apply(MS, Some(&cmd(seq, MS, t)), None, &mut out);
                assert_eq!(st, SafetyStatus::Damping(DampReason::NonFiniteCommand));
                assert!(is_damping(&out, 4.0));
                assert!(
                    out.motors
                        .iter()
                        .all(|m| m.q.is_finite() || m.q == POS_STOP_F)
                );
            }
        }
    }
    assert_eq!(s.counters().nonfinite_commands, seq);
    // A NaN in the measured state damps too.
    let mut state = LowState::default();
    state.motors[5].dq = f32::NAN;
    let st = s.apply(MS, Some(&cmd(seq + 1, MS, stand())), Some(&state), &mut out);
    assert_eq!(st, SafetyStatus::Damping(DampReason::NonFiniteState));
    assert_eq!(s.counters().nonfinite_states, 1);
}

#[test]
fn random_out_of_limit_commands_never_leave_unclamped() {
    let settings = SafetySettings::default();
    let mut s = SafetyLayer::new(settings.clone()).unwrap();
    let mut out = LowCmd::default();
    let mut x: u64 = 42;
    let mut rnd = || {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        // Wide spread: ±1e6 with many exact zeros and huge values.
        let u = (x >> 11) as f64 / (1u64 << 53) as f64;
        match x % 7 {
            0 => 0.0,
            1 => (u - 0.5) * 2e6,
            2 => (u - 0.5) * 1e30,
            _ => (u - 0.5) * 200.0,
        }
    };
    let mut clamped_any = 0;
    for seq in 0..5000 {
        let mut t = JointTargets::default();
        for j in 0..NUM_JOINTS {
            t.q[j] = rnd();
            t.dq[j] = rnd();
            t.tau[j] = rnd();
            t.kp[j] = rnd();
            t.kd[j] = rnd();
        }
        let st = s.apply(MS, Some(&cmd(seq, MS, t)), None, &mut out);
        if let SafetyStatus::Applied { clamped } = st {
            clamped_any += (clamped > 0) as u32;
        } else {
            panic!("{st:?}");
        }
        assert_within_limits(&out, &settings);
    }
    assert!(clamped_any > 4000);
    assert_eq!(s.counters().clamped_ticks, clamped_any as u64);
}

#[test]
fn limits_at_the_boundary_pass_unchanged() {
    let settings = SafetySettings::default();
    let mut s = SafetyLayer::new(settings.clone()).unwrap();
    let mut t = stand();
    let l = &settings.limits;
    for j in 0..NUM_JOINTS {
        t.q[j] = l.q_max[j % 3];
        t.tau[j] = -l.tau_max[j % 3];
        t.dq[j] = l.dq_max[j % 3];
        t.kp[j] = settings.kp_max;
        t.kd[j] = settings.kd_max;
    }
    let mut out = LowCmd::default();
    assert_eq!(
        s.apply(0, Some(&cmd(0, 0, t)), None, &mut out),
        SafetyStatus::Applied { clamped: 0 }
    );
    assert_within_limits(&out, &settings);
    // One past: each field clamps.
    t.q[0] += 0.1;
    t.kp[3] += 1.0;
    t.kd[4] = -1.0;
    assert_eq!(
        s.apply(0, Some(&cmd(1, 0, t)), None, &mut out),
        SafetyStatus::Applied { clamped: 3 }
    );
    assert_within_limits(&out, &settings);
    assert_eq!(out.motors[MODEL_TO_SDK[4]].dq, VEL_STOP_F); // kd clamped to 0: loop off
}

#[test]
fn power_protection_trips_and_releases() {
    let mut s = layer();
    let mut out = LowCmd::default();
    let c = cmd(1, 0, stand());
    let mut cool = LowState::default();
    for (k, m) in cool.motors[..NUM_JOINTS].iter_mut().enumerate() {
        m.q = [0.0, 0.67, -1.3][k % 3];
    }
    let mut hot = cool;
    // 12 × 10 N·m × 5 rad/s = 600 W > 500 W.
    for m in hot.motors[..NUM_JOINTS].iter_mut() {
        m.tau_est = 10.0;
        m.dq = -5.0;
    }
    // Five over-budget calls are tolerated, the sixth trips (as the SDK's count of 5).
    for i in 0..5 {
        assert!(
            matches!(
                s.apply(0, Some(&c), Some(&hot), &mut out),
                SafetyStatus::Applied { .. }
            ),
            "call {i}"
        );
    }
    assert_eq!(
        s.apply(0, Some(&c), Some(&hot), &mut out),
        SafetyStatus::Damping(DampReason::PowerProtect)
    );
    assert!(s.power_tripped());
    assert_eq!(s.counters().power_trips, 1);
    assert!(is_damping(&out, 4.0));
    // Held until the counter decays to zero (6 cool calls).
    for _ in 0..5 {
        assert_eq!(
            s.apply(0, Some(&c), Some(&cool), &mut out),
            SafetyStatus::Damping(DampReason::PowerProtect)
        );
    }
    assert!(matches!(
        s.apply(0, Some(&c), Some(&cool), &mut out),
        SafetyStatus::Applied { .. }
    ));
    assert_eq!(s.counters().position_violations, 0);
    // A measured hip beyond its range is counted (the SDK's PositionProtect would exit).
    cool.motors[0].q = 0.9;
    s.apply(0, Some(&c), Some(&cool), &mut out);
    assert_eq!(s.counters().position_violations, 1);
}

#[test]
fn settings_validate_names_the_field() {
    let mut st = SafetySettings::default();
    st.limits.tau_max[2] = 200.0;
    let e = st.validate().unwrap_err();
    assert!(e.to_string().contains("limits.tau_max[2] (calf)"), "{e}");
    let mut st = SafetySettings::default();
    st.limits.q_min[1] = 5.0;
    assert!(st.validate().unwrap_err().to_string().contains("thigh"));
    let mut st = SafetySettings::default();
    st.damping_kd = 50.0;
    assert!(
        st.validate()
            .unwrap_err()
            .to_string()
            .contains("damping_kd")
    );
    let mut st = SafetySettings::default();
    st.command_timeout_ms = f64::NAN;
    assert!(SafetyLayer::new(st).is_err());
}

#[test]
fn default_limits_are_the_urdf_limits() {
    let urdf = include_str!("../../configs/a1/a1.urdf");
    let l = JointLimits::default();
    let attr = |line: &str, key: &str| -> f64 {
        let at = line.find(&format!("{key}=\"")).unwrap() + key.len() + 2;
        line[at..].split('"').next().unwrap().parse().unwrap()
    };
    let mut seen = 0;
    let mut lines = urdf.lines();
    while let Some(line) = lines.next() {
        let Some(kind) = ["hip", "thigh", "calf"]
            .iter()
            .position(|k| line.contains("<joint name=") && line.contains(&format!("_{k}_joint")))
        else {
            continue;
        };
        let limit = lines.by_ref().find(|l| l.contains("<limit")).unwrap();
        assert!(
            (attr(limit, "lower") - l.q_min[kind]).abs() < 1e-9,
            "{limit}"
        );
        assert!(
            (attr(limit, "upper") - l.q_max[kind]).abs() < 1e-9,
            "{limit}"
        );
        assert_eq!(attr(limit, "velocity"), l.dq_max[kind]);
        assert_eq!(attr(limit, "effort"), l.tau_max[kind]);
        seen += 1;
    }
    assert_eq!(seen, 12);
}
