//! Per-grid condensed LQ data: the Newton-step subproblem handed from stage evaluation to the
//! Riccati recursion (and to the dense oracle).
//!
//! # The subproblem
//!
//! Grids `i = 0 … N−1` (the last one terminal) carry the tangent state direction `dx_i ∈ R^nx`
//! (`nx = 2·nv`), and intermediate/lift grids the control direction `du_i ∈ R^nu`. The horizon
//! is split by `ne` events into `ne + 1` phases; event `e` ends phase `e` and starts phase `e+1`.
//! Each event has a switching-time direction `dt_e` (zero when the event is fixed). The duration
//! direction of phase `k` is `dD_k = dt_k − dt_{k−1}` (with `dt_{−1} = dt_{ne} = 0`: the horizon
//! start and end are fixed).
//!
//! Minimize over all directions
//! ```text
//!   Σ_i [ ½ dxᵀQxx dx + dxᵀQxu du + ½ duᵀQuu du + lxᵀdx + luᵀdu
//!         + dD·(hxᵀdx + huᵀdu) + ½ Qtt dD² + h dD ]            (dD = dD of grid i's phase)
//!   + Σ_k [ ½ qtt_k dD_k² + h_k dD_k ]                           (PhaseLq: e.g. dwell-time barrier)
//!   + Σ_e [ ½ qtt_e dt_e² + h_e dt_e ]                           (EventLq: STO cost, regularization)
//! subject to
//!   dx_0 = dx0
//!   dx_{i+1} = A dx_i + B du_i + defect + ft·dD                 (every non-terminal grid)
//!   Phix dx_i + Phiu du_i + Phit·dD + res = 0                    (grids with a switching constraint)
//! ```
//!
//! # Conventions
//! - All gradients (`lx`, `lu`, `h`, …) are gradients of the *Lagrangian* at the current iterate
//!   (they include the current multipliers' contributions). The multipliers returned by the solve
//!   are then the multiplier *steps*.
//! - Lagrangian sign: `+ λ_{i+1}ᵀ(A dx_i + B du_i + defect + ft dD − dx_{i+1})`,
//!   `+ λ_0ᵀ(dx0 − dx_0)`, `+ νᵀ(Phix dx + Phiu du + Phit dD + res)`. Hence `λ_i = ∂V_i/∂dx_i`.
//! - STO terms are derivatives with respect to the **phase duration** `D_k`, i.e. derivatives in
//!   `dt` already scaled by `1/N_k` (and `Qtt` by `1/N_k²`), `N_k` = [`LqGrid::grids_in_phase`].
//! - An impulse grid (dt = 0) belongs to the phase *before* its event (it sits at the end of that
//!   phase); its STO terms and `nu` are zero. A lift grid is the last intermediate grid of a phase
//!   that ends with a lift-off; its LQ structure is that of an intermediate grid. The phase index
//!   increases by one exactly after each impulse and lift grid. `grids_in_phase` counts the
//!   intermediate and lift grids of the phase (not the impulse or terminal grid).
//! - The terminal grid has only `Qxx`, `lx` (no STO terms: it has no duration).
//!
//! # Allocation
//! [`LqProblem::new`] allocates everything for the capacities given; refilling and
//! [`LqProblem::set_structure`] within those capacities allocate nothing.

use faer::{Col, ColMut, ColRef, Mat, MatMut, MatRef};
use thiserror::Error;

mod solution;
pub use solution::{LqResidual, LqSolution};

/// What a grid is; decides its dynamics in the stage and its LQ shape here.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridKind {
    /// Ordinary stage with duration dt > 0 and a control.
    Intermediate,
    /// Intermediate grid just before a lift-off event: the next grid starts a new phase.
    Lift,
    /// Impulse grid at a touch-down (dt = 0, state jump, no control); the next grid starts a new phase.
    Impulse,
    /// Last grid: terminal cost only.
    Terminal,
}

impl GridKind {
    /// Whether this kind carries a control (`nu > 0`).
    pub fn has_control(self) -> bool {
        matches!(self, GridKind::Intermediate | GridKind::Lift)
    }
    /// Whether the grid after this one starts a new phase.
    pub fn ends_phase(self) -> bool {
        matches!(self, GridKind::Lift | GridKind::Impulse)
    }
}

