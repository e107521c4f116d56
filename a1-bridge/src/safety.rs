//! The bridge's safety layer: what may reach the motors, whatever the input.
//!
//! Pure and allocation-free: [`SafetyLayer::apply`] turns the newest joint command (model order)
//! and the newest decoded robot state into the 12 leg motor commands of a [`LowCmd`] (SDK order).
//! Rules (ARCHITECTURE.md §6):
//! * no command, a command older than `command_timeout_ms`, or any non-finite value in the
//!   command or in the measured `q`, `dq`, `tauEst` → damping (zero torque, zero Kp, Kd =
//!   `damping_kd` towards zero velocity);
//! * otherwise every field is clamped: q to the joint range, dq and tau to ±limit, gains to
//!   [0, max]; the results always fit the wire's fixed-point ranges;
//! * PowerProtect-like: P = Σ|tauEst·dq| over the legs from the measured state; a counter rises
//!   by one per call above `power_limit_w` and falls by one otherwise; above `power_trip_count`
//!   the layer damps until the counter is back at zero (the SDK instead stops the motors and
//!   exits, PROTOCOL.md §5.2).

use serde::{Deserialize, Serialize};

use crate::order::{MODEL_TO_SDK, NUM_JOINTS};
use crate::wire::{LowCmd, LowState, MODE_SERVO, MotorCmd, POS_STOP_F, VEL_STOP_F};

/// Joint limits per joint kind (hip, thigh, calf), the same on all four legs.
///
/// Defaults are the A1 URDF (`configs/a1/a1.urdf`, from unitree_ros; equal to the SDK's
/// `a1_const.h`, PROTOCOL.md §5.1): hip ±0.802851, thigh −1.047198…4.188790, calf
/// −2.696534…−0.916298 rad, 21 rad/s and 33.5 N·m on every joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JointLimits {
    /// Lower position limit (rad) for hip, thigh, calf.
    pub q_min: [f64; 3],
    /// Upper position limit (rad) for hip, thigh, calf.
    pub q_max: [f64; 3],
    /// Velocity limit (rad/s) for hip, thigh, calf.
    pub dq_max: [f64; 3],
    /// Torque limit (N·m) for hip, thigh, calf.
    pub tau_max: [f64; 3],
}

impl Default for JointLimits {
    // The URDF's digits verbatim (thigh −60° happens to be −π/3).
    #[allow(clippy::approx_constant)]
    fn default() -> Self {
        Self {
            q_min: [-0.802_851_455_917, -1.047_197_551_2, -2.696_533_694_33],
            q_max: [0.802_851_455_917, 4.188_790_204_79, -0.916_297_857_297],
            dq_max: [21.0; 3],
            tau_max: [33.5; 3],
        }
    }
}

/// Safety settings (the `[safety]` table of `configs/bridge.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySettings {
    pub limits: JointLimits,
    /// Largest position gain passed on (N·m/rad). Default 300 (unitree_guide's stiffest
    /// simulated stance gain); the wire allows < 1024.
    pub kp_max: f64,
    /// Largest velocity gain passed on (N·m·s/rad). Default 20; the wire allows < 2048.
    pub kd_max: f64,
    /// Command age (ms) beyond which the bridge damps. Default 10 (4 MPC periods at 400 Hz).
    pub command_timeout_ms: f64,
    /// A new command older than this on first use (ms) is counted as late. Default 5.
    pub late_command_ms: f64,
    /// Kd (N·m·s/rad) of the damping mode. Default 4 (the SDK's velocity example).
    pub damping_kd: f64,
    /// Mechanical power budget Σ|tauEst·dq| (W). Default 500 W (SDK factor 5, as
    /// legged_control's A1 config).
    pub power_limit_w: f64,
    /// Net over-budget calls before power protection damps. Default 5 (the SDK's count).
    pub power_trip_count: u32,
}

impl Default for SafetySettings {
    fn default() -> Self {
        Self {
            limits: JointLimits::default(),
            kp_max: 300.0,
            kd_max: 20.0,
            command_timeout_ms: 10.0,
            late_command_ms: 5.0,
            damping_kd: 4.0,
            power_limit_w: 500.0,
            power_trip_count: 5,
        }
    }
}

