//! Simulator settings (serde, documented defaults, `validate()`).

use serde::{Deserialize, Serialize};

/// Error in [`SimSettings`]; names the offending field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    #[error("sim setting `{field}` = {value}: {reason}")]
    BadValue {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("sim setting `{field}`: {reason}")]
    BadName {
        field: &'static str,
        reason: &'static str,
    },
}

/// MuJoCo integrator. RK4 is left out: the split `mj_step1`/`mj_step2` stepping used here
/// (motor law between the two) supports only Euler and the implicit integrators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    Euler,
    Implicit,
    Implicitfast,
}

/// Friction cone approximation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cone {
    Pyramidal,
    Elliptic,
}

/// Contact model. Defaults are the stiff set of simulator.md §5.3: MuJoCo's defaults are too
/// soft (1.45 mm penetration, mm-scale creep) for a controller that assumes rigid contacts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactSettings {
    /// `solref` (time constant s, damping ratio); MuJoCo holds the time constant at >= 2 timesteps.
    pub solref: [f64; 2],
    /// `solimp` (d0, dwidth, width m).
    pub solimp: [f64; 3],
    pub cone: Cone,
    /// Ratio of frictional to normal constraint impedance; high values stop static creep.
    pub impratio: f64,
    pub noslip_iterations: u32,
    /// Sliding friction coefficient of every geom (MuJoCo uses the larger of the pair).
    pub friction: f64,
}

impl Default for ContactSettings {
    fn default() -> Self {
        Self {
            solref: [0.002, 1.0],
            solimp: [0.99, 0.99, 0.001],
            cone: Cone::Elliptic,
            impratio: 100.0,
            noslip_iterations: 0,
            friction: 1.0,
        }
    }
}

/// Sensor noise: white Gaussian per reading (standard deviations) plus IMU turn-on biases and bias
/// random walks; all zero = noise off. Ground truth is never noisy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseSettings {
    pub seed: u64,
    /// rad/s
    pub gyro: f64,
    /// m/s^2
    pub accel: f64,
    /// rad, a small random rotation of the IMU orientation
    pub orientation: f64,
    /// rad
    pub joint_position: f64,
    /// rad/s
    pub joint_velocity: f64,
    /// N·m
    pub joint_torque: f64,
    /// N, on each component of the foot force
    pub foot_force: f64,
    /// Turn-on gyro bias: each axis drawn uniformly in ±`gyro_bias` rad/s at reset.
    pub gyro_bias: f64,
    /// Turn-on accelerometer bias: each axis uniform in ±`accel_bias` m/s² at reset.
    pub accel_bias: f64,
    /// Gyro bias random walk, rad/s/√s (stepped with the physics, independent of reads).
    pub gyro_bias_walk: f64,
    /// Accelerometer bias random walk, m/s²/√s.
    pub accel_bias_walk: f64,
}

impl Default for NoiseSettings {
    fn default() -> Self {
        Self {
            seed: 0,
            gyro: 0.0,
            accel: 0.0,
            orientation: 0.0,
            joint_position: 0.0,
            joint_velocity: 0.0,
            joint_torque: 0.0,
            foot_force: 0.0,
            gyro_bias: 0.0,
            accel_bias: 0.0,
            gyro_bias_walk: 0.0,
            accel_bias_walk: 0.0,
        }
    }
}

impl NoiseSettings {
    pub fn is_off(&self) -> bool {
        [
            self.gyro,
            self.accel,
            self.orientation,
            self.joint_position,
            self.joint_velocity,
            self.joint_torque,
            self.foot_force,
            self.gyro_bias,
            self.accel_bias,
            self.gyro_bias_walk,
            self.accel_bias_walk,
        ]
        .iter()
        .all(|&s| s == 0.0)
    }
}

/// Scene and physics settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimSettings {
    /// Physics step, s (1 kHz).
    pub timestep: f64,
    pub integrator: Integrator,
    /// Gravity magnitude, m/s^2, along -z.
    pub gravity: f64,
    /// Reflected rotor inertia added to every actuated joint, kg·m². 0 keeps the URDF's dynamics
    /// exactly (the controller's model); 0.005–0.01 stabilises explicit PD with Kd above ~10.
    pub armature: f64,
    pub contact: ContactSettings,
    pub noise: NoiseSettings,
    /// Foot links in the model's foot order; each must carry one sphere collision.
    pub foot_links: [String; 4],
    /// Link that carries the IMU site.
    pub imu_link: String,
    /// The gyro and accelerometer report the mean over the last this many physics steps (a real
    /// IMU's anti-alias/decimation filter); set it to the physics steps per sample so that the
    /// accelerometer integrates to the velocity change between samples. 1 = the last step only.
    pub imu_average_steps: usize,
    /// Accelerometer full-scale range, m/s² per axis: noisy readings are clipped to ±this
    /// (e.g. 16 g = 156.96); 0 = unlimited. Ground truth is never clipped.
    pub imu_accel_range: f64,
}

