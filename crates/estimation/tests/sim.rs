//! Acceptance in the MuJoCo A1 (kairos-sim, lockstep 1 kHz): modelled IMU noise plus turn-on bias
//! and bias random walk, noisy joint positions, velocities and torques.

use kairos_estimation::math::V3;
use kairos_estimation::so3;
use kairos_estimation::{
    A1Legs, Estimator, EstimatorSettings, LegEvent, LowStateSample, NUM_LEGS, ScheduleHint,
};
use kairos_sim::{MotorCommand, NJ, NoiseSettings, STAND_JOINTS, Sim, SimSettings, StepStatus};

/// The simulated A1 with its own sensor model: IMU white noise, turn-on bias and bias random
/// walk, accelerometer averaged over the sample (kairos-sim), noisy q, q̇ and τ.
struct Rig {
    sim: Sim,
}

/// Sensor noise of the acceptance runs (estimator.md §6.2): white noise per 1 ms sample,
/// turn-on biases, bias random walks 10× the filter's densities.
fn sim_noise(seed: u64) -> NoiseSettings {
    NoiseSettings {
        seed,
        gyro: 0.01,
        accel: 0.1,
        joint_position: 0.001,
        joint_velocity: 0.1,
        joint_torque: 0.3,
        gyro_bias: 0.01,
        accel_bias: 0.1,
        gyro_bias_walk: 1e-4,
        accel_bias_walk: 1e-3,
        ..Default::default()
    }
}

impl Rig {
    fn new(seed: u64) -> Self {
        let settings = SimSettings {
            noise: sim_noise(seed),
            ..Default::default()
        };
        let mut sim = Sim::a1(settings).expect("A1 scene");
        sim.reset_on_floor(&STAND_JOINTS, 0.001);
        sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
        Self { sim }
    }

    fn bias(&self) -> (V3, V3) {
        let b = self.sim.imu_bias();
        (V3(b.gyro), V3(b.accel))
    }

    fn step(&mut self) -> LowStateSample {
        assert_eq!(self.sim.step(1), StepStatus::Ok);
        let s = self.sim.sensors();
        LowStateSample {
            stamp: s.t,
            gyro: s.imu.gyro,
            accel: s.imu.accel,
            q: s.q,
            dq: s.dq,
            tau: s.tau,
        }
    }
}

#[derive(Default, Debug)]
struct Errors {
    n: usize,
    vel_sq: f64,
    tilt_sq: f64,
    max_height: f64,
    max_tilt_deg: f64,
}

impl Errors {
    fn add(&mut self, est: &Estimator<A1Legs>, sim: &Sim) {
        let st = sim.state();
        let o = est.output();
        let rt = so3::from_quat_xyzw([st.q[3], st.q[4], st.q[5], st.q[6]]);
        let re = so3::from_quat_xyzw([o.q[3], o.q[4], o.q[5], o.q[6]]);
        let (r0, p0) = so3::roll_pitch(rt);
        let (r1, p1) = so3::roll_pitch(re);
        let dv = V3::new(o.v[0] - st.v[0], o.v[1] - st.v[1], o.v[2] - st.v[2]);
        self.n += 1;
        self.vel_sq += dv.dot(dv);
        self.tilt_sq += (r1 - r0).powi(2) + (p1 - p0).powi(2);
        self.max_height = self.max_height.max((o.q[2] - st.q[2]).abs());
        self.max_tilt_deg = self
            .max_tilt_deg
            .max((r1 - r0).abs().max((p1 - p0).abs()).to_degrees());
    }
    fn vel_rmse(&self) -> f64 {
        (self.vel_sq / self.n as f64).sqrt()
    }
    fn tilt_rms_deg(&self) -> f64 {
        (self.tilt_sq / (2 * self.n) as f64).sqrt().to_degrees()
    }
}

fn estimator() -> Estimator<A1Legs> {
    Estimator::new(EstimatorSettings::default(), A1Legs::default()).unwrap()
}

