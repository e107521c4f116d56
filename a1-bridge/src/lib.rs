//! A1 low-level UDP bridge with a safety layer.
//!
//! * [`wire`]: byte-exact codec of the 610-byte LowCmd and 771-byte LowState (PROTOCOL.md §2),
//!   with [`crc`] the SDK's CRC32 variant. Used by the bridge and by the simulated A1.
//! * [`order`]: the single mapping between SDK motor order (FR, FL, RR, RL) and model joint
//!   order (FL, FR, RL, RR).

pub mod config;
pub mod crc;
pub mod link;
pub mod order;
pub mod run;
pub mod safety;
pub mod wire;