/// Largest [`SimSettings::imu_average_steps`] (fixed history, no allocation while stepping).
pub const MAX_IMU_AVERAGE_STEPS: usize = 64;

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            timestep: 0.001,
            integrator: Integrator::Implicitfast,
            gravity: 9.81,
            armature: 0.0,
            contact: ContactSettings::default(),
            noise: NoiseSettings::default(),
            foot_links: ["FL_foot", "FR_foot", "RL_foot", "RR_foot"].map(String::from),
            imu_link: "imu_link".into(),
            imu_average_steps: 1,
            imu_accel_range: 0.0,
        }
    }
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    reason: &'static str,
) -> Result<(), SettingsError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(SettingsError::BadValue {
            field,
            value,
            reason,
        })
    }
}

impl SimSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        let t = self.timestep;
        check(
            "timestep",
            t,
            t > 0.0 && t <= 0.01,
            "must be in (0, 0.01] s",
        )?;
        check("gravity", self.gravity, self.gravity >= 0.0, "must be >= 0")?;
        check(
            "armature",
            self.armature,
            self.armature >= 0.0,
            "must be >= 0",
        )?;
        let c = &self.contact;
        check(
            "contact.solref[0]",
            c.solref[0],
            c.solref[0] > 0.0,
            "time constant must be > 0 (direct stiffness is not supported)",
        )?;
        check(
            "contact.solref[1]",
            c.solref[1],
            c.solref[1] > 0.0,
            "damping ratio must be > 0",
        )?;
        for (i, field) in ["contact.solimp[0]", "contact.solimp[1]"]
            .into_iter()
            .enumerate()
        {
            let v = c.solimp[i];
            check(field, v, v > 0.0 && v < 1.0, "must be in (0, 1)")?;
        }
        check(
            "contact.solimp[2]",
            c.solimp[2],
            c.solimp[2] > 0.0,
            "width must be > 0",
        )?;
        check(
            "contact.impratio",
            c.impratio,
            c.impratio >= 1.0,
            "must be >= 1",
        )?;
        check(
            "contact.friction",
            c.friction,
            c.friction > 0.0,
            "must be > 0",
        )?;
        let n = &self.noise;
        for (field, v) in [
            ("noise.gyro", n.gyro),
            ("noise.accel", n.accel),
            ("noise.orientation", n.orientation),
            ("noise.joint_position", n.joint_position),
            ("noise.joint_velocity", n.joint_velocity),
            ("noise.joint_torque", n.joint_torque),
            ("noise.foot_force", n.foot_force),
            ("noise.gyro_bias", n.gyro_bias),
            ("noise.accel_bias", n.accel_bias),
            ("noise.gyro_bias_walk", n.gyro_bias_walk),
            ("noise.accel_bias_walk", n.accel_bias_walk),
        ] {
            check(field, v, v >= 0.0, "must be >= 0")?;
        }
        if self.foot_links.iter().any(|s| s.is_empty()) {
            return Err(SettingsError::BadName {
                field: "foot_links",
                reason: "empty link name",
            });
        }
        for i in 0..4 {
            if self.foot_links[i + 1..].contains(&self.foot_links[i]) {
                return Err(SettingsError::BadName {
                    field: "foot_links",
                    reason: "duplicate link name",
                });
            }
        }
        let k = self.imu_average_steps;
        check(
            "imu_average_steps",
            k as f64,
            (1..=MAX_IMU_AVERAGE_STEPS).contains(&k),
            "must be in 1..=64",
        )?;
        check(
            "imu_accel_range",
            self.imu_accel_range,
            self.imu_accel_range >= 0.0,
            "must be >= 0 (0 = unlimited)",
        )?;
        if self.imu_link.is_empty() {
            return Err(SettingsError::BadName {
                field: "imu_link",
                reason: "empty link name",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        SimSettings::default().validate().unwrap();
        assert!(SimSettings::default().noise.is_off());
    }

    #[test]
    fn bad_values_name_the_field() {
        let mut s = SimSettings::default();
        s.contact.solimp[1] = 1.5;
        match s.validate() {
            Err(SettingsError::BadValue { field, .. }) => assert_eq!(field, "contact.solimp[1]"),
            other => panic!("{other:?}"),
        }
        let mut s = SimSettings::default();
        s.timestep = f64::NAN;
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadValue {
                field: "timestep",
                ..
            })
        ));
        let mut s = SimSettings::default();
        s.noise.gyro = -1.0;
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadValue {
                field: "noise.gyro",
                ..
            })
        ));
        let mut s = SimSettings::default();
        s.foot_links[2] = s.foot_links[0].clone();
        assert!(matches!(
            s.validate(),
            Err(SettingsError::BadName {
                field: "foot_links",
                ..
            })
        ));
    }
}
