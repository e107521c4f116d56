//! `a1-sim`: the simulated A1 on UDP (see the crate docs).

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use kairos_a1_sim::{
    ClientTimeout, Mode, RunEnd, SimConfig, SimRobot, TruthOut, resolve, run_lockstep_with,
    run_realtime,
};

#[derive(Parser)]
#[command(about = "The simulated Unitree A1 (MuJoCo) behind the A1 low-level UDP protocol")]
struct Args {
    /// Configuration (TOML); default configs/sim.toml.
    #[arg(long, default_value = "configs/sim.toml")]
    config: PathBuf,
    /// Robot endpoint to bind (overrides `bind`); port 0 picks a free one.
    #[arg(long)]
    bind: Option<SocketAddr>,
    #[arg(long, value_parser = ["lockstep", "realtime"])]
    mode: Option<String>,
    /// LowState (control) rate, Hz.
    #[arg(long)]
    rate: Option<f64>,
    /// Simulated seconds to run (0 = until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Send ground truth datagrams here.
    #[arg(long)]
    truth_udp: Option<SocketAddr>,
    /// Write ground truth CSV here.
    #[arg(long)]
    truth_csv: Option<PathBuf>,
    /// Lockstep: damp the motors after this many wall ms without a LowCmd (0 = off).
    #[arg(long)]
    client_timeout_ms: Option<f64>,
    /// Pin the simulation thread to this core (overrides `rt.core`).
    #[arg(long)]
    rt_core: Option<usize>,
    /// SCHED_FIFO priority of the simulation thread (overrides `rt.fifo_priority`).
    #[arg(long)]
    rt_fifo: Option<i32>,
}

fn run(args: Args) -> Result<RunEnd, Box<dyn std::error::Error>> {
    let mut cfg = SimConfig::from_file(&resolve(&args.config))?;
    if let Some(b) = args.bind {
        cfg.bind = b;
    }
    if let Some(m) = &args.mode {
        cfg.mode = if m == "realtime" {
            Mode::Realtime
        } else {
            Mode::Lockstep
        };
    }
    if let Some(r) = args.rate {
        cfg.state_rate_hz = r;
    }
    if let Some(d) = args.duration {
        cfg.duration_s = d;
    }
    if args.truth_udp.is_some() {
        cfg.truth.udp = args.truth_udp;
    }
    if args.truth_csv.is_some() {
        cfg.truth.csv = args.truth_csv;
    }
    if let Some(t) = args.client_timeout_ms {
        cfg.client_timeout_ms = t;
    }
    if args.rt_core.is_some() {
        cfg.rt.core = args.rt_core;
    }
    if args.rt_fifo.is_some() {
        cfg.rt.fifo_priority = args.rt_fifo;
    }
    cfg.validate()?;
    // The simulation runs on this thread.
    let rt = kairos_rt::sched::apply(&cfg.rt)?;
    if cfg.rt != kairos_rt::RtSettings::default() {
        eprintln!(
            "a1-sim: real time: pin {:?}, SCHED_FIFO {:?}, mlockall {:?}",
            rt.thread.pin, rt.thread.fifo, rt.mlock
        );
    }
    let mut robot = SimRobot::new(&cfg)?;
    let mut truth = TruthOut::new(&cfg.truth)?;
    let socket = UdpSocket::bind(cfg.bind)?;
    let stop = kairos_a1_bridge::run::install_stop_handler();
    // Tests read this line to learn the port.
    println!(
        "a1-sim: listening on {} ({:?}, {} Hz)",
        socket.local_addr()?,
        cfg.mode,
        cfg.state_rate_hz
    );
    let end = match cfg.mode {
        Mode::Lockstep => run_lockstep_with(
            &mut robot,
            &socket,
            &mut truth,
            stop,
            cfg.duration_s,
            &ClientTimeout::from_config(&cfg),
        )?,
        Mode::Realtime => run_realtime(&mut robot, &socket, &mut truth, stop, cfg.duration_s)?,
    };
    truth.flush()?;
    eprintln!(
        "a1-sim: {end:?} at t = {:.3} s, {:?}",
        robot.time(),
        robot.counters()
    );
    Ok(end)
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(RunEnd::Diverged) => ExitCode::from(3),
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("a1-sim: {e}");
            ExitCode::FAILURE
        }
    }
}
