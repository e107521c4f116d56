//! Per-thread and per-process real-time setup: pinning, SCHED_FIFO, mlockall, timer slack,
//! PREEMPT_RT detection. Every step degrades gracefully: it reports what it achieved (and the
//! errno when the kernel refused) and logs a warning, so an unprivileged run still works.

use serde::{Deserialize, Serialize};

/// Outcome of one real-time setup step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepStatus {
    /// The settings did not ask for this step.
    NotRequested,
    /// Done as requested.
    Applied,
    /// Done in a weaker form (e.g. `mlockall` without `MCL_FUTURE` under a small RLIMIT_MEMLOCK).
    Degraded,
    /// The kernel refused; `errno` says why (EPERM: no CAP_SYS_NICE / RLIMIT_RTPRIO, ...).
    Refused { errno: i32 },
    /// The request itself was invalid here (core not in the affinity mask, priority out of range).
    Invalid,
}

impl StepStatus {
    /// True when the step was asked for and not fully achieved.
    pub fn is_shortfall(self) -> bool {
        !matches!(self, StepStatus::NotRequested | StepStatus::Applied)
    }
}

/// What a thread achieved of its real-time request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ThreadRtReport {
    pub core: Option<usize>,
    pub pin: StepStatus,
    pub fifo_priority: Option<i32>,
    pub fifo: StepStatus,
}

/// What the process achieved of its real-time request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtReport {
    /// PREEMPT_RT kernel detected (`/sys/kernel/realtime` or `uname -v`).
    pub preempt_rt: bool,
    pub mlock: StepStatus,
    /// `PR_SET_TIMERSLACK` to 1 ns, used when FIFO is refused (SCHED_OTHER has 50 µs slack).
    pub timer_slack: StepStatus,
    pub thread: ThreadRtReport,
}

impl RtReport {
    /// True when every requested step was fully applied.
    pub fn fully_real_time(&self) -> bool {
        !self.mlock.is_shortfall()
            && !self.thread.pin.is_shortfall()
            && !self.thread.fifo.is_shortfall()
    }
}

/// Real-time request for the calling thread (and, for `lock_memory`, the process).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtSettings {
    /// Core to pin the calling thread to; `None` leaves the affinity alone.
    pub core: Option<usize>,
    /// SCHED_FIFO priority (1..=98); `None` keeps SCHED_OTHER.
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` (only `MCL_CURRENT` under a finite RLIMIT_MEMLOCK).
    pub lock_memory: bool,
    /// Fail instead of degrading when a requested step is refused.
    pub require_rt: bool,
}

impl Default for RtSettings {
    fn default() -> Self {
        Self {
            core: None,
            fifo_priority: None,
            lock_memory: false,
            require_rt: false,
        }
    }
}

/// Errors of the real-time setup.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum RtError {
    #[error("rt settings: fifo_priority {0} out of range 1..=98")]
    BadPriority(i32),
    #[error("rt settings: core {core} is not in this process's affinity mask {allowed:?}")]
    BadCore { core: usize, allowed: Vec<usize> },
    #[error("real time required (require_rt) but step `{step}` was not achieved: {status:?}")]
    Required {
        step: &'static str,
        status: StepStatus,
    },
}

impl RtSettings {
    pub fn validate(&self) -> Result<(), RtError> {
        if let Some(p) = self.fifo_priority {
            validate_priority(p)?;
        }
        if let Some(c) = self.core {
            validate_core(c)?;
        }
        Ok(())
    }
}

pub(crate) fn validate_priority(p: i32) -> Result<(), RtError> {
    if (1..=98).contains(&p) {
        Ok(())
    } else {
        Err(RtError::BadPriority(p))
    }
}

/// Cores in the calling thread's affinity mask.
pub fn allowed_cores() -> Vec<usize> {
    core_affinity::get_core_ids()
        .unwrap_or_default()
        .into_iter()
        .map(|c| c.id)
        .collect()
}

/// Number of configured CPUs (valid core ids are `0..n`).
pub fn configured_cores() -> usize {
    // SAFETY: plain sysconf query.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    if n > 0 { n as usize } else { 1 }
}

// Checked against the configured CPUs, not the caller's mask: a thread spawned by a pinned
// thread inherits that pin and must still be able to move to its own core.
pub(crate) fn validate_core(c: usize) -> Result<(), RtError> {
    if c < configured_cores() && c < libc::CPU_SETSIZE as usize {
        Ok(())
    } else {
        Err(RtError::BadCore {
            core: c,
            allowed: (0..configured_cores()).collect(),
        })
    }
}

fn last_errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Pins the calling thread to `core` (the kernel refuses cores outside the process's cpuset,
/// e.g. systemd `CPUAffinity=`/`AllowedCPUs=`, with EINVAL).
pub fn pin_current_thread(core: usize) -> StepStatus {
    if validate_core(core).is_err() {
        tracing::warn!(core, "rt: cannot pin, no such core");
        return StepStatus::Invalid;
    }
    // SAFETY: cpu_set_t is plain data; CPU_SET index checked above; syscall on this thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        StepStatus::Applied
    } else {
        let errno = last_errno();
        tracing::warn!(core, errno, "rt: pinning refused");
        StepStatus::Refused { errno }
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority`.
pub fn set_current_thread_fifo(priority: i32) -> StepStatus {
    if validate_priority(priority).is_err() {
        return StepStatus::Invalid;
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall wrapper on the calling thread with a valid param struct.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        StepStatus::Applied
    } else {
        tracing::warn!(
            priority,
            errno = rc,
            "rt: SCHED_FIFO refused (needs CAP_SYS_NICE or RLIMIT_RTPRIO, e.g. systemd LimitRTPRIO=); staying SCHED_OTHER"
        );
        StepStatus::Refused { errno: rc }
    }
}

