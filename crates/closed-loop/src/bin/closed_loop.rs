//! `kairos-closed-loop`: one closed-loop run of the jump MPC on the MuJoCo A1,
//! writing `log.csv` and PNG plots to the output directory.

use clap::{Parser, ValueEnum};
use kairos_closed_loop::{RunSettings, judge, run_logged};
use kairos_mpc::JumpPattern;
use kairos_mpc::policy::GainSource;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Kind {
    Stand,
    Forward,
    Lateral,
    Back,
    Yaw,
}

#[derive(Parser, Debug)]
#[command(about = "Closed-loop jump MPC on the MuJoCo A1 (lockstep, 1 kHz physics, 400 Hz MPC)")]
struct Args {
    /// Jump type.
    #[arg(long, value_enum, default_value = "forward")]
    jump: Kind,
    /// Jump length in metres (default per type: forward 0.6, lateral 0.4, back 0.3, yaw 0.1 forward).
    #[arg(long)]
    length: Option<f64>,
    /// Yaw rotation in degrees (yaw jumps; default 30).
    #[arg(long, default_value_t = 30.0)]
    yaw: f64,
    /// Successive jumps.
    #[arg(long, default_value_t = 1)]
    count: u32,
    /// Switching-time optimization on/off.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    sto: bool,
    /// Simulated time (s).
    #[arg(long, default_value_t = 2.5)]
    duration: f64,
    /// Time of the jump request (s).
    #[arg(long, default_value_t = 0.1)]
    jump_at: f64,
    /// Initial guess: lift-off and touch-down after the request (s), e.g. 0.35,0.65.
    #[arg(long, value_delimiter = ',')]
    guess: Option<Vec<f64>>,
    /// Base offset of the start from the standing pose (m): x,y,z (z > 0 drops it).
    #[arg(long, value_delimiter = ',')]
    start_offset: Option<Vec<f64>>,
    /// Threads of the stage-parallel evaluation.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Joint gains: riccati (paper §V-A), fixed, none (pure torque).
    #[arg(long, default_value = "none")]
    gains: String,
    /// Newton iterations per update.
    #[arg(long, default_value_t = 2)]
    iterations: usize,
    /// Apply the policy of the previous sample (paper: on).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    delay: bool,
    /// Overrides of the OCP solver settings as JSON, e.g. '{"hessian":"exact"}'.
    #[arg(long)]
    solver_json: Option<String>,
    /// MPC settings as JSON (missing fields: defaults), applied before the other options.
    #[arg(long)]
    mpc_json: Option<String>,
    /// Exact Hessian for the initial solves (converges; slow).
    #[arg(long)]
    init_exact: bool,
    /// Output directory.
    #[arg(long, default_value = "out/closed-loop")]
    out: PathBuf,
}

fn main() {
    let a = Args::parse();
    let mut rs = RunSettings {
        duration: a.duration,
        jump_at: a.jump_at,
        ..Default::default()
    };
    if let Some(j) = &a.mpc_json {
        let gains = rs.mpc.gains;
        rs.mpc = serde_json::from_str(j).unwrap_or_else(|e| {
            eprintln!("--mpc-json: {e}");
            std::process::exit(2);
        });
        rs.mpc.gains = gains;
    }
    rs.mpc.n_threads = a.threads;
    rs.mpc.newton_iterations = a.iterations;
    rs.feedback_delay = a.delay;
    if a.init_exact {
        rs.mpc.init_hessian = kairos_ocp::settings::HessianMode::Exact;
    }
    if let Some(j) = &a.solver_json {
        rs.mpc.solver = serde_json::from_str(j).unwrap_or_else(|e| {
            eprintln!("--solver-json: {e}");
            std::process::exit(2);
        });
    }
    rs.mpc.gains = match a.gains.as_str() {
        "riccati" => GainSource::Riccati,
        "fixed" => GainSource::Fixed,
        "none" => GainSource::None,
        g => {
            eprintln!("unknown --gains {g}");
            std::process::exit(2);
        }
    };
    let mut p = match a.jump {
        Kind::Stand => None,
        Kind::Forward => Some(JumpPattern::forward(a.length.unwrap_or(0.6))),
        Kind::Lateral => Some(JumpPattern::lateral(a.length.unwrap_or(0.4))),
        Kind::Back => Some(JumpPattern::back(a.length.unwrap_or(0.3))),
        Kind::Yaw => Some(JumpPattern::rotation(
            a.length.unwrap_or(0.1),
            a.yaw.to_radians(),
        )),
    };
    if let Some(p) = &mut p {
        p.count = a.count;
        p.sto = a.sto;
    }
    rs.jump = p;
    match a.start_offset.as_deref() {
        None => {}
        Some(&[x, y, z]) => rs.start_offset = [x, y, z],
        Some(o) => {
            eprintln!("--start-offset needs X,Y,Z (3 values), got {}", o.len());
            std::process::exit(2);
        }
    }
    rs.guess = match a.guess.as_deref() {
        None => None,
        Some([l, t]) => Some((*l, *t)),
        Some(g) => {
            eprintln!("--guess needs LIFT,TD (2 values), got {}", g.len());
            std::process::exit(2);
        }
    };
    std::fs::create_dir_all(&a.out).expect("create the output directory");
    let t0 = std::time::Instant::now();
    let (log, err) = run_logged(&rs);
    if let Some(e) = &err {
        eprintln!("run failed: {e}");
    }
    log.write_csv(&a.out.join("log.csv"))
        .expect("write log.csv");
    if let Err(e) = log.plots(&a.out) {
        eprintln!("plots: {e}");
    }
    let end = log.records.last().unwrap();
    println!(
        "simulated {:.2} s in {:.1} s wall; final base ({:.3}, {:.3}, {:.3}); update wall p50 {:.3} ms p99 {:.3} ms, thread CPU p50 {:.3} ms p99 {:.3} ms, {:.1}% outside the iterations; {} updates retried",
        end.t,
        t0.elapsed().as_secs_f64(),
        end.q[0],
        end.q[1],
        end.q[2],
        log.solve_time_percentile(0.5) * 1e3,
        log.solve_time_percentile(0.99) * 1e3,
        log.update_cpu_percentile(0.5) * 1e3,
        log.update_cpu_percentile(0.99) * 1e3,
        100.0 * log.overhead_share(),
        log.retried_updates()
    );
    if rs.jump.is_some() {
        let o = judge(&log, 1.0, 0.1);
        println!("{o:?}");
    }
    println!("wrote {}", a.out.display());
    if err.is_some() {
        std::process::exit(1);
    }
}