#[test]
fn standing_ten_seconds() {
    let mut rig = Rig::new(11);
    for _ in 0..500 {
        rig.step();
    }
    let mut est = estimator();
    let mut err = Errors::default();
    let calib = est.settings().init.calibration_time;
    let mut false_events = 0;
    let mut standing_ticks = 0;
    for k in 0..((calib + 10.0) * 1000.0) as usize {
        let s = rig.step();
        let out = est.step(&s, None);
        standing_ticks += out.standing as usize;
        false_events += out
            .leg_events
            .iter()
            .filter(|e| **e != LegEvent::None)
            .count();
        if k as f64 * 1e-3 >= calib {
            assert!(
                out.contact.iter().all(|&c| c),
                "lost a stance contact at {}",
                s.stamp
            );
            err.add(&est, &rig.sim);
        }
    }
    println!(
        "standing: lock on {standing_ticks} ticks, vel RMSE {:.4} m/s, roll/pitch RMS {:.3} deg (max {:.3}), max height error {:.4} m, bias g {:?} (true {:?}), a {:?} (true {:?})",
        err.vel_rmse(),
        err.tilt_rms_deg(),
        err.max_tilt_deg,
        err.max_height,
        est.output().bias_gyro,
        rig.bias().0,
        est.output().bias_accel,
        rig.bias().1
    );
    assert_eq!(false_events, 0);
    // Static stand: the torque-based forces carry the robot's weight.
    let weight = rig.sim.total_mass() * rig.sim.settings().gravity;
    let fz: f64 = est.output().foot_force_world.iter().map(|f| f[2]).sum();
    println!("sum of estimated normal forces {fz:.1} N, weight {weight:.1} N");
    assert!((fz - weight).abs() < 0.05 * weight, "{fz} vs {weight}");
    assert!(err.max_height <= 0.01, "{err:?}");
    assert!(err.tilt_rms_deg() <= 0.5, "{err:?}");
    assert!(err.vel_rmse() <= 0.05, "{err:?}");
}

/// Biases really are estimated: the filter starts (standing, without the static calibration)
/// from zero bias estimates while the IMU carries its turn-on bias plus a known offset; the
/// legs, the flat-ground prior and the standing lock must find the biases, yaw-rate included.
/// The filter's IMU noise is matched to the simulated sensor (the default is the author's,
/// ~30× above it, which slows the bias convergence to tens of seconds).
#[test]
fn injected_bias_is_recovered() {
    let mut rig = Rig::new(41);
    for _ in 0..500 {
        rig.step();
    }
    let mut settings = EstimatorSettings::default();
    let n = sim_noise(0);
    let sqrt_dt = rig.sim.timestep().sqrt();
    settings.imu.gyro = n.gyro * sqrt_dt;
    settings.imu.accel = n.accel * sqrt_dt;
    settings.imu.gyro_bias = n.gyro_bias_walk;
    settings.imu.accel_bias = n.accel_bias_walk;
    let mut est = Estimator::new(settings, A1Legs::default()).unwrap();
    let dg = V3::new(0.006, -0.004, 0.008);
    let da = V3::new(0.08, -0.06, 0.1);
    let st = rig.sim.state();
    let mut q = [0.0; NJ];
    q.copy_from_slice(&st.q[7..]);
    est.init(
        st.t,
        so3::from_quat_xyzw([st.q[3], st.q[4], st.q[5], st.q[6]]),
        V3::ZERO,
        V3::new(st.q[0], st.q[1], st.q[2]),
        V3::ZERO,
        V3::ZERO,
        q,
        [true; 4],
    );
    let mut err_after = (0f64, 0f64);
    let mut standing = 0;
    let end = st.t + 8.0;
    while rig.sim.time() < end {
        let mut s = rig.step();
        s.gyro = (V3(s.gyro) + dg).0;
        s.accel = (V3(s.accel) + da).0;
        let out = *est.step(&s, None);
        standing += out.standing as usize;
        if s.stamp >= end - 1.0 {
            // Last second: worst per-axis error against the true bias plus the offset.
            let (bg, ba) = rig.bias();
            let eg = V3(out.bias_gyro) - (bg + dg);
            let ea = V3(out.bias_accel) - (ba + da);
            err_after.0 = err_after
                .0
                .max(eg.0.iter().fold(0f64, |m, x| m.max(x.abs())));
            err_after.1 = err_after
                .1
                .max(ea.0.iter().fold(0f64, |m, x| m.max(x.abs())));
        }
    }
    let (bg, ba) = rig.bias();
    println!(
        "bias from zero: gyro est {:?} (true {:?}); accel est {:?} (true {:?}); worst error in the last 1 s: gyro {:.2e} rad/s, accel {:.3} m/s²; lock on {standing} ticks",
        est.output().bias_gyro,
        bg + dg,
        est.output().bias_accel,
        ba + da,
        err_after.0,
        err_after.1
    );
    assert!(standing > 5000, "standing lock on {standing} ticks");
    // Biases of norm ~0.018 rad/s and ~0.21 m/s²: recovered per axis to 1e-3 and 0.01.
    assert!(err_after.0 < 1e-3, "gyro bias error {}", err_after.0);
    assert!(err_after.1 < 0.01, "accel bias error {}", err_after.1);
}

