//! The committed SDK vectors, byte for byte, and codec round trips.

#![allow(clippy::field_reassign_with_default)] // fixtures read best field by field

use kairos_a1_bridge::crc::packet_crc;
use kairos_a1_bridge::wire::*;

fn vector(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/vectors/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    parse_hex(&text).unwrap_or_else(|| panic!("{path}: bad hex"))
}

fn stored_crc(b: &[u8]) -> u32 {
    u32::from_le_bytes(b[b.len() - 4..].try_into().unwrap())
}

/// The C-side LowCmd the SDK encoded into `lowcmd_pattern.hex` (PROTOCOL.md §2.4).
fn pattern_cmd() -> LowCmd {
    let mut cmd = LowCmd::default();
    for (i, m) in cmd.motors.iter_mut().enumerate() {
        let fi = i as f32;
        // The generator computed in double, then rounded to float; motor 0's dq is +0.0.
        let di = i as f64;
        *m = MotorCmd {
            mode: 0x0A,
            q: (0.1 * di) as f32,
            dq: (0.0 - 0.01 * di) as f32,
            tau: fi - 8.5,
            kp: 20.0 + fi,
            kd: 0.5 + 0.25 * fi,
            reserve: [0; 3],
        };
    }
    for i in 0..12 {
        cmd.led[i / 3][i % 3] = (i + 1) as u8;
    }
    for i in 0..40 {
        cmd.wireless_remote[i] = 0xA0 + i as u8;
    }
    cmd.reserve = 0xDEAD_BEEF;
    cmd
}

fn pattern_state() -> LowState {
    let mut s = LowState::default();
    s.header = Header {
        level_flag: 0xFF,
        comm_version: 0x0102,
        robot_id: 0x0304,
        sn: 0x0506_0708,
        band_width: 9,
    };
    s.imu = Imu {
        quaternion: [1.0, 0.0, 0.0, 0.0],
        gyroscope: [0.1, 0.2, 0.3],
        accelerometer: [0.0, 0.0, 9.81],
        rpy: [0.01, 0.02, 0.03],
        temperature: 35,
    };
    for (i, m) in s.motors.iter_mut().enumerate() {
        let fi = i as f32;
        let di = i as f64;
        *m = MotorState {
            mode: 0x0A,
            q: (0.1 * di) as f32,
            dq: (0.0 - 0.2 * di) as f32,
            ddq: 100 + i as i16,
            tau_est: fi - 5.0,
            q_raw: fi,
            dq_raw: 2.0 * fi,
            ddq_raw: -7,
            temperature: 30 + i as i8,
            reserve: [0x1111_1111 * (i as u32 % 15), 0x22],
        };
    }
    s.foot_force = [10, 20, 30, 40];
    s.foot_force_est = [-1, -2, -3, -4];
    s.tick = 123_456_789;
    for i in 0..40 {
        s.wireless_remote[i] = 0xC0 + i as u8;
    }
    s.reserve = 0xCAFE_BABE;
    s
}

#[test]
fn default_lowcmd_matches_sdk_vector() {
    let v = vector("lowcmd_default.hex");
    assert_eq!(v.len(), LOW_CMD_LEN);
    assert_eq!(stored_crc(&v), 0x1359_692F);
    let mut out = [0u8; LOW_CMD_LEN];
    LowCmd::default().encode(&mut out);
    assert_eq!(out.as_slice(), v.as_slice());
    assert_eq!(&out[606..], &[0x2F, 0x69, 0x59, 0x13]);
    assert_eq!(&out[11..15], &[0xB9, 0xD2, 0xFF, 0x4E]); // PosStopF
    assert_eq!(LowCmd::decode(&v).unwrap(), LowCmd::default());
}

#[test]
fn pattern_lowcmd_matches_sdk_vector() {
    let v = vector("lowcmd_pattern.hex");
    assert_eq!(stored_crc(&v), 0xFD0E_A932);
    let mut out = [0u8; LOW_CMD_LEN];
    pattern_cmd().encode(&mut out);
    assert_eq!(out.as_slice(), v.as_slice());
    // Motor 3 fixed-point raws quoted in PROTOCOL.md.
    let at = 10 + 27 * 3;
    assert_eq!(i16::from_le_bytes([v[at + 9], v[at + 10]]), -1408);
    assert_eq!(u16::from_le_bytes([v[at + 11], v[at + 12]]), 736);
    assert_eq!(u16::from_le_bytes([v[at + 13], v[at + 14]]), 20);
    // Decoding gives the truncated fixed-point values; re-encoding is byte-exact.
    let d = LowCmd::decode(&v).unwrap();
    assert_eq!(d.motors[3].tau, -5.5);
    assert_eq!(d.motors[3].kp, 23.0);
    assert_eq!(d.motors[3].kd, 1.25);
    let mut again = [0u8; LOW_CMD_LEN];
    d.encode(&mut again);
    assert_eq!(again, out);
}

