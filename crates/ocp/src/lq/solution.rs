//! The Newton direction of an [`LqProblem`] and its KKT residual.

use super::{GridKind, LqDims, LqProblem};
use faer::{Col, ColRef};

/// Solution of the LQ subproblem (the Newton direction). Allocated once from [`LqDims`].
#[derive(Clone, Debug)]
pub struct LqSolution {
    /// State directions per grid.
    pub dx: Vec<Col<f64>>,
    /// Control directions per grid (`nu` long; only the active part is meaningful).
    pub du: Vec<Col<f64>>,
    /// Costate steps `dλ_i` (multiplier of the equation defining `dx_i`).
    pub dlmd: Vec<Col<f64>>,
    /// Switching-constraint multiplier steps per grid (`nc_max` long; first `nc` active).
    pub dnu: Vec<Col<f64>>,
    /// Switching-time steps per event (0 for fixed events).
    pub dts: Vec<f64>,
    /// Phase-duration steps `dD_k = dt_k − dt_{k−1}`.
    pub ddur: Vec<f64>,
}

impl LqSolution {
    /// Zero solution for the capacities in `dims`.
    pub fn new(d: &LqDims) -> Self {
        Self {
            dx: (0..d.max_grids).map(|_| Col::zeros(d.nx)).collect(),
            du: (0..d.max_grids).map(|_| Col::zeros(d.nu)).collect(),
            dlmd: (0..d.max_grids).map(|_| Col::zeros(d.nx)).collect(),
            dnu: (0..d.max_grids).map(|_| Col::zeros(d.nc_max)).collect(),
            dts: vec![0.0; d.max_events],
            ddur: vec![0.0; d.max_events + 1],
        }
    }
}

/// Largest absolute entries of the LQ KKT residual, by block.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LqResidual {
    /// Stationarity in x.
    pub lx: f64,
    /// Stationarity in u.
    pub lu: f64,
    /// Stationarity in the switching times of optimized events.
    pub lt: f64,
    /// State-equation (and initial-state) residual.
    pub dyn_: f64,
    /// Switching-constraint residual.
    pub sc: f64,
}

impl LqResidual {
    /// Largest of all blocks.
    pub fn max(&self) -> f64 {
        self.lx
            .max(self.lu)
            .max(self.lt)
            .max(self.dyn_)
            .max(self.sc)
    }
}

fn dot(a: ColRef<'_, f64>, b: ColRef<'_, f64>) -> f64 {
    (0..a.nrows()).map(|i| a[i] * b[i]).sum()
}

impl LqProblem {
    /// Evaluate the KKT residual of the LQ subproblem at `sol`, block by block, directly from the
    /// per-grid equations (independent of any solver). Allocates (diagnostic use only).
    pub fn kkt_residual(&self, sol: &LqSolution) -> LqResidual {
        let n = self.num_grids();
        let ne = self.num_events();
        let mut r = LqResidual::default();
        // ∂L/∂D_k accumulated per phase; mapped to events at the end.
        let mut ld = vec![0.0; ne + 1];
        let amax = |c: &Col<f64>| c.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        // initial state
        r.dyn_ = amax(&(&self.dx0 - &sol.dx[0]));
        for i in 0..n {
            let g = &self.grids[i];
            let x = &sol.dx[i];
            let k = g.phase;
            let d = sol.ddur[k];
            let mut gx = &g.qxx * x + &g.lx - &sol.dlmd[i];
            if g.kind == GridKind::Terminal {
                r.lx = r.lx.max(amax(&gx));
                continue;
            }
            let nu = g.nu();
            let u = sol.du[i].as_ref().subrows(0, nu);
            let lnext = &sol.dlmd[i + 1];
            gx += g.qxu_act() * u + g.a.transpose() * lnext + d * &g.sto.hx;
            let mut gu = g.qxu_act().transpose() * x
                + g.quu_act() * u
                + g.lu_act()
                + g.b_act().transpose() * lnext
                + d * g.sto.hu.as_ref().subrows(0, nu);
            let xn = &g.a * x + g.b_act() * u + &g.defect + d * &g.sto.ft;
            r.dyn_ = r.dyn_.max(amax(&(&xn - &sol.dx[i + 1])));
            let mut lt = g.sto.qtt * d
                + g.sto.h
                + dot(g.sto.hx.as_ref(), x.as_ref())
                + dot(g.sto.hu.as_ref().subrows(0, nu), u)
                + dot(g.sto.ft.as_ref(), lnext.as_ref());
            if g.nc > 0 {
                let nu_i = sol.dnu[i].as_ref().subrows(0, g.nc);
                gx += g.phix_act().transpose() * nu_i;
                gu += g.phiu_act().transpose() * nu_i;
                lt += dot(g.phit_act(), nu_i);
                let c = g.phix_act() * x + g.phiu_act() * u + d * g.phit_act() + g.sc_res_act();
                r.sc = r.sc.max(amax(&c));
            }
            r.lx = r.lx.max(amax(&gx));
            if nu > 0 {
                r.lu = r.lu.max(amax(&gu));
            }
            ld[k] += lt;
        }
        for (k, l) in ld.iter_mut().enumerate() {
            *l += self.phases[k].qtt * sol.ddur[k] + self.phases[k].h;
        }
        for e in 0..ne {
            let ev = &self.events[e];
            if ev.optimized {
                // dD_e/dt_e = +1, dD_{e+1}/dt_e = −1
                let lt = ld[e] - ld[e + 1] + ev.qtt * sol.dts[e] + ev.h;
                r.lt = r.lt.max(lt.abs());
            }
        }
        r
    }
}
