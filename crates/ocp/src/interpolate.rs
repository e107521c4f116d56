//! Interpolation of a solution trajectory from one time discretization to another (warm starts):
//! the MPC shift of the horizon start (events fixed in absolute time, moving relative to t0,
//! popped when they pass t0, appearing at the horizon end) and mesh refinement (a phase gets
//! more grids).
//!
//! # Rules
//! - Phases correspond by index: new phase `k` ↔ old phase `k + event_offset`, where
//!   `event_offset` is the number of events popped from the front since the old solve. New
//!   phases past the old last phase take their values from the old last phase.
//! - Inside a phase, a new grid's time `t` is mapped to old time `τ` with the phase's event
//!   boundaries as anchors (an affine map if both ends are events, a shift if one is, the
//!   identity if none). Events that did not move give `τ = t`.
//! - Values are interpolated between the two old grids of that phase bracketing `τ` (never
//!   across an event): `q` on the Lie group, `q_a ⊕ α(q_b ⊖ q_a)`; `v`, `u`, `w = [a, f]`,
//!   costates and multipliers linearly; beyond the first/last grid of the phase linearly
//!   extrapolated up to `max_extrapolation` old intervals, then held. Hence trajectories linear
//!   in time (and `q` along a constant twist) are reproduced exactly.
//! - Controls, accelerations and forces use only grids with a control (no terminal values).
//! - Forces and contact multipliers are mapped contact by contact (a contact the source grid
//!   lacks starts at zero).
//! - Slacks and duals are interpolated only between grids of the same inequality layout and
//!   only inside the bracket (convex combinations of positive values stay positive); beyond it
//!   the nearest value is held. A grid whose layout has no counterpart gets 1 for both (a
//!   positive placeholder) and is flagged in `needs_ineq_init` for the caller's interior-point
//!   (re)initialization.
//! - A new phase beyond the old last phase holds the old last phase's end values (no
//!   extrapolation into a phase the old solve never saw).
//! - An impulse grid copies the old impulse grid of the same event (pre-impact state, velocity
//!   jump, impulse, everything); the first grid after it takes the old first post-impact grid,
//!   so pre- and post-impact values never mix.
//!
//! Allocation: [`Interpolator::new`] allocates its scratch; [`Interpolator::interpolate`]
//! allocates nothing.

use crate::contact::ContactMask;
use crate::grid::{GridInfo, StageKind};
use crate::robot::RobotModel;
use crate::stage::{StageLayout, StageSolution};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The configuration manifold: `q ⊕ v` and `q1 ⊖ q0`.
pub trait ConfigSpace {
    /// Configuration dimension.
    fn nq(&self) -> usize;
    /// Tangent dimension.
    fn nv(&self) -> usize;
    /// `out = q ⊕ v`.
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]);
    /// `out = q1 ⊖ q0`.
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]);
}

impl<R: RobotModel> ConfigSpace for R {
    fn nq(&self) -> usize {
        RobotModel::nq(self)
    }
    fn nv(&self) -> usize {
        RobotModel::nv(self)
    }
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]) {
        RobotModel::integrate(self, q, v, out)
    }
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]) {
        RobotModel::difference(self, q0, q1, out)
    }
}

/// Euclidean configurations (`nq = nv`), e.g. fixed-base robots or tests.
#[derive(Clone, Copy, Debug)]
pub struct VectorSpace(pub usize);

impl ConfigSpace for VectorSpace {
    fn nq(&self) -> usize {
        self.0
    }
    fn nv(&self) -> usize {
        self.0
    }
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]) {
        for ((o, a), b) in out.iter_mut().zip(q).zip(v) {
            *o = a + b;
        }
    }
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]) {
        for ((o, a), b) in out.iter_mut().zip(q0).zip(q1) {
            *o = b - a;
        }
    }
}

/// What interpolation needs to know about one grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridPoint {
    /// Time of the grid.
    pub t: f64,
    /// Kind of the grid.
    pub kind: StageKind,
    /// Phase index in its own discretization (an impact grid carries the post-impact phase, as
    /// in [`GridInfo`]).
    pub phase: usize,
    /// Contacts of the force (impulse) block of `w` and of the contact multipliers.
    pub mask: ContactMask,
    /// Active inequality rows (slacks/duals).
    pub n_ineq: usize,
    /// Which inequality row groups the grid has (a bitmask; [`GridPoint::from_grid`] sets joint
    /// position 1, velocity 2, torque 4, friction cone 8): slacks are only carried over between
    /// grids with the same groups, mask and count.
    pub ineq_groups: u8,
    /// Whether the grid carries a switching constraint.
    pub switching: bool,
}

