#![allow(missing_docs)]
//! Time discretization: direct multiple shooting over phases, with an impact
//! stage (dt = 0) at each touch-down and a lift grid opening each post-lift phase.
//!
//! Each phase k keeps a fixed grid count `N_k`, fixed by [`TimeDiscretization::discretize`]
//! from the nominal grid `t0 + j·T/N` (robotoc-notes §5.3), and its grids are spread
//! uniformly between its events, `dt_k = D_k / N_k`. [`TimeDiscretization::respread`]
//! re-spreads them after the event times moved (STO) without changing `N_k`.

use crate::contact::{ContactSequence, EventKind};
use thiserror::Error;

/// What a grid does; the only kind-dependent code dispatches on this.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageKind {
    /// Contact dynamics over `dt`.
    Intermediate,
    /// Impulse at a touch-down: dt = 0, velocity jump, no control.
    Impact,
    /// First grid after a lift-off; dynamics as Intermediate.
    Lift,
    /// End of the horizon: cost only.
    Terminal,
}

/// One grid of the horizon.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridInfo {
    pub kind: StageKind,
    /// Position in the horizon.
    pub index: usize,
    pub t: f64,
    /// Step to the next grid (0 on Impact and Terminal grids).
    pub dt: f64,
    /// Step of the next grid (0 if it is an Impact or the Terminal grid).
    pub dt_next: f64,
    /// Phase index into the contact sequence. An Impact grid belongs to the
    /// post-impact phase but is not counted in its `n_grids_in_phase`.
    pub phase: usize,
    /// Position of the grid in its phase (0 for the first, Impact grids: 0).
    pub stage_in_phase: usize,
    /// N_k of the grid's phase.
    pub n_grids_in_phase: usize,
    /// Event index for Impact and Lift grids.
    pub event: Option<usize>,
    /// Event index of the impact whose switching constraint this grid carries
    /// (the grid two before that Impact grid, in the same phase).
    pub switching: Option<usize>,
    /// The phase duration depends on an STO event (start or end).
    pub sto: bool,
    /// The next phase's duration depends on an STO event.
    pub sto_next: bool,
}

#[derive(Debug, Error, PartialEq)]
pub enum GridError {
    #[error("horizon {horizon} must be > 0 and finite")]
    Horizon { horizon: f64 },
    #[error("number of grids must be >= 1")]
    NoGrids,
    #[error("event {event} at t = {time} is not after the horizon start {t0}")]
    EventBeforeStart { event: usize, time: f64, t0: f64 },
    #[error("{needed} grids exceed the reserved capacity {capacity}")]
    Capacity { needed: usize, capacity: usize },
}

/// The horizon's grids; allocation happens only in `new`.
#[derive(Clone, Debug)]
pub struct TimeDiscretization {
    horizon: f64,
    n: usize,
    t0: f64,
    grids: Vec<GridInfo>,
    /// Phase start times (phase k starts at `phase_start[k]`), one entry beyond the last phase (horizon end).
    phase_start: Vec<f64>,
    phase_n: Vec<usize>,
    phase_sto: Vec<bool>,
    /// Grid index of each event in the horizon (Impact or Lift grid).
    event_grid: Vec<usize>,
    n_events: usize,
}

/// Tolerance for events that fall on a nominal grid point (absorbed).
const TIME_EPS: f64 = 1e-8;

impl TimeDiscretization {
    /// Reserves storage for `n` nominal grids and up to `max_events` events.
    pub fn new(horizon: f64, n: usize, max_events: usize) -> Result<Self, GridError> {
        if !(horizon > 0.0 && horizon.is_finite()) {
            return Err(GridError::Horizon { horizon });
        }
        if n == 0 {
            return Err(GridError::NoGrids);
        }
        Ok(Self {
            horizon,
            n,
            t0: 0.0,
            grids: Vec::with_capacity(Self::capacity_for(n, max_events)),
            phase_start: Vec::with_capacity(max_events + 2),
            phase_n: Vec::with_capacity(max_events + 1),
            phase_sto: Vec::with_capacity(max_events + 2),
            event_grid: Vec::with_capacity(max_events),
            n_events: 0,
        })
    }

    /// Grid count bound: N + 1 per lift + 2 per impact + terminal.
    pub fn capacity_for(n: usize, max_events: usize) -> usize {
        n + 2 * max_events + 1
    }

