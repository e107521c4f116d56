//! Real-time helpers for the kairos processes: the fixed worker pool used by stage-parallel OCP
//! evaluation, thread pinning / SCHED_FIFO / mlockall with graceful fallback, an absolute-time
//! periodic timer, deadline accounting, clocks (monotonic and lockstep), and the systemd notify
//! client with its heartbeat-gated watchdog (`notify`).

pub mod clock;
pub mod deadline;
pub mod notify;
pub mod pool;
pub mod sched;
pub mod timer;

pub use clock::{AnyClock, Clock, LockstepClock, MonotonicClock, monotonic_ns};
pub use deadline::{DeadlineMonitor, DeadlineSummary, Histogram};
pub use pool::{PoolError, PoolSettings, WorkerPool};
pub use sched::{RtError, RtReport, RtSettings, StepStatus, ThreadRtReport};
pub use timer::{PeriodicTimer, Tick};
