#![allow(missing_docs)]
//! Contact sequence: phases of active contacts and the events between them.
//!
//! A phase is a set of active contacts (a [`ContactMask`]) with their target
//! positions (used by the Baumgarte term and, for contacts that touch down, by
//! the switching constraint) and friction coefficients. Between two phases lies
//! an event: an impact if any contact becomes active, else a lift.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Most contacts a robot may have (the mask is a `u8`).
pub const MAX_CONTACTS: usize = 8;

/// Active contacts as a bitset over the robot's contact list.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Default, Serialize, Deserialize)]
pub struct ContactMask(pub u8);

impl ContactMask {
    pub const EMPTY: Self = Self(0);

    /// All of the first `n` contacts active.
    pub fn all(n: usize) -> Self {
        assert!(n <= MAX_CONTACTS);
        Self(((1u16 << n) - 1) as u8)
    }

    pub fn from_indices(idx: &[usize]) -> Self {
        let mut m = Self::EMPTY;
        for &i in idx {
            m = m.with(i, true);
        }
        m
    }

    #[inline]
    pub fn is_active(self, i: usize) -> bool {
        i < MAX_CONTACTS && self.0 & (1 << i) != 0
    }

    #[inline]
    pub fn with(self, i: usize, active: bool) -> Self {
        assert!(i < MAX_CONTACTS);
        if active {
            Self(self.0 | (1 << i))
        } else {
            Self(self.0 & !(1 << i))
        }
    }

    #[inline]
    pub fn count(self) -> usize {
        self.0.count_ones() as usize
    }

    #[inline]
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// Contacts active in `self` but not in `other`.
    #[inline]
    pub fn minus(self, other: Self) -> Self {
        Self(self.0 & !other.0)
    }

    /// Active contact indices in increasing order (the stacking order of forces).
    pub fn iter(self) -> impl Iterator<Item = usize> {
        (0..MAX_CONTACTS).filter(move |&i| self.is_active(i))
    }
}

/// One phase: which contacts are active, where they are, their friction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactPhase {
    pub mask: ContactMask,
    /// World positions of the contact points (meaningful for active contacts).
    pub positions: [[f64; 3]; MAX_CONTACTS],
    /// Friction coefficient per contact.
    pub friction: [f64; MAX_CONTACTS],
}

impl ContactPhase {
    pub fn new(mask: ContactMask, friction: f64) -> Self {
        Self {
            mask,
            positions: [[0.0; 3]; MAX_CONTACTS],
            friction: [friction; MAX_CONTACTS],
        }
    }
}

/// Kind of a discrete event. A mixed event (some lift, some touch down) is an impact.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    Impact,
    Lift,
}

/// The switch from phase `e` to phase `e + 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactEvent {
    pub time: f64,
    /// Whether this event's time is a decision variable (STO).
    pub sto: bool,
    pub kind: EventKind,
    /// Contacts that become active (impulses act on these).
    pub impact_mask: ContactMask,
    /// Contacts that become inactive.
    pub lift_mask: ContactMask,
}

#[derive(Debug, Error, PartialEq)]
pub enum ContactError {
    #[error("contact index {index} out of range (robot has {n_contacts} contacts)")]
    ContactIndex { index: usize, n_contacts: usize },
    #[error("event {event}: time {time} is not after the previous event time {previous}")]
    NonIncreasingTime {
        event: usize,
        time: f64,
        previous: f64,
    },
    #[error("event {event}: the contact mask does not change")]
    NoChange { event: usize },
    #[error("event {event} does not exist ({n_events} events)")]
    NoSuchEvent { event: usize, n_events: usize },
    #[error("phase {phase}: friction coefficient of contact {contact} is {value}, must be > 0")]
    Friction {
        phase: usize,
        contact: usize,
        value: f64,
    },
    #[error("event {event}: time {time} is not finite")]
    NonFiniteTime { event: usize, time: f64 },
}

/// Phases and events, ordered in time. `phases.len() == events.len() + 1`.
#[derive(Clone, Debug)]
pub struct ContactSequence {
    n_contacts: usize,
    phases: Vec<ContactPhase>,
    events: Vec<ContactEvent>,
}