    pub fn horizon(&self) -> f64 {
        self.horizon
    }
    pub fn n_nominal(&self) -> usize {
        self.n
    }
    pub fn t0(&self) -> f64 {
        self.t0
    }
    pub fn grids(&self) -> &[GridInfo] {
        &self.grids
    }
    pub fn grid(&self, i: usize) -> &GridInfo {
        &self.grids[i]
    }
    pub fn len(&self) -> usize {
        self.grids.len()
    }
    pub fn is_empty(&self) -> bool {
        self.grids.is_empty()
    }
    /// Events of the contact sequence that lie inside the horizon (the first ones).
    pub fn n_events(&self) -> usize {
        self.n_events
    }
    pub fn n_phases(&self) -> usize {
        self.n_events + 1
    }
    pub fn event_grid(&self, e: usize) -> usize {
        self.event_grid[e]
    }
    pub fn phase_n_grids(&self, k: usize) -> usize {
        self.phase_n[k]
    }
    pub fn phase_start(&self, k: usize) -> f64 {
        self.phase_start[k]
    }
    /// Phase duration D_k at the current event times.
    pub fn phase_duration(&self, k: usize) -> f64 {
        self.phase_start[k + 1] - self.phase_start[k]
    }
    pub fn max_dt(&self) -> f64 {
        self.grids.iter().map(|g| g.dt).fold(0.0, f64::max)
    }

    /// Builds the grids for the sequence from `t0`; fixes N_k per phase from the
    /// nominal grid and spreads each phase uniformly.
    pub fn discretize(&mut self, cs: &ContactSequence, t0: f64) -> Result<(), GridError> {
        let dt_nom = self.horizon / self.n as f64;
        let t_end = t0 + self.horizon;
        self.t0 = t0;
        // Events within half a nominal step of the horizon end are ignored.
        let mut n_events = 0;
        for (e, ev) in cs.events().iter().enumerate() {
            if ev.time <= t0 + TIME_EPS {
                return Err(GridError::EventBeforeStart {
                    event: e,
                    time: ev.time,
                    t0,
                });
            }
            if ev.time < t_end - 0.5 * dt_nom {
                n_events += 1;
            } else {
                break;
            }
        }
        if n_events > self.phase_n.capacity() {
            return Err(GridError::Capacity {
                needed: n_events,
                capacity: self.phase_n.capacity(),
            });
        }
        self.n_events = n_events;
        self.phase_n.clear();
        for k in 0..=n_events {
            let b0 = if k == 0 { t0 } else { cs.event(k - 1).time };
            let b1 = if k == n_events {
                t_end
            } else {
                cs.event(k).time
            };
            let inner = (1..self.n)
                .filter(|&j| {
                    let tj = t0 + j as f64 * dt_nom;
                    tj > b0 + TIME_EPS && tj < b1 - TIME_EPS
                })
                .count();
            self.phase_n.push(1 + inner);
        }
        self.rebuild(cs)
    }

    /// Re-spreads each phase's grids between the current event times (N_k fixed).
    pub fn respread(&mut self, cs: &ContactSequence) -> Result<(), GridError> {
        for e in 0..self.n_events {
            if cs.event(e).time <= self.t0 + TIME_EPS {
                return Err(GridError::EventBeforeStart {
                    event: e,
                    time: cs.event(e).time,
                    t0: self.t0,
                });
            }
        }
        self.rebuild(cs)
    }

    /// Sets explicit grid counts per phase (mesh refinement), then rebuilds.
    pub fn set_phase_grids(
        &mut self,
        cs: &ContactSequence,
        counts: &[usize],
    ) -> Result<(), GridError> {
        assert_eq!(counts.len(), self.n_events + 1, "one count per phase");
        for (k, &c) in counts.iter().enumerate() {
            self.phase_n[k] = c.max(1);
        }
        self.rebuild(cs)
    }

