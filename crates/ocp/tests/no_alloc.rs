//! `solve` allocates nothing after the first call (kairos-testing's counting allocator), on
//! one thread and on two (the pool worker's allocations counted too).

mod common;

use common::jump::Jump;
use kairos_ocp::contact::ContactMask;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::robot::{ContactKinematics, EqLinearization, RobotModel};
use kairos_ocp::settings::SolverSettings;
use kairos_ocp::solver::OcpSolver;
use kairos_testing::{CountingAlloc, count_allocations, count_tracked};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// The A1 whose every query marks the calling thread as tracked, so that the
/// solver's pool workers (which evaluate stages through it) are counted by
/// `count_tracked`. Marking is a thread-local flag write: it allocates nothing.
struct Tracked(RbdRobot);

thread_local! {
    static TEST_THREAD: Cell<bool> = const { Cell::new(false) };
}
/// Robot queries made by threads other than the test's (the pool worker).
static WORKER_CALLS: AtomicUsize = AtomicUsize::new(0);

fn track_current_thread() {
    kairos_testing::track_current_thread();
    if !TEST_THREAD.with(|t| t.get()) {
        WORKER_CALLS.fetch_add(1, Ordering::Relaxed);
    }
}

impl RobotModel for Tracked {
    type Data = <RbdRobot as RobotModel>::Data;
    fn new_data(&self) -> Self::Data {
        track_current_thread();
        self.0.new_data()
    }
    fn nq(&self) -> usize {
        self.0.nq()
    }
    fn nv(&self) -> usize {
        self.0.nv()
    }
    fn nu(&self) -> usize {
        self.0.nu()
    }
    fn floating_base(&self) -> bool {
        self.0.floating_base()
    }
    fn n_contacts(&self) -> usize {
        self.0.n_contacts()
    }
    fn total_mass(&self) -> f64 {
        self.0.total_mass()
    }
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]) {
        track_current_thread();
        self.0.integrate(q, v, out)
    }
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]) {
        track_current_thread();
        self.0.difference(q0, q1, out)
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
        track_current_thread();
        self.0.rnea(d, q, v, a, mask, f, gravity, tau)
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
        track_current_thread();
        self.0.contact_kinematics(d, q, v, a, mask, out)
    }
    fn frame_position(&self, d: &mut Self::Data, q: &[f64], frame: usize) -> [f64; 3] {
        track_current_thread();
        self.0.frame_position(d, q, frame)
    }
    fn com(&self, d: &mut Self::Data, q: &[f64]) -> [f64; 3] {
        track_current_thread();
        self.0.com(d, q)
    }
    fn position_limits(&self) -> (&[f64], &[f64]) {
        self.0.position_limits()
    }
    fn velocity_limits(&self) -> &[f64] {
        self.0.velocity_limits()
    }
    fn effort_limits(&self) -> &[f64] {
        self.0.effort_limits()
    }
    fn d_difference(&self, q0: &[f64], q1: &[f64], wrt_q1: bool, out: &mut [f64]) {
        track_current_thread();
        self.0.d_difference(q0, q1, wrt_q1, out)
    }
    fn d_integrate(&self, q: &[f64], v: &[f64], wrt_v: bool, out: &mut [f64]) {
        track_current_thread();
        self.0.d_integrate(q, v, wrt_v, out)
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
        track_current_thread();
        self.0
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
        track_current_thread();
        self.0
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
        track_current_thread();
        self.0
            .contact_jacobians(d, q, mask, lin_world, ang_local, kin)
    }
    fn frame_position_jacobian(
        &self,
        d: &mut Self::Data,
        q: &[f64],
        frame: usize,
        out: &mut [f64],
    ) -> [f64; 3] {
        track_current_thread();
        self.0.frame_position_jacobian(d, q, frame, out)
    }
    fn com_jacobian(&self, d: &mut Self::Data, q: &[f64], out: &mut [f64]) -> [f64; 3] {
        track_current_thread();
        self.0.com_jacobian(d, q, out)
    }
}

/// Every inequality of the hop, the impulse friction cone included.
fn with_impulse_cone(o: &mut kairos_ocp::settings::OcpSettings) {
    o.constraints.impulse_friction_cone = true;
}

fn settings(n_threads: usize) -> SolverSettings {
    SolverSettings {
        max_iter: 2,
        n_threads,
        ..Default::default()
    }
}

#[test]
fn solve_does_not_allocate_after_first_call() {
    // A hop in place (T 0.4 s, N 8).
    let (mut solver, q, _) = Jump::short(0.0).solver(settings(1), with_impulse_cone);
    let v = vec![0.0; 18];
    solver.solve(&q, &v);
    let n = count_allocations(|| {
        solver.solve(&q, &v);
        solver.solve(&q, &v);
    });
    assert_eq!(n, 0, "solve allocated {n} times");
    assert!(solver.stats().iterations >= 1);
}

/// With a pool worker: its stage evaluations are counted as well.
#[test]
fn solve_on_two_threads_does_not_allocate_after_first_call() {
    TEST_THREAD.with(|t| t.set(true));
    let mut p = Jump::short(0.0).problem();
    with_impulse_cone(&mut p.ocp);
    let mut solver = OcpSolver::new(Tracked(p.robot), p.ocp, settings(2), p.cs, &p.q0).unwrap();
    let (q, v) = (p.q0, vec![0.0; 18]);
    // Warm up until the worker has evaluated stages (and so is tracked).
    for _ in 0..100 {
        solver.solve(&q, &v);
        if WORKER_CALLS.load(Ordering::Relaxed) > 0 {
            break;
        }
    }
    assert!(
        WORKER_CALLS.load(Ordering::Relaxed) > 0,
        "the pool worker never ran"
    );
    let before = WORKER_CALLS.load(Ordering::Relaxed);
    let n = count_tracked(|| {
        solver.solve(&q, &v);
        solver.solve(&q, &v);
    });
    assert_eq!(n, 0, "solve on 2 threads allocated {n} times");
    let worker = WORKER_CALLS.load(Ordering::Relaxed) - before;
    eprintln!("worker robot queries in the counted solves: {worker}");
    assert!(solver.stats().iterations >= 1);
}