/// A setting that cannot be used; names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("safety.{field}: {reason}")]
pub struct SafetySettingsError {
    pub field: String,
    pub reason: String,
}

impl SafetySettings {
    /// Checks ranges, including that every limit fits the LowCmd fixed-point encoding.
    pub fn validate(&self) -> Result<(), SafetySettingsError> {
        let err = |field: String, reason: &str| {
            Err(SafetySettingsError {
                field,
                reason: reason.to_string(),
            })
        };
        const KIND: [&str; 3] = ["hip", "thigh", "calf"];
        let l = &self.limits;
        for (k, kind) in KIND.iter().enumerate() {
            let name = |f: &str| format!("limits.{f}[{k}] ({kind})");
            if !(l.q_min[k].is_finite() && l.q_max[k].is_finite() && l.q_min[k] < l.q_max[k]) {
                return err(name("q_min"), "needs finite q_min < q_max");
            }
            if !(l.dq_max[k] > 0.0 && l.dq_max[k] <= 100.0) {
                return err(name("dq_max"), "must be in (0, 100] rad/s");
            }
            // |tau| < 128 N·m is the i16 ×256 wire range.
            if !(l.tau_max[k] > 0.0 && l.tau_max[k] < 128.0) {
                return err(name("tau_max"), "must be in (0, 128) N·m (wire range)");
            }
        }
        if !(self.kp_max >= 0.0 && self.kp_max < 1024.0) {
            return err("kp_max".into(), "must be in [0, 1024) (wire range)");
        }
        if !(self.kd_max >= 0.0 && self.kd_max < 1024.0) {
            return err("kd_max".into(), "must be in [0, 1024)");
        }
        if !(self.damping_kd >= 0.0 && self.damping_kd <= self.kd_max) {
            return err("damping_kd".into(), "must be in [0, kd_max]");
        }
        if !(self.command_timeout_ms > 0.0 && self.command_timeout_ms <= 1000.0) {
            return err("command_timeout_ms".into(), "must be in (0, 1000] ms");
        }
        if !(self.late_command_ms > 0.0 && self.late_command_ms <= self.command_timeout_ms) {
            return err(
                "late_command_ms".into(),
                "must be in (0, command_timeout_ms]",
            );
        }
        if !(self.power_limit_w > 0.0 && self.power_limit_w.is_finite()) {
            return err("power_limit_w".into(), "must be positive and finite");
        }
        if self.power_trip_count == 0 {
            return err("power_trip_count".into(), "must be at least 1");
        }
        Ok(())
    }
}

/// Desired joint targets in model order (FL, FR, RL, RR × hip, thigh, calf).
///
/// Motor law: τ = tau + kp·(q − q_meas) + kd·(dq − dq_meas).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointTargets {
    pub q: [f64; NUM_JOINTS],
    pub dq: [f64; NUM_JOINTS],
    pub tau: [f64; NUM_JOINTS],
    pub kp: [f64; NUM_JOINTS],
    pub kd: [f64; NUM_JOINTS],
}

/// A joint command as the safety layer sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedCommand {
    /// Publisher sequence number; a change marks a new command.
    pub seq: u64,
    /// Stamp (ns) on the same clock as `now_ns` of [`SafetyLayer::apply`].
    pub stamp_ns: u64,
    pub targets: JointTargets,
}

/// Why the layer damps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DampReason {
    /// No command received yet.
    NoCommand,
    /// The newest command is older than the timeout.
    StaleCommand,
    /// The newest command holds a NaN or an infinity.
    NonFiniteCommand,
    /// The measured state holds a NaN or an infinity.
    NonFiniteState,
    /// Power protection tripped.
    PowerProtect,
}

/// What [`SafetyLayer::apply`] did this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafetyStatus {
    /// The command was passed on, clamped where needed (`clamped` fields changed).
    Applied { clamped: u32 },
    /// Damping commands were written.
    Damping(DampReason),
}

