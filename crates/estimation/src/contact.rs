//! Per-leg contact decision from the estimated normal foot force (hysteresis and debounce in
//! force space, optional gating by the planned schedule) and robot-level flight/landing events.

use serde::{Deserialize, Serialize};

use crate::legs::NUM_LEGS;
use crate::settings::SettingsError;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactSettings {
    /// Contact ON when f_n ≥ this (N) ...
    pub force_on: f64,
    /// ... for this many consecutive samples.
    pub samples_on: u32,
    /// Contact OFF when f_n ≤ this (N) ...
    pub force_off: f64,
    /// ... for this many consecutive samples.
    pub samples_off: u32,
    /// Logistic probability p = 1/(1 + exp(−β1 f_n − β0)); diagnostic only.
    pub logistic_beta0: f64,
    pub logistic_beta1: f64,
    /// Accept a touch-down only while the schedule says the leg may land.
    pub schedule_gating: bool,
    /// Robot touch-down: two legs ON within this window (s) ...
    pub touchdown_pair_window: f64,
    /// ... or one leg ON and a vertical specific force above this many g.
    pub touchdown_spike_g: f64,
    /// Robot "landed": at least this many legs ON after a touch-down.
    pub landed_legs: usize,
}

impl Default for ContactSettings {
    fn default() -> Self {
        Self {
            force_on: 20.0,
            samples_on: 2,
            force_off: 10.0,
            samples_off: 3,
            logistic_beta0: -30.0,
            logistic_beta1: 2.0,
            schedule_gating: false,
            touchdown_pair_window: 0.03,
            touchdown_spike_g: 1.5,
            landed_legs: 3,
        }
    }
}

impl ContactSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        let bad = |f: &'static str| Err(SettingsError::BadValue(f));
        if !(self.force_on.is_finite() && self.force_off.is_finite()) {
            return bad("contact.force_on/force_off");
        }
        if self.force_off >= self.force_on {
            return bad("contact.force_off (must be below force_on)");
        }
        if self.samples_on == 0 {
            return bad("contact.samples_on");
        }
        if self.samples_off == 0 {
            return bad("contact.samples_off");
        }
        if !(self.touchdown_pair_window >= 0.0) {
            return bad("contact.touchdown_pair_window");
        }
        if !(self.touchdown_spike_g > 0.0) {
            return bad("contact.touchdown_spike_g");
        }
        if !(1..=NUM_LEGS).contains(&self.landed_legs) {
            return bad("contact.landed_legs");
        }
        Ok(())
    }

    pub fn probability(&self, force_normal: f64) -> f64 {
        let p = 1.0 / (1.0 + (-self.logistic_beta1 * force_normal - self.logistic_beta0).exp());
        if p.is_finite() { p } else { 0.0 }
    }
}

/// A contact switch of one leg, stamped with the first sample of the debounce run.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum LegEvent {
    #[default]
    None,
    TouchDown {
        stamp: f64,
    },
    LiftOff {
        stamp: f64,
    },
}

/// Robot-level events of this tick (stamps in seconds).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RobotEvents {
    /// All legs OFF.
    pub takeoff: Option<f64>,
    /// First two legs ON within the pair window (or one leg plus an impact spike); stamped with
    /// the earliest of them.
    pub touchdown: Option<f64>,
    /// `landed_legs` legs ON after a touch-down.
    pub landed: Option<f64>,
}

#[derive(Clone, Copy, Debug, Default)]
struct LegState {
    contact: bool,
    run: u32,
    run_start: f64,
    since: f64,
}

#[derive(Clone, Debug)]
pub struct ContactDetector {
    pub settings: ContactSettings,
    legs: [LegState; NUM_LEGS],
    airborne: bool,
    landing_pending: bool,
    /// Touch-down stamps of legs that landed since take-off.
    flight_td: [Option<f64>; NUM_LEGS],
}

impl ContactDetector {
    pub fn new(settings: ContactSettings) -> Self {
        Self {
            settings,
            legs: [LegState::default(); NUM_LEGS],
            airborne: false,
            landing_pending: false,
            flight_td: [None; NUM_LEGS],
        }
    }