/// Scripted jump: crouch, push with a stiff PD towards an extended pose, back to the stand pose
/// in flight, land under the stand PD. `p` = (push pose thigh, calf, Kp, duration).
#[derive(Clone, Copy, Debug)]
struct JumpScript {
    push: [f64; 2],
    kp: f64,
    duration: f64,
}

const JUMP: JumpScript = JumpScript {
    push: [0.65, -1.3],
    kp: 150.0,
    duration: 0.16,
};

fn jump_command(t: f64, t0: f64, js: JumpScript) -> MotorCommand {
    let crouch = [0.0, 1.15, -2.3];
    let push = [0.0, js.push[0], js.push[1]];
    let lerp = |a: [f64; 3], b: [f64; 3], s: f64| {
        [
            a[0] + (b[0] - a[0]) * s,
            a[1] + (b[1] - a[1]) * s,
            a[2] + (b[2] - a[2]) * s,
        ]
    };
    let stand = [STAND_JOINTS[0], STAND_JOINTS[1], STAND_JOINTS[2]];
    let tt = t - t0;
    let (leg, kp, kd) = if tt < 0.0 {
        (stand, 60.0, 2.0)
    } else if tt < 0.4 {
        (lerp(stand, crouch, tt / 0.4), 80.0, 2.0)
    } else if tt < 0.6 {
        (crouch, 80.0, 2.0)
    } else if tt < 0.6 + js.duration {
        // Ramp the target so the feet stay under the hips (a step saturates the joints unevenly).
        (lerp(crouch, push, (tt - 0.6) / js.duration), js.kp, 3.0)
    } else if tt < 1.4 {
        // Keep the legs still in flight: retracting them would pitch the trunk.
        (push, 60.0, 2.0)
    } else {
        (lerp(push, stand, ((tt - 1.4) / 0.5).min(1.0)), 60.0, 2.0)
    };
    let mut q = [0.0; NJ];
    for l in 0..NUM_LEGS {
        q[3 * l..3 * l + 3].copy_from_slice(&leg);
    }
    MotorCommand::hold(q, kp, kd)
}

#[test]
#[ignore = "exploratory: ground-truth flight and landing of scripted jumps"]
fn jump_profile() {
    for push in [[0.75, -1.5], [0.65, -1.3]] {
        for kp in [100.0, 150.0, 200.0] {
            for duration in [0.08, 0.12, 0.16] {
                let js = JumpScript { push, kp, duration };
                let mut rig = Rig::new(5);
                let (mut t_off, mut t_on, mut max_pitch, mut max_z) = (None, None, 0f64, 0f64);
                for k in 0..3500 {
                    let t = k as f64 * 1e-3;
                    rig.sim.set_command(&jump_command(t, 1.0, js));
                    rig.step();
                    let f = rig.sim.foot_forces();
                    let st = rig.sim.state();
                    let (r, p) =
                        so3::roll_pitch(so3::from_quat_xyzw([st.q[3], st.q[4], st.q[5], st.q[6]]));
                    max_pitch = max_pitch.max(p.abs().max(r.abs()).to_degrees());
                    max_z = max_z.max(st.q[2]);
                    let any = f.iter().any(|f| f[2] > 0.0);
                    if t > 1.6 && t_off.is_none() && !any {
                        t_off = Some(t);
                    }
                    if t_off.is_some() && t_on.is_none() && any {
                        t_on = Some(t);
                    }
                }
                let st = rig.sim.state();
                println!(
                    "{js:?}: off {t_off:?} on {t_on:?} max tilt {max_pitch:.1} max z {max_z:.3} final z {:.3}",
                    st.q[2]
                );
            }
        }
    }
}