/// Problem dimensions and capacities.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LqDims {
    /// Tangent state dimension (`2·nv`).
    pub nx: usize,
    /// Control dimension on intermediate/lift grids.
    pub nu: usize,
    /// Capacity of switching-constraint rows per grid (≤ nu).
    pub nc_max: usize,
    /// Capacity of grids (including the terminal grid).
    pub max_grids: usize,
    /// Capacity of events (phases = events + 1).
    pub max_events: usize,
}

/// Errors in the structure or dimensions of an LQ problem; each names the bad element.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LqError {
    /// A capacity was exceeded.
    #[error("{what} = {value} exceeds capacity {cap}")]
    Capacity {
        /// Which quantity.
        what: &'static str,
        /// Requested value.
        value: usize,
        /// Capacity.
        cap: usize,
    },
    /// Bad dimensions at setup.
    #[error("bad dimensions: {0}")]
    Dims(&'static str),
    /// The grid sequence is inconsistent.
    #[error("grid {grid}: {reason}")]
    Structure {
        /// Offending grid index.
        grid: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// The number of events does not match the phases of the grids.
    #[error("grids span {phases} phases but {events} events are set")]
    EventCount {
        /// Phases found on the grids.
        phases: usize,
        /// Events set.
        events: usize,
    },
}

/// Switching-constraint rows on one grid (the pure-state touch-down constraint moved by
/// constraint transformation onto this grid): `Phix dx + Phiu du + Phit dD + res = 0`.
/// Storage has `nc_max` rows; the first [`LqGrid::nc`] are active.
#[derive(Clone, Debug)]
pub struct SwitchingConstraintLq {
    /// ∂/∂x, `nc_max × nx`.
    pub phix: Mat<f64>,
    /// ∂/∂u, `nc_max × nu`.
    pub phiu: Mat<f64>,
    /// ∂/∂D (phase duration, scaled by 1/N_k), `nc_max`.
    pub phit: Col<f64>,
    /// Residual, `nc_max`.
    pub res: Col<f64>,
}

/// STO terms of a grid: Hamiltonian value and derivatives with respect to its phase duration.
#[derive(Clone, Debug)]
pub struct StoLq {
    /// `h`: ∂(Lagrangian)/∂D of this grid (1/N_k-scaled Hamiltonian).
    pub h: f64,
    /// `hx`: ∂²L/∂D∂x, `nx`.
    pub hx: Col<f64>,
    /// `hu`: ∂²L/∂D∂u, `nu`.
    pub hu: Col<f64>,
    /// `ft`: ∂(state equation)/∂D, `nx`.
    pub ft: Col<f64>,
    /// `Qtt`: ∂²L/∂D² (1/N_k²-scaled).
    pub qtt: f64,
}

/// LQ data of one grid. Matrices are allocated at full size (`nu` columns even on impulse and
/// terminal grids, which simply ignore them).
#[derive(Clone, Debug)]
pub struct LqGrid {
    /// Kind of the grid.
    pub kind: GridKind,
    /// Phase index (0-based; +1 after each impulse and lift grid).
    pub phase: usize,
    /// `N_k`: intermediate+lift grids of this grid's phase (informational; terms come pre-scaled).
    pub grids_in_phase: usize,
    /// Active switching-constraint rows on this grid (0: none).
    pub nc: usize,
    /// Hessian block `nx × nx`.
    pub qxx: Mat<f64>,
    /// Hessian block `nx × nu`.
    pub qxu: Mat<f64>,
    /// Hessian block `nu × nu` (symmetric; full storage).
    pub quu: Mat<f64>,
    /// Gradient in x.
    pub lx: Col<f64>,
    /// Gradient in u.
    pub lu: Col<f64>,
    /// State-equation Jacobian in x (tangent coordinates): `nx × nx`.
    pub a: Mat<f64>,
    /// State-equation Jacobian in u: `nx × nu`.
    pub b: Mat<f64>,
    /// State-equation defect (`dx_{i+1} = A dx + B du + defect`).
    pub defect: Col<f64>,
    /// STO terms (ignored when the grid's phase has a fixed duration).
    pub sto: StoLq,
    /// Switching-constraint rows.
    pub sc: SwitchingConstraintLq,
}

impl LqGrid {
    /// Zero-filled grid for the given dims.
    pub fn new(d: &LqDims) -> Self {
        let (nx, nu, nc) = (d.nx, d.nu, d.nc_max);
        Self {
            kind: GridKind::Intermediate,
            phase: 0,
            grids_in_phase: 1,
            nc: 0,
            qxx: Mat::zeros(nx, nx),
            qxu: Mat::zeros(nx, nu),
            quu: Mat::zeros(nu, nu),
            lx: Col::zeros(nx),
            lu: Col::zeros(nu),
            a: Mat::zeros(nx, nx),
            b: Mat::zeros(nx, nu),
            defect: Col::zeros(nx),
            sto: StoLq {
                h: 0.0,
                hx: Col::zeros(nx),
                hu: Col::zeros(nu),
                ft: Col::zeros(nx),
                qtt: 0.0,
            },
            sc: SwitchingConstraintLq {
                phix: Mat::zeros(nc, nx),
                phiu: Mat::zeros(nc, nu),
                phit: Col::zeros(nc),
                res: Col::zeros(nc),
            },
        }
    }

    /// Active control dimension of this grid (0 on impulse and terminal grids).
    pub fn nu(&self) -> usize {
        if self.kind.has_control() {
            self.quu.nrows()
        } else {
            0
        }
    }

    /// Active `Qxu` view (`nx × nu()`).
    pub fn qxu_act(&self) -> MatRef<'_, f64> {
        self.qxu.as_ref().subcols(0, self.nu())
    }
    /// Active `Quu` view.
    pub fn quu_act(&self) -> MatRef<'_, f64> {
        let nu = self.nu();
        self.quu.as_ref().submatrix(0, 0, nu, nu)
    }
    /// Active `lu` view.
    pub fn lu_act(&self) -> ColRef<'_, f64> {
        self.lu.as_ref().subrows(0, self.nu())
    }
    /// Active `B` view.
    pub fn b_act(&self) -> MatRef<'_, f64> {
        self.b.as_ref().subcols(0, self.nu())
    }
    /// Active switching-constraint `Phix` rows.
    pub fn phix_act(&self) -> MatRef<'_, f64> {
        self.sc.phix.as_ref().subrows(0, self.nc)
    }
    /// Active switching-constraint `Phiu` rows and active control columns.
    pub fn phiu_act(&self) -> MatRef<'_, f64> {
        self.sc.phiu.as_ref().submatrix(0, 0, self.nc, self.nu())
    }
    /// Active `Phit`.
    pub fn phit_act(&self) -> ColRef<'_, f64> {
        self.sc.phit.as_ref().subrows(0, self.nc)
    }
    /// Active residual of the switching constraint.
    pub fn sc_res_act(&self) -> ColRef<'_, f64> {
        self.sc.res.as_ref().subrows(0, self.nc)
    }

    /// Zero all numerical data (kind, phase and nc unchanged).
    pub fn clear(&mut self) {
        fn z(m: MatMut<'_, f64>) {
            let mut m = m;
            m.fill(0.0);
        }
        fn zc(c: ColMut<'_, f64>) {
            let mut c = c;
            c.fill(0.0);
        }
        z(self.qxx.as_mut());
        z(self.qxu.as_mut());
        z(self.quu.as_mut());
        zc(self.lx.as_mut());
        zc(self.lu.as_mut());
        z(self.a.as_mut());
        z(self.b.as_mut());
        zc(self.defect.as_mut());
        self.sto.h = 0.0;
        self.sto.qtt = 0.0;
        zc(self.sto.hx.as_mut());
        zc(self.sto.hu.as_mut());
        zc(self.sto.ft.as_mut());
        z(self.sc.phix.as_mut());
        z(self.sc.phiu.as_mut());
        zc(self.sc.phit.as_mut());
        zc(self.sc.res.as_mut());
    }

    /// [`Self::clear`] of only the terms a stage evaluation does not overwrite
    /// whole: the u blocks when the grid has no inputs, the dynamics without a
    /// successor, the STO terms when they are off, and the switching rows.
    pub fn clear_unwritten(&mut self, inputs: bool, dynamics: bool, sto: bool) {
        fn z(m: MatMut<'_, f64>) {
            let mut m = m;
            m.fill(0.0);
        }
        fn zc(c: ColMut<'_, f64>) {
            let mut c = c;
            c.fill(0.0);
        }
        if !inputs {
            z(self.qxu.as_mut());
            z(self.quu.as_mut());
            zc(self.lu.as_mut());
            z(self.b.as_mut());
            zc(self.sto.hu.as_mut());
        }
        if !dynamics {
            z(self.a.as_mut());
            z(self.b.as_mut());
            zc(self.defect.as_mut());
        }
        if !sto {
            self.sto.h = 0.0;
            self.sto.qtt = 0.0;
            zc(self.sto.hx.as_mut());
            zc(self.sto.hu.as_mut());
            zc(self.sto.ft.as_mut());
        }
        if self.nc > 0 {
            // Rows beyond `nc` are never read; only these were written since.
            z(self.sc.phix.as_mut());
            z(self.sc.phiu.as_mut());
            zc(self.sc.phit.as_mut());
            zc(self.sc.res.as_mut());
        }
    }
}

