//! The simulated A1: MuJoCo stepping with the motor law, sensors and ground truth.

use std::path::{Path, PathBuf};

use mujoco_rs::mujoco_c::mjtWarning;
use mujoco_rs::prelude::*;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::motor::{MotorCommand, NJ, motor_torque};
use crate::scene::{self, Scene, SceneError};
use crate::settings::{MAX_IMU_AVERAGE_STEPS, NoiseSettings, SettingsError, SimSettings};

/// Configuration size in the rbd model's convention: [p, quat (x y z w), 12 joints].
pub const NQ: usize = 7 + NJ;
/// Velocity size: [base linear, base angular (both in the base frame), 12 joints].
pub const NV: usize = 6 + NJ;
/// Number of feet.
pub const NFEET: usize = 4;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("the scene has {found} actuated joints, the A1 needs {NJ}")]
    JointCount { found: usize },
    #[error("MuJoCo could not load the generated scene: {0}")]
    Load(String),
    #[error("`{0}` missing from the compiled scene")]
    Missing(String),
}

/// Result of [`Sim::step`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepStatus {
    Ok,
    /// MuJoCo met a non-finite or huge position, velocity or acceleration and reset the state;
    /// stepping stopped after `step` steps of the call.
    Diverged {
        step: usize,
    },
}

/// Ground-truth state in the rbd model's conventions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub t: f64,
    /// [p (world), quat x y z w (base to world), joints FL, FR, RL, RR]
    pub q: [f64; NQ],
    /// [base linear velocity (base frame), base angular velocity (base frame), joints]
    pub v: [f64; NV],
}

/// IMU reading at the IMU site (A1 conventions: quaternion w first; gyro and accelerometer in the
/// IMU frame, the accelerometer reads about +9.81 on z when standing). The quaternion is the
/// current orientation; gyro and accelerometer are means over the last
/// [`SimSettings::imu_average_steps`] physics steps (see [`Sim::imu_truth`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuReading {
    pub quat_wxyz: [f64; 4],
    pub gyro: [f64; 3],
    pub accel: [f64; 3],
}

/// What the robot's own sensors report (noisy if noise is configured), joints in model order.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorReading {
    pub t: f64,
    pub imu: ImuReading,
    pub q: [f64; NJ],
    pub dq: [f64; NJ],
    /// Joint acceleration (noise-free), rad/s².
    pub ddq: [f64; NJ],
    /// Motor torque being applied.
    pub tau: [f64; NJ],
    /// Force of the floor on each foot, world frame, in foot order.
    pub foot_force: [[f64; 3]; NFEET],
}

/// Gaussian sample from a seeded generator (Box–Muller, so no extra dependency).
fn gauss(rng: &mut SmallRng, std: f64) -> f64 {
    if std == 0.0 {
        return 0.0;
    }
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    std * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// True IMU biases, added to the gyro and accelerometer readings of [`Sim::sensors`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuBias {
    /// rad/s, IMU frame
    pub gyro: [f64; 3],
    /// m/s², IMU frame
    pub accel: [f64; 3],
}

/// Sensor noise: per-reading white noise and the IMU bias process. The bias has its own
/// generator and moves with the physics steps, so it does not depend on how often one reads.
struct Noise {
    s: NoiseSettings,
    rng: SmallRng,
    bias_rng: SmallRng,
    bias: ImuBias,
}

impl Noise {
    fn new(s: &NoiseSettings) -> Self {
        let mut n = Self {
            s: s.clone(),
            rng: SmallRng::seed_from_u64(0),
            bias_rng: SmallRng::seed_from_u64(0),
            bias: ImuBias::default(),
        };
        n.reseed();
        n
    }

    /// Restarts both generators from the seed and draws new turn-on biases.
    fn reseed(&mut self) {
        self.rng = SmallRng::seed_from_u64(self.s.seed);
        self.bias_rng = SmallRng::seed_from_u64(self.s.seed ^ 0x9e37_79b9_7f4a_7c15);
        let (bg, ba) = (self.s.gyro_bias, self.s.accel_bias);
        let r = &mut self.bias_rng;
        self.bias.gyro = [0; 3].map(|_| bg * (2.0 * r.random::<f64>() - 1.0));
        self.bias.accel = [0; 3].map(|_| ba * (2.0 * r.random::<f64>() - 1.0));
    }