impl ContactSequence {
    /// A sequence with one phase. `capacity` events are reserved so that an MPC
    /// can push and pop without allocating.
    pub fn new(
        n_contacts: usize,
        initial: ContactPhase,
        capacity: usize,
    ) -> Result<Self, ContactError> {
        if n_contacts > MAX_CONTACTS {
            return Err(ContactError::ContactIndex {
                index: n_contacts,
                n_contacts: MAX_CONTACTS,
            });
        }
        let mut phases = Vec::with_capacity(capacity + 1);
        let events = Vec::with_capacity(capacity);
        check_phase(n_contacts, 0, &initial)?;
        phases.push(initial);
        Ok(Self {
            n_contacts,
            phases,
            events,
        })
    }

    pub fn n_contacts(&self) -> usize {
        self.n_contacts
    }
    pub fn n_phases(&self) -> usize {
        self.phases.len()
    }
    pub fn n_events(&self) -> usize {
        self.events.len()
    }
    pub fn phase(&self, k: usize) -> &ContactPhase {
        &self.phases[k]
    }
    pub fn event(&self, e: usize) -> &ContactEvent {
        &self.events[e]
    }
    pub fn events(&self) -> &[ContactEvent] {
        &self.events
    }
    pub fn phases(&self) -> &[ContactPhase] {
        &self.phases
    }

    /// Appends a phase that starts at `time`.
    pub fn push_back(
        &mut self,
        phase: ContactPhase,
        time: f64,
        sto: bool,
    ) -> Result<(), ContactError> {
        let e = self.events.len();
        if !time.is_finite() {
            return Err(ContactError::NonFiniteTime { event: e, time });
        }
        check_phase(self.n_contacts, self.phases.len(), &phase)?;
        if let Some(prev) = self.events.last() {
            if time <= prev.time {
                return Err(ContactError::NonIncreasingTime {
                    event: e,
                    time,
                    previous: prev.time,
                });
            }
        }
        let pre = self.phases.last().expect("at least one phase").mask;
        let impact_mask = phase.mask.minus(pre);
        let lift_mask = pre.minus(phase.mask);
        let kind = if !impact_mask.is_empty() {
            EventKind::Impact
        } else if !lift_mask.is_empty() {
            EventKind::Lift
        } else {
            return Err(ContactError::NoChange { event: e });
        };
        self.events.push(ContactEvent {
            time,
            sto,
            kind,
            impact_mask,
            lift_mask,
        });
        self.phases.push(phase);
        Ok(())
    }

    /// Drops the first phase and the event that ends it (the MPC passed it).
    pub fn pop_front(&mut self) {
        if !self.events.is_empty() {
            self.events.remove(0);
            self.phases.remove(0);
        }
    }

    pub fn pop_back(&mut self) {
        if !self.events.is_empty() {
            self.events.pop();
            self.phases.pop();
        }
    }

    /// Moves event `e` (the STO update). Keeps the order strict.
    pub fn set_event_time(&mut self, e: usize, time: f64) -> Result<(), ContactError> {
        let n = self.events.len();
        if e >= n {
            return Err(ContactError::NoSuchEvent {
                event: e,
                n_events: n,
            });
        }
        if !time.is_finite() {
            return Err(ContactError::NonFiniteTime { event: e, time });
        }
        if e > 0 && time <= self.events[e - 1].time {
            return Err(ContactError::NonIncreasingTime {
                event: e,
                time,
                previous: self.events[e - 1].time,
            });
        }
        if e + 1 < n && self.events[e + 1].time <= time {
            return Err(ContactError::NonIncreasingTime {
                event: e + 1,
                time: self.events[e + 1].time,
                previous: time,
            });
        }
        self.events[e].time = time;
        Ok(())
    }

    /// Sets the contact positions of phase `k`; the touch-down targets of the
    /// event starting phase `k` are these positions.
    pub fn set_positions(&mut self, k: usize, positions: &[[f64; 3]]) {
        for (i, p) in positions.iter().enumerate().take(self.n_contacts) {
            self.phases[k].positions[i] = *p;
        }
    }