/// Terms in the duration `D_k` of one phase (e.g. the condensed minimum-dwell-time barrier,
/// [`crate::sto`]): `½ qtt dD² + h dD`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PhaseLq {
    /// Gradient with respect to the phase duration.
    pub h: f64,
    /// Hessian with respect to the phase duration.
    pub qtt: f64,
}

/// Per-event switching-time data: `½ qtt dt² + h dt` in the switching time itself
/// (STO cost hook); fixed events have `dt = 0` and their terms are ignored.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EventLq {
    /// Whether this switching time is a decision variable.
    pub optimized: bool,
    /// Gradient with respect to the switching time (STO cost).
    pub h: f64,
    /// Hessian with respect to the switching time (STO cost).
    pub qtt: f64,
}

/// The whole LQ subproblem of one Newton iteration.
#[derive(Clone, Debug)]
pub struct LqProblem {
    /// Dimensions and capacities.
    pub dims: LqDims,
    /// Grid data; only the first [`LqProblem::num_grids`] are active.
    pub grids: Vec<LqGrid>,
    /// Per-phase terms; `num_events + 1` active.
    pub phases: Vec<PhaseLq>,
    /// Per-event terms; `num_events` active.
    pub events: Vec<EventLq>,
    /// Initial-state direction `dx_0` (e.g. measured ⊖ current, in tangent coordinates).
    pub dx0: Col<f64>,
    num_grids: usize,
    num_events: usize,
    phase_counts: Vec<usize>,
}