#[test]
fn pattern_lowstate_matches_vector() {
    let v = vector("lowstate_pattern.hex");
    assert_eq!(v.len(), LOW_STATE_LEN);
    assert_eq!(stored_crc(&v), 0x7054_C8CC);
    let s = LowState::decode(&v).unwrap();
    assert_eq!(s, pattern_state());
    assert_eq!(s.motors[7].tau_est, 2.0);
    assert_eq!(s.motors[7].ddq, 107);
    assert_eq!(s.tick, 123_456_789);
    let mut out = [0u8; LOW_STATE_LEN];
    pattern_state().encode(&mut out);
    assert_eq!(out.as_slice(), v.as_slice());
}

#[test]
fn fixed_point_follows_sdk_rules() {
    assert_eq!(sdk_fixed16(-5.5, 256.0) as i16, -1408);
    assert_eq!(sdk_fixed16(0.01, 256.0), 2); // 2.56 truncated
    assert_eq!(sdk_fixed16(-0.01, 256.0) as i16, -2); // toward zero
    assert_eq!(sdk_fixed16(128.0, 256.0), 0x8000); // wraps, no saturation
    assert_eq!(sdk_fixed16(1e10, 256.0), 0); // beyond i32: 0x8000_0000 low half
    assert_eq!(sdk_fixed16(f32::NAN, 32.0), 0);
    assert_eq!(tau_est_raw(1000.0), i16::MAX);
    assert_eq!(tau_est_raw(-0.3 / 256.0), 0);
    assert_eq!(tau_est_raw(1.7 / 256.0), 2);
}

#[test]
fn random_round_trips_are_exact() {
    let mut x: u64 = 0x1234_5678_9ABC_DEF0;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for _ in 0..200 {
        // Any CRC-valid LowState re-encodes to the same bytes (all fields are stored raw).
        let mut buf = [0u8; LOW_STATE_LEN];
        for b in buf.iter_mut() {
            *b = next() as u8;
        }
        buf[0] = 0xFF;
        let crc = packet_crc(&buf);
        buf[767..].copy_from_slice(&crc.to_le_bytes());
        let s = LowState::decode(&buf).unwrap();
        let mut out = [0u8; LOW_STATE_LEN];
        s.encode(&mut out);
        // Bytes 764..767 are not covered by the CRC and belong to no field: the upper 3 bytes
        // of `reserve` are inside it, so everything must match.
        assert_eq!(out, buf);

        let mut cbuf = [0u8; LOW_CMD_LEN];
        for b in cbuf.iter_mut() {
            *b = next() as u8;
        }
        cbuf[0] = 0xFF;
        let crc = packet_crc(&cbuf);
        cbuf[606..].copy_from_slice(&crc.to_le_bytes());
        let c = LowCmd::decode(&cbuf).unwrap();
        let mut cout = [0u8; LOW_CMD_LEN];
        c.encode(&mut cout);
        assert_eq!(cout, cbuf);
    }
}

#[test]
fn decode_errors_are_typed_and_ordered() {
    let mut v = vector("lowcmd_default.hex");
    assert_eq!(
        LowCmd::decode(&v[..609]),
        Err(DecodeError::Length {
            packet: "LowCmd",
            expected: 610,
            got: 609
        })
    );
    v[100] ^= 0x01;
    assert!(matches!(
        LowCmd::decode(&v),
        Err(DecodeError::Crc {
            stored: 0x1359_692F,
            ..
        })
    ));
    v[100] ^= 0x01;
    // A change outside CRC coverage (byte 604) is not detected, exactly as in the SDK.
    v[604] ^= 0xFF;
    assert!(LowCmd::decode(&v).is_ok());
    // Wrong level flag with a valid CRC.
    let mut s = [0u8; LOW_STATE_LEN];
    pattern_state().encode(&mut s);
    s[0] = 0x00;
    let crc = packet_crc(&s);
    s[767..].copy_from_slice(&crc.to_le_bytes());
    assert_eq!(
        LowState::decode(&s),
        Err(DecodeError::LevelFlag {
            packet: "LowState",
            got: 0
        })
    );
    let msg = LowState::decode(&s[..10]).unwrap_err().to_string();
    assert!(msg.contains("LowState") && msg.contains("771"), "{msg}");
}