    fn walk_bias(&mut self, dt: f64) {
        let (sg, sa) = (
            self.s.gyro_bias_walk * dt.sqrt(),
            self.s.accel_bias_walk * dt.sqrt(),
        );
        if sg == 0.0 && sa == 0.0 {
            return;
        }
        for k in 0..3 {
            self.bias.gyro[k] += gauss(&mut self.bias_rng, sg);
            self.bias.accel[k] += gauss(&mut self.bias_rng, sa);
        }
    }

    fn gauss(&mut self, std: f64) -> f64 {
        gauss(&mut self.rng, std)
    }
}

/// Gyro and accelerometer of the last physics steps (ring buffer), for the IMU's averaging.
struct ImuHistory {
    /// [gyro, accel] per step, IMU frame.
    buf: [[f64; 6]; MAX_IMU_AVERAGE_STEPS],
    next: usize,
    len: usize,
}

impl ImuHistory {
    fn clear(&mut self) {
        self.next = 0;
        self.len = 0;
    }

    fn push(&mut self, x: [f64; 6]) {
        self.buf[self.next] = x;
        self.next = (self.next + 1) % MAX_IMU_AVERAGE_STEPS;
        self.len = (self.len + 1).min(MAX_IMU_AVERAGE_STEPS);
    }

    /// Mean of the newest `n` entries (fewer if fewer were pushed); `None` if empty.
    fn mean(&self, n: usize) -> Option<[f64; 6]> {
        let n = n.min(self.len);
        if n == 0 {
            return None;
        }
        let mut m = [0.0; 6];
        for i in 0..n {
            let x = &self.buf[(self.next + MAX_IMU_AVERAGE_STEPS - 1 - i) % MAX_IMU_AVERAGE_STEPS];
            for k in 0..6 {
                m[k] += x[k];
            }
        }
        Some(m.map(|x| x / n as f64))
    }
}

