//! Dense oracle: the Newton step of the full problem (condensed stages +
//! Riccati + expansion) against a dense solve of the *uncondensed* KKT system
//! (every stage variable, equality multiplier, slack, dual and costate),
//! assembled with faer from the per-grid linearizations. Returns the worst
//! deviation and where it sits (grid, block, row), plus backward errors, so
//! callers choose the tolerance; `kkt.rs` wraps it with the default assertion.
#![allow(dead_code, clippy::needless_range_loop)]

use super::Lcg;
use faer::Mat;
use faer::linalg::solvers::Solve;
use kairos_ocp::rbd_robot::RbdRobot;
use kairos_ocp::solver::OcpSolver;

struct Blocks {
    z: usize,
    nu_eq: usize,
    xi: usize,
    s: usize,
    dual: usize,
    lam: usize,
}

/// Moves the iterate of `solver` off the standing point (every term active).
pub fn perturb(solver: &mut OcpSolver<RbdRobot>, seed: u64) {
    let n = solver.n_grids();
    let nv = solver.model.nv;
    // Move the iterate away from the standing point so that every term is active.
    let mut rng = Lcg(seed);
    for i in 0..n {
        let s = solver.solution_mut(i);
        let mut dq = vec![0.0; nv];
        for x in dq.iter_mut() {
            *x = 0.05 * rng.uniform();
        }
        let q0 = s.q.clone();
        let _ = q0;
        for x in s.v.iter_mut() {
            *x += 0.1 * rng.uniform();
        }
        for x in s.u.iter_mut() {
            *x += 1.0 * rng.uniform();
        }
        for x in s.w.iter_mut() {
            *x += 0.5 * rng.uniform();
        }
        for x in s.lam.iter_mut() {
            *x = 0.3 * rng.uniform();
        }
        for x in s.nu_eq.iter_mut() {
            *x = 0.3 * rng.uniform();
        }
        for x in s.xi.iter_mut() {
            *x = 0.3 * rng.uniform();
        }
        for (sl, du) in s.slack.iter_mut().zip(s.dual.iter_mut()) {
            *sl = 0.5 + 0.4 * rng.uniform();
            *du = 0.5 + 0.4 * rng.uniform();
        }
    }
    for i in 0..n {
        let mut q = solver.solution(i).q.clone();
        let mut dq = vec![0.0; nv];
        for x in dq.iter_mut() {
            *x = 0.03 * rng.uniform();
        }
        use kairos_ocp::robot::RobotModel;
        let q0 = q.clone();
        solver.model.robot.integrate(&q0, &dq, &mut q);
        solver.solution_mut(i).q.copy_from_slice(&q);
    }
}

/// Worst deviation of the Riccati Newton step from the dense solve.
#[derive(Debug)]
pub struct Report {
    /// max |riccati − dense| over every block and the switching times.
    pub worst: f64,
    /// max(1, max |dense|).
    pub scale: f64,
    /// Where `worst` sits.
    pub at: String,
    /// (riccati, dense) step of each switching time.
    pub dts: Vec<(f64, f64)>,
    /// Dimension of the dense system.
    pub dim: usize,
    /// ‖K x − b‖∞ / (‖K‖∞ ‖x‖∞ + ‖b‖∞) of the dense solution and of the Riccati step.
    pub res_dense: f64,
    pub res_riccati: f64,
}