/// Results of [`jump_run`].
#[derive(Debug)]
struct JumpStats {
    flights: usize,
    latencies: Vec<f64>,
    /// Lift-off event time minus the true lift-off (first force-free sample), per leg and jump.
    liftoff_latencies: Vec<f64>,
    /// Lift-off events more than 50 ms from any true lift-off.
    stance_liftoffs: usize,
    false_td: usize,
    vel_rmse: f64,
    worst_height: f64,
}

/// Three scripted jumps; sensor noise ×`noise_scale`, reported torques ×`tau_scale`.
fn jump_run(seed: u64, noise_scale: f64, tau_scale: f64) -> JumpStats {
    let mut n = sim_noise(seed);
    for x in [
        &mut n.gyro,
        &mut n.accel,
        &mut n.joint_position,
        &mut n.joint_velocity,
        &mut n.joint_torque,
        &mut n.gyro_bias,
        &mut n.accel_bias,
        &mut n.gyro_bias_walk,
        &mut n.accel_bias_walk,
    ] {
        *x *= noise_scale;
    }
    let mut sim = Sim::a1(SimSettings {
        noise: n,
        ..Default::default()
    })
    .unwrap();
    sim.reset_on_floor(&STAND_JOINTS, 0.001);
    sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
    let mut rig = Rig { sim };
    for _ in 0..500 {
        rig.step();
    }
    let mut est = estimator();
    let starts = [2.0, 4.5, 7.0];
    let mut latencies = Vec::new();
    let mut false_td = 0;
    let mut flights = 0;
    let mut err = Errors::default();
    let mut worst_height = 0f64;
    // Ground truth flight: all feet force-free; per-leg true touch-down = first force after it.
    let mut air_since: Option<f64> = None;
    let mut in_flight = false;
    let mut true_td: [Option<f64>; 4] = [None; 4];
    let mut pending = [false; 4];
    let mut was_touching = [true; 4];
    let mut true_lo: [Vec<f64>; 4] = Default::default();
    let mut event_lo: [Vec<f64>; 4] = Default::default();
    for k in 0..9500 {
        let t = 0.5 + (k + 1) as f64 * 1e-3;
        let t0 = starts
            .iter()
            .rev()
            .find(|&&s| t >= s)
            .copied()
            .unwrap_or(f64::INFINITY);
        rig.sim.set_command(&jump_command(t, t0, JUMP));
        let mut s = rig.step();
        s.tau = s.tau.map(|x| x * tau_scale);
        let out = *est.step(&s, None);
        let f = rig.sim.foot_forces();
        let touching = f.map(|f| f[2] > 0.0);
        if touching.iter().any(|&c| c) {
            air_since = None;
        } else if air_since.is_none() {
            air_since = Some(s.stamp);
        }
        if let Some(a) = air_since {
            if s.stamp - a >= 0.02 && !in_flight {
                in_flight = true;
                flights += 1;
                pending = [true; 4];
                true_td = [None; 4];
            }
        }
        for j in 0..4 {
            if was_touching[j] && !touching[j] {
                true_lo[j].push(s.stamp);
            }
            was_touching[j] = touching[j];
            if let LegEvent::LiftOff { .. } = out.leg_events[j] {
                event_lo[j].push(s.stamp);
            }
            if pending[j] && touching[j] && true_td[j].is_none() {
                true_td[j] = Some(s.stamp);
            }
            if let LegEvent::TouchDown { .. } = out.leg_events[j] {
                if pending[j] {
                    match true_td[j] {
                        Some(t) => latencies.push(s.stamp - t),
                        None => false_td += 1,
                    }
                    pending[j] = false;
                }
            }
        }
        if in_flight && pending.iter().all(|p| !p) {
            in_flight = false;
        }
        if std::env::var("IMU_TRACE").is_ok() && (2.58..2.72).contains(&t) && k % 2 == 0 {
            let st = rig.sim.state();
            let rt = so3::from_quat_xyzw([st.q[3], st.q[4], st.q[5], st.q[6]]);
            let vw = rt * V3::new(st.v[0], st.v[1], st.v[2]);
            let aw = rt * V3(s.accel);
            let imu = rig.sim.imu_truth();
            println!(
                "{t:.3} vw_z {:.4} accel_w_z-g {:.3} imu_truth_z {:.3} est vz {:.4}",
                vw[2],
                aw[2] - 9.81,
                imu.accel[2],
                out.v[2]
            );
        }
        if std::env::var("JUMP_TRACE").is_ok() && (2.5..3.2).contains(&t) && k % 5 == 0 {
            let st = rig.sim.state();
            println!(
                "{t:.3} z {:.3}/{:.3} vz {:.3}/{:.3} c {:?} fn {:?} true {:?}",
                st.q[2],
                out.q[2],
                st.v[2],
                out.v[2],
                out.contact.map(|c| c as u8),
                out.foot_force_world.map(|f| f[2].round()),
                f.map(|f| f[2].round())
            );
        }
        if est.status() == kairos_estimation::EstimatorStatus::Running
            && t0.is_finite()
            && t - t0 < 2.0
        {
            err.add(&est, &rig.sim);
            worst_height = worst_height.max((out.q[2] - rig.sim.state().q[2]).abs());
        }
    }
    latencies.sort_by(f64::total_cmp);
    // Each reported lift-off against the nearest true one (negative = before the force is 0).
    let mut liftoff_latencies: Vec<f64> = (0..4)
        .flat_map(|j| {
            let tl = &true_lo[j];
            event_lo[j].iter().map(move |&e| {
                tl.iter()
                    .map(|&t| e - t)
                    .min_by(|a, b| a.abs().total_cmp(&b.abs()))
                    .unwrap_or(f64::INFINITY)
            })
        })
        .collect();
    liftoff_latencies.sort_by(f64::total_cmp);
    // Lift-offs far from any true one: a lightly loaded stance foot (~12 N) dipping under f_off.
    let stance_liftoffs = liftoff_latencies.iter().filter(|l| l.abs() > 0.05).count();
    liftoff_latencies.retain(|l| l.abs() <= 0.05);
    JumpStats {
        stance_liftoffs,
        flights,
        latencies,
        liftoff_latencies,
        false_td,
        vel_rmse: err.vel_rmse(),
        worst_height,
    }
}

