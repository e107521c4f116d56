//! `a1-bridge`: the A1 low-level UDP bridge process.
//!
//! Publishes `low_state`, applies the newest `joint_command` through the safety layer, sends
//! LowCmd. Creating the iceoryx2 node first removes resources of a killed predecessor, so a
//! restart after SIGKILL works. SIGINT/SIGTERM send damping stop frames, then exit.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use kairos_a1_bridge::config::{BridgeConfig, Endpoint, LoopMode};
use kairos_a1_bridge::link::ModelLowState;
use kairos_a1_bridge::run::{
    Bridge, BridgeStats, CommandSource, StateSink, install_stop_handler, low_state_sample,
};
use kairos_a1_bridge::safety::{JointTargets, TimedCommand};
use kairos_ipc::{Bus, CommandMode, JointCommand, LowState, Publisher, Subscriber};

#[derive(Parser, Debug)]
#[command(
    name = "a1-bridge",
    about = "A1 low-level UDP bridge with a safety layer"
)]
struct Args {
    /// Bridge configuration (TOML); defaults when omitted.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Only load and validate the configuration, print it, and exit.
    #[arg(long)]
    check: bool,
    /// Override `mode`.
    #[arg(long, value_parser = ["realtime", "lockstep"])]
    mode: Option<String>,
    /// Override the robot endpoint, e.g. 127.0.0.1:8007.
    #[arg(long)]
    robot: Option<SocketAddr>,
    /// Override the local bind, e.g. 127.0.0.1:0.
    #[arg(long)]
    local: Option<SocketAddr>,
    /// Override `ipc.iox_prefix`.
    #[arg(long)]
    iox_prefix: Option<String>,
    /// Override `ipc.service_prefix`.
    #[arg(long)]
    service_prefix: Option<String>,
    /// Override `link_timeout_ms` (real time) and `lockstep.link_timeout_ms`.
    #[arg(long)]
    link_timeout_ms: Option<f64>,
}

/// Publishes each decoded state on `low_state`.
struct IpcSink {
    publisher: Publisher<LowState>,
    errors: u64,
}

impl StateSink for IpcSink {
    fn publish(&mut self, stamp_ns: u64, s: &ModelLowState, stats: &BridgeStats) {
        let m = low_state_sample(s, stats);
        if self.publisher.publish(&m, stamp_ns).is_err() {
            self.errors += 1;
        }
    }
}

/// The newest `joint_command`, converted to safety-layer targets.
struct IpcSource {
    subscriber: Subscriber<JointCommand>,
    newest: Option<TimedCommand>,
    damping_kd: f64,
    errors: u64,
}

impl IpcSource {
    fn convert(&self, c: &JointCommand) -> TimedCommand {
        let mut t = JointTargets {
            q: c.q_des,
            dq: c.dq_des,
            tau: c.tau_ff,
            kp: c.kp,
            kd: c.kd,
        };
        match c.mode() {
            CommandMode::Position => {}
            CommandMode::Torque => {
                t.kp = [0.0; 12];
                t.kd = [0.0; 12];
            }
            // Requested damping (and unknown modes): finite by construction.
            CommandMode::Damping => {
                t = JointTargets {
                    kd: [self.damping_kd; 12],
                    ..JointTargets::default()
                };
            }
        }
        TimedCommand {
            seq: c.header.seq,
            stamp_ns: c.header.stamp_ns,
            targets: t,
        }
    }
}

impl CommandSource for IpcSource {
    fn newest(&mut self) -> Option<TimedCommand> {
        match self.subscriber.receive_newest() {
            Ok(Some(c)) => self.newest = Some(self.convert(&c)),
            Ok(None) => {}
            Err(_) => self.errors += 1,
        }
        self.newest
    }
}

fn endpoint(a: SocketAddr) -> Endpoint {
    Endpoint {
        address: a.ip(),
        port: a.port(),
    }
}