/// Newton direction at the current iterate vs the dense uncondensed KKT solve.
pub fn dense_report(solver: &mut OcpSolver<RbdRobot>) -> Report {
    let n = solver.n_grids();
    let nv = solver.model.nv;
    let nx = 2 * nv;
    let (_kkt, _, _) = solver.newton_direction().expect("newton direction");

    // Assemble the uncondensed KKT system.
    let mut blocks = Vec::new();
    let mut off = 0;
    for i in 0..n {
        let l = solver.stage_data(i).layout;
        let ng = l.n_ineq;
        let b = Blocks {
            z: off,
            nu_eq: off + l.nz,
            xi: off + l.nz + l.nw,
            s: off + l.nz + l.nw + l.ns,
            dual: off + l.nz + l.nw + l.ns + ng,
            lam: off + l.nz + l.nw + l.ns + 2 * ng,
        };
        off = b.lam + nx;
        blocks.push(b);
    }
    // Switching-time directions, one per event, after the grid blocks.
    let lq = solver.lq();
    let ne = if solver.sto_enabled() {
        lq.num_events()
    } else {
        0
    };
    let t_off = off;
    let dim = off + ne;
    let mut k = Mat::<f64>::zeros(dim, dim);
    let mut rhs = Mat::<f64>::zeros(dim, 1);
    let dx0 = solver.lq().dx0.clone();
    for i in 0..n {
        let d = solver.stage_data(i);
        let l = d.layout;
        let b = &blocks[i];
        let s = solver.solution(i);
        let jac = |r: usize, c: usize| d.jac.at(r, c);
        // stationarity in z
        for r in 0..l.nz {
            for c in 0..l.nz {
                k[(b.z + r, b.z + c)] = d.h_gn.at(r, c);
            }
            rhs[(b.z + r, 0)] = -d.g_kkt[r];
            for e in 0..l.nw {
                k[(b.z + r, b.nu_eq + e)] = jac(e, r);
            }
            for e in 0..l.ns {
                k[(b.z + r, b.xi + e)] = jac(l.row_p() + e, r);
            }
            for e in 0..l.n_ineq {
                k[(b.z + r, b.dual + e)] = jac(l.row_ineq() + e, r);
            }
            if l.has_dyn {
                for e in 0..nx {
                    k[(b.z + r, blocks[i + 1].lam + e)] = d.afull.at(e, r);
                }
            }
        }
        for e in 0..nx {
            k[(b.z + e, b.lam + e)] -= 1.0;
        }
        // E, P rows
        for e in 0..l.nw {
            for c in 0..l.nz {
                k[(b.nu_eq + e, b.z + c)] = jac(e, c);
            }
            rhs[(b.nu_eq + e, 0)] = -d.r[e];
        }
        for e in 0..l.ns {
            for c in 0..l.nz {
                k[(b.xi + e, b.z + c)] = jac(l.row_p() + e, c);
            }
            rhs[(b.xi + e, 0)] = -d.r[l.row_p() + e];
        }
        // slacks: J dz + ds = −(g + s); complementarity: z ds + s dz = −(s z − μ)
        for e in 0..l.n_ineq {
            for c in 0..l.nz {
                k[(b.s + e, b.z + c)] = jac(l.row_ineq() + e, c);
            }
            k[(b.s + e, b.s + e)] = 1.0;
            rhs[(b.s + e, 0)] = -d.ineq_res[e];
            k[(b.dual + e, b.s + e)] = s.dual[e];
            k[(b.dual + e, b.dual + e)] = s.slack[e];
            rhs[(b.dual + e, 0)] = -d.cmpl[e];
        }
        // costate rows: the equation defining dx_i
        if i == 0 {
            for e in 0..nx {
                k[(b.lam + e, b.z + e)] = 1.0;
                rhs[(b.lam + e, 0)] = dx0[e];
            }
        }
        if d.has_cross {
            // Exact Hessian: curvature between q_i and q_{i+1} of the state equation.
            let bn = &blocks[i + 1];
            for r in 0..nv {
                for c in 0..nv {
                    k[(b.z + r, bn.z + c)] += d.cross.at(r, c);
                    k[(bn.z + c, b.z + r)] += d.cross.at(r, c);
                }
            }
        }
        if l.has_dyn {
            let bn = &blocks[i + 1];
            for e in 0..nx {
                for c in 0..l.nz {
                    k[(bn.lam + e, b.z + c)] = d.afull.at(e, c);
                }
                k[(bn.lam + e, bn.z + e)] = -1.0;
                rhs[(bn.lam + e, 0)] = -d.defect[e];
            }
        }
    }
    if ne > 0 {
        // dD_k = dt_k − dt_{k−1} (horizon ends fixed): ∂dD_k/∂dt_e = [k == e] − [k == e+1].
        let dd_dt = |kph: usize, e: usize| -> f64 {
            (kph == e) as i32 as f64 - (kph == e + 1) as i32 as f64
        };
        for i in 0..n {
            let d = solver.stage_data(i);
            if !d.has_sto {
                continue;
            }
            let l = d.layout;
            let b = &blocks[i];
            let g = &lq.grids[i];
            for e in 0..ne {
                let c = dd_dt(g.phase, e);
                if c == 0.0 {
                    continue;
                }
                let te = t_off + e;
                // z-stationarity ∂²L/∂z∂D and its transpose in the time row.
                for r in 0..l.nz {
                    k[(b.z + r, te)] += c * d.gdt[r];
                    k[(te, b.z + r)] += c * d.gdt[r];
                }
                // State equation into grid i+1 and the switching constraint move with dD.
                let bn = &blocks[i + 1];
                for r in 0..nx {
                    k[(bn.lam + r, te)] += c * g.sto.ft[r];
                    k[(te, bn.lam + r)] += c * g.sto.ft[r];
                }
                for r in 0..l.ns {
                    k[(b.xi + r, te)] += c * g.sc.phit[r];
                    k[(te, b.xi + r)] += c * g.sc.phit[r];
                }
                rhs[(te, 0)] -= c * d.sto_h;
                for e2 in 0..ne {
                    let c2 = dd_dt(g.phase, e2);
                    k[(te, t_off + e2)] += c * c2 * g.sto.qtt;
                }
            }
        }
        for e in 0..ne {
            let te = t_off + e;
            if !lq.events[e].optimized {
                k[(te, te)] = 1.0;
                for c in 0..dim {
                    if c != te {
                        k[(te, c)] = 0.0;
                    }
                }
                rhs[(te, 0)] = 0.0;
                continue;
            }
            k[(te, te)] += lq.events[e].qtt;
            rhs[(te, 0)] -= lq.events[e].h;
            for kph in 0..=lq.num_events() {
                let c = dd_dt(kph, e);
                if c == 0.0 || !lq.phase_sto(kph) {
                    continue;
                }
                rhs[(te, 0)] -= c * lq.phases[kph].h;
                for e2 in 0..ne {
                    k[(te, t_off + e2)] += c * dd_dt(kph, e2) * lq.phases[kph].qtt;
                }
            }
        }
    }
    let sol = k.partial_piv_lu().solve(&rhs);
    // Compare.
    let mut worst: f64 = 0.0;
    let mut scale: f64 = 1.0;
    let mut where_ = String::new();
    for i in 0..n {
        let l = solver.stage_data(i).layout;
        let b = &blocks[i];
        let dir = solver.direction(i);
        let mut cmp = |a: f64, x: f64, what: &str, r: usize| {
            if (a - x).abs() > worst {
                where_ = format!("grid {i} {what}[{r}]: {a:e} vs {x:e}");
            }
            worst = worst.max((a - x).abs());
            scale = scale.max(x.abs());
        };
        for r in 0..l.nz {
            cmp(dir.dz[r], sol[(b.z + r, 0)], "dz", r);
        }
        for e in 0..l.nw {
            cmp(dir.dnu_eq[e], sol[(b.nu_eq + e, 0)], "dnu", e);
        }
        for e in 0..l.ns {
            cmp(dir.dxi[e], sol[(b.xi + e, 0)], "dxi", e);
        }
        for e in 0..l.n_ineq {
            cmp(dir.dslack[e], sol[(b.s + e, 0)], "dslack", e);
            cmp(dir.ddual[e], sol[(b.dual + e, 0)], "ddual", e);
        }
        for e in 0..nx {
            cmp(dir.dlam[e], sol[(b.lam + e, 0)], "dlam", e);
        }
    }
    // The Riccati step in the dense layout, to tell an inaccurate oracle from a wrong step.
    let mut xr = Mat::<f64>::zeros(dim, 1);
    for i in 0..n {
        let l = solver.stage_data(i).layout;
        let b = &blocks[i];
        let dir = solver.direction(i);
        for r in 0..l.nz {
            xr[(b.z + r, 0)] = dir.dz[r];
        }
        for e in 0..l.nw {
            xr[(b.nu_eq + e, 0)] = dir.dnu_eq[e];
        }
        for e in 0..l.ns {
            xr[(b.xi + e, 0)] = dir.dxi[e];
        }
        for e in 0..l.n_ineq {
            xr[(b.s + e, 0)] = dir.dslack[e];
            xr[(b.dual + e, 0)] = dir.ddual[e];
        }
        for e in 0..nx {
            xr[(b.lam + e, 0)] = dir.dlam[e];
        }
    }
    for e in 0..ne {
        xr[(t_off + e, 0)] = solver.lq_solution().dts[e];
    }
    let knorm = (0..dim)
        .map(|r| (0..dim).map(|c| k[(r, c)].abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let inf = |m: &Mat<f64>| (0..dim).map(|r| m[(r, 0)].abs()).fold(0.0, f64::max);
    let rel_res = |x: &Mat<f64>| {
        let r = &k * x - &rhs;
        inf(&r) / (knorm * inf(x) + inf(&rhs))
    };
    let (res_dense, res_riccati) = (rel_res(&sol), rel_res(&xr));
    let mut dts = Vec::new();
    for e in 0..ne {
        let (a, x) = (solver.lq_solution().dts[e], sol[(t_off + e, 0)]);
        if (a - x).abs() > worst {
            where_ = format!("switching time {e}: {a:e} vs {x:e}");
        }
        worst = worst.max((a - x).abs());
        scale = scale.max(x.abs());
        dts.push((a, x));
    }
    Report {
        worst,
        scale,
        at: where_,
        dts,
        dim,
        res_dense,
        res_riccati,
    }
}
