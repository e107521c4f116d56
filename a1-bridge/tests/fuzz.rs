//! Malformed and foreign datagrams are dropped and counted, never decoded, never panic.

#![allow(clippy::field_reassign_with_default)] // fixtures read best field by field

use std::net::SocketAddr;

use kairos_a1_bridge::link::{BridgeCore, Drop};
use kairos_a1_bridge::safety::{SafetyLayer, SafetySettings};
use kairos_a1_bridge::wire::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

fn robot() -> SocketAddr {
    "192.168.123.10:8007".parse().unwrap()
}

fn core() -> BridgeCore {
    BridgeCore::new(
        robot(),
        SafetyLayer::new(SafetySettings::default()).unwrap(),
    )
}

fn valid_state(tick: u32) -> [u8; LOW_STATE_LEN] {
    let mut s = LowState::default();
    s.tick = tick;
    s.imu.quaternion = [1.0, 0.0, 0.0, 0.0];
    s.motors[4].q = 0.67;
    let mut b = [0u8; LOW_STATE_LEN];
    s.encode(&mut b);
    b
}

/// Feeds `bytes` and checks it was dropped, counted, and did not replace the newest state.
fn assert_dropped(c: &mut BridgeCore, src: SocketAddr, bytes: &[u8]) -> Drop {
    let before = *c.counters();
    let latest = c.latest_state().copied();
    let err = c.on_datagram(src, bytes).expect_err("must be dropped");
    let after = *c.counters();
    assert_eq!(after.rx_ok, before.rx_ok);
    assert_eq!(after.rx_dropped(), before.rx_dropped() + 1);
    assert_eq!(c.latest_state().copied(), latest);
    err
}

#[test]
fn random_datagrams_are_dropped() {
    let mut rng = SmallRng::seed_from_u64(1);
    let mut c = core();
    c.on_datagram(robot(), &valid_state(1)).unwrap();
    let mut buf = vec![0u8; 2048];
    for i in 0..20_000 {
        // Half of them have exactly the right length and the right level flag.
        let len = if i % 2 == 0 {
            LOW_STATE_LEN
        } else {
            rng.random_range(0..2048)
        };
        rng.fill(&mut buf[..len]);
        if len > 0 && i % 4 == 0 {
            buf[0] = 0xFF;
        }
        assert_dropped(&mut c, robot(), &buf[..len]);
    }
    let n = c.counters();
    assert_eq!(n.rx_ok, 1);
    assert!(n.rx_crc_errors >= 10_000, "{n:?}");
    assert!(n.rx_bad_length >= 9_000, "{n:?}");
    assert_eq!(c.latest_state().unwrap().tick, 1);
}

#[test]
fn truncated_and_over_long_datagrams_are_dropped() {
    let mut c = core();
    let good = valid_state(7);
    for len in 0..LOW_STATE_LEN {
        let e = assert_dropped(&mut c, robot(), &good[..len]);
        assert!(matches!(e, Drop::Decode(DecodeError::Length { got, .. }) if got == len));
    }
    let mut long = good.to_vec();
    for _ in 1..=64 {
        long.push(0);
        assert_dropped(&mut c, robot(), &long);
    }
    // A LowCmd (610 bytes, valid CRC) sent back to the bridge is not a LowState.
    let mut cmd = [0u8; LOW_CMD_LEN];
    LowCmd::default().encode(&mut cmd);
    assert_dropped(&mut c, robot(), &cmd);
    assert_eq!(c.counters().rx_bad_length, LOW_STATE_LEN as u64 + 64 + 1);
    assert!(c.latest_state().is_none());
}

#[test]
fn bit_flips_are_dropped_except_in_the_sdk_crc_gap() {
    let mut c = core();
    let good = valid_state(9);
    let mut rng = SmallRng::seed_from_u64(2);
    for byte in 0..LOW_STATE_LEN {
        for bit in 0..8 {
            let mut b = good;
            b[byte] ^= 1 << bit;
            if (764..767).contains(&byte) {
                // The upper bytes of `reserve` are outside the SDK's CRC coverage
                // (PROTOCOL.md §2.4); they are accepted, as by the SDK.
                let s = c.on_datagram(robot(), &b).unwrap();
                assert_ne!(s.reserve, 0);
                continue;
            }
            let e = assert_dropped(&mut c, robot(), &b);
            assert!(
                matches!(e, Drop::Decode(DecodeError::Crc { .. })),
                "{byte}.{bit}: {e}"
            );
        }
    }
    // Several random flips per datagram, anywhere in the covered range or the CRC.
    for _ in 0..20_000 {
        let mut b = good;
        for _ in 0..rng.random_range(2..8) {
            let mut at = rng.random_range(0..LOW_STATE_LEN - 3);
            if at >= 764 {
                at += 3;
            }
            b[at] ^= 1 << rng.random_range(0..8);
        }
        if b == good {
            continue;
        }
        assert_dropped(&mut c, robot(), &b);
    }
}

#[test]
fn valid_datagrams_from_other_sources_are_dropped() {
    let mut c = core();
    let good = valid_state(3);
    for src in [
        "192.168.123.10:8008",
        "192.168.123.11:8007",
        "127.0.0.1:8007",
        "[::1]:8007",
        "0.0.0.0:8007",
    ] {
        let e = assert_dropped(&mut c, src.parse().unwrap(), &good);
        assert!(matches!(e, Drop::WrongSource { .. }));
    }
    assert_eq!(c.counters().rx_wrong_source, 5);
    assert!(c.latest_state().is_none());
    // The same bytes from the robot are accepted.
    assert_eq!(c.on_datagram(robot(), &good).unwrap().tick, 3);
}

#[test]
fn wrong_level_flag_with_valid_crc_is_dropped() {
    let mut c = core();
    let mut s = LowState::default();
    s.header.level_flag = 0x00;
    let mut b = [0u8; LOW_STATE_LEN];
    s.encode(&mut b);
    let e = assert_dropped(&mut c, robot(), &b);
    assert_eq!(
        e,
        Drop::Decode(DecodeError::LevelFlag {
            packet: "LowState",
            got: 0
        })
    );
    assert_eq!(c.counters().rx_bad_header, 1);
}