    /// Force the contact state (initialisation).
    pub fn reset(&mut self, contact: [bool; NUM_LEGS], stamp: f64) {
        for (l, &c) in self.legs.iter_mut().zip(&contact) {
            *l = LegState {
                contact: c,
                run: 0,
                run_start: stamp,
                since: stamp,
            };
        }
        self.airborne = !contact.iter().any(|&c| c);
        self.landing_pending = false;
        self.flight_td = [None; NUM_LEGS];
    }

    pub fn contact(&self) -> [bool; NUM_LEGS] {
        self.legs.map(|l| l.contact)
    }

    /// Stamp of leg `j`'s last switch.
    pub fn since(&self, j: usize) -> f64 {
        self.legs[j].since
    }

    pub fn airborne(&self) -> bool {
        self.airborne
    }

    /// One sample. `force_normal[j] = None` (unknown, e.g. bad joint data) holds leg j.
    /// `may_land[j]` is the schedule's permission, used when `schedule_gating` is on.
    /// `vertical_specific_force` is the world-z specific force (m/s²) for the spike cue.
    pub fn update(
        &mut self,
        stamp: f64,
        force_normal: [Option<f64>; NUM_LEGS],
        may_land: [bool; NUM_LEGS],
        vertical_specific_force: f64,
    ) -> ([LegEvent; NUM_LEGS], RobotEvents) {
        let s = &self.settings;
        let mut events = [LegEvent::None; NUM_LEGS];
        for j in 0..NUM_LEGS {
            let Some(f) = force_normal[j].filter(|f| f.is_finite()) else {
                self.legs[j].run = 0;
                continue;
            };
            let l = &mut self.legs[j];
            let wants_switch = if l.contact {
                f <= s.force_off
            } else {
                f >= s.force_on && (!s.schedule_gating || may_land[j])
            };
            if !wants_switch {
                l.run = 0;
                continue;
            }
            if l.run == 0 {
                l.run_start = stamp;
            }
            l.run += 1;
            let needed = if l.contact {
                s.samples_off
            } else {
                s.samples_on
            };
            if l.run >= needed {
                l.contact = !l.contact;
                l.run = 0;
                l.since = l.run_start;
                events[j] = if l.contact {
                    LegEvent::TouchDown { stamp: l.run_start }
                } else {
                    LegEvent::LiftOff { stamp: l.run_start }
                };
            }
        }

        let mut robot = RobotEvents::default();
        let n_on = self.legs.iter().filter(|l| l.contact).count();
        if !self.airborne && n_on == 0 {
            self.airborne = true;
            self.landing_pending = false;
            self.flight_td = [None; NUM_LEGS];
            let last_off = self
                .legs
                .iter()
                .map(|l| l.since)
                .fold(f64::NEG_INFINITY, f64::max);
            robot.takeoff = Some(last_off);
        } else if self.airborne {
            for j in 0..NUM_LEGS {
                match events[j] {
                    LegEvent::TouchDown { stamp } => self.flight_td[j] = Some(stamp),
                    LegEvent::LiftOff { .. } => self.flight_td[j] = None,
                    LegEvent::None => {}
                }
            }
            let mut td = [f64::INFINITY; NUM_LEGS];
            let mut k = 0;
            for t in self.flight_td.iter().flatten() {
                td[k] = *t;
                k += 1;
            }
            td[..k].sort_by(f64::total_cmp);
            let pair = (1..k)
                .find(|&i| td[i] - td[i - 1] <= s.touchdown_pair_window)
                .map(|i| td[i - 1]);
            let spike =
                (k >= 1 && vertical_specific_force > s.touchdown_spike_g * 9.81).then(|| td[0]);
            // Fallback: enough legs ON, however spread out.
            let many = (k >= s.landed_legs).then(|| td[0]);
            if let Some(t) = pair.or(spike).or(many) {
                robot.touchdown = Some(t);
                self.airborne = false;
                self.landing_pending = true;
            }
        }
        if self.landing_pending && n_on >= s.landed_legs {
            robot.landed = Some(stamp);
            self.landing_pending = false;
        }
        (events, robot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(det: &mut ContactDetector, t: f64, f: [f64; 4]) -> ([LegEvent; 4], RobotEvents) {
        det.update(t, f.map(Some), [true; 4], 9.81)
    }

    #[test]
    fn hysteresis_and_debounce() {
        let mut det = ContactDetector::new(ContactSettings::default());
        det.reset([false; 4], 0.0);
        // 15 N sits between the thresholds: never switches on.
        for k in 0..10 {
            run(&mut det, k as f64 * 1e-3, [15.0; 4]);
        }
        assert_eq!(det.contact(), [false; 4]);
        // A single-sample spike is debounced away.
        run(&mut det, 0.010, [25.0, 0.0, 0.0, 0.0]);
        run(&mut det, 0.011, [15.0, 0.0, 0.0, 0.0]);
        assert!(!det.contact()[0]);
        // Two samples above f_on switch on, stamped with the first of them.
        run(&mut det, 0.012, [25.0, 0.0, 0.0, 0.0]);
        let (ev, _) = run(&mut det, 0.013, [25.0, 0.0, 0.0, 0.0]);
        assert_eq!(ev[0], LegEvent::TouchDown { stamp: 0.012 });
        // Dropping to 15 N (inside the band) keeps contact; two samples ≤ f_off do not yet release.
        run(&mut det, 0.014, [15.0, 0.0, 0.0, 0.0]);
        run(&mut det, 0.015, [5.0, 0.0, 0.0, 0.0]);
        run(&mut det, 0.016, [5.0, 0.0, 0.0, 0.0]);
        assert!(det.contact()[0]);
        let (ev, _) = run(&mut det, 0.017, [5.0, 0.0, 0.0, 0.0]);
        assert_eq!(ev[0], LegEvent::LiftOff { stamp: 0.015 });
    }

    #[test]
    fn schedule_gating_blocks_early_touchdown_but_never_creates_contact() {
        let s = ContactSettings {
            schedule_gating: true,
            ..Default::default()
        };
        let mut det = ContactDetector::new(s);
        det.reset([false; 4], 0.0);
        for k in 0..5 {
            det.update(k as f64 * 1e-3, [Some(40.0); 4], [false; 4], 9.81);
        }
        assert_eq!(det.contact(), [false; 4]);
        for k in 5..10 {
            det.update(k as f64 * 1e-3, [Some(0.0); 4], [true; 4], 9.81);
        }
        assert_eq!(det.contact(), [false; 4]);
        det.update(0.010, [Some(40.0); 4], [true; 4], 9.81);
        det.update(0.011, [Some(40.0); 4], [true; 4], 9.81);
        assert_eq!(det.contact(), [true; 4]);
    }

    #[test]
    fn flight_and_landing_events() {
        let mut det = ContactDetector::new(ContactSettings::default());
        det.reset([true; 4], 0.0);
        let mut takeoff = None;
        let mut touchdown = None;
        let mut landed = None;
        for k in 0..400 {
            let t = k as f64 * 1e-3;
            // Lift-off at 0.1 s, flight, legs land at 0.30 (FR), 0.305 (FL), 0.31 (RR, RL).
            let td = [0.30, 0.305, 0.31, 0.31];
            let f = td.map(|ti| if t < 0.1 || t >= ti { 30.0 } else { 0.0 });
            let (_, ev) = run(&mut det, t, f);
            takeoff = takeoff.or(ev.takeoff);
            touchdown = touchdown.or(ev.touchdown);
            landed = landed.or(ev.landed);
            if (0.11..0.299).contains(&t) {
                assert!(det.airborne());
            }
        }
        assert_eq!(takeoff, Some(0.1));
        assert_eq!(touchdown, Some(0.30));
        assert!(
            landed.is_some_and(|t| (t - 0.311).abs() < 1e-9),
            "{landed:?}"
        );
        // A lone leg without a second one within the window does not make a touch-down.
        det.reset([false; 4], 0.0);
        let mut td = None;
        for k in 0..100 {
            let t = k as f64 * 1e-3;
            let f = [30.0, if t > 0.05 { 30.0 } else { 0.0 }, 0.0, 0.0];
            let (_, ev) = run(&mut det, t, f);
            if t < 0.049 {
                assert!(ev.touchdown.is_none());
            }
            td = td.or(ev.touchdown);
        }
        assert_eq!(td, None, "legs 50 ms apart are outside the 30 ms window");
    }
}
