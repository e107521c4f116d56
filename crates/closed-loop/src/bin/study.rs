//! `kairos-sto-study`: the paper's comparison (§IV, Fig. 6) — a grid of initial
//! guesses of lift-off × touch-down time, MPC-STO vs. MPC with fixed switching
//! times, per jump type; writes a markdown success table and heat maps.
//!
//! ```text
//! cargo run -p kairos-closed-loop --bin kairos-sto-study -- --jumps forward --out docs/study
//! ```

use clap::Parser;
use kairos_closed_loop::{RunSettings, judge, run_logged};
use kairos_mpc::JumpPattern;
use kairos_plot::{HeatMap, heat_map};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Mutex;

#[derive(Parser, Debug)]
#[command(about = "Grid of initial switching-time guesses: MPC-STO vs fixed-time MPC")]
struct Args {
    /// Jump types: forward, lateral, back, yaw (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "forward")]
    jumps: Vec<String>,
    /// Lift-off guesses after the request: first, last, count.
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.10, 0.40, 7.0])]
    lift: Vec<f64>,
    /// Touch-down guesses after the request: first, last, count.
    #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [0.40, 0.70, 7.0])]
    touchdown: Vec<f64>,
    /// Smallest flight of a cell (shorter cells are skipped).
    #[arg(long, default_value_t = 0.1)]
    min_flight: f64,
    /// Parallel runs.
    #[arg(long, default_value_t = 2)]
    jobs: usize,
    /// Seconds simulated after the guessed touch-down (STO may delay the touch-down by
    /// 0.3 s or more; the judge needs 1 s after the actual one).
    #[arg(long, default_value_t = 1.6)]
    after: f64,
    #[arg(long, default_value = "docs/study")]
    out: PathBuf,
    /// Controllers to run: sto, fixed or both.
    #[arg(long, value_delimiter = ',', default_value = "sto,fixed")]
    controllers: Vec<String>,
    /// MPC settings as JSON for every run (missing fields: defaults), e.g.
    /// '{"warm_start_ipm":false}' for session 2's re-initializing interior point.
    #[arg(long)]
    mpc_json: Option<String>,
}

fn lin(v: &[f64]) -> Vec<f64> {
    let n = v[2] as usize;
    (0..n)
        .map(|i| v[0] + (v[1] - v[0]) * i as f64 / (n.max(2) - 1) as f64)
        .collect()
}

