//! `kairosd [--config configs/daemon.toml] [--check] [--mode lockstep|realtime] ...`

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use kairos_daemon::config::resolve;
use kairos_daemon::{ControllerKind, DaemonConfig, LoopMode};

#[derive(Parser, Debug)]
#[command(
    name = "kairosd",
    about = "kairos solver daemon: stand, jump (MPC-STO), damp, status"
)]
struct Args {
    /// Daemon configuration (TOML).
    #[arg(long, default_value = "configs/daemon.toml")]
    config: PathBuf,
    /// Load and validate the configuration and the URDF, print the configuration, exit.
    #[arg(long)]
    check: bool,
    /// Override `mode`.
    #[arg(long, value_parser = ["realtime", "lockstep"])]
    mode: Option<String>,
    /// Override `controller`.
    #[arg(long, value_parser = ["stand", "mpc"])]
    controller: Option<String>,
    /// Override `rate_hz` (lockstep: the robot_state rate, e.g. a1-sim --rate 500).
    #[arg(long)]
    rate: Option<f64>,
    /// Override `urdf`.
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Override `ipc.iox_prefix`.
    #[arg(long)]
    iox_prefix: Option<String>,
    /// Override `ipc.service_prefix`.
    #[arg(long)]
    service_prefix: Option<String>,
    /// Fail start-up when a real-time step is refused (systemd then shows the failure).
    #[arg(long)]
    require_rt: bool,
    /// Override `mpc_config` (kairos-mpc settings TOML).
    #[arg(long)]
    mpc_config: Option<PathBuf>,
    /// Override `lockstep.feedback_delay`.
    #[arg(long)]
    feedback_delay: Option<bool>,
    /// Override `pool.n_threads` (the MPC's stage threads, the control thread included).
    #[arg(long)]
    pool_threads: Option<usize>,
    /// Override `rt.fifo_priority` (the control thread) and `pool.fifo_priority` (its
    /// workers, one below).
    #[arg(long)]
    fifo_priority: Option<i32>,
    /// Diagnosis: set `diag.truth_udp` (control from a1-sim's ground truth, lockstep).
    #[arg(long)]
    truth_udp: Option<std::net::SocketAddr>,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::SeqCst);
}

fn load(args: &Args) -> Result<DaemonConfig, String> {
    let path = resolve(&args.config);
    let mut cfg = if path.exists() {
        DaemonConfig::from_file(&path).map_err(|e| e.to_string())?
    } else {
        return Err(format!("{}: no such file", args.config.display()));
    };
    if let Some(m) = &args.mode {
        cfg.mode = if m == "lockstep" {
            LoopMode::Lockstep
        } else {
            LoopMode::Realtime
        };
    }
    if let Some(c) = &args.controller {
        cfg.controller = if c == "mpc" {
            ControllerKind::Mpc
        } else {
            ControllerKind::Stand
        };
    }
    if let Some(r) = args.rate {
        cfg.rate_hz = r;
    }
    if let Some(u) = &args.urdf {
        cfg.urdf = u.clone();
    }
    if let Some(p) = &args.iox_prefix {
        cfg.ipc.iox_prefix = p.clone();
    }
    if let Some(p) = &args.service_prefix {
        cfg.ipc.service_prefix = p.clone();
    }
    if args.require_rt {
        cfg.rt.require_rt = true;
    }
    if let Some(p) = &args.mpc_config {
        cfg.mpc_config = Some(p.clone());
    }
    if let Some(d) = args.feedback_delay {
        cfg.lockstep.feedback_delay = d;
    }
    if let Some(n) = args.pool_threads {
        cfg.pool.n_threads = n;
    }
    if let Some(p) = args.fifo_priority {
        cfg.rt.fifo_priority = Some(p);
        cfg.pool.fifo_priority = Some(p - 1);
    }
    if args.truth_udp.is_some() {
        cfg.diag.truth_udp = args.truth_udp;
    }
    // Our handler sets STOP; iceoryx2's would replace it.
    cfg.ipc.handle_signals = false;
    cfg.validate().map_err(|e| e.to_string())?;
    Ok(cfg)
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
            eprintln!("kairosd: config: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = cfg.load_model() {
        eprintln!("kairosd: {e}");
        return ExitCode::from(2);
    }
    if args.check {
        let _ = writeln!(
            std::io::stdout(),
            "{}",
            toml::to_string(&cfg).unwrap_or_default()
        );
        return ExitCode::SUCCESS;
    }
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    match kairos_daemon::run(&cfg, &STOP, kairos_daemon::mpc_factory()) {
        Ok(s) => {
            eprintln!(
                "kairosd: stopped after {} updates; compute p50 {:.3} ms p99 {:.3} ms max {:.3} ms \
                 (thread CPU p50 {:.3} ms p99 {:.3} ms); deadline misses {} ({} with the thread \
                 CPU time over the budget)",
                s.cycles,
                s.compute_p50_ns as f64 * 1e-6,
                s.compute_p99_ns as f64 * 1e-6,
                s.compute_max_ns as f64 * 1e-6,
                s.compute_cpu_p50_ns as f64 * 1e-6,
                s.compute_cpu_p99_ns as f64 * 1e-6,
                s.deadline_misses,
                s.cpu_misses
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("kairosd: {e}");
            ExitCode::FAILURE
        }
    }
}
