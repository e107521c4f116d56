//! Estimator settings (serde, with documented defaults for the A1; estimator.md §5.7).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::contact::ContactSettings;

#[derive(Debug, Error, PartialEq)]
pub enum SettingsError {
    #[error("bad value for `{0}`")]
    BadValue(&'static str),
}

/// IMU noise as continuous-time densities (standard deviations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuNoise {
    /// rad/s/√Hz
    pub gyro: f64,
    /// m/s²/√Hz
    pub accel: f64,
    /// rad/s²/√Hz
    pub gyro_bias: f64,
    /// m/s³/√Hz
    pub accel_bias: f64,
}

impl Default for ImuNoise {
    fn default() -> Self {
        Self {
            gyro: 0.01,
            accel: 0.1,
            gyro_bias: 1e-5,
            accel_bias: 1e-4,
        }
    }
}

/// Initial standard deviations after calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitSettings {
    /// Roll/pitch (rad).
    pub tilt: f64,
    /// Yaw (rad); small, yaw is a definition at start.
    pub yaw: f64,
    pub velocity: f64,
    pub position: f64,
    pub gyro_bias: f64,
    pub accel_bias: f64,
    /// Static calibration length (s) before the filter starts; 0 = call `Estimator::init`.
    pub calibration_time: f64,
}

impl Default for InitSettings {
    fn default() -> Self {
        Self {
            tilt: 0.05,
            yaw: 1e-3,
            velocity: 0.1,
            position: 0.01,
            gyro_bias: 0.005,
            accel_bias: 0.05,
            calibration_time: 1.0,
        }
    }
}

/// Flat-ground prior: stance feet (sphere centres) at `height + foot_radius`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlatGround {
    pub enabled: bool,
    pub height: f64,
    pub sigma: f64,
}

impl Default for FlatGround {
    fn default() -> Self {
        Self {
            enabled: true,
            height: 0.0,
            sigma: 0.005,
        }
    }
}

/// Standing-still lock (Pronto's "bias lock"): while all four feet are in contact and the
/// slow-filtered joint speeds and body rate stay small for `hold_time`, the filter adds a
/// zero-velocity and a zero-rate measurement. The zero rate makes all three gyro biases
/// observable (yaw included), the zero velocity pins the accelerometer bias with the legs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StandingLock {
    pub enabled: bool,
    /// Largest RMS over the 12 joints of q̇ (rad/s), low-passed at `detect_lpf_hz`.
    pub joint_speed_rms: f64,
    /// Largest |ω̃ − b̂_g| (rad/s), low-passed at `detect_lpf_hz`.
    pub rate_max: f64,
    /// Largest | |f̃ − b̂_a| − g | (m/s²), low-passed at `detect_lpf_hz`.
    pub accel_tol: f64,
    /// The conditions must hold this long (s).
    pub hold_time: f64,
    pub detect_lpf_hz: f64,
    /// σ of the per-sample zero-velocity measurement (m/s).
    pub velocity_sigma: f64,
    /// σ of the per-sample zero-rate measurement (rad/s); about the gyro's per-sample noise.
    pub rate_sigma: f64,
}

impl Default for StandingLock {
    fn default() -> Self {
        Self {
            enabled: true,
            joint_speed_rms: 0.08,
            rate_max: 0.02,
            accel_tol: 0.5,
            hold_time: 0.25,
            detect_lpf_hz: 5.0,
            velocity_sigma: 0.02,
            rate_sigma: 0.03,
        }
    }
}

/// Accelerometer saturation: a reading with any |component| ≥ `fraction`·`accel_range` is
/// clipped, the true value unknown, so its variance is inflated by `sigma`² for that step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Saturation {
    /// Full-scale range (m/s²; 156.96 = 16 g); 0 = no saturation handling.
    pub accel_range: f64,
    pub fraction: f64,
    /// Added acceleration σ (m/s²) while saturated; ~2× a 16 g range, so that the legs, not the
    /// clipped reading, carry the velocity through a landing spike.
    pub sigma: f64,
}

