//! Test support shared by the kairos crates (dev-dependency only).
//!
//! - [`alloc`]: a counting global allocator; counts per thread, so parallel tests in one binary
//!   do not see each other's allocations.
//! - [`process`]: child processes killed on drop, banner parsing, SIGTERM, bounded waits.
//! - [`loopback`]: spawning `a1-sim` and `a1-bridge` the way the loopback tests do.
//! - `ipc` (feature `ipc`): an iceoryx2 prefix whose files are removed at teardown.

pub mod alloc;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod loopback;
pub mod process;

pub use alloc::{CountingAlloc, count_allocations, count_tracked, track_current_thread};