/// Event counters, monotonic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SafetyCounters {
    /// Calls of `apply`.
    pub ticks: u64,
    /// Ticks that sent damping.
    pub damping_ticks: u64,
    /// Transitions into damping because the command went stale.
    pub watchdog_trips: u64,
    /// Distinct commands rejected for non-finite values.
    pub nonfinite_commands: u64,
    /// Ticks whose measured state was non-finite.
    pub nonfinite_states: u64,
    /// Distinct commands already older than `late_command_ms` on first use.
    pub late_commands: u64,
    /// Ticks on which at least one field was clamped.
    pub clamped_ticks: u64,
    /// Individual field clamps.
    pub clamped_fields: u64,
    /// Transitions into power protection.
    pub power_trips: u64,
    /// Ticks on which a measured joint position was outside its limits.
    pub position_violations: u64,
}

/// The safety layer's state: settings, watchdog and power counters.
#[derive(Debug, Clone)]
pub struct SafetyLayer {
    settings: SafetySettings,
    timeout_ns: u64,
    late_ns: u64,
    last_seq: Option<u64>,
    stale: bool,
    power_count: u32,
    power_tripped: bool,
    counters: SafetyCounters,
}

impl SafetyLayer {
    /// Builds the layer; `settings` must pass [`SafetySettings::validate`].
    pub fn new(settings: SafetySettings) -> Result<Self, SafetySettingsError> {
        settings.validate()?;
        Ok(Self {
            timeout_ns: (settings.command_timeout_ms * 1e6) as u64,
            late_ns: (settings.late_command_ms * 1e6) as u64,
            settings,
            last_seq: None,
            stale: false,
            power_count: 0,
            power_tripped: false,
            counters: SafetyCounters::default(),
        })
    }

    pub fn settings(&self) -> &SafetySettings {
        &self.settings
    }

    pub fn counters(&self) -> &SafetyCounters {
        &self.counters
    }

    /// True while power protection holds the robot in damping.
    pub fn power_tripped(&self) -> bool {
        self.power_tripped
    }

    /// The damping command for one motor.
    pub fn damping_motor(&self) -> MotorCmd {
        MotorCmd {
            mode: MODE_SERVO,
            q: POS_STOP_F,
            dq: 0.0,
            tau: 0.0,
            kp: 0.0,
            kd: self.settings.damping_kd as f32,
            reserve: [0; 3],
        }
    }

    /// Writes damping commands into leg motors 0..12 of `out`.
    pub fn write_damping(&self, out: &mut LowCmd) {
        let m = self.damping_motor();
        out.motors[..NUM_JOINTS].fill(m);
    }

    /// Updates the watchdog and power protection and writes motors 0..12 of `out`.
    ///
    /// `now_ns` and `cmd.stamp_ns` share one clock (monotonic in real time, simulated time in
    /// lockstep). `state` is the newest decoded LowState, if any.
    pub fn apply(
        &mut self,
        now_ns: u64,
        cmd: Option<&TimedCommand>,
        state: Option<&LowState>,
        out: &mut LowCmd,
    ) -> SafetyStatus {
        self.counters.ticks += 1;
        let status = self.decide(now_ns, cmd, state);
        match status {
            SafetyStatus::Damping(_) => {
                self.counters.damping_ticks += 1;
                self.write_damping(out);
                status
            }
            SafetyStatus::Applied { .. } => {
                let cmd = cmd.expect("decide applies only with a command");
                let clamped = self.write_clamped(&cmd.targets, out);
                if clamped > 0 {
                    self.counters.clamped_ticks += 1;
                    self.counters.clamped_fields += clamped as u64;
                }
                SafetyStatus::Applied { clamped }
            }
        }
    }

    fn decide(
        &mut self,
        now_ns: u64,
        cmd: Option<&TimedCommand>,
        state: Option<&LowState>,
    ) -> SafetyStatus {
        let state_ok = state.is_none_or(|s| self.observe_state(s));
        let Some(cmd) = cmd else {
            return SafetyStatus::Damping(DampReason::NoCommand);
        };
        let age = now_ns.saturating_sub(cmd.stamp_ns);
        let fresh_seq = self.last_seq != Some(cmd.seq);
        if fresh_seq {
            self.last_seq = Some(cmd.seq);
            if !targets_finite(&cmd.targets) {
                self.counters.nonfinite_commands += 1;
            }
            if age > self.late_ns {
                self.counters.late_commands += 1;
            }
        }
        if !targets_finite(&cmd.targets) {
            return SafetyStatus::Damping(DampReason::NonFiniteCommand);
        }
        if age > self.timeout_ns {
            if !self.stale {
                self.stale = true;
                self.counters.watchdog_trips += 1;
            }
            return SafetyStatus::Damping(DampReason::StaleCommand);
        }
        self.stale = false;
        if !state_ok {
            return SafetyStatus::Damping(DampReason::NonFiniteState);
        }
        if self.power_tripped {
            return SafetyStatus::Damping(DampReason::PowerProtect);
        }
        SafetyStatus::Applied { clamped: 0 }
    }

