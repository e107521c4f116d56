//! Per-sample log of a closed-loop run, CSV output and PNG plots.

use crate::RunSettings;
use kairos_mpc::planner::{JumpTarget, yaw_of};
use kairos_mpc::{MAX_SWITCHES, MpcInfo, MpcPhase, UpdateBreakdown};
use kairos_plot::{Series, line_plot};
use std::io::Write;
use std::path::Path;

#[derive(Clone, Debug)]
pub struct Record {
    pub t: f64,
    pub q: [f64; 19],
    pub v: [f64; 18],
    pub phase: MpcPhase,
    pub iterations: u32,
    pub kkt: f64,
    pub switching_times: [f64; MAX_SWITCHES],
    pub n_switching: usize,
    pub solve_time_s: f64,
    /// Of which in the Newton iterations.
    pub iteration_time_s: f64,
    /// Thread CPU time of the update (the MPC runs on the loop's thread).
    pub update_cpu_s: f64,
    /// Normal force per foot (simulator order FL, FR, RL, RR).
    pub foot_fz: [f64; 4],
    /// Minimum dwell time of the last phase in the horizon (eq. 16 bound).
    pub dwell_last: f64,
    /// The update was retried from a cold interior point (`MpcInfo::retry_cause`).
    pub retried: bool,
    /// Where the update's time went (`MpcInfo::breakdown`).
    pub breakdown: UpdateBreakdown,
    /// Page faults (minor, major) of the loop's thread during the update (`/proc`; -1: unknown).
    pub faults: [i64; 2],
}

impl Record {
    pub fn yaw(&self) -> f64 {
        yaw_of(&self.q[3..7])
    }
    /// Angle between the base z axis and the world z axis (roll/pitch bound).
    pub fn tilt_deg(&self) -> f64 {
        let (x, y) = (self.q[3], self.q[4]);
        (1.0 - 2.0 * (x * x + y * y))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }
    pub fn phase_code(&self) -> f64 {
        match self.phase {
            MpcPhase::Standing => 0.0,
            MpcPhase::Jumping { phase, .. } => 1.0 + phase as f64,
            MpcPhase::Landed => 4.0,
        }
    }
}

#[derive(Clone, Debug, Default)]
pub struct RunLog {
    pub records: Vec<Record>,
    pub targets: Vec<JumpTarget>,
    pub request_time: f64,
    /// Horizon T and the part of it in which an event counts as inside (the
    /// MPC's T − T/(2N)), for the eq. 16 check.
    pub horizon: f64,
    pub horizon_inside: f64,
    /// Why the run stopped early.
    pub error: Option<String>,
}

impl RunLog {
    pub fn new(rs: &RunSettings) -> Self {
        Self {
            records: Vec::with_capacity((rs.duration / rs.mpc.sample_period) as usize + 1),
            targets: Vec::new(),
            request_time: f64::INFINITY,
            horizon: rs.mpc.horizon,
            horizon_inside: rs.mpc.horizon - 0.5 * rs.mpc.horizon / rs.mpc.n_grids as f64,
            error: None,
        }
    }

    pub fn push(
        &mut self,
        t: f64,
        q: &[f64],
        v: &[f64],
        info: &MpcInfo,
        forces: &[[f64; 3]; 4],
        dwell_last: f64,
    ) {
        let mut r = Record {
            t,
            q: [0.0; 19],
            v: [0.0; 18],
            phase: info.phase,
            iterations: info.iterations,
            kkt: info.kkt_error,
            switching_times: info.switching_times,
            n_switching: info.n_switching_times,
            solve_time_s: info.solve_time_s,
            iteration_time_s: info.iteration_time_s,
            update_cpu_s: f64::NAN,
            foot_fz: [0.0; 4],
            dwell_last,
            retried: info.retry_cause.is_some(),
            breakdown: info.breakdown,
            faults: [-1; 2],
        };
        r.q.copy_from_slice(q);
        r.v.copy_from_slice(v);
        for i in 0..4 {
            r.foot_fz[i] = forces[i][2];
        }
        self.records.push(r);
    }