impl JumpStats {
    fn median_max(&self) -> (f64, f64) {
        let l = &self.latencies;
        let median = l.get(l.len() / 2).copied().unwrap_or(f64::NAN);
        (median, l.last().copied().unwrap_or(f64::NAN))
    }
}

#[test]
fn scripted_jumps() {
    let r = jump_run(23, 1.0, 1.0);
    let (median, max) = r.median_max();
    let lo = &r.liftoff_latencies;
    println!(
        "jumps: flights {}, touch-downs {} latency median {:.1} ms max {:.1} ms, false {}, vel RMSE {:.4} m/s, max height error {:.4} m; lift-offs {} latency median {:.1} ms max |{:.1}| ms, {} more in stance",
        r.flights,
        r.latencies.len(),
        median * 1e3,
        max * 1e3,
        r.false_td,
        r.vel_rmse,
        r.worst_height,
        lo.len(),
        lo.get(lo.len() / 2).copied().unwrap_or(f64::NAN) * 1e3,
        lo.iter().fold(0f64, |m, l| m.max(l.abs())) * 1e3,
        r.stance_liftoffs,
    );
    assert_eq!(lo.len(), 12, "every lift-off of every jump");
    assert!(
        lo.iter().all(|l| l.abs() <= 0.015),
        "lift-off latencies {lo:?}"
    );
    assert_eq!(r.flights, 3);
    assert_eq!(r.latencies.len(), 12, "every leg of every landing detected");
    assert_eq!(r.false_td, 0);
    assert!(
        median <= 0.010 && max <= 0.020,
        "latency median {median} max {max}"
    );
    assert!(r.vel_rmse <= 0.05, "vel RMSE {}", r.vel_rmse);
    assert!(r.worst_height <= 0.02, "{}", r.worst_height);
}