/// Rotation matrix (row-major) of a unit quaternion (w, x, y, z).
fn quat_to_mat([w, x, y, z]: [f64; 4]) -> [[f64; 3]; 3] {
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// The A1 in MuJoCo. Step with [`Sim::step`]; the held [`MotorCommand`] is evaluated every physics step.
pub struct Sim {
    data: MjData<Box<MjModel>>,
    scene: Scene,
    settings: SimSettings,
    qadr: [usize; NJ],
    vadr: [usize; NJ],
    act: [usize; NJ],
    limit: [f64; NJ],
    free_q: usize,
    free_v: usize,
    floor_geom: usize,
    foot_geom: [usize; NFEET],
    imu_adr: [usize; 3],
    /// Rotation of the IMU site in the base frame (row-major), for the gyro from the base velocity.
    imu_in_base: [[f64; 3]; 3],
    imu_hist: ImuHistory,
    cmd: MotorCommand,
    tau: [f64; NJ],
    /// Kinematics, sensors and contact forces are consistent with the current state and command.
    fresh: bool,
    noise: Option<Noise>,
    total_mass: f64,
}

impl Sim {
    /// The repository's A1 URDF (`configs/a1/a1.urdf`).
    pub fn a1_urdf_path() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/a1/a1.urdf")
    }

    /// The A1 from the repository's URDF.
    pub fn a1(settings: SimSettings) -> Result<Self, SimError> {
        Self::from_urdf_file(Self::a1_urdf_path(), settings)
    }

    pub fn from_urdf_file(path: impl AsRef<Path>, settings: SimSettings) -> Result<Self, SimError> {
        let robot = urdf_rs::read_file(path).map_err(SceneError::from)?;
        Self::new(&robot, settings)
    }

    pub fn new(robot: &urdf_rs::Robot, settings: SimSettings) -> Result<Self, SimError> {
        settings.validate()?;
        let scene = scene::build_scene(robot, &settings)?;
        if scene.joints.len() != NJ {
            return Err(SimError::JointCount {
                found: scene.joints.len(),
            });
        }
        let model =
            MjModel::from_xml_string(&scene.xml).map_err(|e| SimError::Load(e.to_string()))?;
        let id = |kind: MjtObjBase, name: &str| {
            model
                .name_to_id(kind, name)
                .ok_or_else(|| SimError::Missing(name.into()))
        };
        let mut qadr = [0; NJ];
        let mut vadr = [0; NJ];
        let mut act = [0; NJ];
        let mut limit = [0.0; NJ];
        for (k, (name, effort)) in scene.joints.iter().enumerate() {
            let j = id(MjtObjBase::mjOBJ_JOINT, name)?;
            qadr[k] = model.jnt_qposadr()[j] as usize;
            vadr[k] = model.jnt_dofadr()[j] as usize;
            act[k] = id(MjtObjBase::mjOBJ_ACTUATOR, &scene::motor_name(name))?;
            limit[k] = *effort;
        }
        let free = id(
            MjtObjBase::mjOBJ_JOINT,
            &format!("{}_free", scene.base_body),
        )?;
        let (free_q, free_v) = (
            model.jnt_qposadr()[free] as usize,
            model.jnt_dofadr()[free] as usize,
        );
        let floor_geom = id(MjtObjBase::mjOBJ_GEOM, scene::FLOOR_GEOM)?;
        let mut foot_geom = [0; NFEET];
        for (k, link) in settings.foot_links.iter().enumerate() {
            foot_geom[k] = id(MjtObjBase::mjOBJ_GEOM, &scene::foot_geom_name(link))?;
        }
        let mut imu_adr = [0; 3];
        for (k, name) in [
            scene::IMU_QUAT_SENSOR,
            scene::IMU_GYRO_SENSOR,
            scene::IMU_ACCEL_SENSOR,
        ]
        .iter()
        .enumerate()
        {
            imu_adr[k] = model.sensor_adr()[id(MjtObjBase::mjOBJ_SENSOR, name)?] as usize;
        }
        let total_mass = model.body_mass().iter().sum();
        let imu_site = id(MjtObjBase::mjOBJ_SITE, scene::IMU_SITE)?;
        let noise = (!settings.noise.is_off()).then(|| Noise::new(&settings.noise));
        let data = MjData::new(Box::new(model));
        let mut sim = Self {
            data,
            scene,
            settings,
            qadr,
            vadr,
            act,
            limit,
            free_q,
            free_v,
            floor_geom,
            foot_geom,
            imu_adr,
            imu_in_base: [[0.0; 3]; 3],
            imu_hist: ImuHistory {
                buf: [[0.0; 6]; MAX_IMU_AVERAGE_STEPS],
                next: 0,
                len: 0,
            },
            cmd: MotorCommand::zero_torque(),
            tau: [0.0; NJ],
            fresh: false,
            noise,
            total_mass,
        };
        sim.refresh();
        // The site is rigid on the base: R_base^T R_site is constant.
        let (qpos, xs) = (sim.data.qpos(), sim.data.site_xmat()[imu_site]);
        let rb = quat_to_mat([
            qpos[free_q + 3],
            qpos[free_q + 4],
            qpos[free_q + 5],
            qpos[free_q + 6],
        ]);
        for (i, row) in sim.imu_in_base.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = (0..3).map(|k| rb[k][i] * xs[3 * k + j]).sum();
            }
        }
        Ok(sim)
    }

    /// Resets time to 0, the state to (`q`, `v`) in the rbd conventions, motors off, noise re-seeded.
    pub fn reset(&mut self, q: &[f64; NQ], v: &[f64; NV]) {
        self.data.reset();
        let [x, y, z, qx, qy, qz, qw] = [q[0], q[1], q[2], q[3], q[4], q[5], q[6]];
        let n = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
        let quat = [qw / n, qx / n, qy / n, qz / n];
        let r = quat_to_mat(quat);
        // MuJoCo's free joint: linear velocity in the world frame, angular in the body frame.
        let mut v_world = [0.0; 3];
        for (i, vw) in v_world.iter_mut().enumerate() {
            *vw = (0..3).map(|j| r[i][j] * v[j]).sum();
        }
        let (fq, fv) = (self.free_q, self.free_v);
        let qpos = self.data.qpos_mut();
        qpos[fq..fq + 3].copy_from_slice(&[x, y, z]);
        qpos[fq + 3..fq + 7].copy_from_slice(&quat);
        for k in 0..NJ {
            qpos[self.qadr[k]] = q[7 + k];
        }
        let qvel = self.data.qvel_mut();
        qvel[fv..fv + 3].copy_from_slice(&v_world);
        qvel[fv + 3..fv + 6].copy_from_slice(&v[3..6]);
        for k in 0..NJ {
            qvel[self.vadr[k]] = v[6 + k];
        }
        self.cmd = MotorCommand::zero_torque();
        self.tau = [0.0; NJ];
        if let Some(n) = &mut self.noise {
            n.reseed();
        }
        self.imu_hist.clear();
        self.fresh = false;
        self.refresh();
    }

    /// Resets to an upright, still robot with the given joint angles and the base at the height that
    /// puts the lowest foot sphere `clearance` m above the floor.
    pub fn reset_on_floor(&mut self, joints: &[f64; NJ], clearance: f64) {
        let mut q = [0.0; NQ];
        q[6] = 1.0;
        q[7..].copy_from_slice(joints);
        self.reset(&q, &[0.0; NV]);
        let lowest = self
            .foot_positions()
            .iter()
            .map(|p| p[2])
            .fold(f64::INFINITY, f64::min);
        let r = self.scene.foot_radius.iter().copied().fold(0.0, f64::max);
        q[2] = r + clearance - lowest;
        self.reset(&q, &[0.0; NV]);
    }

    /// Holds `cmd` from now on (evaluated every physics step).
    pub fn set_command(&mut self, cmd: &MotorCommand) {
        self.cmd = *cmd;
        self.fresh = false;
    }

    pub fn command(&self) -> &MotorCommand {
        &self.cmd
    }

    fn apply_motor_law(&mut self) {
        let (qpos, qvel) = (self.data.qpos(), self.data.qvel());
        for k in 0..NJ {
            self.tau[k] = motor_torque(
                &self.cmd,
                k,
                qpos[self.qadr[k]],
                qvel[self.vadr[k]],
                self.limit[k],
            );
        }
        let ctrl = self.data.ctrl_mut();
        for k in 0..NJ {
            ctrl[self.act[k]] = self.tau[k];
        }
    }

    fn bad_state_warnings(&self) -> i32 {
        let w = self.data.warning();
        [
            mjtWarning::mjWARN_BADQPOS,
            mjtWarning::mjWARN_BADQVEL,
            mjtWarning::mjWARN_BADQACC,
        ]
        .iter()
        .map(|&k| w[k as usize].number)
        .sum()
    }

    /// Advances `n` physics steps (lockstep: time moves only here). Allocation-free.
    pub fn step(&mut self, n: usize) -> StepStatus {
        let warnings = self.bad_state_warnings();
        for i in 0..n {
            if !self.fresh {
                self.data.step1();
            }
            self.apply_motor_law();
            self.data.step2();
            self.fresh = false;
            self.record_imu();
            if self.bad_state_warnings() != warnings {
                return StepStatus::Diverged { step: i + 1 };
            }
        }
        StepStatus::Ok
    }

    /// Stores this step's gyro and accelerometer. mj_step2 evaluated the accelerometer at the
    /// pre-step state with the applied torques, i.e. the acceleration that produced this step's
    /// velocity change; the gyro is the post-step angular velocity, the one that rotated the
    /// base over the step (semi-implicit integration).
    fn record_imu(&mut self) {
        let c = self.imu_adr[2];
        let s = self.data.sensordata();
        let accel = [s[c], s[c + 1], s[c + 2]];
        let w = &self.data.qvel()[self.free_v + 3..self.free_v + 6];
        let r = &self.imu_in_base;
        let gyro = [0, 1, 2].map(|i| (0..3).map(|k| r[k][i] * w[k]).sum::<f64>());
        self.imu_hist
            .push([gyro[0], gyro[1], gyro[2], accel[0], accel[1], accel[2]]);
        let dt = self.settings.timestep;
        if let Some(n) = &mut self.noise {
            n.walk_bias(dt);
        }
    }

    /// Makes kinematics, sensors and contact forces consistent with the current state, with the
    /// torque the held command produces there.
    fn refresh(&mut self) {
        if !self.fresh {
            self.apply_motor_law();
            self.data.forward();
            self.fresh = true;
        }
    }

    pub fn time(&self) -> f64 {
        self.data.time()
    }

    pub fn timestep(&self) -> f64 {
        self.settings.timestep
    }

    pub fn settings(&self) -> &SimSettings {
        &self.settings
    }

    /// Sum of all body masses, kg.
    pub fn total_mass(&self) -> f64 {
        self.total_mass
    }

    /// Actuated joint names in model order.
    pub fn joint_names(&self) -> impl Iterator<Item = &str> {
        self.scene.joints.iter().map(|(n, _)| n.as_str())
    }

    /// Motor torque limits (the URDF effort limits), N·m.
    pub fn torque_limits(&self) -> &[f64; NJ] {
        &self.limit
    }

    pub fn foot_radius(&self) -> &[f64; NFEET] {
        &self.scene.foot_radius
    }

    /// The generated MJCF.
    pub fn scene_xml(&self) -> &str {
        &self.scene.xml
    }

    /// The underlying MuJoCo data (and, through it, the model), for inspection.
    pub fn mujoco(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// Ground truth.
    pub fn state(&self) -> State {
        let (qpos, qvel) = (self.data.qpos(), self.data.qvel());
        let (fq, fv) = (self.free_q, self.free_v);
        let quat = [qpos[fq + 3], qpos[fq + 4], qpos[fq + 5], qpos[fq + 6]];
        let r = quat_to_mat(quat);
        let mut q = [0.0; NQ];
        let mut v = [0.0; NV];
        q[..3].copy_from_slice(&qpos[fq..fq + 3]);
        q[3..7].copy_from_slice(&[quat[1], quat[2], quat[3], quat[0]]);
        for i in 0..3 {
            v[i] = (0..3).map(|j| r[j][i] * qvel[fv + j]).sum();
        }
        v[3..6].copy_from_slice(&qvel[fv + 3..fv + 6]);
        for k in 0..NJ {
            q[7 + k] = qpos[self.qadr[k]];
            v[6 + k] = qvel[self.vadr[k]];
        }
        State {
            t: self.data.time(),
            q,
            v,
        }
    }

    /// Torque the motors apply at the current state under the held command, N·m.
    pub fn joint_torques(&mut self) -> [f64; NJ] {
        self.refresh();
        self.tau
    }

    /// Noise- and bias-free IMU reading. The quaternion is the current orientation. Gyro and
    /// accelerometer are the means over the last `imu_average_steps` physics steps, so the
    /// accelerometer is (Δv/Δt − g) of the site over that window, as a real IMU's decimation
    /// filter delivers it. (The instantaneous acceleration at the current state would use the
    /// held command, which the next command replaces: it read 8–10 % low in a jump push-off.)
    /// Before the first step after a reset, the instantaneous values at the current state.
    pub fn imu_truth(&mut self) -> ImuReading {
        self.refresh();
        let s = self.data.sensordata();
        let [a, b, c] = self.imu_adr;
        let quat_wxyz = [s[a], s[a + 1], s[a + 2], s[a + 3]];
        match self.imu_hist.mean(self.settings.imu_average_steps) {
            Some(m) => ImuReading {
                quat_wxyz,
                gyro: [m[0], m[1], m[2]],
                accel: [m[3], m[4], m[5]],
            },
            None => ImuReading {
                quat_wxyz,
                gyro: [s[b], s[b + 1], s[b + 2]],
                accel: [s[c], s[c + 1], s[c + 2]],
            },
        }
    }

    /// The IMU's instantaneous gyro and accelerometer at the current state under the held command
    /// (MuJoCo's sensors after `mj_forward`), noise-free; for comparison with [`Sim::imu_truth`].
    pub fn imu_instantaneous(&mut self) -> ImuReading {
        self.refresh();
        let s = self.data.sensordata();
        let [a, b, c] = self.imu_adr;
        ImuReading {
            quat_wxyz: [s[a], s[a + 1], s[a + 2], s[a + 3]],
            gyro: [s[b], s[b + 1], s[b + 2]],
            accel: [s[c], s[c + 1], s[c + 2]],
        }
    }

    /// True IMU biases now (zero without a bias model).
    pub fn imu_bias(&self) -> ImuBias {
        self.noise.as_ref().map_or(ImuBias::default(), |n| n.bias)
    }

    /// Changes the IMU averaging window (physics steps; see [`SimSettings::imu_average_steps`]).
    pub fn set_imu_average_steps(&mut self, n: usize) -> Result<(), SimError> {
        // Checked on its own (no settings clone: a1-sim calls this every period).
        if !(1..=MAX_IMU_AVERAGE_STEPS).contains(&n) {
            return Err(SettingsError::BadValue {
                field: "imu_average_steps",
                value: n as f64,
                reason: "must be in 1..=64",
            }
            .into());
        }
        self.settings.imu_average_steps = n;
        Ok(())
    }

    /// World-frame force of the floor on each foot sphere, N, in foot order.
    pub fn foot_forces(&mut self) -> [[f64; 3]; NFEET] {
        self.refresh();
        let mut out = [[0.0; 3]; NFEET];
        for (i, c) in self.data.contact().iter().enumerate() {
            let (g1, g2) = (c.geom[0] as usize, c.geom[1] as usize);
            let (foot, sign) = match self.foot_geom.iter().position(|&g| g == g1 || g == g2) {
                // The contact frame's normal points from geom1 to geom2; the force acts on geom2 along it.
                Some(k) if g2 == self.foot_geom[k] && g1 == self.floor_geom => (k, 1.0),
                Some(k) if g1 == self.foot_geom[k] && g2 == self.floor_geom => (k, -1.0),
                _ => continue,
            };
            let f = self.data.contact_force(i);
            for j in 0..3 {
                out[foot][j] +=
                    sign * (f[0] * c.frame[j] + f[1] * c.frame[3 + j] + f[2] * c.frame[6 + j]);
            }
        }
        out
    }

    /// Summed vertical force of the floor on everything that is not a foot, N (should be 0 while walking).
    pub fn non_foot_floor_force(&mut self) -> f64 {
        self.refresh();
        let mut fz = 0.0;
        for (i, c) in self.data.contact().iter().enumerate() {
            let (g1, g2) = (c.geom[0] as usize, c.geom[1] as usize);
            if self.foot_geom.contains(&g1) || self.foot_geom.contains(&g2) {
                continue;
            }
            let f = self.data.contact_force(i);
            fz += (f[0] * c.frame[2] + f[1] * c.frame[5] + f[2] * c.frame[8]).abs();
        }
        fz
    }

    /// World positions of the foot sphere centres, in foot order.
    pub fn foot_positions(&mut self) -> [[f64; 3]; NFEET] {
        self.refresh();
        let xpos = self.data.geom_xpos();
        self.foot_geom.map(|g| xpos[g])
    }

    /// The robot's sensors, with noise and IMU bias if configured, the accelerometer clipped to
    /// `imu_accel_range`.
    pub fn sensors(&mut self) -> SensorReading {
        let imu = self.imu_truth();
        let foot_force = self.foot_forces();
        let st = self.state();
        let qacc = self.data.qacc();
        let mut r = SensorReading {
            t: st.t,
            imu,
            q: [0.0; NJ],
            dq: [0.0; NJ],
            ddq: self.vadr.map(|a| qacc[a]),
            tau: self.tau,
            foot_force,
        };
        r.q.copy_from_slice(&st.q[7..]);
        r.dq.copy_from_slice(&st.v[6..]);
        if let Some(n) = &mut self.noise {
            let s = n.s.clone();
            for k in 0..3 {
                r.imu.gyro[k] += n.bias.gyro[k] + n.gauss(s.gyro);
                r.imu.accel[k] += n.bias.accel[k] + n.gauss(s.accel);
            }
            if s.orientation > 0.0 {
                // Small body-frame rotation exp(δ/2).
                let d = [
                    n.gauss(s.orientation),
                    n.gauss(s.orientation),
                    n.gauss(s.orientation),
                ];
                let dq = [1.0, 0.5 * d[0], 0.5 * d[1], 0.5 * d[2]];
                let mut q = quat_mul(r.imu.quat_wxyz, dq);
                let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                q.iter_mut().for_each(|x| *x /= norm);
                r.imu.quat_wxyz = q;
            }
            for k in 0..NJ {
                r.q[k] += n.gauss(s.joint_position);
                r.dq[k] += n.gauss(s.joint_velocity);
                r.tau[k] += n.gauss(s.joint_torque);
            }
            for f in &mut r.foot_force {
                for x in f.iter_mut() {
                    *x += n.gauss(s.foot_force);
                }
            }
        }
        let range = self.settings.imu_accel_range;
        if range > 0.0 {
            r.imu.accel = r.imu.accel.map(|a| a.clamp(-range, range));
        }
        r
    }
}