impl GridPoint {
    /// From the grid description and the stage layout.
    pub fn from_grid(g: &GridInfo, l: &StageLayout) -> Self {
        Self {
            t: g.t,
            kind: g.kind,
            phase: g.phase,
            mask: l.mask,
            n_ineq: l.n_ineq,
            ineq_groups: l.joint_pos as u8
                | (l.joint_vel as u8) << 1
                | (l.joint_torque as u8) << 2
                | (l.cone as u8) << 3,
            switching: g.switching.is_some(),
        }
    }
}

/// Interpolation settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InterpSettings {
    /// Linear extrapolation beyond the first/last grid of a phase, at most this many old
    /// intervals of that phase; values are held beyond.
    pub max_extrapolation: f64,
}

impl Default for InterpSettings {
    fn default() -> Self {
        Self {
            max_extrapolation: 1.0,
        }
    }
}

/// Invalid interpolation settings.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum InterpSettingsError {
    /// `max_extrapolation` must be finite and non-negative.
    #[error("max_extrapolation = {0} must be finite and >= 0")]
    MaxExtrapolation(f64),
}

impl InterpSettings {
    /// Check the settings.
    pub fn validate(&self) -> Result<(), InterpSettingsError> {
        if !(self.max_extrapolation >= 0.0 && self.max_extrapolation.is_finite()) {
            return Err(InterpSettingsError::MaxExtrapolation(
                self.max_extrapolation,
            ));
        }
        Ok(())
    }
}

/// Bad input to [`Interpolator::interpolate`]; each names the offending element.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum InterpError {
    /// Points and solutions differ in length.
    #[error("{which}: {points} grid points but {solutions} solutions")]
    Count {
        /// `"old"`, `"new"` or `"needs_ineq_init"`.
        which: &'static str,
        /// Points given.
        points: usize,
        /// Solutions (or flags) given.
        solutions: usize,
    },
    /// A solution vector has the wrong length.
    #[error("{which} grid {grid}: {field} has length {len}, expected {expected}")]
    Dims {
        /// `"old"` or `"new"`.
        which: &'static str,
        /// Grid index.
        grid: usize,
        /// Field name.
        field: &'static str,
        /// Length found.
        len: usize,
        /// Length expected.
        expected: usize,
    },
    /// Grid times decrease or phases do not increase by at most one.
    #[error("{which} grid {grid}: {reason}")]
    Order {
        /// `"old"` or `"new"`.
        which: &'static str,
        /// Grid index.
        grid: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// The old discretization has no grid.
    #[error("the old discretization is empty")]
    EmptyOld,
    /// An old phase has no grid to interpolate from.
    #[error("old phase {phase} has no non-impact grid")]
    EmptyPhase {
        /// Old phase index.
        phase: usize,
    },
}

/// Summary of one interpolation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InterpReport {
    /// New grids whose slacks/duals have no counterpart (flagged in `needs_ineq_init`).
    pub ineq_init: usize,
    /// New grids whose values were extrapolated or held beyond an old phase's grids.
    pub extrapolated: usize,
    /// Impulse grids copied from the old impulse grid of the same event.
    pub impulses_copied: usize,
}

/// Two old grids and the weight of the second: value = (1−α)·a + α·b.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bracket {
    /// First old grid.
    pub a: usize,
    /// Second old grid (`== a` when held).
    pub b: usize,
    /// Weight of `b` (outside `[0, 1]` when extrapolating).
    pub alpha: f64,
}

impl Bracket {
    /// Whether `α ∈ [0, 1]` (interpolation, not extrapolation).
    pub fn inside(&self) -> bool {
        (0.0..=1.0).contains(&self.alpha)
    }
    /// The grid nearer in time.
    pub fn nearest(&self) -> usize {
        if self.alpha <= 0.5 { self.a } else { self.b }
    }
}

/// `out = (1−α)·a + α·b`.
pub fn lerp(a: &[f64], b: &[f64], alpha: f64, out: &mut [f64]) {
    for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
        *o = x + alpha * (y - x);
    }
}

