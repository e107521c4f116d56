//! The A1 motor law, evaluated every physics step (PROTOCOL.md §3.3).

/// Number of actuated joints of the A1.
pub const NJ: usize = 12;

/// `q` at or beyond this magnitude (e.g. the SDK's PosStopF, 2.146e9) disables the position term.
pub const POS_STOP: f64 = 1.0e9;
/// `dq` at or beyond this magnitude (e.g. the SDK's VelStopF, 16000) disables the velocity term.
pub const VEL_STOP: f64 = 1.0e4;

/// Motor mode. `Servo` is the A1's 0x0A; `Off` (0x00, stop) produces no torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MotorMode {
    #[default]
    Off,
    Servo,
}

/// Per-joint command in the model's joint order: τ = τ_ff + Kp (q_des − q) + Kd (dq_des − dq).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorCommand {
    pub mode: [MotorMode; NJ],
    pub q: [f64; NJ],
    pub dq: [f64; NJ],
    pub kp: [f64; NJ],
    pub kd: [f64; NJ],
    pub tau: [f64; NJ],
}

impl Default for MotorCommand {
    /// All motors off.
    fn default() -> Self {
        Self::zero_torque()
    }
}

impl MotorCommand {
    /// All motors off (no torque).
    pub fn zero_torque() -> Self {
        Self {
            mode: [MotorMode::Off; NJ],
            q: [0.0; NJ],
            dq: [0.0; NJ],
            kp: [0.0; NJ],
            kd: [0.0; NJ],
            tau: [0.0; NJ],
        }
    }

    /// Servo every joint to `q` with the given gains, zero velocity and feed-forward.
    pub fn hold(q: [f64; NJ], kp: f64, kd: f64) -> Self {
        Self {
            mode: [MotorMode::Servo; NJ],
            q,
            dq: [0.0; NJ],
            kp: [kp; NJ],
            kd: [kd; NJ],
            tau: [0.0; NJ],
        }
    }
}

/// Torque of joint `j` at measured `q`, `dq`, saturated to ±`limit`.
///
/// A non-finite command term is treated as absent, so a bad command cannot poison the physics
/// (the bridge's safety layer is where such commands are rejected and counted).
#[inline]
pub fn motor_torque(cmd: &MotorCommand, j: usize, q: f64, dq: f64, limit: f64) -> f64 {
    if cmd.mode[j] == MotorMode::Off {
        return 0.0;
    }
    let finite_or_zero = |x: f64| if x.is_finite() { x } else { 0.0 };
    let mut tau = finite_or_zero(cmd.tau[j]);
    let (q_des, kp) = (cmd.q[j], finite_or_zero(cmd.kp[j]));
    if q_des.is_finite() && q_des.abs() < POS_STOP {
        tau += kp * (q_des - q);
    }
    let (dq_des, kd) = (cmd.dq[j], finite_or_zero(cmd.kd[j]));
    if dq_des.is_finite() && dq_des.abs() < VEL_STOP {
        tau += kd * (dq_des - dq);
    }
    if tau.is_finite() {
        tau.clamp(-limit, limit)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_plus_feedforward_then_saturation() {
        let mut c = MotorCommand::hold([0.5; NJ], 20.0, 2.0);
        c.dq[3] = 1.0;
        c.tau[3] = 0.7;
        let t = motor_torque(&c, 3, 0.4, -0.5, 33.5);
        approx::assert_abs_diff_eq!(t, 0.7 + 20.0 * 0.1 + 2.0 * 1.5, epsilon = 1e-12);
        c.kp[3] = 1000.0;
        assert_eq!(motor_torque(&c, 3, -0.5, 0.0, 33.5), 33.5);
        assert_eq!(motor_torque(&c, 3, 1.5, 0.0, 33.5), -33.5);
    }

    #[test]
    fn stop_values_nan_and_off() {
        let mut c = MotorCommand::hold([2.146e9; NJ], 50.0, 3.0);
        c.dq = [16000.0; NJ];
        c.tau[0] = 1.25;
        assert_eq!(
            motor_torque(&c, 0, 0.3, 2.0, 33.5),
            1.25,
            "pure torque mode"
        );
        c.q[1] = f64::NAN;
        c.dq[1] = 0.0;
        approx::assert_abs_diff_eq!(motor_torque(&c, 1, 0.3, 2.0, 33.5), -6.0, epsilon = 1e-12);
        c.tau[2] = f64::INFINITY;
        assert_eq!(motor_torque(&c, 2, 0.0, 0.0, 33.5), 0.0);
        c.mode[0] = MotorMode::Off;
        assert_eq!(motor_torque(&c, 0, 0.3, 2.0, 33.5), 0.0);
    }
}