/// Makes the calling thread an ordinary one: SCHED_OTHER, allowed on `cores` (e.g. the
/// process's mask taken before the control thread pinned itself). A helper spawned by a pinned
/// SCHED_FIFO thread inherits both, and on a busy control core it would starve.
pub fn demote_current_thread(cores: &[usize]) -> StepStatus {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall wrapper on the calling thread with a valid param struct.
    let rc =
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
    if rc != 0 {
        return StepStatus::Refused { errno: rc };
    }
    if cores.iter().any(|&c| validate_core(c).is_err()) || cores.is_empty() {
        return StepStatus::Invalid;
    }
    // SAFETY: cpu_set_t is plain data; every index checked above; syscall on this thread.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cores {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        StepStatus::Applied
    } else {
        StepStatus::Refused {
            errno: last_errno(),
        }
    }
}

/// Scheduling policy of the calling thread (`libc::SCHED_*`).
pub fn current_thread_policy() -> i32 {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: out-pointers are valid locals.
    unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    policy
}

/// Sets the calling thread's timer slack to 1 ns (SCHED_OTHER default is 50 µs).
pub fn set_timer_slack_1ns() -> StepStatus {
    // SAFETY: prctl with integer arguments.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if rc == 0 {
        StepStatus::Applied
    } else {
        StepStatus::Refused {
            errno: last_errno(),
        }
    }
}

/// Locks the process's memory. Uses `MCL_FUTURE` only when RLIMIT_MEMLOCK is unlimited or we
/// are root: under a small limit every later mmap (thread stack, shm segment) would fail with
/// EAGAIN and abort the process (ipc-rt.md §3.3).
pub fn lock_memory() -> StepStatus {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: valid out-pointer.
    unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) };
    // SAFETY: no arguments.
    let root = unsafe { libc::geteuid() } == 0;
    let future_ok = root || lim.rlim_cur == libc::RLIM_INFINITY;
    let flags = if future_ok {
        libc::MCL_CURRENT | libc::MCL_FUTURE
    } else {
        libc::MCL_CURRENT
    };
    // SAFETY: plain syscall.
    let rc = unsafe { libc::mlockall(flags) };
    if rc != 0 {
        let errno = last_errno();
        tracing::warn!(
            errno,
            "rt: mlockall refused (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity); memory may page-fault"
        );
        return StepStatus::Refused { errno };
    }
    #[cfg(target_env = "gnu")]
    // SAFETY: glibc tunables; keep freed memory mapped so it is never re-faulted.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
        libc::mallopt(libc::M_MMAP_MAX, 0);
    }
    if future_ok {
        StepStatus::Applied
    } else {
        tracing::warn!(
            limit = lim.rlim_cur,
            "rt: RLIMIT_MEMLOCK is finite, locked current memory only (no MCL_FUTURE)"
        );
        StepStatus::Degraded
    }
}

/// PREEMPT_RT detection as ros2_control does it: `/sys/kernel/realtime` == 1, else `uname -v`
/// containing `PREEMPT_RT`.
pub fn detect_preempt_rt() -> bool {
    if let Ok(s) = std::fs::read_to_string("/sys/kernel/realtime") {
        if s.trim() == "1" {
            return true;
        }
    }
    // SAFETY: utsname is plain old data, filled by the kernel.
    let mut u: libc::utsname = unsafe { std::mem::zeroed() };
    // SAFETY: valid out-pointer.
    if unsafe { libc::uname(&mut u) } != 0 {
        return false;
    }
    // SAFETY: the kernel NUL-terminates the field.
    let v = unsafe { std::ffi::CStr::from_ptr(u.version.as_ptr()) };
    v.to_string_lossy().contains("PREEMPT_RT")
}

/// Touches `bytes` of the calling thread's stack so later use does not page-fault.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(left: usize) {
        let mut buf = [0u8; CHUNK];
        // One write per page keeps every page of this frame resident.
        for i in (0..CHUNK).step_by(4096) {
            // SAFETY: index in bounds; volatile so the write is not optimised away.
            unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        }
        std::hint::black_box(&buf);
        if left > CHUNK {
            touch(left - CHUNK);
        }
    }
    if bytes > 0 {
        touch(bytes);
    }
}

