//! Diagnosis only: a1-sim's ground truth in place of the estimate (lockstep), to tell estimator
//! effects from everything else. Never used on the robot.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use kairos_ipc::{NQ, NV};

use crate::controller::StateView;

/// a1-sim `TruthSample`: magic "KGT1", pad u32, seq u64, then t, q, v and 4 foot forces as
/// little-endian f64.
const LEN: usize = 16 + 8 * (1 + NQ + NV + 12);

/// Receives truth datagrams and substitutes them for the estimate of the same tick.
pub struct TruthSource {
    sock: UdpSocket,
    buf: [u8; 1024],
    /// Newest truth received: (time in µs, q, v).
    newest: Option<(u64, [f64; NQ], [f64; NV])>,
    pub misses: u64,
}

fn decode(b: &[u8]) -> Option<(u64, [f64; NQ], [f64; NV])> {
    if b.len() != LEN || &b[..4] != b"KGT1" {
        return None;
    }
    let f = |i: usize| f64::from_le_bytes(b[16 + 8 * i..24 + 8 * i].try_into().expect("8 bytes"));
    let t_us = (f(0) * 1e6).round() as u64;
    Some((
        t_us,
        std::array::from_fn(|i| f(1 + i)),
        std::array::from_fn(|i| f(1 + NQ + i)),
    ))
}

impl TruthSource {
    pub fn bind(addr: SocketAddr) -> io::Result<Self> {
        let sock = UdpSocket::bind(addr)?;
        Ok(Self {
            sock,
            buf: [0; 1024],
            newest: None,
            misses: 0,
        })
    }

    /// Replaces `s.q`, `s.v` by the truth of the same tick (waits up to `wait` for it; a1-sim
    /// sends it right after the LowState). Without it the estimate stays and a miss is counted.
    pub fn substitute(&mut self, s: &mut StateView, wait: Duration) -> io::Result<bool> {
        let want = s.stamp_ns / 1000;
        let deadline = Instant::now() + wait;
        loop {
            if let Some((t, q, v)) = self.newest {
                if t == want {
                    s.q = q;
                    s.v = v;
                    return Ok(true);
                }
                if t > want {
                    break;
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            self.sock.set_read_timeout(Some(left))?;
            match self.sock.recv(&mut self.buf) {
                Ok(n) => {
                    if let Some(x) = decode(&self.buf[..n]) {
                        self.newest = Some(x);
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock
                            | io::ErrorKind::TimedOut
                            | io::ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e),
            }
        }
        self.misses += 1;
        Ok(false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, z: f64) -> Vec<u8> {
        let mut b = b"KGT1".to_vec();
        b.extend([0u8; 4]);
        b.extend(7u64.to_le_bytes());
        let mut vals = vec![t];
        let mut q = [0.0; NQ];
        q[2] = z;
        q[6] = 1.0;
        vals.extend(q);
        vals.extend([0.5; NV]);
        vals.extend([0.0; 12]);
        for x in vals {
            b.extend(x.to_le_bytes());
        }
        b
    }

    #[test]
    fn truth_of_the_same_tick_replaces_the_estimate() {
        let mut src = TruthSource::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let to = src.sock.local_addr().unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for (t, z) in [(0.0025, 0.2), (0.005, 0.3)] {
            tx.send_to(&sample(t, z), to).unwrap();
        }
        tx.send_to(b"garbage", to).unwrap();
        let mut s = StateView {
            stamp_ns: 5_000_000,
            seq: 2,
            t: 0.005,
            q: [0.0; NQ],
            v: [0.0; NV],
            status: None,
            contact_mask: 0,
        };
        assert!(src.substitute(&mut s, Duration::from_secs(2)).unwrap());
        assert_eq!((s.q[2], s.v[0]), (0.3, 0.5));
        // An older tick than the newest truth: no substitution, counted.
        let mut old = StateView {
            stamp_ns: 2_500_000,
            ..s
        };
        old.q[2] = 9.0;
        assert!(!src.substitute(&mut old, Duration::from_millis(50)).unwrap());
        assert_eq!((old.q[2], src.misses), (9.0, 1));
    }
}
