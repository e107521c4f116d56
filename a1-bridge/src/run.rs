//! The bridge loops over a real UDP socket, generic over where states go and commands come
//! from (iceoryx2 in the `a1-bridge` binary, plain closures in tests).

use std::io;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::config::{BridgeConfig, LoopMode};
use crate::link::{BridgeCore, LinkCounters, ModelLowState};
use crate::safety::{SafetyCounters, SafetyLayer, SafetyStatus, TimedCommand};
use crate::wire::LOW_CMD_LEN;

/// Larger than any valid datagram, so over-long ones are seen as such, not truncated to fit.
const RX_BUF: usize = 2048;

/// Where decoded states go. `stamp_ns` is the receive time (real time) or the robot's time
/// (lockstep), on the same clock the watchdog uses. When the robot falls silent the last state
/// is published once more, with its own stamp and `stats.link_state == LinkState::Lost`.
pub trait StateSink {
    fn publish(&mut self, stamp_ns: u64, state: &ModelLowState, stats: &BridgeStats);
}

/// Counters published along with each state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BridgeStats {
    pub link: LinkCounters,
    pub safety: SafetyCounters,
    pub looping: LoopCounters,
    pub link_state: LinkState,
}

/// The UDP link to the robot as the bridge sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinkState {
    /// No valid state yet.
    #[default]
    Unknown,
    /// Valid states arrive.
    Up,
    /// No valid state for longer than the link timeout.
    Lost,
}

/// The `low_state` sample the bridge publishes for a state (header left for the publisher).
pub fn low_state_sample(s: &ModelLowState, stats: &BridgeStats) -> kairos_ipc::LowState {
    use kairos_ipc::LinkStatus;
    kairos_ipc::LowState {
        tick: s.tick,
        link: match stats.link_state {
            LinkState::Unknown => LinkStatus::Unknown,
            LinkState::Up => LinkStatus::Up,
            LinkState::Lost => LinkStatus::Lost,
        } as u8,
        imu_temperature: s.imu_temperature,
        imu_quat_wxyz: s.quaternion,
        gyro: s.gyroscope,
        accel: s.accelerometer,
        rpy: s.rpy,
        q: s.q,
        dq: s.dq,
        ddq: s.ddq,
        tau_est: s.tau_est,
        temperature: s.motor_temperature,
        foot_force_raw: s.foot_force.map(|f| f as i16),
        crc_errors: stats.link.rx_crc_errors,
        drops: stats.link.rx_dropped() - stats.link.rx_crc_errors,
        late_commands: stats.safety.late_commands,
        datagrams_rx: stats.link.rx_datagrams,
        commands_tx: stats.looping.tx_sent,
        wireless_remote: s.wireless_remote,
        ..kairos_ipc::LowState::default()
    }
}

/// Where joint commands come from: the newest one, if any was ever received.
pub trait CommandSource {
    fn newest(&mut self) -> Option<TimedCommand>;
}

impl<F: FnMut(u64, &ModelLowState, &BridgeStats)> StateSink for F {
    fn publish(&mut self, stamp_ns: u64, state: &ModelLowState, stats: &BridgeStats) {
        self(stamp_ns, state, stats)
    }
}

/// A command source backed by a closure.
pub struct FnSource<F>(pub F);

impl<F: FnMut() -> Option<TimedCommand>> CommandSource for FnSource<F> {
    fn newest(&mut self) -> Option<TimedCommand> {
        (self.0)()
    }
}

/// Loop counters, monotonic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopCounters {
    /// LowCmds sent.
    pub tx_sent: u64,
    /// `send_to` failures.
    pub tx_errors: u64,
    /// `recv_from` failures other than timeouts.
    pub rx_io_errors: u64,
    /// States published.
    pub published: u64,
    /// Real time: send ticks that started more than one period late (the schedule is reset).
    pub overruns: u64,
    /// Lockstep: LowCmds resent because the robot side stayed silent.
    pub hellos: u64,
    /// Commands answered in damping mode.
    pub damping_sent: u64,
    /// Up -> Lost transitions (the robot stopped sending).
    pub link_losses: u64,
}

/// `CLOCK_MONOTONIC` in ns, the clock of real-time stamps across processes.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Unwraps the robot's 32-bit µs tick into a 64-bit ns time.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickUnwrap {
    last: Option<u32>,
    wraps: u64,
}

impl TickUnwrap {
    pub fn ns(&mut self, tick: u32) -> u64 {
        if let Some(last) = self.last {
            // A tick far below the last one is a wrap, a slightly lower one is reordering.
            if tick < last && last - tick > u32::MAX / 2 {
                self.wraps += 1;
            }
        }
        self.last = Some(tick);
        ((self.wraps << 32) + tick as u64) * 1000
    }
}