    /// Largest excess of the last predicted event inside the horizon over its
    /// eq. 16 bound t + T − Δ_last (s); ≤ 0 when the bound held at every sample.
    pub fn max_dwell_violation(&self) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for r in &self.records {
            if !matches!(r.phase, MpcPhase::Jumping { .. }) || !r.dwell_last.is_finite() {
                continue;
            }
            let inside = r.switching_times[..r.n_switching]
                .iter()
                .take_while(|&&te| te < r.t + self.horizon_inside)
                .last();
            if let Some(&te) = inside {
                worst = worst.max(te - (r.t + self.horizon - r.dwell_last));
            }
        }
        worst
    }

    /// Updates that were retried after a solver failure.
    pub fn retried_updates(&self) -> usize {
        self.records.iter().filter(|r| r.retried).count()
    }

    /// Mean share of the update wall time spent outside the Newton iterations
    /// (updates after the first; the request's initial solve is not an update).
    pub fn overhead_share(&self) -> f64 {
        let (mut all, mut it) = (0.0, 0.0);
        for r in self.records.iter().skip(1) {
            all += r.solve_time_s;
            it += r.iteration_time_s;
        }
        if all > 0.0 { 1.0 - it / all } else { f64::NAN }
    }

    /// Update wall-time percentile (0..=1) in seconds.
    pub fn solve_time_percentile(&self, p: f64) -> f64 {
        percentile(self.records.iter().map(|r| r.solve_time_s).collect(), p)
    }

    /// Update thread-CPU-time percentile (0..=1) in seconds.
    pub fn update_cpu_percentile(&self, p: f64) -> f64 {
        percentile(self.records.iter().map(|r| r.update_cpu_s).collect(), p)
    }

    pub fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
        write!(
            f,
            "t,x,y,z,qx,qy,qz,qw,vx,vy,vz,wx,wy,wz,yaw,tilt_deg,phase,iterations,kkt,solve_time_s,n_switch"
        )?;
        for k in 0..MAX_SWITCHES {
            write!(f, ",ts{k}")?;
        }
        writeln!(
            f,
            ",fz_FL,fz_FR,fz_RL,fz_RR,dwell_last,iteration_time_s,retried,update_cpu_s,\
             prepare_s,evaluation_s,riccati_s,step_s,iter0_s,iter1_s,finish_s,n_grids,\
             reinit_grids,popped,minflt,majflt,taken_over"
        )?;
        for r in &self.records {
            write!(f, "{:.4}", r.t)?;
            for x in &r.q[..7] {
                write!(f, ",{x:.6}")?;
            }
            for x in &r.v[..6] {
                write!(f, ",{x:.5}")?;
            }
            write!(
                f,
                ",{:.5},{:.3},{},{},{:.3e},{:.6},{}",
                r.yaw(),
                r.tilt_deg(),
                r.phase_code(),
                r.iterations,
                r.kkt,
                r.solve_time_s,
                r.n_switching
            )?;
            for k in 0..MAX_SWITCHES {
                if k < r.n_switching {
                    write!(f, ",{:.5}", r.switching_times[k])?;
                } else {
                    write!(f, ",")?;
                }
            }
            for x in &r.foot_fz {
                write!(f, ",{x:.2}")?;
            }
            write!(
                f,
                ",{:.4},{:.6},{},{:.6}",
                r.dwell_last, r.iteration_time_s, r.retried as u8, r.update_cpu_s
            )?;
            let b = &r.breakdown;
            writeln!(
                f,
                ",{:.7},{:.7},{:.7},{:.7},{:.7},{:.7},{:.7},{},{},{},{},{},{}",
                b.prepare_s,
                b.evaluation_s,
                b.riccati_s,
                b.step_s,
                b.iteration_s[0],
                b.iteration_s[1],
                b.finish_s,
                b.n_grids,
                b.reinitialized_grids,
                b.popped,
                r.faults[0],
                r.faults[1],
                b.taken_over
            )?;
        }
        f.flush()
    }

    /// base.png, height.png, contacts.png, switching_times.png, solve_time.png in `dir`.
    pub fn plots(&self, dir: &Path) -> Result<(), kairos_plot::PlotError> {
        let r = &self.records;
        let t: Vec<f64> = r.iter().map(|x| x.t).collect();
        let col = |f: &dyn Fn(&Record) -> f64| r.iter().map(f).collect::<Vec<f64>>();
        line_plot(
            dir.join("base.png"),
            "base trajectory",
            "t [s]",
            "position [m] / yaw [rad]",
            &[
                Series::new("x", t.clone(), col(&|x| x.q[0])),
                Series::new("y", t.clone(), col(&|x| x.q[1])),
                Series::new("z", t.clone(), col(&|x| x.q[2])),
                Series::new("yaw", t.clone(), col(&|x| x.yaw())),
            ],
        )?;
        line_plot(
            dir.join("height.png"),
            "base height and tilt",
            "t [s]",
            "z [m], tilt [deg/100]",
            &[
                Series::new("z", t.clone(), col(&|x| x.q[2])),
                Series::new("tilt/100", t.clone(), col(&|x| x.tilt_deg() / 100.0)),
            ],
        )?;
        let names = ["FL", "FR", "RL", "RR"];
        let mut contacts: Vec<Series> = (0..4)
            .map(|i| {
                Series::new(
                    format!("{} in contact (at {})", names[i], 8 - i),
                    t.clone(),
                    col(&|x| {
                        if x.foot_fz[i] > 1.0 {
                            8.0 - i as f64
                        } else {
                            f64::NAN
                        }
                    }),
                )
            })
            .collect();
        contacts.push(Series::new(
            "MPC phase (0 stand, 1 pre-lift, 2 flight, 3 landed stance, 4 landed)",
            t.clone(),
            col(&|x| x.phase_code()),
        ));
        line_plot(
            dir.join("contacts.png"),
            "contact phases",
            "t [s]",
            "foot / phase",
            &contacts,
        )?;
        let mut ts = Vec::new();
        for k in 0..4 {
            let (mut x, mut y) = (Vec::new(), Vec::new());
            for rec in r {
                if k < rec.n_switching {
                    x.push(rec.t);
                    y.push(rec.switching_times[k]);
                }
            }
            if !x.is_empty() {
                ts.push(Series::points(format!("next event {k}"), x, y));
            }
        }
        if !ts.is_empty() {
            line_plot(
                dir.join("switching_times.png"),
                "predicted switching times",
                "t [s]",
                "event time [s]",
                &ts,
            )?;
        }
        line_plot(
            dir.join("solve_time.png"),
            "MPC update time",
            "t [s]",
            "update [ms]",
            &[Series::points(
                "update",
                t.clone(),
                col(&|x| x.solve_time_s * 1e3),
            )],
        )?;
        Ok(())
    }
}

/// Percentile (0..=1) of `v` (nearest rank); NaN when empty.
fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}
