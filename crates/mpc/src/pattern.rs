//! Jump patterns as data.

use serde::{Deserialize, Serialize};

/// One kind of jump, repeated `count` times. Lengths in metres in the base's
/// yaw frame at lift-off, yaw in radians; times in seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JumpPattern {
    pub forward: f64,
    pub lateral: f64,
    pub yaw: f64,
    pub count: u32,
    /// Initial guess of the flight duration.
    pub flying_time: f64,
    /// Initial guess of the ground time after touch-down (and between jumps).
    pub ground_time: f64,
    pub min_flying_time: f64,
    pub min_ground_time: f64,
    /// Optimize the switching times (off = the paper's conventional MPC).
    pub sto: bool,
}

impl Default for JumpPattern {
    fn default() -> Self {
        Self {
            forward: 0.6,
            lateral: 0.0,
            yaw: 0.0,
            count: 1,
            flying_time: 0.3,
            ground_time: 0.3,
            min_flying_time: 0.2,
            min_ground_time: 0.2,
            sto: true,
        }
    }
}

/// A pattern field that is out of range.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("jump pattern `{field}` = {value}: {reason}")]
pub struct PatternError {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

impl JumpPattern {
    /// robotoc's checks (robotoc-notes §6.4) plus finiteness and a count bound.
    pub fn validate(&self, horizon: f64, max_jumps: u32) -> Result<(), PatternError> {
        let bad = |field, value, reason| {
            Err(PatternError {
                field,
                value,
                reason,
            })
        };
        for (f, v) in [
            ("forward", self.forward),
            ("lateral", self.lateral),
            ("yaw", self.yaw),
        ] {
            if !v.is_finite() {
                return bad(f, v, "must be finite");
            }
        }
        for (f, v) in [
            ("flying_time", self.flying_time),
            ("ground_time", self.ground_time),
            ("min_flying_time", self.min_flying_time),
            ("min_ground_time", self.min_ground_time),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(f, v, "must be > 0");
            }
        }
        if self.count == 0 || self.count > max_jumps {
            return bad("count", self.count as f64, "must be in 1..=max_jumps");
        }
        if self.flying_time + self.ground_time > horizon {
            return bad(
                "flying_time",
                self.flying_time,
                "flying_time + ground_time must not exceed the horizon",
            );
        }
        if self.min_flying_time + self.min_ground_time > horizon {
            return bad(
                "min_flying_time",
                self.min_flying_time,
                "min_flying_time + min_ground_time must not exceed the horizon",
            );
        }
        if self.min_flying_time > self.flying_time {
            return bad(
                "min_flying_time",
                self.min_flying_time,
                "exceeds flying_time",
            );
        }
        if self.min_ground_time > self.ground_time {
            return bad(
                "min_ground_time",
                self.min_ground_time,
                "exceeds ground_time",
            );
        }
        Ok(())
    }

    /// The paper's jump types (Fig. 4, Fig. 7).
    pub fn forward(length: f64) -> Self {
        Self {
            forward: length,
            ..Self::default()
        }
    }
    pub fn lateral(length: f64) -> Self {
        Self {
            forward: 0.0,
            lateral: length,
            ..Self::default()
        }
    }
    pub fn back(length: f64) -> Self {
        Self {
            forward: -length,
            ..Self::default()
        }
    }
    pub fn rotation(forward: f64, yaw: f64) -> Self {
        Self {
            forward,
            yaw,
            ..Self::default()
        }
    }
}