/// Installs SIGINT/SIGTERM handlers that set the returned flag (without `SA_RESTART`, so a
/// blocking receive returns early).
pub fn install_stop_handler() -> &'static AtomicBool {
    static STOP: AtomicBool = AtomicBool::new(false);
    extern "C" fn on_signal(_: libc::c_int) {
        STOP.store(true, Ordering::SeqCst);
    }
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
    }
    &STOP
}

/// Builds a safety layer from the config (already validated).
pub fn build_core(cfg: &BridgeConfig) -> BridgeCore {
    let safety = SafetyLayer::new(cfg.safety.clone()).expect("validated config");
    BridgeCore::new(cfg.robot.socket_addr(), safety)
}

/// The bridge process loop: socket, core, sink and source.
pub struct Bridge<S, C> {
    cfg: BridgeConfig,
    socket: UdpSocket,
    core: BridgeCore,
    sink: S,
    source: C,
    rx: Box<[u8; RX_BUF]>,
    tx: [u8; LOW_CMD_LEN],
    counters: LoopCounters,
    ticks: TickUnwrap,
    link_state: LinkState,
    /// Wall time (monotonic ns) of the newest valid state.
    last_rx_ns: u64,
    /// The newest valid state and its published stamp, republished when the link is lost.
    last_state: Option<(u64, ModelLowState)>,
    /// Advanced once per loop iteration (the systemd watchdog pings only while it moves).
    heartbeat: Option<std::sync::Arc<std::sync::atomic::AtomicU64>>,
}

impl<S: StateSink, C: CommandSource> Bridge<S, C> {
    /// Binds `cfg.local` and builds the bridge. `cfg` must be validated.
    pub fn bind(cfg: BridgeConfig, sink: S, source: C) -> io::Result<Self> {
        let socket = UdpSocket::bind(cfg.local.socket_addr())?;
        Ok(Self::with_socket(cfg, socket, sink, source))
    }

    /// Uses an already bound socket (tests bind port 0).
    pub fn with_socket(cfg: BridgeConfig, socket: UdpSocket, sink: S, source: C) -> Self {
        Self {
            core: build_core(&cfg),
            cfg,
            socket,
            sink,
            source,
            rx: Box::new([0; RX_BUF]),
            tx: [0; LOW_CMD_LEN],
            counters: LoopCounters::default(),
            ticks: TickUnwrap::default(),
            link_state: LinkState::Unknown,
            last_rx_ns: 0,
            last_state: None,
            heartbeat: None,
        }
    }

    pub fn socket(&self) -> &UdpSocket {
        &self.socket
    }

    pub fn core(&self) -> &BridgeCore {
        &self.core
    }

    pub fn counters(&self) -> &LoopCounters {
        &self.counters
    }

    /// All counters now.
    pub fn stats(&self) -> BridgeStats {
        BridgeStats {
            link: *self.core.counters(),
            safety: *self.core.safety().counters(),
            looping: self.counters,
            link_state: self.link_state,
        }
    }

    pub fn link_state(&self) -> LinkState {
        self.link_state
    }

    /// Marks the link lost after `timeout_ns` of wall time without a valid state, and
    /// republishes the last state once, flagged `Lost` (consumers then see why it ages).
    fn check_link(&mut self, timeout_ns: u64) {
        if self.link_state != LinkState::Up
            || monotonic_ns().saturating_sub(self.last_rx_ns) <= timeout_ns
        {
            return;
        }
        self.link_state = LinkState::Lost;
        self.counters.link_losses += 1;
        tracing::warn!(
            robot = %self.core.robot(),
            timeout_ms = timeout_ns as f64 * 1e-6,
            "a1-bridge: link lost (no valid state from the robot)"
        );
        if let Some((stamp, state)) = self.last_state {
            let stats = self.stats();
            self.sink.publish(stamp, &state, &stats);
        }
    }

    /// Runs until `stop` is set, then sends damping frames and returns.
    pub fn run(&mut self, stop: &AtomicBool) -> io::Result<()> {
        match self.cfg.mode {
            LoopMode::Realtime => self.run_realtime(stop),
            LoopMode::Lockstep => self.run_lockstep(stop),
        }?;
        self.shutdown();
        Ok(())
    }

    fn send(&mut self) {
        match self.socket.send_to(&self.tx, self.core.robot()) {
            Ok(_) => self.counters.tx_sent += 1,
            Err(_) => self.counters.tx_errors += 1,
        }
    }

    fn command_tick(&mut self, now_ns: u64, cmd: Option<TimedCommand>) {
        let status = self.core.make_command(now_ns, cmd.as_ref(), &mut self.tx);
        if matches!(status, SafetyStatus::Damping(_)) {
            self.counters.damping_sent += 1;
        }
        self.send();
    }

