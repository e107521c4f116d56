//! Dense KKT oracle: the LQ problem of [`crate::lq`] assembled as one saddle-point system over all
//! grids, multipliers and optimized switching times, solved with faer's partial-pivoting LU.
//! For tests and diagnostics only (allocates, O(N³)).
//!
//! Unknowns `[z; y]`, `z = (x_0, u_0, …, x_{N−1}, t_opt…)`, `y = (λ_0, ν_0, …, λ_{N−1})`;
//! the system is `[[H, Cᵀ], [C, 0]]·[z; y] = −[g; c]` for the Lagrangian
//! `½zᵀHz + gᵀz + yᵀ(Cz + c)` with the sign conventions of [`crate::lq`].

#![allow(clippy::needless_range_loop)] // index arithmetic over blocks reads clearer

use crate::lq::{GridKind, LqProblem, LqSolution};
use faer::Mat;
use faer::linalg::solvers::Solve;

/// Dense KKT system of one LQ problem.
pub struct DenseKkt {
    /// The KKT matrix.
    pub kkt: Mat<f64>,
    /// Right-hand side.
    pub rhs: Mat<f64>,
    xoff: Vec<usize>,
    uoff: Vec<usize>,
    loff: Vec<usize>,
    noff: Vec<usize>,
    toff: Vec<Option<usize>>,
}

/// Time coefficients of a phase duration: `dD_k = Σ coef·t[idx]`.
fn dmap(lq: &LqProblem, toff: &[Option<usize>], k: usize) -> Vec<(usize, f64)> {
    let ne = lq.num_events();
    let mut d = Vec::new();
    if k >= 1
        && let Some(j) = toff[k - 1]
    {
        d.push((j, -1.0));
    }
    if k < ne
        && let Some(j) = toff[k]
    {
        d.push((j, 1.0));
    }
    d
}

impl DenseKkt {
    /// Assemble; `sto_reg` is added to the curvature of each optimized switching time.
    pub fn assemble(lq: &LqProblem, sto_reg: f64) -> Self {
        let n = lq.num_grids();
        let ne = lq.num_events();
        let nx = lq.dims.nx;
        let mut off = 0;
        let (mut xoff, mut uoff) = (vec![0; n], vec![0; n]);
        for i in 0..n {
            xoff[i] = off;
            off += nx;
            uoff[i] = off;
            off += lq.grids[i].nu();
        }
        let mut toff = vec![None; ne];
        for (e, t) in toff.iter_mut().enumerate() {
            if lq.events[e].optimized {
                *t = Some(off);
                off += 1;
            }
        }
        let nz = off;
        let (mut loff, mut noff) = (vec![0; n], vec![0; n]);
        for i in 0..n {
            loff[i] = off;
            off += nx;
            noff[i] = off;
            off += lq.grids[i].nc;
        }
        let dim = off;
        let mut kkt = Mat::<f64>::zeros(dim, dim);
        let mut rhs = Mat::<f64>::zeros(dim, 1);
        // symmetric add helpers
        let addh = |k: &mut Mat<f64>, r: usize, c: usize, v: f64| {
            k[(r, c)] += v;
        };
        // primal Hessian and gradient (g goes to rhs with a minus sign)
        for i in 0..n {
            let g = &lq.grids[i];
            let nu = g.nu();
            let (xo, uo) = (xoff[i], uoff[i]);
            for c in 0..nx {
                for r in 0..nx {
                    addh(&mut kkt, xo + r, xo + c, g.qxx[(r, c)]);
                }
                rhs[(xo + c, 0)] -= g.lx[c];
            }
            if g.kind == GridKind::Terminal {
                continue;
            }
            for c in 0..nu {
                for r in 0..nx {
                    addh(&mut kkt, xo + r, uo + c, g.qxu[(r, c)]);
                    addh(&mut kkt, uo + c, xo + r, g.qxu[(r, c)]);
                }
                for r in 0..nu {
                    addh(&mut kkt, uo + r, uo + c, g.quu[(r, c)]);
                }
                rhs[(uo + c, 0)] -= g.lu[c];
            }
            if lq.phase_sto(g.phase) {
                let d = dmap(lq, &toff, g.phase);
                for &(ja, ca) in &d {
                    for &(jb, cb) in &d {
                        addh(&mut kkt, ja, jb, ca * cb * g.sto.qtt);
                    }
                    for r in 0..nx {
                        addh(&mut kkt, xo + r, ja, ca * g.sto.hx[r]);
                        addh(&mut kkt, ja, xo + r, ca * g.sto.hx[r]);
                    }
                    for r in 0..nu {
                        addh(&mut kkt, uo + r, ja, ca * g.sto.hu[r]);
                        addh(&mut kkt, ja, uo + r, ca * g.sto.hu[r]);
                    }
                    rhs[(ja, 0)] -= ca * g.sto.h;
                }
            }
        }
        for k in 0..=ne {
            if !lq.phase_sto(k) {
                continue;
            }
            let d = dmap(lq, &toff, k);
            for &(ja, ca) in &d {
                for &(jb, cb) in &d {
                    addh(&mut kkt, ja, jb, ca * cb * lq.phases[k].qtt);
                }
                rhs[(ja, 0)] -= ca * lq.phases[k].h;
            }
        }
        for e in 0..ne {
            if let Some(j) = toff[e] {
                addh(&mut kkt, j, j, lq.events[e].qtt + sto_reg);
                rhs[(j, 0)] -= lq.events[e].h;
            }
        }
        // constraints: C (row block at multiplier offset) and Cᵀ
        let addc = |k: &mut Mat<f64>, row: usize, col: usize, v: f64| {
            k[(row, col)] += v;
            k[(col, row)] += v;
        };
        // initial state: λ_0ᵀ(dx0 − x_0)
        for r in 0..nx {
            addc(&mut kkt, loff[0] + r, xoff[0] + r, -1.0);
            rhs[(loff[0] + r, 0)] -= lq.dx0[r];
        }
        for i in 0..n - 1 {
            let g = &lq.grids[i];
            let nu = g.nu();
            let lo = loff[i + 1];
            let d = if lq.phase_sto(g.phase) {
                dmap(lq, &toff, g.phase)
            } else {
                Vec::new()
            };
            for r in 0..nx {
                for c in 0..nx {
                    addc(&mut kkt, lo + r, xoff[i] + c, g.a[(r, c)]);
                }
                for c in 0..nu {
                    addc(&mut kkt, lo + r, uoff[i] + c, g.b[(r, c)]);
                }
                addc(&mut kkt, lo + r, xoff[i + 1] + r, -1.0);
                for &(j, cj) in &d {
                    addc(&mut kkt, lo + r, j, cj * g.sto.ft[r]);
                }
                rhs[(lo + r, 0)] -= g.defect[r];
            }
            let no = noff[i];
            for r in 0..g.nc {
                for c in 0..nx {
                    addc(&mut kkt, no + r, xoff[i] + c, g.sc.phix[(r, c)]);
                }
                for c in 0..nu {
                    addc(&mut kkt, no + r, uoff[i] + c, g.sc.phiu[(r, c)]);
                }
                for &(j, cj) in &d {
                    addc(&mut kkt, no + r, j, cj * g.sc.phit[r]);
                }
                rhs[(no + r, 0)] -= g.sc.res[r];
            }
        }
        let _ = nz;
        Self {
            kkt,
            rhs,
            xoff,
            uoff,
            loff,
            noff,
            toff,
        }
    }