/// `out = qa ⊕ α·(qb ⊖ qa)`; `tangent` is nv scratch.
pub fn interpolate_configuration<C: ConfigSpace + ?Sized>(
    space: &C,
    qa: &[f64],
    qb: &[f64],
    alpha: f64,
    tangent: &mut [f64],
    out: &mut [f64],
) {
    space.difference(qa, qb, tangent);
    tangent.iter_mut().for_each(|x| *x *= alpha);
    space.integrate(qa, tangent, out);
}

/// Grid index range `[first, last]` of phase `k` (including its impact grid) and its time
/// boundaries `(b0, b1)`: `b0` is the time of its first non-impact grid, `b1` the next phase's
/// `b0` (or the time of the last grid).
fn phase_bounds(p: &[GridPoint], k: usize) -> Option<(usize, usize, f64, f64)> {
    let first = p.iter().position(|g| g.phase == k)?;
    let last = p.iter().rposition(|g| g.phase == k)?;
    let b0 = p[first..=last]
        .iter()
        .find(|g| g.kind != StageKind::Impact)?
        .t;
    let b1 = match p.get(last + 1) {
        Some(n) => n.t,
        None => p[last].t,
    };
    Some((first, last, b0, b1))
}

fn n_phases(p: &[GridPoint]) -> usize {
    p.last().map_or(0, |g| g.phase + 1)
}

/// Bracket of `tau` among the old grids `first..=last` selected by `knot`.
fn bracket(
    p: &[GridPoint],
    first: usize,
    last: usize,
    tau: f64,
    max_ex: f64,
    knot: impl Fn(&GridPoint) -> bool,
) -> Option<Bracket> {
    let mut prev: Option<usize> = None;
    let mut k0: Option<(usize, usize)> = None; // first two knots
    let mut kl: Option<(usize, usize)> = None; // last two knots
    let mut single = None;
    for i in first..=last {
        if !knot(&p[i]) {
            continue;
        }
        single.get_or_insert(i);
        if let Some(a) = prev {
            if k0.is_none() {
                k0 = Some((a, i));
            }
            kl = Some((a, i));
            let (ta, tb) = (p[a].t, p[i].t);
            if tau >= ta && tau <= tb && tb > ta {
                return Some(Bracket {
                    a,
                    b: i,
                    alpha: (tau - ta) / (tb - ta),
                });
            }
        }
        prev = Some(i);
    }
    let (a, b) = match (k0, kl) {
        (Some(f), Some(l)) => {
            if tau < p[f.0].t {
                f
            } else {
                l
            }
        }
        _ => {
            let i = single?;
            return Some(Bracket {
                a: i,
                b: i,
                alpha: 0.0,
            });
        }
    };
    let h = p[b].t - p[a].t;
    if h <= 0.0 {
        return Some(Bracket {
            a,
            b: a,
            alpha: 0.0,
        });
    }
    let alpha = ((tau - p[a].t) / h).clamp(-max_ex, 1.0 + max_ex);
    Some(Bracket { a, b, alpha })
}

/// Same inequality layout (rows mean the same).
fn same_ineq(a: &GridPoint, b: &GridPoint) -> bool {
    a.n_ineq == b.n_ineq && a.mask == b.mask && a.ineq_groups == b.ineq_groups
}

/// Slacks and duals of a flagged grid: 1 (positive) until the caller initializes them.
fn placeholder(s: &mut StageSolution) {
    s.slack.iter_mut().for_each(|x| *x = 1.0);
    s.dual.iter_mut().for_each(|x| *x = 1.0);
}

/// Interpolation scratch (allocated once).
#[derive(Clone, Debug)]
pub struct Interpolator {
    settings: InterpSettings,
    nq: usize,
    nv: usize,
    tangent: Vec<f64>,
}

/// `out[block of c] = lerp(a, b)` per contact of `mask`, mapped from the stacks of
/// `mask_a`/`mask_b` (3 entries per contact after `off` leading entries), zero if absent.
#[allow(clippy::too_many_arguments)]
fn lerp_contacts(
    out: &mut [f64],
    mask: ContactMask,
    a: &[f64],
    mask_a: ContactMask,
    b: &[f64],
    mask_b: ContactMask,
    alpha: f64,
    off: usize,
) {
    let slot = |m: ContactMask, c: usize| off + 3 * m.iter().take_while(|&i| i < c).count();
    for c in mask.iter() {
        let o = slot(mask, c);
        for r in 0..3 {
            let va = mask_a.is_active(c).then(|| a[slot(mask_a, c) + r]);
            let vb = mask_b.is_active(c).then(|| b[slot(mask_b, c) + r]);
            out[o + r] = match (va, vb) {
                (Some(x), Some(y)) => x + alpha * (y - x),
                (Some(x), None) => x,
                (None, Some(y)) => y,
                (None, None) => 0.0,
            };
        }
    }
}

