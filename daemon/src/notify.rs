//! systemd notify and watchdog: shared with a1-bridge and kairos-estimator in kairos-rt.

pub use kairos_rt::notify::*;