    pub fn set_friction(&mut self, k: usize, mu: f64) -> Result<(), ContactError> {
        if !(mu > 0.0 && mu.is_finite()) {
            return Err(ContactError::Friction {
                phase: k,
                contact: 0,
                value: mu,
            });
        }
        self.phases[k].friction = [mu; MAX_CONTACTS];
        Ok(())
    }

    /// Touch-down target of contact `i` at event `e` (post-event phase positions).
    pub fn touchdown_position(&self, e: usize, i: usize) -> [f64; 3] {
        self.phases[e + 1].positions[i]
    }
}

fn check_phase(n_contacts: usize, k: usize, p: &ContactPhase) -> Result<(), ContactError> {
    for i in 0..MAX_CONTACTS {
        if p.mask.is_active(i) && i >= n_contacts {
            return Err(ContactError::ContactIndex {
                index: i,
                n_contacts,
            });
        }
        if i < n_contacts && !(p.friction[i] > 0.0 && p.friction[i].is_finite()) {
            return Err(ContactError::Friction {
                phase: k,
                contact: i,
                value: p.friction[i],
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_ops() {
        let m = ContactMask::from_indices(&[0, 2, 3]);
        assert_eq!(m.count(), 3);
        assert_eq!(m.iter().collect::<Vec<_>>(), vec![0, 2, 3]);
        assert_eq!(
            m.minus(ContactMask::from_indices(&[2]))
                .iter()
                .collect::<Vec<_>>(),
            vec![0, 3]
        );
        assert_eq!(ContactMask::all(4).0, 0b1111);
        assert!(!m.is_active(1));
    }

    #[test]
    fn jump_sequence_events() {
        let ground = ContactPhase::new(ContactMask::all(4), 0.5);
        let flight = ContactPhase::new(ContactMask::EMPTY, 0.5);
        let mut cs = ContactSequence::new(4, ground, 4).unwrap();
        cs.push_back(flight, 0.2, true).unwrap();
        cs.push_back(ground, 0.5, true).unwrap();
        assert_eq!(cs.event(0).kind, EventKind::Lift);
        assert_eq!(cs.event(0).lift_mask, ContactMask::all(4));
        assert_eq!(cs.event(1).kind, EventKind::Impact);
        assert_eq!(cs.event(1).impact_mask, ContactMask::all(4));
        assert_eq!(
            cs.push_back(flight, 0.4, false),
            Err(ContactError::NonIncreasingTime {
                event: 2,
                time: 0.4,
                previous: 0.5
            })
        );
        assert_eq!(
            cs.push_back(ground, 0.9, false),
            Err(ContactError::NoChange { event: 2 })
        );
        assert!(cs.set_event_time(0, 0.55).is_err());
        cs.set_event_time(0, 0.25).unwrap();
        cs.pop_front();
        assert_eq!(cs.n_phases(), 2);
        assert_eq!(cs.event(0).kind, EventKind::Impact);
    }

    #[test]
    fn mixed_event_is_impact() {
        let a = ContactPhase::new(ContactMask::from_indices(&[0, 3]), 0.5);
        let b = ContactPhase::new(ContactMask::from_indices(&[1, 2]), 0.5);
        let mut cs = ContactSequence::new(4, a, 1).unwrap();
        cs.push_back(b, 0.1, false).unwrap();
        assert_eq!(cs.event(0).kind, EventKind::Impact);
        assert_eq!(cs.event(0).impact_mask, ContactMask::from_indices(&[1, 2]));
        assert_eq!(cs.event(0).lift_mask, ContactMask::from_indices(&[0, 3]));
    }

    #[test]
    fn bad_contact_index_named() {
        let a = ContactPhase::new(ContactMask::from_indices(&[5]), 0.5);
        assert_eq!(
            ContactSequence::new(4, a, 0).unwrap_err(),
            ContactError::ContactIndex {
                index: 5,
                n_contacts: 4
            }
        );
    }
}