impl Interpolator {
    /// Scratch for configurations of `nq` and tangents of `nv`.
    pub fn new(
        nq: usize,
        nv: usize,
        settings: InterpSettings,
    ) -> Result<Self, InterpSettingsError> {
        settings.validate()?;
        Ok(Self {
            settings,
            nq,
            nv,
            tangent: vec![0.0; nv],
        })
    }

    /// Settings in use.
    pub fn settings(&self) -> &InterpSettings {
        &self.settings
    }

    fn check(
        &self,
        which: &'static str,
        p: &[GridPoint],
        s: &[StageSolution],
        like: &StageSolution,
    ) -> Result<(), InterpError> {
        if p.len() != s.len() {
            return Err(InterpError::Count {
                which,
                points: p.len(),
                solutions: s.len(),
            });
        }
        for (i, (g, x)) in p.iter().zip(s).enumerate() {
            let fields: [(&'static str, usize, usize); 9] = [
                ("q", x.q.len(), self.nq),
                ("v", x.v.len(), self.nv),
                ("u", x.u.len(), like.u.len()),
                ("w", x.w.len(), like.w.len()),
                ("lam", x.lam.len(), like.lam.len()),
                ("nu_eq", x.nu_eq.len(), like.nu_eq.len()),
                ("xi", x.xi.len(), like.xi.len()),
                ("slack", x.slack.len(), like.slack.len()),
                ("dual", x.dual.len(), like.dual.len()),
            ];
            for (field, len, expected) in fields {
                if len != expected {
                    return Err(InterpError::Dims {
                        which,
                        grid: i,
                        field,
                        len,
                        expected,
                    });
                }
            }
            let cap = x.slack.len().min(x.dual.len());
            if g.n_ineq > cap {
                return Err(InterpError::Dims {
                    which,
                    grid: i,
                    field: "n_ineq",
                    len: g.n_ineq,
                    expected: cap,
                });
            }
            if 3 * g.mask.count() + self.nv > x.w.len().min(x.nu_eq.len()) {
                return Err(InterpError::Dims {
                    which,
                    grid: i,
                    field: "w (contacts)",
                    len: x.w.len(),
                    expected: 3 * g.mask.count() + self.nv,
                });
            }
            if i > 0 {
                let q = &p[i - 1];
                if g.t < q.t {
                    return Err(InterpError::Order {
                        which,
                        grid: i,
                        reason: "time decreases",
                    });
                }
                if g.phase != q.phase && g.phase != q.phase + 1 {
                    return Err(InterpError::Order {
                        which,
                        grid: i,
                        reason: "phase index must increase by at most one",
                    });
                }
            }
        }
        Ok(())
    }

    /// Interpolate `old_sol` on the grids `old` onto the grids `new`, writing `new_sol`.
    /// `event_offset` is the number of events popped from the front of the contact sequence
    /// since `old` was built. `needs_ineq_init[j]` is set for the new grids whose slacks and
    /// duals must be (re)initialized by the caller. Allocates nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn interpolate<C: ConfigSpace + ?Sized>(
        &mut self,
        space: &C,
        old: &[GridPoint],
        old_sol: &[StageSolution],
        new: &[GridPoint],
        new_sol: &mut [StageSolution],
        event_offset: usize,
        needs_ineq_init: &mut [bool],
    ) -> Result<InterpReport, InterpError> {
        if old.is_empty() {
            return Err(InterpError::EmptyOld);
        }
        self.check("old", old, old_sol, &old_sol[0])?;
        self.check("new", new, new_sol, &old_sol[0])?;
        if needs_ineq_init.len() != new.len() {
            return Err(InterpError::Count {
                which: "needs_ineq_init",
                points: new.len(),
                solutions: needs_ineq_init.len(),
            });
        }
        let n_old = n_phases(old);
        let n_new = n_phases(new);
        for k in 0..n_old {
            if phase_bounds(old, k).is_none() {
                return Err(InterpError::EmptyPhase { phase: k });
            }
        }
        let mut rep = InterpReport::default();
        for j in 0..new.len() {
            let g = new[j];
            needs_ineq_init[j] = false;
            if g.kind == StageKind::Impact {
                let ko = g.phase + event_offset;
                if ko < n_old
                    && let Some(io) = (0..old.len())
                        .find(|&i| old[i].phase == ko && old[i].kind == StageKind::Impact)
                {
                    self.copy_grid(&old[io], &old_sol[io], &g, &mut new_sol[j], &mut rep);
                    needs_ineq_init[j] = !same_ineq(&old[io], &g);
                    rep.ineq_init += needs_ineq_init[j] as usize;
                    rep.impulses_copied += 1;
                    continue;
                }
                // no old impulse for this event: pre-impact state at the end of the phase
                // before, zero jump and impulse
                let kp = g.phase.saturating_sub(1);
                self.fill(
                    space,
                    old,
                    old_sol,
                    new,
                    j,
                    &mut new_sol[j],
                    kp,
                    event_offset,
                    n_old,
                    n_new,
                    &mut rep,
                );
                let s = &mut new_sol[j];
                s.w.iter_mut().for_each(|x| *x = 0.0);
                s.nu_eq.iter_mut().for_each(|x| *x = 0.0);
                s.xi.iter_mut().for_each(|x| *x = 0.0);
                needs_ineq_init[j] = g.n_ineq > 0;
                placeholder(&mut new_sol[j]);
                rep.ineq_init += needs_ineq_init[j] as usize;
                continue;
            }
            let flag = self.fill(
                space,
                old,
                old_sol,
                new,
                j,
                &mut new_sol[j],
                g.phase,
                event_offset,
                n_old,
                n_new,
                &mut rep,
            );
            let (sol_j, flag) = (&mut new_sol[j], flag);
            needs_ineq_init[j] = flag;
            rep.ineq_init += flag as usize;
            // switching-constraint multipliers: from the old switching grid of the same phase
            let ko = (g.phase + event_offset).min(n_old - 1);
            let src = if g.switching {
                (0..old.len())
                    .find(|&i| old[i].phase == ko && old[i].switching && old[i].mask == g.mask)
            } else {
                None
            };
            match src {
                Some(i) => sol_j.xi.copy_from_slice(&old_sol[i].xi),
                None => sol_j.xi.iter_mut().for_each(|x| *x = 0.0),
            }
        }
        Ok(rep)
    }