    /// Power protection and position checks on the measured state; false if non-finite.
    fn observe_state(&mut self, s: &LowState) -> bool {
        let legs = &s.motors[..NUM_JOINTS];
        if legs
            .iter()
            .any(|m| !(m.q.is_finite() && m.dq.is_finite() && m.tau_est.is_finite()))
        {
            self.counters.nonfinite_states += 1;
            return false;
        }
        let power: f64 = legs
            .iter()
            .map(|m| (m.tau_est as f64 * m.dq as f64).abs())
            .sum();
        if power > self.settings.power_limit_w {
            self.power_count += 1;
        } else {
            self.power_count = self.power_count.saturating_sub(1);
        }
        if !self.power_tripped && self.power_count > self.settings.power_trip_count {
            self.power_tripped = true;
            self.counters.power_trips += 1;
        } else if self.power_tripped && self.power_count == 0 {
            self.power_tripped = false;
        }
        let l = &self.settings.limits;
        // SDK motor k is joint kind k % 3 in both orders.
        if legs
            .iter()
            .enumerate()
            .any(|(k, m)| (m.q as f64) < l.q_min[k % 3] || (m.q as f64) > l.q_max[k % 3])
        {
            self.counters.position_violations += 1;
        }
        true
    }

    /// Clamps, reorders to SDK order and converts; returns the number of clamped fields.
    fn write_clamped(&self, t: &JointTargets, out: &mut LowCmd) -> u32 {
        let s = &self.settings;
        let l = &s.limits;
        let mut clamped = 0u32;
        let mut clamp = |v: f64, lo: f64, hi: f64| {
            let c = v.clamp(lo, hi);
            if c != v {
                clamped += 1;
            }
            c
        };
        for (j, &sdk) in MODEL_TO_SDK.iter().enumerate() {
            let k = j % 3;
            let q = clamp(t.q[j], l.q_min[k], l.q_max[k]);
            let dq = clamp(t.dq[j], -l.dq_max[k], l.dq_max[k]);
            let tau = clamp(t.tau[j], -l.tau_max[k], l.tau_max[k]);
            let kp = clamp(t.kp[j], 0.0, s.kp_max);
            let kd = clamp(t.kd[j], 0.0, s.kd_max);
            // f64 -> f32 rounding must not leave the range: shrink toward zero if it does.
            let tau32 = toward_zero_f32(tau);
            out.motors[sdk] = MotorCmd {
                mode: MODE_SERVO,
                // A zero gain turns its loop off, as the SDK examples do.
                q: if kp == 0.0 { POS_STOP_F } else { q as f32 },
                dq: if kd == 0.0 { VEL_STOP_F } else { dq as f32 },
                tau: tau32,
                kp: toward_zero_f32(kp),
                kd: toward_zero_f32(kd),
                reserve: [0; 3],
            };
        }
        clamped
    }
}

fn targets_finite(t: &JointTargets) -> bool {
    [&t.q, &t.dq, &t.tau, &t.kp, &t.kd]
        .iter()
        .all(|a| a.iter().all(|v| v.is_finite()))
}

/// Nearest f32 not larger in magnitude than `v`.
fn toward_zero_f32(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64).abs() > v.abs() {
        f32::from_bits(f.to_bits() - 1)
    } else {
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::approx_constant)]
    fn toward_zero_never_grows() {
        for v in [
            0.1f64,
            -0.1,
            33.5,
            -1.047_197_551_2,
            1e-30,
            4.188_790_204_79,
        ] {
            let f = toward_zero_f32(v);
            assert!((f as f64).abs() <= v.abs(), "{v} -> {f}");
            assert!(((f as f64) - v).abs() < 1e-6 * v.abs().max(1e-30));
        }
        assert_eq!(toward_zero_f32(0.0), 0.0);
    }
}
