//! The simulated A1 behind the real UDP protocol.