fn load(args: &Args) -> Result<BridgeConfig, String> {
    let mut cfg = match &args.config {
        Some(p) => BridgeConfig::from_file(p).map_err(|e| e.to_string())?,
        None => BridgeConfig::default(),
    };
    if let Some(m) = &args.mode {
        cfg.mode = if m == "lockstep" {
            LoopMode::Lockstep
        } else {
            LoopMode::Realtime
        };
    }
    if let Some(a) = args.robot {
        cfg.robot = endpoint(a);
    }
    if let Some(a) = args.local {
        cfg.local = endpoint(a);
    }
    if let Some(p) = &args.iox_prefix {
        cfg.ipc.iox_prefix = p.clone();
    }
    if let Some(p) = &args.service_prefix {
        cfg.ipc.service_prefix = p.clone();
    }
    if let Some(t) = args.link_timeout_ms {
        cfg.link_timeout_ms = t;
        cfg.lockstep.link_timeout_ms = t;
    }
    // Our handler sends the stop frames.
    cfg.ipc.handle_signals = false;
    cfg.validate().map_err(|e| e.to_string())?;
    Ok(cfg)
}

fn run(cfg: BridgeConfig) -> Result<(), String> {
    let rt = kairos_rt::sched::apply(&cfg.rt).map_err(|e| e.to_string())?;
    let bus = Bus::new("a1-bridge", &cfg.ipc).map_err(|e| e.to_string())?;
    let sink = IpcSink {
        publisher: bus.publisher::<LowState>().map_err(|e| e.to_string())?,
        errors: 0,
    };
    let source = IpcSource {
        subscriber: bus
            .subscriber::<JointCommand>()
            .map_err(|e| e.to_string())?,
        newest: None,
        damping_kd: cfg.safety.damping_kd,
        errors: 0,
    };
    let stop = install_stop_handler();
    let mode = cfg.mode;
    let robot = cfg.robot.socket_addr();
    let mut bridge = Bridge::bind(cfg, sink, source).map_err(|e| format!("bind: {e}"))?;
    let local = bridge.socket().local_addr().map_err(|e| e.to_string())?;
    eprintln!(
        "a1-bridge: {mode:?} on {local} <-> robot {robot}; rt fully applied: {}",
        rt.fully_real_time()
    );
    let notifier =
        kairos_rt::notify::Notifier::from_env(stop).map_err(|e| format!("NOTIFY_SOCKET: {e}"))?;
    bridge.set_heartbeat(notifier.heartbeat());
    notifier.send(&format!(
        "READY=1\nSTATUS={mode:?} on {local} <-> robot {robot}"
    ));
    bridge.run(stop).map_err(|e| format!("loop: {e}"))?;
    notifier.send("STOPPING=1");
    let s = bridge.stats();
    eprintln!(
        "a1-bridge: stopped. rx ok {} crc {} length {} header {} wrong-source {}; tx {}; \
         damping {} (watchdog trips {}, non-finite {}, power trips {}); late {}; overruns {}; \
         link losses {}",
        s.link.rx_ok,
        s.link.rx_crc_errors,
        s.link.rx_bad_length,
        s.link.rx_bad_header,
        s.link.rx_wrong_source,
        s.looping.tx_sent,
        s.looping.damping_sent,
        s.safety.watchdog_trips,
        s.safety.nonfinite_commands,
        s.safety.power_trips,
        s.safety.late_commands,
        s.looping.overruns,
        s.looping.link_losses,
    );
    Ok(())
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let cfg = match load(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("a1-bridge: config: {e}");
            return ExitCode::from(2);
        }
    };
    if args.check {
        // A closed pipe (`| head`) is not an error worth a panic.
        let _ = writeln!(
            std::io::stdout(),
            "{}",
            toml::to_string(&cfg).unwrap_or_default()
        );
        return ExitCode::SUCCESS;
    }
    match run(cfg) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("a1-bridge: {e}");
            ExitCode::FAILURE
        }
    }
}
