//! Stage-parallel evaluation gives the same iterate for 1, 2 and 3 threads, and the Riccati pass
//! that overlaps it gives the same direction as the serial pass after the evaluation (each grid
//! on the thread that owns it, the recursions handed between the owners).

mod common;

use common::jump::Jump;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::settings::SolverSettings;
use kairos_ocp::solver::OcpSolver;

fn run(threads: usize, sto: bool) -> Vec<Vec<f64>> {
    run_with_owners(threads, sto).0
}

fn run_with_owners(threads: usize, sto: bool) -> (Vec<Vec<f64>>, Vec<usize>) {
    let settings = SolverSettings {
        max_iter: 3,
        n_threads: threads,
        ..Default::default()
    };
    // With the impulse friction cone: its rows are evaluated in parallel too.
    let jump = Jump {
        sto,
        ..Jump::short(0.3)
    };
    let (mut solver, q, _) = jump.solver(settings, |o| {
        o.constraints.impulse_friction_cone = true;
    });
    // The layout planned before any cost is measured (deterministic: the measured costs, and
    // so the later layouts, depend on the machine's load; the iterate does not).
    solver.evaluate().unwrap();
    let owners = solver.grid_owners().to_vec();
    solver.solve(&q, &[0.0; 18]);
    let sol = (0..solver.n_grids())
        .map(|i| {
            let s = solver.solution(i);
            [
                &s.q[..],
                &s.v[..],
                &s.u[..],
                &s.w[..],
                &s.lam[..],
                &s.nu_eq[..],
                &s.slack[..],
                &s.dual[..],
            ]
            .concat()
        })
        .collect();
    (sol, owners)
}

#[test]
fn one_and_two_threads_agree() {
    for sto in [false, true] {
        let a = run(1, sto);
        for threads in [2, 3] {
            let (b, owners) = run_with_owners(threads, sto);
            // every thread owns grids (the layout is in use)
            for k in 0..threads {
                assert!(owners.contains(&k), "thread {k} owns no grid: {owners:?}");
            }
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(&b) {
                // Each grid is evaluated by exactly the same code on its own data: bitwise equal.
                assert_eq!(x, y, "sto {sto}, {threads} threads");
            }
        }
    }
}

/// Every entry of the LQ solution (directions, costates, multipliers, switching times).
fn lq_direction(solver: &OcpSolver<RbdRobot>) -> Vec<f64> {
    let s = solver.lq_solution();
    let n = solver.n_grids();
    let cols = [&s.dx, &s.du, &s.dlmd, &s.dnu];
    let mut out: Vec<f64> = cols
        .iter()
        .flat_map(|c| c[..n].iter().flat_map(|x| x.iter().copied()))
        .collect();
    out.extend_from_slice(&s.dts);
    out.extend_from_slice(&s.ddur);
    out
}

/// Every entry of the expanded Newton direction of every grid.
fn stage_directions(solver: &OcpSolver<RbdRobot>) -> Vec<f64> {
    let mut out = Vec::new();
    for i in 0..solver.n_grids() {
        let d = solver.direction(i);
        for v in [
            &d.dz,
            &d.dlam,
            &d.dlam_true,
            &d.dnu_eq,
            &d.dxi,
            &d.dslack,
            &d.ddual,
        ] {
            out.extend_from_slice(v);
        }
        out.push(d.ddur);
    }
    out
}

#[test]
fn overlapped_riccati_pass_equals_the_serial_pass() {
    for sto in [false, true] {
        for threads in [1, 2, 3] {
            let settings = SolverSettings {
                max_iter: 2,
                n_threads: threads,
                ..Default::default()
            };
            let jump = Jump {
                sto,
                ..Jump::short(0.3)
            };
            let (mut solver, q, _) = jump.solver(settings, |_| {});
            solver.solve(&q, &[0.0; 18]);
            for _ in 0..20 {
                // the backward pass runs on the caller while the grids are evaluated, the
                // forward pass while the grids are expanded
                let (_, ap, ad) = solver.newton_direction().unwrap();
                let overlapped = lq_direction(&solver);
                let expanded = stage_directions(&solver);
                // the serial passes on the same evaluation
                solver.evaluate().unwrap();
                solver.riccati_pass().unwrap();
                let serial = lq_direction(&solver);
                assert!(overlapped.iter().any(|&x| x != 0.0));
                assert_eq!(overlapped, serial, "sto {sto}, {threads} thread(s)");
                let (sp, sd) = solver.expand_pass();
                assert_eq!(
                    expanded,
                    stage_directions(&solver),
                    "sto {sto}, {threads} thread(s)"
                );
                assert_eq!((ap.to_bits(), ad.to_bits()), (sp.to_bits(), sd.to_bits()));
            }
        }
    }
}