impl LqProblem {
    /// Allocate for the given capacities. Starts as one phase of `max_grids − 1` intermediate
    /// grids and a terminal grid.
    pub fn new(dims: LqDims) -> Result<Self, LqError> {
        if dims.nx == 0 {
            return Err(LqError::Dims("nx must be positive"));
        }
        if dims.nc_max > dims.nu {
            return Err(LqError::Dims("nc_max must not exceed nu"));
        }
        if dims.max_grids < 2 {
            return Err(LqError::Dims("max_grids must be at least 2"));
        }
        let grids = (0..dims.max_grids).map(|_| LqGrid::new(&dims)).collect();
        let mut p = Self {
            dims,
            grids,
            phases: vec![PhaseLq::default(); dims.max_events + 1],
            events: vec![EventLq::default(); dims.max_events],
            dx0: Col::zeros(dims.nx),
            num_grids: dims.max_grids,
            num_events: 0,
            phase_counts: vec![0; dims.max_events + 1],
        };
        let n = dims.max_grids;
        for (i, g) in p.grids.iter_mut().enumerate() {
            g.kind = if i + 1 == n {
                GridKind::Terminal
            } else {
                GridKind::Intermediate
            };
            g.grids_in_phase = n - 1;
        }
        Ok(p)
    }

    /// Number of active grids (including the terminal grid).
    pub fn num_grids(&self) -> usize {
        self.num_grids
    }
    /// Number of active events.
    pub fn num_events(&self) -> usize {
        self.num_events
    }
    /// Active grids.
    pub fn active_grids(&self) -> &[LqGrid] {
        &self.grids[..self.num_grids]
    }

