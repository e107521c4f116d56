//! `kairos`: the command-line client of `kairosd`.
//!
//! Exit codes: 0 done, 1 the daemon refused or the wait timed out, 2 usage, 3 the daemon is
//! not running (or not answering), 4 local I/O (log or plot files).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use kairos_client::{Table, format_status, jump_summary, log_header, plot_log, write_row};
use kairos_ipc::{
    Bus, ClientReply, ClientRequest, Failsafe, IpcError, IpcSettings, JointCommand, MpcMode,
    MpcStatus, ReplyCode, RequestClient, RequestKind, RobotState,
};

#[derive(Parser)]
#[command(
    name = "kairos",
    about = "Client of the kairos solver daemon (kairosd)"
)]
struct Args {
    /// iceoryx2 prefix of the stack (default: $KAIROS_IOX_PREFIX or "kairos_").
    #[arg(long, global = true)]
    iox_prefix: Option<String>,
    /// Service-name prefix (default: $KAIROS_SERVICE_PREFIX or "kairos").
    #[arg(long, global = true)]
    service_prefix: Option<String>,
    /// Reply timeout (ms).
    #[arg(long, global = true, default_value_t = 2000)]
    timeout_ms: u64,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Ramp to the stand pose, then hold (standing MPC when configured).
    Stand {
        /// Wait up to this many seconds until standing.
        #[arg(long)]
        wait: Option<f64>,
    },
    /// Jump: forward --length, or --back, and/or --lateral (m, left positive), --yaw (deg).
    Jump {
        #[arg(long, default_value_t = 0.0)]
        length: f64,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        lateral: f64,
        #[arg(long, default_value_t = 0.0)]
        back: f64,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        yaw: f64,
        #[arg(long, default_value_t = 1)]
        count: u32,
        /// Fixed switching times (the conventional MPC).
        #[arg(long)]
        no_sto: bool,
        /// Wait up to this many seconds until the jumps are done and the robot stands.
        #[arg(long)]
        wait: Option<f64>,
    },
    /// Motors to damping (soft stop).
    Damp,
    /// Phase, solve times, KKT error, switching times.
    Status {
        /// Refresh until interrupted.
        #[arg(long)]
        watch: bool,
        #[arg(long, default_value_t = 500)]
        interval_ms: u64,
    },
    /// Record robot_state (with the newest joint_command and mpc_status) to a CSV file.
    Log {
        file: PathBuf,
        /// Stop after this many wall-clock seconds (default: until SIGINT/SIGTERM).
        #[arg(long)]
        duration: Option<f64>,
    },
    /// PNG plots of a log.
    Plot {
        file: PathBuf,
        /// Output directory (default: next to the log, `<file stem>-plots`).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Jump outcome of a log or an a1-sim truth CSV: distance, landing error, tilt.
    Summary {
        file: PathBuf,
        /// Target displacement (m) forward and left from the start.
        #[arg(long, default_value_t = 0.6)]
        target_x: f64,
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        target_y: f64,
    },
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signals() {
    let h = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, h);
        libc::signal(libc::SIGTERM, h);
    }
}

enum Fail {
    Refused(String),
    NotRunning(String),
    Io(String),
}

impl From<IpcError> for Fail {
    fn from(e: IpcError) -> Self {
        match e {
            IpcError::NotFound { .. } | IpcError::NoServer { .. } | IpcError::Timeout { .. } => {
                Fail::NotRunning(format!("kairosd is not running or not answering ({e})"))
            }
            other => Fail::NotRunning(other.to_string()),
        }
    }
}

struct Conn {
    bus: Bus,
    client: RequestClient,
    timeout: Duration,
}

impl Conn {
    fn open(a: &Args) -> Result<Self, Fail> {
        let mut s = IpcSettings::default();
        if let Some(p) = a
            .iox_prefix
            .clone()
            .or(std::env::var("KAIROS_IOX_PREFIX").ok())
        {
            s.iox_prefix = p;
        }
        if let Some(p) = a
            .service_prefix
            .clone()
            .or(std::env::var("KAIROS_SERVICE_PREFIX").ok())
        {
            s.service_prefix = p;
        }
        s.handle_signals = false;
        let name = format!("kairos-client-{}", std::process::id());
        let bus = Bus::new(&name, &s)?;
        let client = bus.request_client()?;
        Ok(Self {
            bus,
            client,
            timeout: Duration::from_millis(a.timeout_ms),
        })
    }

