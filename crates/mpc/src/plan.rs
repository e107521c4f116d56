//! The contact plan of the MPC: the events still ahead (lift-offs and
//! touch-downs of the requested jumps), event popping as they pass, and the
//! minimum dwell times of the phases in the horizon (robotoc-notes §6.4,
//! paper eq. 16).

use crate::pattern::JumpPattern;

/// Event times within this of a sample count as passed (robotoc: √ε).
pub const EVENT_EPS: f64 = 1.5e-8;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EventType {
    LiftOff,
    TouchDown,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedEvent {
    pub time: f64,
    pub kind: EventType,
    /// Jump this event belongs to (0-based).
    pub jump: u32,
}

/// Events ahead, in time order, plus what is needed for the dwell-time bounds.
#[derive(Clone, Debug)]
pub struct JumpPlan {
    events: Vec<PlannedEvent>,
    /// Events popped since the plan started.
    popped: usize,
    pattern: JumpPattern,
    /// Time at which each remaining event first lay inside the horizon (NaN: not yet).
    entered: Vec<f64>,
    /// Room behind each event at its entry: entry time + T − event time.
    room: Vec<f64>,
    /// Each remaining event's time as scheduled by `start` (STO cost reference).
    scheduled: Vec<f64>,
    horizon: f64,
}

impl JumpPlan {
    /// Storage for `max_jumps` jumps; no allocation afterwards.
    pub fn with_capacity(max_jumps: usize) -> Self {
        Self {
            events: Vec::with_capacity(2 * max_jumps),
            popped: 0,
            pattern: JumpPattern::default(),
            entered: Vec::with_capacity(2 * max_jumps),
            room: Vec::with_capacity(2 * max_jumps),
            scheduled: Vec::with_capacity(2 * max_jumps),
            horizon: 0.0,
        }
    }

    pub fn events(&self) -> &[PlannedEvent] {
        &self.events
    }
    pub fn is_empty(&self) -> bool {
        self.events.is_empty()
    }
    pub fn popped(&self) -> usize {
        self.popped
    }
    pub fn pattern(&self) -> &JumpPattern {
        &self.pattern
    }

    /// Schedules the jumps from `t` the way robotoc's `MPCJump::init` does: the
    /// first lift-off at t + T − ground − flying, the touch-down at t + T − ground;
    /// each later lift-off `ground_time` after the previous touch-down.
    pub fn start(&mut self, t: f64, horizon: f64, p: &JumpPattern) {
        self.events.clear();
        self.entered.clear();
        self.room.clear();
        self.scheduled.clear();
        self.horizon = horizon;
        self.popped = 0;
        self.pattern = p.clone();
        let mut lift = t + horizon - p.ground_time - p.flying_time;
        for j in 0..p.count {
            let td = lift + p.flying_time;
            self.events.push(PlannedEvent {
                time: lift,
                kind: EventType::LiftOff,
                jump: j,
            });
            self.events.push(PlannedEvent {
                time: td,
                kind: EventType::TouchDown,
                jump: j,
            });
            self.entered.push(f64::NAN);
            self.entered.push(f64::NAN);
            self.room.push(f64::NAN);
            self.room.push(f64::NAN);
            self.scheduled.push(lift);
            self.scheduled.push(td);
            lift = td + p.ground_time;
        }
        self.mark_entered(t, horizon);
    }

    fn mark_entered(&mut self, t: f64, horizon: f64) {
        for ((e, ent), room) in self
            .events
            .iter()
            .zip(&mut self.entered)
            .zip(&mut self.room)
        {
            if ent.is_nan() && e.time < t + horizon {
                *ent = t;
                *room = t + self.horizon - e.time;
            }
        }
    }

    /// Drops the events that fall before the next sample (`t + dt`); returns how many.
    pub fn pop_passed(&mut self, t: f64, dt: f64) -> usize {
        let mut n = 0;
        while let Some(e) = self.events.first() {
            if e.time + EVENT_EPS < t + dt {
                self.events.remove(0);
                self.entered.remove(0);
                self.room.remove(0);
                self.scheduled.remove(0);
                self.popped += 1;
                n += 1;
            } else {
                break;
            }
        }
        n
    }

    /// Events before the horizon end (those the OCP sees), after marking new entries.
    pub fn n_in_horizon(&mut self, t: f64, horizon: f64) -> usize {
        self.mark_entered(t, horizon);
        self.events
            .iter()
            .take_while(|e| e.time < t + horizon)
            .count()
    }

    /// Event times as scheduled at `start` (before any STO move).
    pub fn scheduled_times(&self) -> &[f64] {
        &self.scheduled
    }

    pub fn set_time(&mut self, e: usize, time: f64) {
        self.events[e].time = time;
    }

    /// Minimum dwell time of each phase in the horizon (`out[k]` for phase k,
    /// k = 0..=n_in_horizon); returns the phase count. Phase 0 gets `dt` (the next
    /// event stays after the next sample); a flight gets `min_flying_time`; a
    /// ground phase `min_ground_time`, and the LAST phase's bound grows by the time
    /// since its start event entered the horizon — one sampling period per update
    /// (paper eq. 16), so the receding horizon cannot keep pushing it later. The
    /// last phase starts from the smaller of its nominal minimum and the room
    /// it had when its event entered, less one sample: an event entering at the
    /// horizon end (a later jump) is then feasible at entry and stays within a
    /// sample of where it entered. Every bound is at most the pattern's
    /// duration less one sample (strictly feasible start).
    pub fn min_dwell_times(&mut self, t: f64, dt: f64, horizon: f64, out: &mut [f64]) -> usize {
        let n = self.n_in_horizon(t, horizon);
        out[0] = dt;
        for k in 1..=n {
            let ev = &self.events[k - 1];
            // Strictly inside the planned durations (one sample of margin): an
            // interior point needs a strictly feasible start.
            let p = &self.pattern;
            let nominal = match ev.kind {
                EventType::LiftOff => p.min_flying_time.min(p.flying_time - dt),
                EventType::TouchDown => p.min_ground_time.min(p.ground_time - dt),
            };
            out[k] = if k == n {
                nominal.min(self.room[k - 1] - dt).max(0.0) + (t - self.entered[k - 1])
            } else {
                nominal.max(0.0)
            };
        }
        n + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 0.8;
    const DT: f64 = 0.0025;

    #[test]
    fn schedule_matches_robotoc_init() {
        let mut p = JumpPattern::default();
        p.count = 2;
        let mut plan = JumpPlan::with_capacity(4);
        plan.start(1.0, T, &p);
        let ts: Vec<f64> = plan.events().iter().map(|e| e.time).collect();
        let want = [1.2, 1.5, 1.8, 2.1];
        for (a, b) in ts.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{ts:?}");
        }
        assert_eq!(plan.events()[2].kind, EventType::LiftOff);
        assert_eq!(plan.events()[3].jump, 1);
    }

    #[test]
    fn events_pop_when_they_fall_before_the_next_sample() {
        let mut plan = JumpPlan::with_capacity(1);
        plan.start(0.0, T, &JumpPattern::default());
        // Lift-off at 0.2: still ahead at t = 0.1975 + dt = 0.2 (not strictly before).
        assert_eq!(plan.pop_passed(0.2 - DT, DT), 0);
        assert_eq!(plan.pop_passed(0.2 - DT + 1e-6, DT), 1);
        assert_eq!(plan.popped(), 1);
        assert_eq!(plan.events()[0].kind, EventType::TouchDown);
        // A late sample pops everything that passed at once.
        assert_eq!(plan.pop_passed(0.9, DT), 1);
        assert!(plan.is_empty());
        assert_eq!(plan.pop_passed(1.0, DT), 0);
    }

    #[test]
    fn bounds_stay_strictly_inside_the_planned_durations() {
        // A guess whose ground and flight equal their minima (the study's grid).
        let p = JumpPattern {
            flying_time: 0.2,
            ground_time: 0.15,
            min_flying_time: 0.2,
            min_ground_time: 0.15,
            ..Default::default()
        };
        let mut plan = JumpPlan::with_capacity(1);
        plan.start(0.0, T, &p);
        let mut out = [0.0; 8];
        assert_eq!(plan.min_dwell_times(0.0, DT, T, &mut out), 3);
        assert!((out[1] - (0.2 - DT)).abs() < 1e-12, "{out:?}");
        assert!((out[2] - (0.15 - DT)).abs() < 1e-12, "{out:?}");
    }

    #[test]
    fn last_phase_dwell_grows_one_sample_per_update() {
        let p = JumpPattern::default();
        let mut plan = JumpPlan::with_capacity(1);
        plan.start(0.0, T, &p);
        let mut out = [0.0; 8];
        let mut prev: Option<f64> = None;
        for k in 0..40 {
            let t = k as f64 * DT;
            let n = plan.min_dwell_times(t, DT, T, &mut out);
            assert_eq!(n, 3);
            assert_eq!(out[0], DT);
            assert_eq!(out[1], p.min_flying_time);
            if let Some(pr) = prev {
                assert!((out[2] - pr - DT).abs() < 1e-12, "grows by dt");
            } else {
                assert_eq!(out[2], p.min_ground_time);
            }
            prev = Some(out[2]);
            // The implied latest touch-down stays fixed in absolute time: t + T − min.
            assert!((t + T - out[2] - (T - p.min_ground_time)).abs() < 1e-12);
        }
    }

    #[test]
    fn dwell_of_a_ground_phase_stops_growing_once_it_is_not_last() {
        let mut p = JumpPattern::default();
        p.count = 2;
        let mut plan = JumpPlan::with_capacity(2);
        plan.start(0.0, T, &p);
        let mut out = [0.0; 8];
        // Second lift-off (0.8) enters the horizon at t = 0.01 with 0.01 s of room
        // behind it: the new last phase (flight) starts from that room, not from
        // min_flying_time, which it could not satisfy.
        let n = plan.min_dwell_times(0.01, DT, T, &mut out);
        assert_eq!(n, 4);
        assert_eq!(out[2], p.min_ground_time, "between jumps: fixed bound");
        assert!((out[3] - (0.01 - DT)).abs() < 1e-12, "{out:?}");
        // Grows with the horizon: the latest lift-off stays one sample after 0.8
        // (where it entered).
        let n = plan.min_dwell_times(0.11, DT, T, &mut out);
        assert_eq!(n, 4);
        assert!((0.11 + T - out[3] - 0.8 - DT).abs() < 1e-12, "{out:?}");
        // Second touch-down (1.1) enters at t = 0.31: the flight is no longer last
        // (nominal bound), the landing phase starts from its room and grows.
        let n = plan.min_dwell_times(0.31, DT, T, &mut out);
        assert_eq!(n, 5);
        assert_eq!(out[3], p.min_flying_time);
        assert!((out[4] - (0.01 - DT)).abs() < 1e-12, "{out:?}");
        let n = plan.min_dwell_times(0.41, DT, T, &mut out);
        assert_eq!(n, 5);
        assert!((out[4] - (0.01 - DT) - 0.1).abs() < 1e-12);
    }
}
