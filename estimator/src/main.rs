//! `kairos-estimator [--config configs/estimator.toml] [--check]`

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Parser;
use kairos_estimator::{ProcessConfig, run_with};

#[derive(Parser)]
#[command(about = "Contact-aided invariant EKF: low_state in, robot_state out")]
struct Args {
    #[arg(long, default_value = "configs/estimator.toml")]
    config: PathBuf,
    /// Load and validate the configuration and the URDF, then exit.
    #[arg(long)]
    check: bool,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::Relaxed);
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    let args = Args::parse();
    let mut cfg = ProcessConfig::load(&args.config)?;
    // Our own handler sets STOP; iceoryx2's would replace it.
    cfg.ipc.handle_signals = false;
    kairos_estimation::RbdLegs::from_urdf_file(&cfg.urdf)?;
    if args.check {
        println!("{}: ok", args.config.display());
        return Ok(());
    }
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    let notifier = kairos_rt::notify::Notifier::from_env(&STOP)?;
    let stats = run_with(&cfg, &STOP, None, Some(&notifier))?;
    notifier.send("STOPPING=1");
    tracing::info!(samples = stats.samples, "estimator stopped");
    Ok(())
}