impl Default for Saturation {
    fn default() -> Self {
        Self {
            accel_range: 156.96,
            fraction: 0.98,
            sigma: 300.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorSettings {
    /// Nominal sample period (s); a sample's dt is clamped to [0, max_dt_factor · dt] (an
    /// outage up to that long is bridged with the last IMU reading).
    pub dt: f64,
    pub max_dt_factor: f64,
    pub gravity: f64,
    pub imu: ImuNoise,
    pub estimate_accel_bias: bool,
    /// Stance-foot random walk (m/s/√Hz; the author used 0.1, which lets a horizontal velocity
    /// error persist through stance at 3× sensor noise: 0.096 vs 0.033 m/s RMSE over jumps) ...
    pub foot_noise: f64,
    /// ... multiplied by this during the first `stance_ramp_time` of a stance.
    pub stance_ramp_scale: f64,
    pub stance_ramp_time: f64,
    /// Kinematic measurement: σ floor (m) and encoder noise (rad).
    pub kinematic_sigma: f64,
    pub joint_sigma: f64,
    /// Impact covariance α′ ḟ_n² (m² per (N/s)²), capped at `impact_cap`² (m²).
    pub impact_alpha: f64,
    pub impact_cap: f64,
    /// Extra σ (m) during the first `touchdown_time` after a touch-down; also the σ of a new foot.
    pub touchdown_sigma: f64,
    pub touchdown_time: f64,
    /// χ² gate on a leg's 3-D innovation; a leg gated longer than `reinit_time` is re-anchored.
    pub chi2_gate: f64,
    pub reinit_time: f64,
    pub flat_ground: FlatGround,
    pub foot_radius: f64,
    pub init: InitSettings,
    pub contact: ContactSettings,
    /// Torque low-pass for the force estimate used in switching (Hz; 0 = raw).
    pub torque_lpf_hz: f64,
    /// Low-pass of the joint velocities handed to the MPC (Hz; 0 = raw).
    pub dq_lpf_hz: f64,
    /// Low-pass of the specific force used for the apparent gravity on the legs (Hz).
    pub accel_lpf_hz: f64,
    pub standing: StandingLock,
    pub saturation: Saturation,
}

impl Default for EstimatorSettings {
    fn default() -> Self {
        Self {
            dt: 1e-3,
            max_dt_factor: 20.0,
            gravity: 9.81,
            imu: ImuNoise::default(),
            estimate_accel_bias: true,
            foot_noise: 0.03,
            stance_ramp_scale: 5.0,
            stance_ramp_time: 0.02,
            kinematic_sigma: 0.005,
            joint_sigma: 0.001,
            impact_alpha: 1e-12,
            impact_cap: 0.05,
            touchdown_sigma: 0.02,
            touchdown_time: 0.03,
            chi2_gate: 16.3,
            reinit_time: 0.02,
            flat_ground: FlatGround::default(),
            foot_radius: 0.02,
            init: InitSettings::default(),
            contact: ContactSettings::default(),
            torque_lpf_hz: 50.0,
            dq_lpf_hz: 50.0,
            accel_lpf_hz: 250.0,
            standing: StandingLock::default(),
            saturation: Saturation::default(),
        }
    }
}

impl EstimatorSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        let pos = |x: f64, name: &'static str| {
            if x > 0.0 && x.is_finite() {
                Ok(())
            } else {
                Err(SettingsError::BadValue(name))
            }
        };
        let nonneg = |x: f64, name: &'static str| {
            if x >= 0.0 && x.is_finite() {
                Ok(())
            } else {
                Err(SettingsError::BadValue(name))
            }
        };
        pos(self.dt, "dt")?;
        if !(self.max_dt_factor >= 1.0) {
            return Err(SettingsError::BadValue("max_dt_factor"));
        }
        pos(self.gravity, "gravity")?;
        pos(self.imu.gyro, "imu.gyro")?;
        pos(self.imu.accel, "imu.accel")?;
        nonneg(self.imu.gyro_bias, "imu.gyro_bias")?;
        nonneg(self.imu.accel_bias, "imu.accel_bias")?;
        pos(self.foot_noise, "foot_noise")?;
        if !(self.stance_ramp_scale >= 1.0) {
            return Err(SettingsError::BadValue("stance_ramp_scale"));
        }
        nonneg(self.stance_ramp_time, "stance_ramp_time")?;
        pos(self.kinematic_sigma, "kinematic_sigma")?;
        nonneg(self.joint_sigma, "joint_sigma")?;
        nonneg(self.impact_alpha, "impact_alpha")?;
        nonneg(self.impact_cap, "impact_cap")?;
        pos(self.touchdown_sigma, "touchdown_sigma")?;
        nonneg(self.touchdown_time, "touchdown_time")?;
        if !(self.chi2_gate > 0.0) {
            // +inf is allowed: gating off.
            return Err(SettingsError::BadValue("chi2_gate"));
        }
        nonneg(self.reinit_time, "reinit_time")?;
        pos(self.flat_ground.sigma, "flat_ground.sigma")?;
        if !self.flat_ground.height.is_finite() {
            return Err(SettingsError::BadValue("flat_ground.height"));
        }
        nonneg(self.foot_radius, "foot_radius")?;
        pos(self.init.tilt, "init.tilt")?;
        pos(self.init.yaw, "init.yaw")?;
        pos(self.init.velocity, "init.velocity")?;
        pos(self.init.position, "init.position")?;
        pos(self.init.gyro_bias, "init.gyro_bias")?;
        pos(self.init.accel_bias, "init.accel_bias")?;
        nonneg(self.init.calibration_time, "init.calibration_time")?;
        nonneg(self.torque_lpf_hz, "torque_lpf_hz")?;
        nonneg(self.dq_lpf_hz, "dq_lpf_hz")?;
        nonneg(self.accel_lpf_hz, "accel_lpf_hz")?;
        let sl = &self.standing;
        pos(sl.joint_speed_rms, "standing.joint_speed_rms")?;
        pos(sl.rate_max, "standing.rate_max")?;
        pos(sl.accel_tol, "standing.accel_tol")?;
        nonneg(sl.hold_time, "standing.hold_time")?;
        pos(sl.detect_lpf_hz, "standing.detect_lpf_hz")?;
        pos(sl.velocity_sigma, "standing.velocity_sigma")?;
        pos(sl.rate_sigma, "standing.rate_sigma")?;
        let sat = &self.saturation;
        nonneg(sat.accel_range, "saturation.accel_range")?;
        if !(sat.fraction > 0.0 && sat.fraction <= 1.0) {
            return Err(SettingsError::BadValue("saturation.fraction"));
        }
        nonneg(sat.sigma, "saturation.sigma")?;
        self.contact.validate()
    }
}
