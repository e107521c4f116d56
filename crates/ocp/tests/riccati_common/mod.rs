//! Random LQ problems with the switched structure (shared by the riccati/dense_kkt tests and the
//! bench).
#![allow(dead_code)]

use kairos_ocp::lq::{EventLq, GridKind, LqDims, LqProblem, LqSolution, PhaseLq};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// What to put into a random problem.
#[derive(Clone, Debug)]
pub struct Spec {
    pub nx: usize,
    pub nu: usize,
    pub kinds: Vec<GridKind>,
    /// Switching constraint: (grid, rows).
    pub sc: Vec<(usize, usize)>,
    /// Optimized flag per event.
    pub opt: Vec<bool>,
    /// Dwell-time-like terms on the phase durations.
    pub dwell: bool,
    /// STO-cost-like terms on the switching times.
    pub sto_cost: bool,
    pub seed: u64,
}

fn fill(rng: &mut SmallRng, scale: f64) -> f64 {
    scale * rng.random_range(-1.0..1.0)
}

/// Build a kinds list: `phase_len[k]` intermediate grids per phase, events between phases given
/// by `ev` (`'L'` lift, `'I'` impulse).
pub fn kinds(phase_len: &[usize], ev: &[char]) -> Vec<GridKind> {
    let mut k = Vec::new();
    for (p, &n) in phase_len.iter().enumerate() {
        for j in 0..n {
            let last = j + 1 == n;
            if last && p < ev.len() && ev[p] == 'L' {
                k.push(GridKind::Lift);
            } else {
                k.push(GridKind::Intermediate);
            }
        }
        if p < ev.len() && ev[p] == 'I' {
            k.push(GridKind::Impulse);
        }
    }
    k.push(GridKind::Terminal);
    k
}

pub fn random_problem(s: &Spec) -> LqProblem {
    let mut rng = SmallRng::seed_from_u64(s.seed);
    let ne = s.kinds.iter().filter(|k| k.ends_phase()).count();
    let nc_max =
        s.sc.iter()
            .map(|&(_, r)| r)
            .max()
            .unwrap_or(0)
            .max(1)
            .min(s.nu);
    let dims = LqDims {
        nx: s.nx,
        nu: s.nu,
        nc_max,
        max_grids: s.kinds.len(),
        max_events: ne.max(1),
    };
    let mut lq = LqProblem::new(dims).unwrap();
    lq.set_structure(&s.kinds).unwrap();
    let (nx, nu) = (s.nx, s.nu);
    for g in lq.grids.iter_mut() {
        g.clear();
        g.nc = 0;
        // joint Hessian RᵀR + 0.5 I
        let n = nx + nu;
        let r = faer::Mat::<f64>::from_fn(n, n, |_, _| fill(&mut rng, 0.6));
        let h = r.transpose() * &r + faer::Mat::<f64>::identity(n, n) * faer::Scale(0.5);
        for c in 0..nx {
            for rr in 0..nx {
                g.qxx[(rr, c)] = h[(rr, c)];
            }
            for rr in 0..nu {
                g.qxu[(c, rr)] = h[(c, nx + rr)];
            }
        }
        for c in 0..nu {
            for rr in 0..nu {
                g.quu[(rr, c)] = h[(nx + rr, nx + c)];
            }
        }
        for r in 0..nx {
            g.lx[r] = fill(&mut rng, 1.0);
            g.defect[r] = fill(&mut rng, 0.3);
            g.sto.hx[r] = fill(&mut rng, 0.5);
            g.sto.ft[r] = fill(&mut rng, 0.5);
            for c in 0..nx {
                g.a[(r, c)] = if r == c { 1.0 } else { 0.0 } + fill(&mut rng, 0.25);
            }
            for c in 0..nu {
                g.b[(r, c)] = fill(&mut rng, 0.5);
            }
        }
        for r in 0..nu {
            g.lu[r] = fill(&mut rng, 1.0);
            g.sto.hu[r] = fill(&mut rng, 0.5);
        }
        g.sto.h = fill(&mut rng, 0.5);
        g.sto.qtt = 3.0 + fill(&mut rng, 1.0);
        if g.kind == GridKind::Impulse {
            // dt = 0: no STO terms, no control
            g.sto.h = 0.0;
            g.sto.qtt = 0.0;
            g.sto.hx.fill(0.0);
            g.sto.ft.fill(0.0);
        }
        if g.kind == GridKind::Terminal {
            g.a.fill(0.0);
            g.defect.fill(0.0);
        }
    }
    for &(i, rows) in &s.sc {
        let g = &mut lq.grids[i];
        g.nc = rows;
        for r in 0..rows {
            for c in 0..nx {
                g.sc.phix[(r, c)] = fill(&mut rng, 1.0);
            }
            for c in 0..nu {
                g.sc.phiu[(r, c)] = fill(&mut rng, 1.0);
            }
            g.sc.phit[r] = fill(&mut rng, 1.0);
            g.sc.res[r] = fill(&mut rng, 0.3);
        }
    }
    for k in 0..=ne {
        lq.phases[k] = if s.dwell {
            PhaseLq {
                h: fill(&mut rng, 0.5),
                qtt: 2.0 + fill(&mut rng, 1.0),
            }
        } else {
            PhaseLq::default()
        };
    }
    for e in 0..ne {
        lq.events[e] = EventLq {
            optimized: s.opt[e],
            h: if s.sto_cost { fill(&mut rng, 0.5) } else { 0.0 },
            qtt: if s.sto_cost {
                1.0 + fill(&mut rng, 0.5)
            } else {
                0.0
            },
        };
    }
    for r in 0..nx {
        lq.dx0[r] = fill(&mut rng, 0.5);
    }
    lq.validate().unwrap();
    lq
}

/// Largest difference between two solutions, relative to the scale of `b`.
pub fn rel_diff(lq: &LqProblem, a: &LqSolution, b: &LqSolution) -> f64 {
    let mut d = 0.0f64;
    let mut m = 1e-300f64;
    let mut upd = |x: f64, y: f64| {
        d = d.max((x - y).abs());
        m = m.max(y.abs());
    };
    for i in 0..lq.num_grids() {
        let g = &lq.grids[i];
        for r in 0..lq.dims.nx {
            upd(a.dx[i][r], b.dx[i][r]);
            upd(a.dlmd[i][r], b.dlmd[i][r]);
        }
        for r in 0..g.nu() {
            upd(a.du[i][r], b.du[i][r]);
        }
        for r in 0..g.nc {
            upd(a.dnu[i][r], b.dnu[i][r]);
        }
    }
    for e in 0..lq.num_events() {
        upd(a.dts[e], b.dts[e]);
    }
    d / m.max(1.0)
}

/// Give the q rows (`0..nx/2`) of every `[A B]` the pattern of `q' = q ⊕ v·dt`: A_qq and A_qv
/// a dense leading `nb × nb` block plus a diagonal, B_q zero (the other entries zeroed).
pub fn impose_config_rows(lq: &mut LqProblem, nb: usize) {
    let nv = lq.dims.nx / 2;
    for g in lq.grids.iter_mut() {
        for c in 0..lq.dims.nx {
            let cc = c % nv;
            for r in 0..nv {
                if r != cc && !(r < nb && cc < nb) {
                    g.a[(r, c)] = 0.0;
                }
            }
        }
        for c in 0..lq.dims.nu {
            for r in 0..nv {
                g.b[(r, c)] = 0.0;
            }
        }
    }
}