    fn request(&mut self, r: &ClientRequest) -> Result<ClientReply, Fail> {
        Ok(self.client.request(r, self.timeout)?)
    }

    /// Sends `r`; a reply other than Ok is a refusal.
    fn command(&mut self, r: &ClientRequest) -> Result<ClientReply, Fail> {
        let rep = self.request(r)?;
        match rep.code() {
            Some(ReplyCode::Ok) => Ok(rep),
            code => Err(Fail::Refused(format!(
                "kairosd refused ({code:?}): {}",
                rep.message()
            ))),
        }
    }

    /// Polls status until `done` or `secs` pass.
    fn wait_until(
        &mut self,
        secs: f64,
        what: &str,
        done: impl Fn(&MpcStatus) -> bool,
    ) -> Result<MpcStatus, Fail> {
        let t0 = Instant::now();
        loop {
            let st = self
                .request(&ClientRequest::new(RequestKind::Status))?
                .status;
            if done(&st) {
                return Ok(st);
            }
            let mode = MpcMode::from_u8(st.mode);
            // A fallback to the stand controller abandons whatever was under way.
            if matches!(mode, Some(MpcMode::Damping) | Some(MpcMode::Idle))
                || st.failsafe == Failsafe::StandFallback as u8
            {
                return Err(Fail::Refused(format!(
                    "gave up waiting for {what}: daemon is {mode:?}: {}",
                    st.message()
                )));
            }
            if t0.elapsed().as_secs_f64() > secs || STOP.load(Ordering::Relaxed) {
                return Err(Fail::Refused(format!(
                    "timed out after {secs} s waiting for {what}; now {mode:?}: {}",
                    st.message()
                )));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

fn log(a: &Args, file: &PathBuf, duration: Option<f64>) -> Result<(), Fail> {
    let conn = Conn::open(a);
    // Logging needs no daemon: subscribe directly (the bus alone, without the request port).
    let bus = match conn {
        Ok(c) => c.bus,
        Err(Fail::NotRunning(_)) => {
            let mut s = IpcSettings::default();
            if let Some(p) = a
                .iox_prefix
                .clone()
                .or(std::env::var("KAIROS_IOX_PREFIX").ok())
            {
                s.iox_prefix = p;
            }
            if let Some(p) = a.service_prefix.clone() {
                s.service_prefix = p;
            }
            s.handle_signals = false;
            Bus::new(&format!("kairos-log-{}", std::process::id()), &s)?
        }
        Err(e) => return Err(e),
    };
    let mut states = bus.subscriber::<RobotState>()?;
    let mut cmds = bus.subscriber::<JointCommand>()?;
    let mut status = bus.subscriber::<MpcStatus>()?;
    let f =
        std::fs::File::create(file).map_err(|e| Fail::Io(format!("{}: {e}", file.display())))?;
    let mut w = std::io::BufWriter::new(f);
    let io = |e: std::io::Error| Fail::Io(format!("{}: {e}", file.display()));
    writeln!(w, "{}", log_header()).map_err(io)?;
    install_signals();
    let t0 = Instant::now();
    let (mut cmd, mut st) = (None, None);
    let mut rows = 0u64;
    while !STOP.load(Ordering::Relaxed) && duration.is_none_or(|d| t0.elapsed().as_secs_f64() < d) {
        if let Some(c) = cmds.receive_newest()? {
            cmd = Some(c);
        }
        if let Some(m) = status.receive_newest()? {
            st = Some(m);
        }
        let mut any = false;
        while let Some(s) = states.receive()? {
            write_row(&mut w, &s, cmd.as_ref(), st.as_ref()).map_err(io)?;
            rows += 1;
            any = true;
        }
        // A signal interrupts the wait; the loop condition then ends the log.
        if !any && states.wait(Duration::from_millis(2)).is_err() && !STOP.load(Ordering::Relaxed) {
            return Err(Fail::Io("robot_state wait failed".into()));
        }
    }
    w.flush().map_err(io)?;
    eprintln!("kairos log: {rows} rows to {}", file.display());
    Ok(())
}

fn run(a: &Args) -> Result<(), Fail> {
    match &a.cmd {
        Cmd::Stand { wait } => {
            let mut c = Conn::open(a)?;
            let r = c.command(&ClientRequest::new(RequestKind::Stand))?;
            println!("{}", r.message());
            if let Some(secs) = *wait {
                install_signals();
                let st = c.wait_until(secs, "standing", |s| s.mode == MpcMode::Standing as u8)?;
                println!("standing: {}", st.message());
            }
        }
        Cmd::Jump {
            length,
            lateral,
            back,
            yaw,
            count,
            no_sto,
            wait,
        } => {
            let mut c = Conn::open(a)?;
            let req = ClientRequest::jump(*length, *lateral, *back, *yaw, *count, !no_sto);
            let r = c.command(&req)?;
            println!("{}", r.message());
            if let Some(secs) = *wait {
                install_signals();
                let n = *count;
                let st = c.wait_until(secs, "the jumps", |s| {
                    s.jumps_done >= n && s.mode == MpcMode::Standing as u8
                })?;
                println!("{} jump(s) done: {}", st.jumps_done, st.message());
            }
        }
        Cmd::Damp => {
            let mut c = Conn::open(a)?;
            let r = c.command(&ClientRequest::new(RequestKind::Damp))?;
            println!("{}", r.message());
        }
        Cmd::Status { watch, interval_ms } => {
            let mut c = Conn::open(a)?;
            if *watch {
                install_signals();
            }
            loop {
                let r = c.request(&ClientRequest::new(RequestKind::Status))?;
                println!("{}", format_status(&r.status));
                if !*watch || STOP.load(Ordering::Relaxed) {
                    break;
                }
                println!();
                std::thread::sleep(Duration::from_millis(*interval_ms));
            }
        }
        Cmd::Log { file, duration } => log(a, file, *duration)?,
        Cmd::Plot { file, out } => {
            let t = Table::read(file).map_err(|e| Fail::Io(format!("{}: {e}", file.display())))?;
            let dir = out.clone().unwrap_or_else(|| {
                let stem = file
                    .file_stem()
                    .map_or("log".into(), |s| s.to_string_lossy().into_owned());
                file.with_file_name(format!("{stem}-plots"))
            });
            let files = plot_log(&t, &dir).map_err(Fail::Io)?;
            for f in files {
                println!("{}", f.display());
            }
        }
        Cmd::Summary {
            file,
            target_x,
            target_y,
        } => {
            let t = Table::read(file).map_err(|e| Fail::Io(format!("{}: {e}", file.display())))?;
            let s = jump_summary(&t, (*target_x, *target_y)).ok_or_else(|| {
                Fail::Io(format!(
                    "{}: needs columns t, q0..q6 and 2 rows",
                    file.display()
                ))
            })?;
            println!(
                "distance {:.3} m forward, {:.3} m left; landing error {:.3} m (target {:.2}, {:.2}); \
                 final height {:.3} m, min height {:.3} m, max tilt over the last second {:.1} deg",
                s.dx,
                s.dy,
                s.landing_error,
                target_x,
                target_y,
                s.final_height,
                s.min_height,
                s.max_tilt_deg_last_s
            );
            let last = |name: &str| {
                t.col(name)
                    .and_then(|c| c.iter().rev().find(|x| x.is_finite()).copied())
            };
            if let (Some(p), Some(m)) = (last("solve_p99_ms"), last("deadline_misses")) {
                // Older logs have no thread-CPU columns.
                match (last("solve_cpu_p99_ms"), last("cpu_misses")) {
                    (Some(pc), Some(mc)) => println!(
                        "update p99 {p:.3} ms (thread CPU {pc:.3} ms); deadline misses {m} \
                         ({mc} with the thread CPU time over the budget)"
                    ),
                    _ => println!("update p99 {p:.3} ms; deadline misses {m}"),
                }
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Fail::Refused(m)) => {
            eprintln!("kairos: {m}");
            ExitCode::from(1)
        }
        Err(Fail::NotRunning(m)) => {
            eprintln!("kairos: {m}");
            ExitCode::from(3)
        }
        Err(Fail::Io(m)) => {
            eprintln!("kairos: {m}");
            ExitCode::from(4)
        }
    }
}