    /// Copy one old grid's values onto a new grid, contacts mapped.
    fn copy_grid(
        &self,
        og: &GridPoint,
        os: &StageSolution,
        ng: &GridPoint,
        ns: &mut StageSolution,
        _rep: &mut InterpReport,
    ) {
        let nv = self.nv;
        ns.q.copy_from_slice(&os.q);
        ns.v.copy_from_slice(&os.v);
        ns.u.copy_from_slice(&os.u);
        ns.lam.copy_from_slice(&os.lam);
        ns.xi.copy_from_slice(&os.xi);
        if og.mask == ng.mask {
            ns.w.copy_from_slice(&os.w);
            ns.nu_eq.copy_from_slice(&os.nu_eq);
        } else {
            ns.w[..nv].copy_from_slice(&os.w[..nv]);
            ns.nu_eq[..nv].copy_from_slice(&os.nu_eq[..nv]);
            ns.w[nv..].iter_mut().for_each(|x| *x = 0.0);
            ns.nu_eq[nv..].iter_mut().for_each(|x| *x = 0.0);
            lerp_contacts(&mut ns.w, ng.mask, &os.w, og.mask, &os.w, og.mask, 0.0, nv);
            lerp_contacts(
                &mut ns.nu_eq,
                ng.mask,
                &os.nu_eq,
                og.mask,
                &os.nu_eq,
                og.mask,
                0.0,
                nv,
            );
        }
        if same_ineq(og, ng) {
            ns.slack.copy_from_slice(&os.slack);
            ns.dual.copy_from_slice(&os.dual);
        } else {
            placeholder(ns);
        }
    }