/// The 2-thread timeline: every grid evaluated once, its backward step after its evaluation and
/// after the step of the grid behind it, the expansion after the last step, the forward pass
/// inside the expansion; recording it does not change the direction.
#[test]
fn timeline_is_consistent_and_changes_nothing() {
    let settings = SolverSettings {
        max_iter: 2,
        n_threads: 2,
        ..Default::default()
    };
    let jump = Jump {
        sto: true,
        ..Jump::short(0.3)
    };
    let (mut solver, q, _) = jump.solver(settings, |_| {});
    solver.solve(&q, &[0.0; 18]);
    for _ in 0..10 {
        solver.newton_direction().unwrap();
        let plain = lq_direction(&solver);
        solver.set_record_timeline(true);
        solver.newton_direction().unwrap();
        solver.set_record_timeline(false);
        assert_eq!(lq_direction(&solver), plain);
        let tl = solver.timeline();
        let n = solver.n_grids();
        let g = &tl.grids[..n];
        for i in 0..n {
            let (e, b) = (g[i].eval, g[i].backward_step);
            assert!(
                0.0 <= e.0 && e.0 <= e.1 && e.1 <= tl.evaluation_end,
                "grid {i}: {e:?}"
            );
            assert!(
                e.1 <= b.0 && b.0 <= b.1 && b.1 <= tl.forward.0,
                "grid {i}: {b:?}"
            );
            if i + 1 < n {
                assert!(
                    g[i + 1].backward_step.1 <= b.0,
                    "grid {i} before grid {}",
                    i + 1
                );
            }
        }
        // the forward pass runs on the caller inside the expansion dispatch
        let last_step = g.iter().map(|t| t.backward_step.1).fold(0.0, f64::max);
        assert!(last_step <= tl.expand.0, "{last_step} {:?}", tl.expand);
        assert!(tl.expand.0 <= tl.forward.0 && tl.forward.0 <= tl.forward.1);
        assert!(
            tl.forward.1 <= tl.expand.1,
            "{:?} {:?}",
            tl.forward,
            tl.expand
        );
    }
}

static STALL_WORKERS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
thread_local! {
    static IS_TEST_THREAD: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Every robot query of a pool worker takes 100 µs more while `STALL_WORKERS` is set: a
/// worker preempted by a peer process, again and again.
fn stall_workers() {
    if STALL_WORKERS.load(std::sync::atomic::Ordering::Relaxed) && !IS_TEST_THREAD.with(|t| t.get())
    {
        std::thread::sleep(std::time::Duration::from_micros(100));
    }
}

fn nothing() {}

/// A worker that stalls does not hold the iteration up grid by grid: after a short wait the
/// caller evaluates, factors and expands the worker's grids itself; the iterate is the same.
/// (The layout then usually leaves the worker fewer grids — the stalls inflate the costs it
/// measured — but not when the caller took them all: printed, not asserted.)
#[test]
fn a_stalled_workers_grids_are_taken_over() {
    use common::hooked::Hooked;
    IS_TEST_THREAD.with(|t| t.set(true));
    let solve = |threads: usize, hook: fn()| {
        let mut p = Jump::short(0.3).problem();
        p.ocp.constraints.impulse_friction_cone = true;
        let settings = SolverSettings {
            max_iter: 1,
            n_threads: threads,
            ..Default::default()
        };
        let robot = Hooked {
            robot: p.robot,
            hook,
        };
        let mut solver = OcpSolver::new(robot, p.ocp, settings, p.cs, &p.q0).unwrap();
        solver.set_record_timeline(true);
        STALL_WORKERS.store(threads > 1, std::sync::atomic::Ordering::Relaxed);
        // One iteration on the layout planned before any measurement (balanced grid counts).
        solver.solve(&p.q0, &[0.0; 18]);
        let n = solver.n_grids();
        let tl = &solver.timeline().grids[..n];
        let taken = tl.iter().filter(|g| g.owner == 1 && g.on_caller).count();
        let first = tl.iter().filter(|g| g.owner == 1).count();
        // every task taken over in that solve (its one iteration), evaluations among them
        let counted = solver.stats().taken_over;
        // Two more: planned from the measured costs.
        solver.solve(&p.q0, &[0.0; 18]);
        solver.solve(&p.q0, &[0.0; 18]);
        STALL_WORKERS.store(false, std::sync::atomic::Ordering::Relaxed);
        let later = solver.grid_owners().iter().filter(|&&k| k == 1).count();
        let sol: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let s = solver.solution(i);
                [&s.q[..], &s.v[..], &s.u[..], &s.lam[..], &s.slack[..]].concat()
            })
            .collect();
        (sol, taken, first, later, counted)
    };
    let (one, .., none) = solve(1, nothing);
    let (two, taken, first, later, counted) = solve(2, stall_workers);
    assert_eq!(none, 0, "one thread takes nothing over");
    // the stats count them (the last solve's iterations: at least the takeovers seen above
    // need not recur, but a stalled worker is overtaken again)
    assert!(
        counted > 0,
        "SolverStats::taken_over = 0 with a stalled worker"
    );
    eprintln!("stalled worker: owned {first} grids, the caller took {taken}; later owned {later}");
    assert!(first > 0);
    assert!(
        taken > 0,
        "the caller took none of the stalled worker's {first} grids"
    );
    assert_eq!(one, two, "the same iterate");
}