/// Pins and raises the calling thread as asked; never fails, reports and warns instead.
pub fn setup_current_thread(core: Option<usize>, fifo_priority: Option<i32>) -> ThreadRtReport {
    // Pin first: a thread spawned by a pinned FIFO thread inherits both and could starve its
    // parent's core (ipc-rt.md §4.3).
    let pin = core.map_or(StepStatus::NotRequested, pin_current_thread);
    let fifo = fifo_priority.map_or(StepStatus::NotRequested, set_current_thread_fifo);
    ThreadRtReport {
        core,
        pin,
        fifo_priority,
        fifo,
    }
}

/// Applies `settings` to the calling thread (and memory locking to the process).
/// Without privileges this degrades with a warning; with `require_rt` it fails instead.
pub fn apply(settings: &RtSettings) -> Result<RtReport, RtError> {
    settings.validate()?;
    let preempt_rt = detect_preempt_rt();
    if !preempt_rt && settings.fifo_priority.is_some() {
        tracing::warn!("rt: kernel is not PREEMPT_RT; latency tails will be larger");
    }
    let mlock = if settings.lock_memory {
        lock_memory()
    } else {
        StepStatus::NotRequested
    };
    let thread = setup_current_thread(settings.core, settings.fifo_priority);
    let timer_slack = if settings.fifo_priority.is_some() && thread.fifo != StepStatus::Applied {
        set_timer_slack_1ns()
    } else {
        StepStatus::NotRequested
    };
    let report = RtReport {
        preempt_rt,
        mlock,
        timer_slack,
        thread,
    };
    if settings.require_rt {
        for (step, status) in [
            ("mlockall", mlock),
            ("pin", thread.pin),
            ("sched_fifo", thread.fifo),
        ] {
            if status.is_shortfall() {
                return Err(RtError::Required { step, status });
            }
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_priority_and_core_are_named() {
        let s = RtSettings {
            fifo_priority: Some(99),
            ..Default::default()
        };
        assert_eq!(s.validate(), Err(RtError::BadPriority(99)));
        let s = RtSettings {
            core: Some(100_000),
            ..Default::default()
        };
        assert!(matches!(
            s.validate(),
            Err(RtError::BadCore { core: 100_000, .. })
        ));
    }

    #[test]
    fn a_demoted_thread_leaves_its_pin_and_fifo() {
        let cores = allowed_cores();
        let c = *cores.last().unwrap();
        std::thread::spawn(move || {
            assert_eq!(pin_current_thread(c), StepStatus::Applied);
            // FIFO only where permitted (root here); the demotion must undo it either way.
            let fifo = set_current_thread_fifo(10);
            assert_eq!(
                current_thread_policy() == libc::SCHED_FIFO,
                fifo == StepStatus::Applied
            );
            assert_eq!(demote_current_thread(&cores), StepStatus::Applied);
            assert_eq!(allowed_cores(), cores);
            assert_eq!(current_thread_policy(), libc::SCHED_OTHER);
            assert_eq!(demote_current_thread(&[]), StepStatus::Invalid);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn pin_to_allowed_core_applies() {
        let cores = allowed_cores();
        assert!(!cores.is_empty());
        let c = *cores.last().unwrap();
        std::thread::spawn(move || {
            assert_eq!(pin_current_thread(c), StepStatus::Applied);
            assert_eq!(allowed_cores(), vec![c]);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn thread_of_a_pinned_thread_can_move_to_another_core() {
        let n = configured_cores();
        if n < 2 {
            return;
        }
        std::thread::spawn(move || {
            assert_eq!(pin_current_thread(0), StepStatus::Applied);
            std::thread::spawn(move || {
                assert_eq!(allowed_cores(), vec![0], "inherited pin");
                assert_eq!(pin_current_thread(n - 1), StepStatus::Applied);
                assert_eq!(allowed_cores(), vec![n - 1]);
            })
            .join()
            .unwrap();
        })
        .join()
        .unwrap();
    }

    #[test]
    fn fifo_reports_applied_or_refused_consistently() {
        std::thread::spawn(|| {
            let st = set_current_thread_fifo(10);
            match st {
                StepStatus::Applied => assert_eq!(current_thread_policy(), libc::SCHED_FIFO),
                StepStatus::Refused { errno } => {
                    assert!(
                        errno == libc::EPERM || errno == libc::EACCES,
                        "errno {errno}"
                    );
                    assert_eq!(current_thread_policy(), libc::SCHED_OTHER);
                }
                other => panic!("unexpected {other:?}"),
            }
        })
        .join()
        .unwrap();
    }

    #[test]
    fn settings_roundtrip_and_reject_unknown() {
        let s = RtSettings {
            core: Some(1),
            fifo_priority: Some(70),
            lock_memory: true,
            require_rt: false,
        };
        let t = toml::to_string(&s).unwrap();
        assert_eq!(toml::from_str::<RtSettings>(&t).unwrap(), s);
        assert!(toml::from_str::<RtSettings>("prio = 3").is_err());
    }

    #[test]
    fn prefault_does_not_crash() {
        std::thread::Builder::new()
            .stack_size(1 << 20)
            .spawn(|| prefault_stack(256 * 1024))
            .unwrap()
            .join()
            .unwrap();
    }
}