/// A `--lift` / `--touchdown` value as typed: first last count.
fn grid_arg(v: &[f64]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

fn pattern(kind: &str) -> JumpPattern {
    match kind {
        "forward" => JumpPattern::forward(0.6),
        "lateral" => JumpPattern::lateral(0.4),
        "back" => JumpPattern::back(0.3),
        "yaw" => JumpPattern::rotation(0.1, 30f64.to_radians()),
        k => {
            eprintln!("unknown jump type {k}");
            std::process::exit(2);
        }
    }
}

#[derive(Clone, Debug)]
struct Cell {
    success: bool,
    note: String,
}

fn main() {
    let a = Args::parse();
    let (lifts, tds) = (lin(&a.lift), lin(&a.touchdown));
    std::fs::create_dir_all(&a.out).expect("output directory");
    let mut md = String::new();
    writeln!(
        md,
        "# MPC-STO vs fixed-time MPC: grid of initial switching-time guesses\n"
    )
    .unwrap();
    writeln!(
        md,
        "Regenerate: `cargo run --release -p kairos-closed-loop --bin kairos-sto-study -- --jumps {} --lift {} --touchdown {} --controllers {}{} --out {}`\n",
        a.jumps.join(","),
        grid_arg(&a.lift),
        grid_arg(&a.touchdown),
        a.controllers.join(","),
        a.mpc_json
            .as_ref()
            .map(|j| format!(" --mpc-json '{j}'"))
            .unwrap_or_default(),
        a.out.display()
    )
    .unwrap();
    writeln!(md, "Success: touched down, base above 0.15 m and tilt below 30° for 1 s after touch-down, final base within 0.1 m of the target.\n").unwrap();
    let t_start = std::time::Instant::now();
    let header = md.clone();
    let ctrls = [true, false];
    let run_ctrl = [
        a.controllers.iter().any(|c| c == "sto"),
        a.controllers.iter().any(|c| c == "fixed"),
    ];
    let mpc: Option<kairos_mpc::MpcSettings> = a.mpc_json.as_ref().map(|j| {
        serde_json::from_str(j).unwrap_or_else(|e| {
            eprintln!("--mpc-json: {e}");
            std::process::exit(2);
        })
    });
    // Every (jump type, cell, controller) as one job; STO and fixed of a cell are adjacent so a
    // partial run compares like with like. The tables are rewritten after every run.
    let (nl, nt) = (lifts.len(), tds.len());
    let mut jobs: Vec<(usize, usize, usize, usize)> = Vec::new();
    for j in 0..a.jumps.len() {
        for r in 0..nt {
            for c in 0..nl {
                for s in 0..2 {
                    jobs.push((j, r, c, s));
                }
            }
        }
    }
    let ncell = tds.len() * lifts.len();
    let results: Mutex<Vec<Option<Cell>>> = Mutex::new(vec![None; a.jumps.len() * 2 * ncell]);
    let idx = |j: usize, s: usize, r: usize, c: usize| (j * 2 + s) * ncell + r * lifts.len() + c;
    let next = Mutex::new(0usize);
    let write_all = |res: &[Option<Cell>], done: bool| {
        let mut md = header.clone();
        for (j, kind) in a.jumps.iter().enumerate() {
            for (si, &sto) in ctrls.iter().enumerate() {
                if !run_ctrl[si] {
                    continue;
                }
                let name = if sto { "MPC-STO" } else { "fixed-time MPC" };
                let mut n_ok = 0;
                let mut n_run = 0;
                for r in 0..tds.len() {
                    for c in 0..lifts.len() {
                        if let Some(x) = &res[idx(j, si, r, c)] {
                            n_run += 1;
                            n_ok += x.success as usize;
                        }
                    }
                }
                writeln!(md, "## {kind} jump, {name}: {n_ok}/{n_run} succeeded\n").unwrap();
                write!(md, "| touch-down \\ lift-off |").unwrap();
                for l in &lifts {
                    write!(md, " {l:.2} |").unwrap();
                }
                writeln!(md).unwrap();
                writeln!(md, "|---|{}", "---|".repeat(lifts.len())).unwrap();
                let mut values = Vec::with_capacity(ncell);
                for (r, td) in tds.iter().enumerate() {
                    write!(md, "| {td:.2} |").unwrap();
                    for c in 0..lifts.len() {
                        let skip = td - lifts[c] < a.min_flight - 1e-9;
                        match &res[idx(j, si, r, c)] {
                            Some(x) => {
                                write!(md, " {} |", if x.success { "✓" } else { "✗" }).unwrap();
                                values.push(if x.success { 1.0 } else { 0.0 });
                            }
                            None => {
                                write!(md, " {} |", if skip { "–" } else { "…" }).unwrap();
                                values.push(f64::NAN);
                            }
                        }
                    }
                    writeln!(md).unwrap();
                }
                writeln!(md, "\nFailures:\n").unwrap();
                for r in 0..tds.len() {
                    for c in 0..lifts.len() {
                        if let Some(x) = &res[idx(j, si, r, c)] {
                            if !x.success {
                                let (l, t) = (lifts[c], tds[r]);
                                writeln!(md, "- lift-off {l:.2}, touch-down {t:.2}: {}", x.note)
                                    .unwrap();
                            }
                        }
                    }
                }
                writeln!(md).unwrap();
                let file = format!("{kind}_{}.png", if sto { "sto" } else { "fixed" });
                let _ = heat_map(
                    a.out.join(&file),
                    &format!("{kind} jump, {name}: {n_ok}/{n_run} succeeded (grey: not run)"),
                    "initial lift-off guess [s after request]",
                    "initial touch-down guess [s after request]",
                    &HeatMap {
                        x: lifts.clone(),
                        y: tds.clone(),
                        values,
                        range: Some((0.0, 1.0)),
                        annotate: false,
                    },
                );
                writeln!(md, "![{kind} {name}]({file})\n").unwrap();
            }
        }
        writeln!(
            md,
            "{} after {:.0} s wall, {} parallel runs.",
            if done { "Finished" } else { "In progress" },
            t_start.elapsed().as_secs_f64(),
            a.jobs
        )
        .unwrap();
        std::fs::write(a.out.join("README.md"), &md).expect("write the table");
        md
    };
    std::thread::scope(|s| {
        for _ in 0..a.jobs.max(1) {
            s.spawn(|| {
                loop {
                    let k = {
                        let mut n = next.lock().unwrap();
                        let k = *n;
                        *n += 1;
                        k
                    };
                    if k >= jobs.len() {
                        break;
                    }
                    let (j, r, c, si) = jobs[k];
                    let (lift, td, sto, kind) = (lifts[c], tds[r], ctrls[si], &a.jumps[j]);
                    if td - lift < a.min_flight - 1e-9 || !run_ctrl[si] {
                        continue;
                    }
                    let mut p = pattern(kind);
                    p.sto = sto;
                    let mut rs = RunSettings {
                        jump: Some(p),
                        guess: Some((lift, td)),
                        jump_at: 0.1,
                        duration: 0.1 + td + a.after,
                        ..Default::default()
                    };
                    if let Some(m) = &mpc {
                        let gains = rs.mpc.gains;
                        rs.mpc = m.clone();
                        rs.mpc.gains = gains;
                    }
                    let (log, err) = run_logged(&rs);
                    let o = judge(&log, 1.0, 0.1);
                    let note = match &err {
                        Some(e) => format!("error: {e}"),
                        None if !o.landed => "no touch-down".into(),
                        None if o.landing_error > 0.1 => {
                            format!("landing error {:.3} m", o.landing_error)
                        }
                        None if o.min_height_after <= 0.15 => {
                            format!("base down to {:.3} m", o.min_height_after)
                        }
                        None if o.max_tilt_after_deg >= 30.0 => {
                            format!("tilt {:.0}°", o.max_tilt_after_deg)
                        }
                        None if !o.success => "landed too late to judge 1 s".into(),
                        None => format!(
                            "td {:.3} s, travel {:.3} m",
                            o.touchdown_time - log.request_time,
                            o.travel[0].hypot(o.travel[1])
                        ),
                    };
                    // Where it went wrong: the jump's actual events and the landing attitude.
                    let note = if o.landed && !o.success {
                        format!(
                            "{note} (lift-off {:.3} s, touch-down {:.3} s after the request, tilt {:.0}° at touch-down)",
                            o.liftoff_time - log.request_time,
                            o.touchdown_time - log.request_time,
                            o.tilt_at_touchdown_deg
                        )
                    } else {
                        note
                    };
                    let note = match log.retried_updates() {
                        0 => note,
                        n => format!("{note}; {n} updates retried"),
                    };
                    let success = err.is_none() && o.success;
                    eprintln!(
                        "{kind} sto={sto} lift {lift:.3} td {td:.3}: {} ({note})",
                        if success { "ok" } else { "FAIL" }
                    );
                    let mut res = results.lock().unwrap();
                    res[idx(j, si, r, c)] = Some(Cell { success, note });
                    write_all(&res, false);
                }
            });
        }
    });
    let res = results.into_inner().unwrap();
    let md = write_all(&res, true);
    print!("{md}");
}