/// Robustness (estimator.md §6.2): 3× sensor noise and biases, torques reported 20 % high or low.
/// The filter must stay bounded and still see every landing.
#[test]
fn jumps_at_three_times_noise_and_torque_scale_error() {
    for tau_scale in [0.8, 1.2] {
        let r = jump_run(29, 3.0, tau_scale);
        let (median, max) = r.median_max();
        println!(
            "jumps, 3x noise, torque x{tau_scale}: touch-downs {} latency median {:.1} ms max {:.1} ms, false {}, vel RMSE {:.4} m/s, max height error {:.4} m",
            r.latencies.len(),
            median * 1e3,
            max * 1e3,
            r.false_td,
            r.vel_rmse,
            r.worst_height,
        );
        assert_eq!(r.flights, 3);
        assert_eq!(r.latencies.len(), 12, "every landing detected");
        assert_eq!(r.false_td, 0);
        assert!(max <= 0.020, "latency max {max}");
        assert!(r.vel_rmse <= 0.1, "vel RMSE {}", r.vel_rmse);
        assert!(r.worst_height <= 0.03, "{}", r.worst_height);
    }
}

#[test]
fn drop_from_a_quarter_metre() {
    let mut rig = Rig::new(31);
    rig.sim.reset_on_floor(&STAND_JOINTS, 0.25);
    rig.sim
        .set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
    let mut est = estimator();
    let st = rig.sim.state();
    let rot = so3::from_quat_xyzw([st.q[3], st.q[4], st.q[5], st.q[6]]);
    let mut q = [0.0; NJ];
    q.copy_from_slice(&st.q[7..]);
    est.init(
        0.0,
        rot,
        V3::ZERO,
        V3::new(st.q[0], st.q[1], st.q[2]),
        V3::ZERO,
        V3::ZERO,
        q,
        [false; 4],
    );
    let mut td_true = [None; 4];
    let mut td_est = [None; 4];
    let mut robot_td = None;
    let mut max_air_force = 0f64;
    let mut err = Errors::default();
    for _ in 0..1500 {
        let s = rig.step();
        let out = *est.step(&s, None);
        let f = rig.sim.foot_forces();
        for j in 0..4 {
            if f[j][2] > 0.0 && td_true[j].is_none() {
                td_true[j] = Some(s.stamp);
            }
            if td_true[j].is_none() {
                max_air_force = max_air_force.max(out.foot_force_world[j][2].abs());
            }
            if let LegEvent::TouchDown { .. } = out.leg_events[j] {
                assert!(
                    td_true[j].is_some(),
                    "false touch-down of leg {j} in flight at {}",
                    s.stamp
                );
                td_est[j].get_or_insert(s.stamp);
            }
        }
        robot_td = robot_td.or(out.robot_events.touchdown);
        if std::env::var_os("DROP_TRACE").is_some() && (0.2..0.32).contains(&s.stamp) {
            println!(
                "{:.3} fn {:?} true {:?} tau {:?} c {:?}",
                s.stamp,
                out.foot_force_world.map(|f| f[2].round()),
                f.map(|f| f[2].round()),
                &s.tau[..3],
                out.contact
            );
        }
        err.add(&est, &rig.sim);
    }
    let lat: Vec<f64> = (0..4)
        .map(|j| td_est[j].unwrap() - td_true[j].unwrap())
        .collect();
    println!(
        "drop: in-air |f_n| max {max_air_force:.2} N, latencies {lat:?}, robot touch-down {robot_td:?}, max height error {:.4}, vel RMSE {:.4}",
        err.max_height,
        err.vel_rmse()
    );
    assert!(
        max_air_force < est.settings().contact.force_off,
        "apparent force in flight {max_air_force}"
    );
    assert!(lat.iter().all(|&l| (0.0..=0.010).contains(&l)), "{lat:?}");
    assert!(robot_td.is_some());
    assert!(
        err.max_height <= 0.02 && err.vel_rmse() <= 0.05,
        "{err:?} {}",
        err.vel_rmse()
    );
}

