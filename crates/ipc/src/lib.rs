//! kairos IPC: zero-copy sample types ([`msgs`]), service names ([`services`]) and typed
//! publish/subscribe and request/response ports over iceoryx2 `ipc::Service` ([`bus`]) with
//! schema checks, staleness helpers and dead-node cleanup.

pub mod bus;
pub mod msgs;
pub mod services;

pub use bus::{
    Bus, CleanupReport, IpcError, IpcSettings, NodeCounts, Publisher, RequestClient, RequestServer,
    Subscriber, cleanup_dead_nodes, count_nodes, prefix_files, remove_prefix_leftovers,
};
pub use msgs::*;