    /// Set the grid structure: kinds per grid (the last must be terminal). Phases, `grids_in_phase`
    /// and the event count follow from the kinds. Event flags keep their values; set
    /// [`LqProblem::events`] afterwards. Allocates nothing.
    pub fn set_structure(&mut self, kinds: &[GridKind]) -> Result<(), LqError> {
        if kinds.len() > self.dims.max_grids {
            return Err(LqError::Capacity {
                what: "grids",
                value: kinds.len(),
                cap: self.dims.max_grids,
            });
        }
        let ne = kinds.iter().filter(|k| k.ends_phase()).count();
        if ne > self.dims.max_events {
            return Err(LqError::Capacity {
                what: "events",
                value: ne,
                cap: self.dims.max_events,
            });
        }
        let mut phase = 0;
        for (i, &k) in kinds.iter().enumerate() {
            self.grids[i].kind = k;
            self.grids[i].phase = phase;
            if k.ends_phase() {
                phase += 1;
            }
        }
        self.num_grids = kinds.len();
        self.num_events = ne;
        let mut counts = std::mem::take(&mut self.phase_counts);
        counts.iter_mut().for_each(|c| *c = 0);
        for g in &self.grids[..self.num_grids] {
            if g.kind.has_control() {
                counts[g.phase] += 1;
            }
        }
        for g in &mut self.grids[..self.num_grids] {
            g.grids_in_phase = counts[g.phase];
        }
        self.phase_counts = counts;
        self.validate()
    }

    /// Check the structure: terminal last and only last, phases consistent with the kinds, one
    /// event per phase change, each phase with at least one intermediate/lift grid, switching
    /// constraints only on grids with a control and `nc ≤ nc_max`.
    pub fn validate(&self) -> Result<(), LqError> {
        let n = self.num_grids;
        if n < 2 {
            return Err(LqError::Structure {
                grid: 0,
                reason: "need at least one stage and a terminal grid",
            });
        }
        let mut phase = 0;
        let mut controls_in_phase = 0;
        for (i, g) in self.grids[..n].iter().enumerate() {
            if (g.kind == GridKind::Terminal) != (i + 1 == n) {
                return Err(LqError::Structure {
                    grid: i,
                    reason: "the terminal grid must be the last grid and only the last",
                });
            }
            if g.phase != phase {
                return Err(LqError::Structure {
                    grid: i,
                    reason: "phase index must increase by one after each impulse or lift grid",
                });
            }
            if g.nc > 0 && !g.kind.has_control() {
                return Err(LqError::Structure {
                    grid: i,
                    reason: "switching constraint on a grid without control",
                });
            }
            if g.nc > self.dims.nc_max {
                return Err(LqError::Structure {
                    grid: i,
                    reason: "nc exceeds nc_max",
                });
            }
            if g.kind.has_control() {
                controls_in_phase += 1;
            }
            if g.kind.ends_phase() || g.kind == GridKind::Terminal {
                if controls_in_phase == 0 {
                    return Err(LqError::Structure {
                        grid: i,
                        reason: "phase without an intermediate or lift grid",
                    });
                }
                controls_in_phase = 0;
                phase += 1;
            }
        }
        if phase != self.num_events + 1 {
            return Err(LqError::EventCount {
                phases: phase,
                events: self.num_events,
            });
        }
        Ok(())
    }

    /// Whether the duration of phase `k` moves (one of its bounding events is optimized).
    pub fn phase_sto(&self, k: usize) -> bool {
        let ne = self.num_events;
        (k > 0 && k - 1 < ne && self.events[k - 1].optimized)
            || (k < ne && self.events[k].optimized)
    }
}