    /// Interpolate grid `j` of `new` from the old phase corresponding to new phase `k`;
    /// returns whether its slacks/duals need initialization.
    #[allow(clippy::too_many_arguments)]
    fn fill<C: ConfigSpace + ?Sized>(
        &mut self,
        space: &C,
        old: &[GridPoint],
        old_sol: &[StageSolution],
        new: &[GridPoint],
        j: usize,
        ns: &mut StageSolution,
        k: usize,
        event_offset: usize,
        n_old: usize,
        n_new: usize,
        rep: &mut InterpReport,
    ) -> bool {
        let g = new[j];
        let nv = self.nv;
        let appearing = k + event_offset >= n_old;
        let ko = (k + event_offset).min(n_old - 1);
        let (first, last, c0, c1) = phase_bounds(old, ko).expect("checked");
        // new phase boundaries (the pre-impact phase for an impact grid)
        let (b0, b1) = match phase_bounds(new, k) {
            Some((_, _, b0, b1)) => (b0, b1),
            None => (g.t, g.t),
        };
        let s_ev = !appearing && k > 0 && ko > 0;
        let e_ev = !appearing && k + 1 < n_new && ko + 1 < n_old;
        let tau = if s_ev && e_ev && b1 > b0 {
            c0 + (g.t - b0) * (c1 - c0) / (b1 - b0)
        } else if e_ev {
            g.t - b1 + c1
        } else if s_ev {
            g.t - b0 + c0
        } else {
            g.t
        };
        let state = |p: &GridPoint| p.kind != StageKind::Impact;
        let control = |p: &GridPoint| matches!(p.kind, StageKind::Intermediate | StageKind::Lift);
        // a phase the old solve never saw holds the old last phase's end values
        let max_ex = if appearing {
            0.0
        } else {
            self.settings.max_extrapolation
        };
        let bs = bracket(old, first, last, tau, max_ex, state).expect("phase has a grid");
        let bc = bracket(old, first, last, tau, max_ex, control).unwrap_or(bs);
        if !bs.inside() || !bc.inside() || appearing {
            rep.extrapolated += 1;
        }
        let (sa, sb) = (&old_sol[bs.a], &old_sol[bs.b]);
        interpolate_configuration(space, &sa.q, &sb.q, bs.alpha, &mut self.tangent, &mut ns.q);
        lerp(&sa.v, &sb.v, bs.alpha, &mut ns.v);
        lerp(&sa.lam, &sb.lam, bs.alpha, &mut ns.lam);
        // controls, accelerations, forces and their multipliers from grids with a control
        let (ga, gb) = (&old[bc.a], &old[bc.b]);
        let (ca, cb) = (&old_sol[bc.a], &old_sol[bc.b]);
        lerp(&ca.u, &cb.u, bc.alpha, &mut ns.u);
        lerp(&ca.w[..nv], &cb.w[..nv], bc.alpha, &mut ns.w[..nv]);
        lerp(
            &ca.nu_eq[..nv],
            &cb.nu_eq[..nv],
            bc.alpha,
            &mut ns.nu_eq[..nv],
        );
        ns.w[nv..].iter_mut().for_each(|x| *x = 0.0);
        ns.nu_eq[nv..].iter_mut().for_each(|x| *x = 0.0);
        lerp_contacts(
            &mut ns.w, g.mask, &ca.w, ga.mask, &cb.w, gb.mask, bc.alpha, nv,
        );
        lerp_contacts(
            &mut ns.nu_eq,
            g.mask,
            &ca.nu_eq,
            ga.mask,
            &cb.nu_eq,
            gb.mask,
            bc.alpha,
            nv,
        );
        // slacks and duals: same layout only; convex combinations inside, nearest outside
        let same = |p: &GridPoint| same_ineq(p, &g);
        let bi = if g.kind == StageKind::Terminal {
            bs
        } else {
            bc
        };
        let (ia, ib) = (&old[bi.a], &old[bi.b]);
        if g.n_ineq == 0 {
            return false;
        }
        if same(ia) && same(ib) && bi.inside() {
            let (xa, xb) = (&old_sol[bi.a], &old_sol[bi.b]);
            lerp(&xa.slack, &xb.slack, bi.alpha, &mut ns.slack);
            lerp(&xa.dual, &xb.dual, bi.alpha, &mut ns.dual);
            false
        } else {
            let n = bi.nearest();
            if same(&old[n]) {
                ns.slack.copy_from_slice(&old_sol[n].slack);
                ns.dual.copy_from_slice(&old_sol[n].dual);
                false
            } else {
                placeholder(ns);
                true
            }
        }
    }
}
