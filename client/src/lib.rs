//! The `kairos` client's testable parts: the log format (one CSV row per `robot_state` sample
//! with the newest command and status), reading it back, plots and the jump summary.

use std::collections::HashMap;
use std::io::{self, BufRead, Write};
use std::path::Path;

use kairos_ipc::{JointCommand, MpcMode, MpcStatus, RobotState};

/// Columns of the log, in order.
pub fn log_header() -> String {
    let mut h = String::from("t,stamp_ns,seq");
    (0..19).for_each(|i| h.push_str(&format!(",q{i}")));
    (0..18).for_each(|i| h.push_str(&format!(",v{i}")));
    h.push_str(",contact_mask,est_status,cmd_mode");
    (0..12).for_each(|i| h.push_str(&format!(",q_des{i}")));
    (0..12).for_each(|i| h.push_str(&format!(",tau_ff{i}")));
    (0..12).for_each(|i| h.push_str(&format!(",kp{i}")));
    h.push_str(
        ",mpc_mode,failsafe,solve_ms,solve_p99_ms,kkt,iterations,deadline_misses,jumps_done,n_ts",
    );
    (0..4).for_each(|i| h.push_str(&format!(",ts{i}")));
    h.push_str(",solve_cpu_ms,solve_cpu_p99_ms,cpu_misses");
    h
}

/// Writes one row.
pub fn write_row(
    w: &mut impl Write,
    s: &RobotState,
    c: Option<&JointCommand>,
    m: Option<&MpcStatus>,
) -> io::Result<()> {
    write!(
        w,
        "{:.6},{},{}",
        s.header.stamp_ns as f64 * 1e-9,
        s.header.stamp_ns,
        s.header.seq
    )?;
    for x in s.q.iter().chain(&s.v) {
        write!(w, ",{x}")?;
    }
    write!(
        w,
        ",{},{},{}",
        s.contact_mask,
        s.status,
        c.map_or(-1, |c| c.mode as i32)
    )?;
    let c = c.copied().unwrap_or_default();
    for x in c.q_des.iter().chain(&c.tau_ff).chain(&c.kp) {
        write!(w, ",{x}")?;
    }
    match m {
        Some(m) => {
            write!(
                w,
                ",{},{},{},{},{},{},{},{},{}",
                m.mode,
                m.failsafe,
                m.solve_time_ns as f64 * 1e-6,
                m.solve_p99_ns as f64 * 1e-6,
                m.kkt_error,
                m.iterations,
                m.deadline_misses,
                m.jumps_done,
                m.n_switching_times
            )?;
            for i in 0..4 {
                let ts = m.switching_times();
                match ts.get(i) {
                    Some(t) => write!(w, ",{t}")?,
                    None => write!(w, ",nan")?,
                }
            }
            write!(
                w,
                ",{},{},{}",
                m.solve_cpu_time_ns as f64 * 1e-6,
                m.solve_cpu_p99_ns as f64 * 1e-6,
                m.cpu_misses
            )?;
        }
        None => write!(w, ",-1,-1,nan,nan,nan,0,0,0,0,nan,nan,nan,nan,nan,nan,0")?,
    }
    writeln!(w)
}

/// A CSV read back as columns by name.
#[derive(Debug, Default)]
pub struct Table {
    pub names: Vec<String>,
    pub cols: Vec<Vec<f64>>,
    index: HashMap<String, usize>,
}

impl Table {
    pub fn read(path: &Path) -> io::Result<Self> {
        let f = std::fs::File::open(path)?;
        let mut lines = io::BufReader::new(f).lines();
        let head = lines
            .next()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, "empty file"))??;
        let names: Vec<String> = head.split(',').map(|s| s.trim().to_string()).collect();
        let mut cols = vec![Vec::new(); names.len()];
        for (n, line) in lines.enumerate() {
            let line = line?;
            if line.trim().is_empty() {
                continue;
            }
            let vals: Vec<&str> = line.split(',').collect();
            if vals.len() != names.len() {
                // A log cut by a kill may end in a partial line.
                eprintln!(
                    "{}: line {} has {} fields, expected {}; stopping there",
                    path.display(),
                    n + 2,
                    vals.len(),
                    names.len()
                );
                break;
            }
            for (c, v) in cols.iter_mut().zip(vals) {
                c.push(v.trim().parse().unwrap_or(f64::NAN));
            }
        }
        let index = names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.clone(), i))
            .collect();
        Ok(Self { names, cols, index })
    }

    pub fn col(&self, name: &str) -> Option<&[f64]> {
        self.index.get(name).map(|&i| self.cols[i].as_slice())
    }

    pub fn rows(&self) -> usize {
        self.cols.first().map_or(0, |c| c.len())
    }
}