    fn rebuild(&mut self, cs: &ContactSequence) -> Result<(), GridError> {
        let ne = self.n_events;
        let t_end = self.t0 + self.horizon;
        let n_impacts = (0..ne)
            .filter(|&e| cs.event(e).kind == EventKind::Impact)
            .count();
        let needed: usize = self.phase_n.iter().sum::<usize>() + n_impacts + 1;
        if needed > self.grids.capacity() {
            return Err(GridError::Capacity {
                needed,
                capacity: self.grids.capacity(),
            });
        }
        self.phase_start.clear();
        self.phase_start.push(self.t0);
        for e in 0..ne {
            self.phase_start.push(cs.event(e).time);
        }
        self.phase_start.push(t_end);
        // phase_sto[k]: the duration of phase k depends on an STO event.
        self.phase_sto.clear();
        for k in 0..=ne {
            let start = k > 0 && cs.event(k - 1).sto;
            let end = k < ne && cs.event(k).sto;
            self.phase_sto.push(start || end);
        }
        self.phase_sto.push(false);

        self.grids.clear();
        self.event_grid.clear();
        for k in 0..=ne {
            let nk = self.phase_n[k];
            let b0 = self.phase_start[k];
            let dtk = (self.phase_start[k + 1] - b0) / nk as f64;
            let mut first_kind = StageKind::Intermediate;
            if k > 0 {
                let e = k - 1;
                match cs.event(e).kind {
                    EventKind::Impact => {
                        self.event_grid.push(self.grids.len());
                        let index = self.grids.len();
                        self.grids.push(GridInfo {
                            kind: StageKind::Impact,
                            index,
                            t: b0,
                            dt: 0.0,
                            dt_next: dtk,
                            phase: k,
                            stage_in_phase: 0,
                            n_grids_in_phase: nk,
                            event: Some(e),
                            switching: None,
                            sto: self.phase_sto[k],
                            sto_next: self.phase_sto[k + 1],
                        });
                    }
                    EventKind::Lift => {
                        self.event_grid.push(self.grids.len());
                        first_kind = StageKind::Lift;
                    }
                }
            }
            for j in 0..nk {
                let index = self.grids.len();
                let lift = j == 0 && first_kind == StageKind::Lift;
                self.grids.push(GridInfo {
                    kind: if lift {
                        StageKind::Lift
                    } else {
                        StageKind::Intermediate
                    },
                    index,
                    t: b0 + j as f64 * dtk,
                    dt: dtk,
                    dt_next: 0.0,
                    phase: k,
                    stage_in_phase: j,
                    n_grids_in_phase: nk,
                    event: if lift { Some(k - 1) } else { None },
                    switching: None,
                    sto: self.phase_sto[k],
                    sto_next: self.phase_sto[k + 1],
                });
            }
        }
        let index = self.grids.len();
        self.grids.push(GridInfo {
            kind: StageKind::Terminal,
            index,
            t: t_end,
            dt: 0.0,
            dt_next: 0.0,
            phase: ne,
            stage_in_phase: self.phase_n[ne],
            n_grids_in_phase: self.phase_n[ne],
            event: None,
            switching: None,
            sto: false,
            sto_next: false,
        });
        // dt_next and the switching-constraint placement.
        for i in 0..self.grids.len() - 1 {
            let next = self.grids[i + 1];
            self.grids[i].dt_next = if matches!(next.kind, StageKind::Impact | StageKind::Terminal)
            {
                0.0
            } else {
                next.dt
            };
        }
        for i in 0..self.grids.len() {
            if self.grids[i].kind == StageKind::Impact && i >= 2 {
                let (g0, g1) = (self.grids[i - 2], self.grids[i - 1]);
                let ok = |g: &GridInfo| matches!(g.kind, StageKind::Intermediate | StageKind::Lift);
                if ok(&g0) && ok(&g1) && g0.phase == g1.phase {
                    self.grids[i - 2].switching = self.grids[i].event;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::{ContactMask, ContactPhase};

    fn jump(t_lift: f64, t_td: f64) -> ContactSequence {
        let ground = ContactPhase::new(ContactMask::all(4), 0.5);
        let flight = ContactPhase::new(ContactMask::EMPTY, 0.5);
        let mut cs = ContactSequence::new(4, ground, 4).unwrap();
        cs.push_back(flight, t_lift, true).unwrap();
        cs.push_back(ground, t_td, true).unwrap();
        cs
    }

    #[test]
    fn a1_jump_has_23_grids() {
        let cs = jump(0.2, 0.5);
        let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
        td.discretize(&cs, 0.0).unwrap();
        assert_eq!(td.len(), 23);
        assert_eq!(
            (
                td.phase_n_grids(0),
                td.phase_n_grids(1),
                td.phase_n_grids(2)
            ),
            (5, 8, 8)
        );
        let g = td.grids();
        assert!((g[0].dt - 0.04).abs() < 1e-12);
        assert_eq!(g[5].kind, StageKind::Lift);
        assert!((g[5].t - 0.2).abs() < 1e-12);
        assert!((g[5].dt - 0.0375).abs() < 1e-12);
        assert_eq!(g[13].kind, StageKind::Impact);
        assert_eq!(g[13].dt, 0.0);
        assert!((g[13].t - 0.5).abs() < 1e-12);
        assert_eq!(g[22].kind, StageKind::Terminal);
        assert!((g[22].t - 0.8).abs() < 1e-12);
        // switching constraint two grids before the impact, at t = 0.425
        assert_eq!(g[11].switching, Some(1));
        assert!((g[11].t - 0.425).abs() < 1e-12);
        assert_eq!(g.iter().filter(|g| g.switching.is_some()).count(), 1);
        assert_eq!(g[12].dt_next, 0.0);
        assert!(g.iter().all(|g| g.kind == StageKind::Terminal || g.sto));
        assert!(!g[22].sto);
        assert!(!g[14].sto_next);
        assert!(g[0].sto_next);
    }

    #[test]
    fn grid_properties_random_events() {
        // Monotone times, consecutive grids meet, N_k counts, dt_k = D_k / N_k.
        let mut td = TimeDiscretization::new(1.0, 25, 8).unwrap();
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            let masks = [
                ContactMask::all(2),
                ContactMask::from_indices(&[0]),
                ContactMask::EMPTY,
            ];
            let mut cs = ContactSequence::new(2, ContactPhase::new(masks[0], 0.7), 8).unwrap();
            let mut t = 0.0;
            let mut cur = 0;
            for _ in 0..4 {
                t += 0.05 + 0.3 * rnd();
                let next = (cur + 1 + (rnd() * 2.0) as usize) % 3;
                cs.push_back(ContactPhase::new(masks[next], 0.7), t, rnd() < 0.5)
                    .unwrap();
                cur = next;
            }
            td.discretize(&cs, 0.0).unwrap();
            let g = td.grids();
            for w in g.windows(2) {
                assert!(w[1].t >= w[0].t - 1e-14);
                assert!((w[0].t + w[0].dt - w[1].t).abs() < 1e-12);
            }
            assert!((g.last().unwrap().t - 1.0).abs() < 1e-12);
            for k in 0..td.n_phases() {
                let n = g
                    .iter()
                    .filter(|x| {
                        x.phase == k && x.kind != StageKind::Impact && x.kind != StageKind::Terminal
                    })
                    .count();
                assert_eq!(n, td.phase_n_grids(k));
            }
            for e in 0..td.n_events() {
                let gi = td.event_grid(e);
                assert_eq!(g[gi].event, Some(e));
                assert!((g[gi].t - cs.event(e).time).abs() < 1e-12);
                let want = match cs.event(e).kind {
                    EventKind::Impact => StageKind::Impact,
                    EventKind::Lift => StageKind::Lift,
                };
                assert_eq!(g[gi].kind, want);
                if want == StageKind::Impact
                    && gi >= 2
                    && g[gi - 2].phase == g[gi - 1].phase
                    && g[gi - 2].kind != StageKind::Impact
                {
                    assert_eq!(g[gi - 2].switching, Some(e));
                }
            }
            // total intermediate grids: N plus one per event off the nominal grid
            let total: usize = (0..td.n_phases()).map(|k| td.phase_n_grids(k)).sum();
            assert!(total >= 25 && total <= 25 + td.n_events());
        }
    }

    #[test]
    fn respread_keeps_counts() {
        let mut cs = jump(0.2, 0.5);
        let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
        td.discretize(&cs, 0.0).unwrap();
        cs.set_event_time(0, 0.23).unwrap();
        cs.set_event_time(1, 0.47).unwrap();
        td.respread(&cs).unwrap();
        assert_eq!(td.len(), 23);
        let g = td.grids();
        assert!((g[0].dt - 0.23 / 5.0).abs() < 1e-12);
        assert!((g[5].dt - 0.24 / 8.0).abs() < 1e-12);
        assert!((g[13].t - 0.47).abs() < 1e-12);
        assert!((g[14].dt - 0.33 / 8.0).abs() < 1e-12);
    }

    #[test]
    fn event_near_end_dropped_and_before_start_rejected() {
        let cs = jump(0.2, 0.79);
        let mut td = TimeDiscretization::new(0.8, 20, 4).unwrap();
        td.discretize(&cs, 0.0).unwrap();
        assert_eq!(td.n_events(), 1);
        assert!(td.grids().iter().all(|g| g.kind != StageKind::Impact));
        assert_eq!(
            td.discretize(&cs, 0.3),
            Err(GridError::EventBeforeStart {
                event: 0,
                time: 0.2,
                t0: 0.3
            })
        );
    }
}