/// Drop from 0.25 m with an accelerometer that clips at 3 g: the landing saturates it for
/// ~60 ms and the clipped reading misses ~1 m/s of deceleration. With the saturation inflation
/// (default σ 300 m/s²) the legs take over the velocity; without it, the filter trusts the
/// clipped reading. Both are bounded; the inflation halves the worst error.
#[test]
fn saturated_accelerometer_at_landing() {
    let range = 3.0 * 9.81;
    let run = |handle: bool| {
        let settings = SimSettings {
            noise: sim_noise(37),
            imu_accel_range: range,
            ..Default::default()
        };
        let mut sim = Sim::a1(settings).unwrap();
        sim.reset_on_floor(&STAND_JOINTS, 0.25);
        sim.set_command(&MotorCommand::hold(STAND_JOINTS, 60.0, 2.0));
        let mut rig = Rig { sim };
        let mut es = EstimatorSettings::default();
        es.saturation.accel_range = if handle { range } else { 0.0 };
        let mut est = Estimator::new(es, A1Legs::default()).unwrap();
        let st = rig.sim.state();
        let mut q = [0.0; NJ];
        q.copy_from_slice(&st.q[7..]);
        let (bg, ba) = rig.bias();
        est.init(
            0.0,
            so3::from_quat_xyzw([st.q[3], st.q[4], st.q[5], st.q[6]]),
            V3::ZERO,
            V3::new(st.q[0], st.q[1], st.q[2]),
            bg,
            ba,
            q,
            [false; 4],
        );
        let mut err = Errors::default();
        let mut worst_after = 0f64;
        let mut saturated_true = 0;
        let mut td = None;
        for _ in 0..1000 {
            let s = rig.step();
            let out = *est.step(&s, None);
            if s.accel.iter().any(|a| a.abs() >= 0.999 * range) {
                saturated_true += 1;
            }
            if td.is_none() && rig.sim.foot_forces().iter().any(|f| f[2] > 0.0) {
                td = Some(s.stamp);
            }
            err.add(&est, &rig.sim);
            if td.is_some_and(|t| s.stamp - t < 0.1) {
                let st = rig.sim.state();
                let dv = V3::new(out.v[0] - st.v[0], out.v[1] - st.v[1], out.v[2] - st.v[2]);
                worst_after = worst_after.max(dv.norm());
            }
        }
        (
            err.vel_rmse(),
            worst_after,
            saturated_true,
            est.output().accel_saturated,
        )
    };
    let (rmse_on, worst_on, n_sat, flagged) = run(true);
    let (rmse_off, worst_off, _, _) = run(false);
    println!(
        "saturated landing: {n_sat} clipped samples ({flagged} flagged); vel RMSE {rmse_on:.4} / worst in 100 ms after touch-down {worst_on:.3} m/s with inflation, {rmse_off:.4} / {worst_off:.3} without"
    );
    assert!(n_sat > 0, "the landing must saturate the accelerometer");
    assert!(flagged as usize >= n_sat);
    assert!(
        rmse_on <= 0.1 && rmse_on < 0.5 * rmse_off,
        "vel RMSE {rmse_on} vs {rmse_off}"
    );
    assert!(worst_on < 0.6 * worst_off, "{worst_on} vs {worst_off}");
}