    /// Solve the assembled system and scatter into `sol`. Returns the relative residual
    /// `‖K·w − rhs‖ / ‖rhs‖` of the LU solve.
    pub fn solve(&self, lq: &LqProblem, sol: &mut LqSolution) -> f64 {
        let lu = self.kkt.partial_piv_lu();
        let w = lu.solve(&self.rhs);
        let res = &self.kkt * &w - &self.rhs;
        let rel = res.norm_l2() / self.rhs.norm_l2().max(1e-300);
        let n = lq.num_grids();
        let nx = lq.dims.nx;
        for i in 0..n {
            let g = &lq.grids[i];
            for r in 0..nx {
                sol.dx[i][r] = w[(self.xoff[i] + r, 0)];
                sol.dlmd[i][r] = w[(self.loff[i] + r, 0)];
            }
            sol.du[i].fill(0.0);
            for r in 0..g.nu() {
                sol.du[i][r] = w[(self.uoff[i] + r, 0)];
            }
            sol.dnu[i].fill(0.0);
            for r in 0..g.nc {
                sol.dnu[i][r] = w[(self.noff[i] + r, 0)];
            }
        }
        let ne = lq.num_events();
        for e in 0..ne {
            sol.dts[e] = self.toff[e].map_or(0.0, |j| w[(j, 0)]);
        }
        for k in 0..=ne {
            let end = if k < ne { sol.dts[k] } else { 0.0 };
            let start = if k > 0 { sol.dts[k - 1] } else { 0.0 };
            sol.ddur[k] = end - start;
        }
        rel
    }
}

/// Assemble and solve in one call; returns the LU's relative residual.
pub fn solve_dense(lq: &LqProblem, sto_reg: f64, sol: &mut LqSolution) -> f64 {
    DenseKkt::assemble(lq, sto_reg).solve(lq, sol)
}
