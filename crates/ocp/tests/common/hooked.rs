//! The A1 with a hook called on every query that does work (not on the dimension and limit
//! getters): a test marks or stalls the thread that evaluates a stage through it.

use kairos_ocp::contact::ContactMask;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::{ContactKinematics, EqLinearization, RobotModel};

pub struct Hooked {
    pub robot: RbdRobot,
    pub hook: fn(),
}

impl RobotModel for Hooked {
    type Data = <RbdRobot as RobotModel>::Data;
    fn new_data(&self) -> Self::Data {
        (self.hook)();
        self.robot.new_data()
    }
    fn nq(&self) -> usize {
        self.robot.nq()
    }
    fn nv(&self) -> usize {
        self.robot.nv()
    }
    fn nu(&self) -> usize {
        self.robot.nu()
    }
    fn floating_base(&self) -> bool {
        self.robot.floating_base()
    }
    fn n_contacts(&self) -> usize {
        self.robot.n_contacts()
    }
    fn total_mass(&self) -> f64 {
        self.robot.total_mass()
    }
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]) {
        (self.hook)();
        self.robot.integrate(q, v, out)
    }
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]) {
        (self.hook)();
        self.robot.difference(q0, q1, out)
    }
    fn rnea(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        gravity: bool,
        tau: &mut [f64],
    ) {
        (self.hook)();
        self.robot.rnea(d, q, v, a, mask, f, gravity, tau)
    }
    fn contact_kinematics(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        out: &mut [ContactKinematics],
    ) {
        (self.hook)();
        self.robot.contact_kinematics(d, q, v, a, mask, out)
    }
    fn frame_position(&self, d: &mut Self::Data, q: &[f64], frame: usize) -> [f64; 3] {
        (self.hook)();
        self.robot.frame_position(d, q, frame)
    }
    fn com(&self, d: &mut Self::Data, q: &[f64]) -> [f64; 3] {
        (self.hook)();
        self.robot.com(d, q)
    }
    fn position_limits(&self) -> (&[f64], &[f64]) {
        self.robot.position_limits()
    }
    fn velocity_limits(&self) -> &[f64] {
        self.robot.velocity_limits()
    }
    fn effort_limits(&self) -> &[f64] {
        self.robot.effort_limits()
    }
    fn d_difference(&self, q0: &[f64], q1: &[f64], wrt_q1: bool, out: &mut [f64]) {
        (self.hook)();
        self.robot.d_difference(q0, q1, wrt_q1, out)
    }
    fn d_integrate(&self, q: &[f64], v: &[f64], wrt_v: bool, out: &mut [f64]) {
        (self.hook)();
        self.robot.d_integrate(q, v, wrt_v, out)
    }
    fn lifted_linearization(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        kp: f64,
        kv: f64,
        p_ref: &[[f64; 3]],
        world_forces: bool,
        out: &mut EqLinearization,
    ) {
        (self.hook)();
        self.robot
            .lifted_linearization(d, q, v, a, mask, f, kp, kv, p_ref, world_forces, out)
    }
    fn impulse_linearization(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        v: &[f64],
        dv: &[f64],
        mask: ContactMask,
        lam: &[f64],
        world_forces: bool,
        out: &mut EqLinearization,
    ) {
        (self.hook)();
        self.robot
            .impulse_linearization(d, q, v, dv, mask, lam, world_forces, out)
    }
    fn contact_jacobians(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        mask: ContactMask,
        lin_world: &mut [f64],
        ang_local: &mut [f64],
        kin: &mut [ContactKinematics],
    ) {
        (self.hook)();
        self.robot
            .contact_jacobians(d, q, mask, lin_world, ang_local, kin)
    }
    fn frame_position_jacobian(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        frame: usize,
        out: &mut [f64],
    ) -> [f64; 3] {
        (self.hook)();
        self.robot.frame_position_jacobian(d, q, frame, out)
    }
    fn com_jacobian(&self, d: &mut Self::Data, q: &[f64], out: &mut [f64]) -> [f64; 3] {
        (self.hook)();
        self.robot.com_jacobian(d, q, out)
    }
}
