//! The stand controller: a smooth ramp (C¹, smoothstep) from the measured joint angles to the
//! stand pose, then a joint PD hold. Needs joint states only, so it is also the fallback when
//! the MPC fails.

use kairos_ipc::{MpcMode, NJ};
use serde::{Deserialize, Serialize};

use crate::controller::{ControlError, ControlInfo, Controller, Policy, StateView};

/// Stand pose and gains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StandSettings {
    /// Stand pose, model order FL, FR, RL, RR × (hip, thigh, calf), rad. Default 0, 0.67, −1.3
    /// per leg (base about 0.30 m high on the A1).
    pub pose: [f64; NJ],
    /// PD gains of the ramp and the hold (N·m/rad, N·m·s/rad).
    pub kp: f64,
    pub kd: f64,
    /// Ramp duration (s).
    pub ramp_time_s: f64,
}

impl Default for StandSettings {
    fn default() -> Self {
        let leg = [0.0, 0.67, -1.3];
        Self {
            pose: std::array::from_fn(|j| leg[j % 3]),
            kp: 60.0,
            kd: 2.0,
            ramp_time_s: 1.0,
        }
    }
}

/// A bad stand setting.
#[derive(Debug, Clone, PartialEq)]
pub struct StandSettingsError {
    pub field: String,
    pub reason: String,
}

impl StandSettings {
    pub fn validate(&self) -> Result<(), StandSettingsError> {
        let err = |field: String, reason: &str| {
            Err(StandSettingsError {
                field,
                reason: reason.into(),
            })
        };
        for (j, q) in self.pose.iter().enumerate() {
            if !(q.is_finite() && q.abs() < 4.2) {
                return err(format!("pose[{j}]"), "must be finite and within ±4.2 rad");
            }
        }
        if !(self.kp >= 0.0 && self.kp < 1000.0) {
            return err("kp".into(), "must be in [0, 1000)");
        }
        if !(self.kd >= 0.0 && self.kd < 100.0) {
            return err("kd".into(), "must be in [0, 100)");
        }
        if !(self.ramp_time_s >= 0.05 && self.ramp_time_s <= 20.0) {
            return err("ramp_time_s".into(), "must be in [0.05, 20] s");
        }
        Ok(())
    }
}

/// Ramp to the stand pose, then hold.
#[derive(Debug, Clone)]
pub struct StandController {
    settings: StandSettings,
    q0: [f64; NJ],
    t0: f64,
    started: bool,
}

impl StandController {
    pub fn new(settings: StandSettings) -> Self {
        Self {
            settings,
            q0: [0.0; NJ],
            t0: 0.0,
            started: false,
        }
    }

    pub fn settings(&self) -> &StandSettings {
        &self.settings
    }

    /// Ramp progress in [0, 1] at `t`.
    pub fn progress(&self, t: f64) -> f64 {
        ((t - self.t0) / self.settings.ramp_time_s).clamp(0.0, 1.0)
    }
}