    /// Receives one datagram within `timeout`; returns the published stamp of a valid state.
    fn receive(&mut self, timeout: Duration, realtime: bool) -> io::Result<Option<u64>> {
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        match self.socket.recv_from(&mut self.rx[..]) {
            Ok((n, src)) => {
                let Ok(state) = self.core.on_datagram(src, &self.rx[..n]) else {
                    return Ok(None);
                };
                let stamp = if realtime {
                    monotonic_ns()
                } else {
                    self.ticks.ns(state.tick)
                };
                let model = ModelLowState::from_wire(state);
                self.counters.published += 1;
                if self.link_state == LinkState::Lost {
                    tracing::warn!(robot = %self.core.robot(), "a1-bridge: link up again");
                }
                self.link_state = LinkState::Up;
                self.last_rx_ns = monotonic_ns();
                self.last_state = Some((stamp, model));
                let stats = self.stats();
                self.sink.publish(stamp, &model, &stats);
                Ok(Some(stamp))
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(_) => {
                self.counters.rx_io_errors += 1;
                Ok(None)
            }
        }
    }

    /// Shares the loop's heartbeat with a watchdog ([`kairos_rt::notify::Notifier`]).
    pub fn set_heartbeat(&mut self, hb: std::sync::Arc<std::sync::atomic::AtomicU64>) {
        self.heartbeat = Some(hb);
    }

    fn beat(&self) {
        if let Some(h) = &self.heartbeat {
            h.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn run_realtime(&mut self, stop: &AtomicBool) -> io::Result<()> {
        let period = self.cfg.period_ns();
        let link_timeout = (self.cfg.link_timeout_ms * 1e6) as u64;
        let mut next = monotonic_ns();
        while !stop.load(Ordering::Relaxed) {
            self.beat();
            // Receive (and publish) until the send deadline.
            loop {
                let now = monotonic_ns();
                if now >= next || stop.load(Ordering::Relaxed) {
                    break;
                }
                self.receive(Duration::from_nanos(next - now), true)?;
            }
            self.check_link(link_timeout);
            let now = monotonic_ns();
            let cmd = self.source.newest();
            self.command_tick(now, cmd);
            next += period;
            if now > next {
                // More than a period behind: count it and restart the schedule.
                self.counters.overruns += 1;
                next = now + period;
            }
        }
        Ok(())
    }

    fn run_lockstep(&mut self, stop: &AtomicBool) -> io::Result<()> {
        let hello = Duration::from_secs_f64(self.cfg.lockstep.hello_interval_ms * 1e-3);
        let link_timeout = (self.cfg.lockstep.link_timeout_ms * 1e6) as u64;
        let poll = hello
            .min(Duration::from_millis(50))
            .min(Duration::from_nanos(link_timeout.max(1_000_000)));
        // The robot side speaks only after a first command.
        self.core.make_damping(&mut self.tx);
        self.send();
        let mut last_sent = monotonic_ns();
        while !stop.load(Ordering::Relaxed) {
            self.beat();
            match self.receive(poll, false)? {
                Some(stamp) => {
                    let cmd = self.wait_for_command(stamp, stop);
                    self.command_tick(stamp, cmd);
                    last_sent = monotonic_ns();
                }
                None => {
                    self.check_link(link_timeout);
                    if monotonic_ns().saturating_sub(last_sent) >= hello.as_nanos() as u64 {
                        self.send();
                        self.counters.hellos += 1;
                        last_sent = monotonic_ns();
                    }
                }
            }
        }
        Ok(())
    }

    /// Lockstep: the newest command, waiting (wall time) for one recent in robot time.
    fn wait_for_command(&mut self, now_ns: u64, stop: &AtomicBool) -> Option<TimedCommand> {
        let l = &self.cfg.lockstep;
        let wait_ns = (l.command_wait_ms * 1e6) as u64;
        let max_age_ns = (l.max_command_age_ms * 1e6) as u64;
        let fresh = |c: &Option<TimedCommand>| {
            c.as_ref()
                .is_some_and(|c| now_ns.saturating_sub(c.stamp_ns) <= max_age_ns)
        };
        let mut cmd = self.source.newest();
        if wait_ns == 0 || fresh(&cmd) {
            return cmd;
        }
        let start = monotonic_ns();
        while monotonic_ns() - start < wait_ns && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_micros(20));
            cmd = self.source.newest();
            if fresh(&cmd) {
                break;
            }
        }
        cmd
    }

    fn shutdown(&mut self) {
        let frames = match self.cfg.mode {
            LoopMode::Realtime => self.cfg.shutdown_damping_frames,
            LoopMode::Lockstep => self.cfg.shutdown_damping_frames.min(1),
        };
        for i in 0..frames {
            if i > 0 {
                std::thread::sleep(Duration::from_nanos(self.cfg.period_ns()));
            }
            self.core.make_damping(&mut self.tx);
            self.send();
            self.counters.damping_sent += 1;
        }
    }
}