/// Contact gating by the planned schedule: mid-flight, leg 0's torques read their standing
/// values for 8 ms (a glitch that looks like load). Ungated, that is a false touch-down; with
/// the MPC's schedule (landing allowed from 60 ms after take-off) it is rejected, and the real
/// landing is still detected on time.
#[test]
fn schedule_gating_rejects_a_flight_glitch() {
    let run = |gating: bool| {
        let mut rig = Rig::new(53);
        for _ in 0..500 {
            rig.step();
        }
        let stand_tau = rig.step().tau;
        let mut settings = EstimatorSettings::default();
        settings.contact.schedule_gating = gating;
        let mut est = Estimator::new(settings, A1Legs::default()).unwrap();
        let t0 = 2.0;
        let (mut takeoff, mut true_td) = (None::<f64>, [None::<f64>; 4]);
        let (mut false_td, mut lat) = (0, Vec::new());
        let mut seen = [false; 4];
        while rig.sim.time() < t0 + 1.6 {
            let t = rig.sim.time() + 1e-3;
            rig.sim.set_command(&jump_command(t, t0, JUMP));
            let mut s = rig.step();
            let f = rig.sim.foot_forces();
            let air = f.iter().all(|f| f[2] <= 0.0);
            if air && takeoff.is_none() && t > t0 + 0.6 {
                takeoff = Some(s.stamp);
            }
            if let Some(to) = takeoff {
                for j in 0..4 {
                    if f[j][2] > 0.0 && true_td[j].is_none() && s.stamp > to + 0.01 {
                        true_td[j] = Some(s.stamp);
                    }
                }
                if (to + 0.03..to + 0.038).contains(&s.stamp) && true_td[0].is_none() {
                    s.tau[..3].copy_from_slice(&stand_tau[..3]);
                }
            }
            let may_land = takeoff.is_none_or(|to| s.stamp >= to + 0.06);
            let hint = ScheduleHint {
                may_land: [may_land; 4],
            };
            let out = *est.step(&s, Some(&hint));
            if takeoff.is_some() {
                for j in 0..4 {
                    if let LegEvent::TouchDown { .. } = out.leg_events[j] {
                        if seen[j] {
                            continue;
                        }
                        seen[j] = true;
                        match true_td[j] {
                            Some(td) => lat.push(s.stamp - td),
                            None => false_td += 1,
                        }
                    }
                }
            }
        }
        (false_td, lat)
    };
    let (false_off, _) = run(false);
    let (false_on, lat) = run(true);
    println!(
        "schedule gating: false touch-downs {false_off} ungated, {false_on} gated; gated latencies {lat:?}"
    );
    assert!(false_off >= 1, "the glitch must fool the ungated detector");
    assert_eq!(false_on, 0);
    assert_eq!(lat.len(), 4);
    assert!(lat.iter().all(|&l| (0.0..=0.010).contains(&l)), "{lat:?}");
}

/// Sensor dropouts over a jump in the simulator: NaN IMU samples, NaN joint data, infinite
/// torques, NaN stamps, repeated (stale) samples and a 15 ms outage at take-off (bridged with
/// the next IMU reading).
#[test]
fn no_nan_under_dropouts_over_a_jump() {
    let mut rig = Rig::new(61);
    for _ in 0..500 {
        rig.step();
    }
    let mut est = estimator();
    let mut rng = kairos_estimation::synth::Rng::new(5);
    let t0 = 2.0;
    let mut err = Errors::default();
    let mut last = None;
    let (mut fed, mut skipped) = (0, 0);
    while rig.sim.time() < t0 + 2.0 {
        let t = rig.sim.time() + 1e-3;
        rig.sim.set_command(&jump_command(t, t0, JUMP));
        let mut s = rig.step();
        let u = rng.uniform();
        if (t0 + 0.72..t0 + 0.735).contains(&s.stamp) {
            skipped += 1;
            continue; // outage
        }
        if u < 0.05 {
            s.gyro[1] = f64::NAN;
        } else if u < 0.10 {
            s.q[4] = f64::NAN;
        } else if u < 0.12 {
            s.tau[7] = f64::INFINITY;
        } else if u < 0.13 {
            s.stamp = f64::NAN;
        } else if let (true, Some(prev)) = (u < 0.15, last) {
            s = prev; // stale repeat
        }
        last = Some(s);
        fed += 1;
        let out = est.step(&s, None);
        assert!(
            out.q
                .iter()
                .chain(&out.v)
                .chain(&out.cov_diag)
                .all(|x| x.is_finite()),
            "non-finite output at {}",
            rig.sim.time()
        );
        if est.status() == kairos_estimation::EstimatorStatus::Running && rig.sim.time() > t0 {
            err.add(&est, &rig.sim);
        }
    }
    let o = est.output();
    println!(
        "dropouts over a jump: {fed} samples fed, {skipped} skipped, {} IMU / {} joint samples dropped, vel RMSE {:.4} m/s, max height error {:.4} m",
        o.dropped_imu,
        o.dropped_joints,
        err.vel_rmse(),
        err.max_height
    );
    assert!(o.healthy);
    assert!(o.dropped_imu > 0 && o.dropped_joints > 0);
    assert!(err.vel_rmse() <= 0.05 && err.max_height <= 0.02, "{err:?}");
}