impl Controller for StandController {
    fn name(&self) -> &'static str {
        "stand"
    }

    fn needs_base_state(&self) -> bool {
        false
    }

    fn start(&mut self, s: &StateView) -> Result<(), ControlError> {
        if !s.joints_ok() {
            return Err(ControlError::NonFinite {
                controller: "stand",
                field: "joint state",
            });
        }
        self.q0.copy_from_slice(s.joint_q());
        self.t0 = s.t;
        self.started = true;
        Ok(())
    }

    fn update(&mut self, s: &StateView, out: &mut Policy) -> Result<ControlInfo, ControlError> {
        if !self.started {
            return Err(ControlError::NotReady {
                controller: "stand",
                reason: "not started",
            });
        }
        let st = &self.settings;
        let a = self.progress(s.t);
        // Smoothstep: zero velocity at both ends of the ramp.
        let w = a * a * (3.0 - 2.0 * a);
        let dw = if a < 1.0 {
            6.0 * a * (1.0 - a) / st.ramp_time_s
        } else {
            0.0
        };
        for j in 0..NJ {
            let d = st.pose[j] - self.q0[j];
            // Exactly the pose once the ramp is over (no rounding residue in the hold).
            out.q_des[j] = if a >= 1.0 {
                st.pose[j]
            } else {
                self.q0[j] + w * d
            };
            out.dq_des[j] = dw * d;
            out.tau_ff[j] = 0.0;
            out.kp[j] = st.kp;
            out.kd[j] = st.kd;
        }
        Ok(ControlInfo {
            mode: if a >= 1.0 {
                MpcMode::Standing
            } else {
                MpcMode::StandRamp
            },
            ..ControlInfo::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: f64, q: f64) -> StateView {
        let mut s = StateView {
            stamp_ns: (t * 1e9) as u64,
            seq: 1,
            t,
            q: [0.0; 19],
            v: [0.0; 18],
            status: None,
            contact_mask: 0,
        };
        s.q[7..].fill(q);
        s.q[6] = 1.0;
        s
    }

    #[test]
    fn ramp_is_smooth_and_ends_at_the_pose() {
        let mut c = StandController::new(StandSettings::default());
        let mut p = Policy::default();
        c.start(&state(2.0, -0.5)).unwrap();
        let i = c.update(&state(2.0, 0.0), &mut p).unwrap();
        assert_eq!(i.mode, MpcMode::StandRamp);
        assert!(
            p.q_des.iter().all(|&q| q == -0.5),
            "starts at the measured pose"
        );
        assert!(p.dq_des.iter().all(|&v| v == 0.0));
        // Midway: half-way there, the fastest point of the smoothstep (1.5 d / T).
        c.update(&state(2.5, 0.0), &mut p).unwrap();
        let pose = StandSettings::default().pose;
        for j in 0..NJ {
            assert!((p.q_des[j] - (-0.5 + 0.5 * (pose[j] + 0.5))).abs() < 1e-12);
            assert!((p.dq_des[j] - 1.5 * (pose[j] + 0.5)).abs() < 1e-12);
        }
        // The analytic velocity matches a finite difference of q_des.
        let mut p1 = Policy::default();
        let mut p2 = Policy::default();
        c.update(&state(2.3 - 1e-6, 0.0), &mut p1).unwrap();
        c.update(&state(2.3 + 1e-6, 0.0), &mut p2).unwrap();
        c.update(&state(2.3, 0.0), &mut p).unwrap();
        for j in 0..NJ {
            let fd = (p2.q_des[j] - p1.q_des[j]) / 2e-6;
            assert!(
                (fd - p.dq_des[j]).abs() < 1e-6,
                "joint {j}: {fd} vs {}",
                p.dq_des[j]
            );
        }
        let i = c.update(&state(3.5, 0.0), &mut p).unwrap();
        assert_eq!(i.mode, MpcMode::Standing);
        assert_eq!(p.q_des, pose);
        assert!(p.kp.iter().all(|&k| k == 60.0));
    }

    #[test]
    fn refuses_non_finite_joints_and_update_before_start() {
        let mut c = StandController::new(StandSettings::default());
        let mut p = Policy::default();
        assert!(matches!(
            c.update(&state(0.0, 0.0), &mut p),
            Err(ControlError::NotReady { .. })
        ));
        let mut s = state(0.0, 0.0);
        s.v[9] = f64::NAN;
        assert!(matches!(c.start(&s), Err(ControlError::NonFinite { .. })));
    }

    #[test]
    fn settings_validate_names_the_field() {
        let mut s = StandSettings::default();
        s.pose[4] = f64::NAN;
        assert_eq!(s.validate().unwrap_err().field, "pose[4]");
        let s = StandSettings {
            ramp_time_s: 0.0,
            ..Default::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "ramp_time_s");
    }
}