/// Jump outcome from a log (estimated state) or a truth CSV (`seq,t,q0..`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JumpSummary {
    /// Base displacement (m) in the world x/y plane from the first to the last sample.
    pub dx: f64,
    pub dy: f64,
    /// Distance from the target `(target_x, target_y)` relative to the start.
    pub landing_error: f64,
    pub final_height: f64,
    /// Largest roll/pitch over the last second (deg).
    pub max_tilt_deg_last_s: f64,
    pub min_height: f64,
}

fn tilt_deg(qx: f64, qy: f64, qz: f64, qw: f64) -> f64 {
    // Angle between the base z axis and the world z axis.
    let zz = 1.0 - 2.0 * (qx * qx + qy * qy);
    let n = (qx * qx + qy * qy + qz * qz + qw * qw).max(1e-12);
    (zz / n).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Summarises a table with columns `t`, `q0..q6`.
pub fn jump_summary(t: &Table, target: (f64, f64)) -> Option<JumpSummary> {
    let time = t.col("t")?;
    let q: Vec<&[f64]> = (0..7)
        .map(|i| t.col(&format!("q{i}")))
        .collect::<Option<_>>()?;
    let n = t.rows();
    // A log's base pose is meaningful only once the estimator runs (status 2).
    let first = match t.col("est_status") {
        Some(st) => st.iter().position(|&x| x == 2.0)?,
        None => 0,
    };
    if n < first + 2 {
        return None;
    }
    let (dx, dy) = (q[0][n - 1] - q[0][first], q[1][n - 1] - q[1][first]);
    let t_end = time[n - 1];
    let mut max_tilt: f64 = 0.0;
    let mut min_h = f64::INFINITY;
    for k in first..n {
        min_h = min_h.min(q[2][k]);
        if time[k] >= t_end - 1.0 {
            max_tilt = max_tilt.max(tilt_deg(q[3][k], q[4][k], q[5][k], q[6][k]));
        }
    }
    Some(JumpSummary {
        dx,
        dy,
        landing_error: ((dx - target.0).powi(2) + (dy - target.1).powi(2)).sqrt(),
        final_height: q[2][n - 1],
        max_tilt_deg_last_s: max_tilt,
        min_height: min_h,
    })
}

/// Writes the standard PNGs of a log into `dir`; returns the files written.
pub fn plot_log(t: &Table, dir: &Path) -> Result<Vec<std::path::PathBuf>, String> {
    use kairos_plot::{Series, line_plot};
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let time = t.col("t").ok_or("log has no `t` column")?.to_vec();
    let col = |n: &str| {
        t.col(n)
            .map(|c| c.to_vec())
            .ok_or(format!("log has no `{n}` column"))
    };
    let mut out = Vec::new();
    let mut plot = |name: &str, title: &str, y: &str, series: Vec<Series>| -> Result<(), String> {
        let p = dir.join(name);
        line_plot(&p, title, "t [s]", y, &series).map_err(|e| format!("{}: {e}", p.display()))?;
        out.push(p);
        Ok(())
    };
    plot(
        "base_position.png",
        "base position (estimate)",
        "m",
        vec![
            Series::new("x", time.clone(), col("q0")?),
            Series::new("y", time.clone(), col("q1")?),
            Series::new("z", time.clone(), col("q2")?),
        ],
    )?;
    plot(
        "solve_time.png",
        "controller update time",
        "ms",
        vec![Series::points("update", time.clone(), col("solve_ms")?)],
    )?;
    let ts: Vec<Series> = (0..4)
        .filter_map(|i| {
            let c = t.col(&format!("ts{i}"))?;
            c.iter()
                .any(|x| x.is_finite())
                .then(|| Series::points(format!("t_{i}"), time.clone(), c.to_vec()))
        })
        .collect();
    if !ts.is_empty() {
        plot("switching_times.png", "predicted switching times", "s", ts)?;
    }
    let mode = col("mpc_mode")?;
    let contacts: Vec<f64> = col("contact_mask")?;
    plot(
        "mode.png",
        "daemon mode (0 idle 1 damp 2 ramp 3 stand 4 jump 5 land) and contacts",
        "",
        vec![
            Series::new("mode", time.clone(), mode),
            Series::new("contact mask", time.clone(), contacts),
        ],
    )?;
    plot(
        "joints_fl.png",
        "FL joints: measured and desired",
        "rad",
        vec![
            Series::new("hip", time.clone(), col("q7")?),
            Series::new("thigh", time.clone(), col("q8")?),
            Series::new("calf", time.clone(), col("q9")?),
            Series::new("hip des", time.clone(), col("q_des0")?),
            Series::new("thigh des", time.clone(), col("q_des1")?),
            Series::new("calf des", time.clone(), col("q_des2")?),
        ],
    )?;
    Ok(out)
}

fn step_text(s: Option<kairos_rt::StepStatus>) -> String {
    use kairos_rt::StepStatus as S;
    match s {
        None => "unknown".into(),
        Some(S::NotRequested) => "not requested".into(),
        Some(S::Applied) => "applied".into(),
        Some(S::Degraded) => "degraded".into(),
        Some(S::Refused { errno }) => format!("refused (errno {errno})"),
        Some(S::Invalid) => "invalid request".into(),
    }
}

fn format_thread_rt(t: &kairos_ipc::ThreadRt) -> String {
    let core = if t.core < 0 {
        "unpinned".to_string()
    } else {
        format!("core {} pin {}", t.core, step_text(t.pin()))
    };
    if t.fifo_priority == 0 {
        format!("{core}, SCHED_OTHER")
    } else {
        format!(
            "{core}, SCHED_FIFO {} {}",
            t.fifo_priority,
            step_text(t.fifo())
        )
    }
}

/// The real-time lines of the status block: control thread, mlockall, stage-pool workers.
pub fn format_rt(rt: &kairos_ipc::DaemonRt) -> String {
    if rt.reported == 0 {
        return "real time: not reported".into();
    }
    let mut out = format!(
        "real time: control thread {}; mlockall {}; PREEMPT_RT {}\n",
        format_thread_rt(&rt.control),
        step_text(rt.mlock()),
        if rt.preempt_rt != 0 { "yes" } else { "no" }
    );
    match rt.pool_threads {
        0 => out.push_str("stage pool: none (stand controller only)"),
        1 => out.push_str("stage pool: 1 thread (the control thread, no workers)"),
        n => {
            out.push_str(&format!("stage pool: {n} threads"));
            for (k, w) in rt.workers().iter().enumerate() {
                out.push_str(&format!("; worker {}: {}", k + 1, format_thread_rt(w)));
            }
        }
    }
    out
}

/// Human-readable status block.
pub fn format_status(s: &MpcStatus) -> String {
    let mode = MpcMode::from_u8(s.mode).map_or("unknown".to_string(), |m| format!("{m:?}"));
    let fs = kairos_ipc::Failsafe::from_u8(s.failsafe)
        .map_or("unknown".to_string(), |f| format!("{f:?}"));
    let ts: Vec<String> = s
        .switching_times()
        .iter()
        .map(|t| format!("{t:.3}"))
        .collect();
    format!(
        "mode {mode}  failsafe {fs}  \"{}\"\n\
         update last {:.1} us  p50 {:.1} us  p99 {:.1} us  (thread CPU last {:.1} us  p50 {:.1} us  \
         p99 {:.1} us)  iterations {}  KKT {:.2e}\n\
         cycles {}  deadline misses {} ({} with the thread CPU time over the budget)  jumps done {}  \
         STO {}  retried updates {}{}\n\
         switching times [s]: {}\n{}",
        s.message(),
        s.solve_time_ns as f64 * 1e-3,
        s.solve_p50_ns as f64 * 1e-3,
        s.solve_p99_ns as f64 * 1e-3,
        s.solve_cpu_time_ns as f64 * 1e-3,
        s.solve_cpu_p50_ns as f64 * 1e-3,
        s.solve_cpu_p99_ns as f64 * 1e-3,
        s.iterations,
        s.kkt_error,
        s.cycles,
        s.deadline_misses,
        s.cpu_misses,
        s.jumps_done,
        if s.sto_enabled != 0 { "on" } else { "off" },
        s.retried_updates,
        match kairos_ipc::RetryCause::from_u8(s.last_retry_cause) {
            Some(kairos_ipc::RetryCause::None) => String::new(),
            Some(c) => format!(" (last: {c:?})"),
            None => " (last: unknown)".into(),
        },
        if ts.is_empty() {
            "-".into()
        } else {
            ts.join(" ")
        },
        format_rt(&s.rt)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_roundtrip_and_summary() {
        let dir = std::env::temp_dir().join(format!("kairos-client-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("log.csv");
        let mut w = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        writeln!(w, "{}", log_header()).unwrap();
        let mut m = MpcStatus::default();
        m.set_switching_times(&[0.3, 0.6]);
        m.solve_time_ns = 500_000;
        m.solve_cpu_time_ns = 400_000;
        m.cpu_misses = 3;
        for k in 0..300 {
            let mut s = RobotState::default();
            s.header.stamp_ns = k * 10_000_000;
            s.q[0] = 0.002 * k as f64; // 0.598 m over the log
            s.q[2] = 0.3;
            s.q[6] = 1.0;
            s.status = 2;
            write_row(&mut w, &s, None, if k % 2 == 0 { Some(&m) } else { None }).unwrap();
        }
        drop(w);
        let t = Table::read(&path).unwrap();
        assert_eq!(t.rows(), 300);
        assert_eq!(t.names.len(), log_header().split(',').count());
        assert_eq!(t.col("ts1").unwrap()[0], 0.6);
        assert!(t.col("ts1").unwrap()[1].is_nan());
        assert_eq!(t.col("solve_ms").unwrap()[0], 0.5);
        assert!((t.col("solve_cpu_ms").unwrap()[0] - 0.4).abs() < 1e-12);
        assert_eq!(t.col("cpu_misses").unwrap()[0], 3.0);
        assert!(t.col("solve_cpu_ms").unwrap()[1].is_nan());
        let s = jump_summary(&t, (0.6, 0.0)).unwrap();
        assert!((s.dx - 0.598).abs() < 1e-9);
        assert!((s.landing_error - 0.002).abs() < 1e-9);
        assert!(s.max_tilt_deg_last_s < 1e-6);
        let files = plot_log(&t, &dir).unwrap();
        assert!(files.len() >= 4);
        for f in files {
            assert!(
                std::fs::metadata(&f).unwrap().len() > 1000,
                "{}",
                f.display()
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn status_prints_the_control_thread_and_every_pool_worker() {
        use kairos_rt::{RtReport, StepStatus, ThreadRtReport};
        let mut s = MpcStatus::default();
        assert!(format_status(&s).contains("real time: not reported"));
        let control = RtReport {
            preempt_rt: false,
            mlock: StepStatus::Applied,
            timer_slack: StepStatus::NotRequested,
            thread: ThreadRtReport {
                core: Some(0),
                pin: StepStatus::Applied,
                fifo_priority: Some(80),
                fifo: StepStatus::Applied,
            },
        };
        let worker = ThreadRtReport {
            core: Some(1),
            pin: StepStatus::Applied,
            fifo_priority: Some(79),
            fifo: StepStatus::Refused { errno: 1 },
        };
        s.rt = kairos_ipc::DaemonRt::new(&control, Some(&[worker]));
        let text = format_status(&s);
        assert!(
            text.contains(
                "real time: control thread core 0 pin applied, SCHED_FIFO 80 applied; \
                 mlockall applied; PREEMPT_RT no"
            ),
            "{text}"
        );
        assert!(
            text.contains(
                "stage pool: 2 threads; worker 1: core 1 pin applied, SCHED_FIFO 79 \
                 refused (errno 1)"
            ),
            "{text}"
        );
        s.rt = kairos_ipc::DaemonRt::new(&control, None);
        assert!(format_status(&s).contains("stage pool: none"));
    }

    #[test]
    fn tilt_of_a_rolled_base() {
        let a = 20f64.to_radians() / 2.0;
        assert!((tilt_deg(a.sin(), 0.0, 0.0, a.cos()) - 20.0).abs() < 1e-9);
        assert!(
            tilt_deg(0.0, 0.0, 0.3f64.sin(), 0.3f64.cos()) < 1e-6,
            "yaw is not tilt"
        );
    }
}
