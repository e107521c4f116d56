//! Harness of the whole-stack loopback tests: starts a1-sim (lockstep, ground truth over UDP),
//! a1-bridge (lockstep, real UDP on 127.0.0.1), kairos-estimator and kairosd as separate OS
//! processes with a unique iceoryx2 prefix, and drives them through the `kairos` client binary.
//!
//! The binaries come from the same target directory as the test (`target/<profile>/`), or from
//! `$KAIROS_BIN_DIR`. Build them first:
//! `cargo build -p kairos-a1-sim -p kairos-a1-bridge -p kairos-estimator -p kairos-daemon -p kairos-client`
//! (`scripts/test` does).

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kairos_ipc::IpcSettings;

pub const BINARIES: [&str; 5] = [
    "a1-sim",
    "a1-bridge",
    "kairos-estimator",
    "kairosd",
    "kairos",
];

use kairos_testing::loopback::{SimOptions, SimProcess, spawn_a1_sim};
pub use kairos_testing::loopback::{free_udp_port, repo_root};
use kairos_testing::process::ChildGuard;

/// Where the stack's binaries are.
pub fn bin_dir() -> PathBuf {
    if let Ok(d) = std::env::var("KAIROS_BIN_DIR") {
        return d.into();
    }
    // target/<profile>/deps/<test exe> -> target/<profile>
    let exe = std::env::current_exe().expect("current exe");
    exe.parent()
        .and_then(|p| p.parent())
        .expect("target dir")
        .to_path_buf()
}

/// Path of one binary; panics with the build command when it is missing.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} missing. Build the stack first: cargo build -p kairos-a1-sim -p kairos-a1-bridge \
         -p kairos-estimator -p kairos-daemon -p kairos-client (or set KAIROS_BIN_DIR)",
        p.display()
    );
    p
}

/// One ground-truth sample (a1-sim `TruthSample`: magic "KGT1", pad, seq, then t, q, v, foot
/// forces as little-endian f64).
#[derive(Debug, Clone, Copy)]
pub struct Truth {
    pub t: f64,
    pub q: [f64; 19],
}

const TRUTH_LEN: usize = 16 + 8 * (1 + 19 + 18 + 12);

fn decode_truth(b: &[u8]) -> Option<Truth> {
    if b.len() != TRUTH_LEN || &b[..4] != b"KGT1" {
        return None;
    }
    let f = |i: usize| f64::from_le_bytes(b[16 + 8 * i..24 + 8 * i].try_into().unwrap());
    Some(Truth {
        t: f(0),
        q: std::array::from_fn(|i| f(1 + i)),
    })
}

impl Truth {
    /// Angle between base z and world z (deg).
    pub fn tilt_deg(&self) -> f64 {
        let (x, y) = (self.q[3], self.q[4]);
        (1.0 - 2.0 * (x * x + y * y))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }
}

/// A running stack.
pub struct Stack {
    pub ipc: IpcSettings,
    pub sim: ChildGuard,
    pub bridge: ChildGuard,
    pub estimator: ChildGuard,
    pub daemon: Option<ChildGuard>,
    pub bridge_addr: SocketAddr,
    pub truth: Arc<Mutex<Vec<Truth>>>,
    truth_stop: Arc<AtomicBool>,
    truth_thread: Option<std::thread::JoinHandle<()>>,
    pub dir: PathBuf,
    daemon_args: Vec<String>,
    realtime: bool,
    lockstep_rate: String,
    daemon_config: PathBuf,
    // Last field: released after Drop has stopped the processes.
    _serial: std::sync::MutexGuard<'static, ()>,
}

static N: AtomicU64 = AtomicU64::new(0);

/// One stack at a time per test binary: five processes per stack already fill 2 cores, and
/// several stacks starting together made the lockstep timing checks flaky.
static SERIAL: Mutex<()> = Mutex::new(());

/// Options of a stack.
#[derive(Debug, Clone)]
pub struct StackOptions {
    pub tag: &'static str,
    /// Extra kairosd arguments (e.g. `--controller mpc`).
    pub daemon_args: Vec<String>,
    /// Bridge: wall-time wait (ms) per LowState for the daemon's answer (lockstep).
    pub command_wait_ms: f64,
    /// Real time instead of lockstep: a1-sim on the wall clock, bridge at 500 Hz, kairosd at
    /// 400 Hz with its wall-clock failsafes.
    pub realtime: bool,
    /// kairosd configuration text instead of configs/daemon.toml.
    pub daemon_config: Option<String>,
    /// Real time: the bridge's and the estimator's loop threads SCHED_FIFO (85, 84) on the
    /// last core where permitted, as deployed, and a1-sim's simulation thread above them (86,
    /// the robot must not be starved by the controller it stands in for); otherwise all
    /// SCHED_OTHER.
    pub chain_fifo: bool,
    /// Lockstep: control rate of a1-sim and kairosd (Hz). The jump runs at the MPC's 400 Hz
    /// (a1-sim alternates 3 and 2 physics steps, as the in-process closed loop).
    pub lockstep_rate_hz: f64,
}

impl Default for StackOptions {
    fn default() -> Self {
        Self {
            tag: "loop",
            daemon_args: Vec::new(),
            command_wait_ms: 300.0,
            realtime: false,
            daemon_config: None,
            chain_fifo: false,
            lockstep_rate_hz: 500.0,
        }
    }
}

impl Stack {
    pub fn start(opt: StackOptions) -> Self {
        let serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
        for b in BINARIES {
            bin(b);
        }
        let n = N.fetch_add(1, Ordering::Relaxed);
        let mut ipc = IpcSettings::unique_for_test(opt.tag);
        ipc.iox_prefix = format!("lb{}_{n}_{}_", std::process::id(), opt.tag);
        let dir = std::env::temp_dir().join(format!("kairos-{}", ipc.iox_prefix));
        std::fs::create_dir_all(&dir).unwrap();
        let root = repo_root();

        // Ground truth sidecar.
        let truth_sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        truth_sock
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let truth_addr = truth_sock.local_addr().unwrap();
        let truth = Arc::new(Mutex::new(Vec::new()));
        let truth_stop = Arc::new(AtomicBool::new(false));
        let truth_thread = {
            let (truth, stop) = (truth.clone(), truth_stop.clone());
            std::thread::spawn(move || {
                let mut buf = [0u8; 1024];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok(k) = truth_sock.recv(&mut buf)
                        && let Some(s) = decode_truth(&buf[..k])
                    {
                        truth.lock().unwrap().push(s);
                    }
                }
            })
        };

        let SimProcess {
            child: sim,
            addr: sim_addr,
        } = spawn_a1_sim(
            &bin("a1-sim"),
            &SimOptions {
                mode: if opt.realtime { "realtime" } else { "lockstep" },
                rate_hz: if opt.realtime {
                    500.0
                } else {
                    opt.lockstep_rate_hz
                },
                truth_udp: Some(truth_addr),
                extra: if opt.realtime && opt.chain_fifo {
                    vec![
                        "--rt-core".into(),
                        last_core().to_string(),
                        "--rt-fifo".into(),
                        "86".into(),
                    ]
                } else {
                    Vec::new()
                },
                ..Default::default()
            },
        );

        let bridge_cfg = dir.join("bridge.toml");
        let chain_rt = |priority: i32| {
            if opt.chain_fifo {
                format!("[rt]\ncore = {}\nfifo_priority = {priority}\n", last_core())
            } else {
                String::new()
            }
        };
        // The jump's push-off and landing exceed the SDK's default power budget (500 W);
        // 1000 W is the SDK's largest (factor 10).
        let bridge_text = if opt.realtime {
            format!(
                "mode = \"realtime\"\nrate_hz = 500.0\n[safety]\npower_limit_w = 1000.0\n{}",
                chain_rt(85)
            )
        } else {
            format!(
                "mode = \"lockstep\"\n[lockstep]\ncommand_wait_ms = {}\nmax_command_age_ms = 0.0\n\
                 [safety]\npower_limit_w = 1000.0\n",
                opt.command_wait_ms
            )
        };
        std::fs::write(&bridge_cfg, bridge_text).unwrap();
        let bridge_addr: SocketAddr = format!("127.0.0.1:{}", free_udp_port()).parse().unwrap();
        let bridge = ChildGuard::spawn(
            "a1-bridge",
            Command::new(bin("a1-bridge"))
                .current_dir(&root)
                .arg("--config")
                .arg(&bridge_cfg)
                .args(["--local", &bridge_addr.to_string()])
                .args(["--robot", &sim_addr.to_string()])
                .args(["--iox-prefix", &ipc.iox_prefix])
                .stderr(std::fs::File::create(dir.join("bridge.log")).unwrap()),
        );

        let est_cfg = dir.join("estimator.toml");
        std::fs::write(
            &est_cfg,
            // The simulated sensors are exact and the accelerometer does not saturate: raw joint
            // velocities and every accelerometer reading (the A1's: 50 Hz dq low-pass, 16 g).
            format!(
                "urdf = \"{}\"\n[ipc]\niox_prefix = \"{}\"\n[estimator]\ndt = {}\ndq_lpf_hz = 0.0\n\
                 [estimator.saturation]\naccel_range = 0.0\n{}",
                root.join("configs/a1/a1.urdf").display(),
                ipc.iox_prefix,
                1.0 / if opt.realtime {
                    500.0
                } else {
                    opt.lockstep_rate_hz
                },
                if opt.realtime {
                    chain_rt(84)
                } else {
                    String::new()
                }
            ),
        )
        .unwrap();
        let estimator = ChildGuard::spawn(
            "kairos-estimator",
            Command::new(bin("kairos-estimator"))
                .current_dir(&root)
                .arg("--config")
                .arg(&est_cfg)
                .env("RUST_LOG", "warn")
                .stderr(Stdio::inherit()),
        );

        let daemon_config = match &opt.daemon_config {
            Some(text) => {
                let p = dir.join("daemon.toml");
                std::fs::write(&p, text).unwrap();
                p
            }
            None => root.join("configs/daemon.toml"),
        };
        let mut s = Self {
            ipc,
            sim,
            bridge,
            estimator,
            daemon: None,
            bridge_addr,
            truth,
            truth_stop,
            truth_thread: Some(truth_thread),
            dir,
            daemon_args: opt.daemon_args,
            realtime: opt.realtime,
            lockstep_rate: opt.lockstep_rate_hz.to_string(),
            daemon_config,
            _serial: serial,
        };
        s.start_daemon();
        s
    }

    /// Starts (or restarts) kairosd and waits until it answers `status`.
    pub fn start_daemon(&mut self) {
        let root = repo_root();
        let child = ChildGuard::spawn(
            "kairosd",
            Command::new(bin("kairosd"))
                .current_dir(&root)
                .arg("--config")
                .arg(&self.daemon_config)
                .args(if self.realtime {
                    ["--mode", "realtime", "--rate", "400"]
                } else {
                    ["--mode", "lockstep", "--rate", &self.lockstep_rate]
                })
                .args(["--iox-prefix", &self.ipc.iox_prefix])
                .args(&self.daemon_args)
                .stderr(Stdio::inherit()),
        );
        self.daemon = Some(child);
        let t0 = Instant::now();
        loop {
            if self.client(&["status"]).status.success() {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "kairosd did not answer status within 30 s"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// SIGKILLs kairosd (no cleanup, no goodbye).
    pub fn kill_daemon(&mut self) {
        let mut d = self.daemon.take().expect("daemon running");
        d.kill();
    }

    /// Runs the client with this stack's prefix.
    pub fn client(&self, args: &[&str]) -> Output {
        Command::new(bin("kairos"))
            .args(["--iox-prefix", &self.ipc.iox_prefix])
            .args(args)
            .output()
            .expect("run kairos")
    }

    /// Runs the client and asserts success; returns stdout.
    pub fn client_ok(&self, args: &[&str]) -> String {
        let o = self.client(args);
        assert!(
            o.status.success(),
            "kairos {args:?}: {}\nstdout: {}\nstderr: {}",
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    /// Newest ground-truth sample.
    pub fn truth_now(&self) -> Option<Truth> {
        self.truth.lock().unwrap().last().copied()
    }

    /// Waits (wall time up to `timeout`) until simulated time reaches `t`.
    pub fn wait_sim_time(&self, t: f64, timeout: Duration) -> Truth {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.truth_now()
                && s.t >= t
            {
                return s;
            }
            assert!(
                t0.elapsed() < timeout,
                "simulated time did not reach {t} s within {timeout:?} (now {:?})",
                self.truth_now().map(|s| s.t)
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Truth samples with `t0 <= t < t1`.
    pub fn truth_between(&self, t0: f64, t1: f64) -> Vec<Truth> {
        self.truth
            .lock()
            .unwrap()
            .iter()
            .filter(|s| s.t >= t0 && s.t < t1)
            .copied()
            .collect()
    }

    /// Stops everything (SIGTERM, then SIGKILL), cleans up iceoryx2 files of the prefix.
    /// Returns the bridge's stderr (its final counters).
    pub fn stop(mut self) -> String {
        fn term(c: &mut ChildGuard) {
            c.sigterm();
            if c.wait_timeout(Duration::from_secs(5)).is_none() {
                c.kill();
            }
        }
        if let Some(mut d) = self.daemon.take() {
            term(&mut d);
        }
        term(&mut self.estimator);
        term(&mut self.bridge);
        term(&mut self.sim);
        let err = std::fs::read_to_string(self.dir.join("bridge.log")).unwrap_or_default();
        self.truth_stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.truth_thread.take() {
            let _ = t.join();
        }
        let _ = kairos_ipc::cleanup_dead_nodes(&self.ipc);
        kairos_ipc::remove_prefix_leftovers(&self.ipc);
        let _ = std::fs::remove_dir_all(&self.dir);
        err
    }
}

impl Drop for Stack {
    // A failed assertion must not leave the processes running.
    fn drop(&mut self) {
        // ChildGuard kills on drop; the daemon first, as `stop` does.
        self.daemon.take();
        self.truth_stop.store(true, Ordering::Relaxed);
    }
}

/// The highest online core (the real-time studies keep core 0 for kairosd).
pub fn last_core() -> usize {
    // SAFETY: sysconf query.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    (n.max(1) - 1) as usize
}

/// Height statistics of truth samples: (min, max, mean).
pub fn height_stats(s: &[Truth]) -> (f64, f64, f64) {
    let h: Vec<f64> = s.iter().map(|x| x.q[2]).collect();
    let min = h.iter().copied().fold(f64::INFINITY, f64::min);
    let max = h.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (min, max, h.iter().sum::<f64>() / h.len().max(1) as f64)
}

/// What a watcher saw of one low_state sample.
#[derive(Debug, Clone, Copy)]
pub struct LowSeen {
    pub stamp_ns: u64,
    pub tau: [f64; 12],
    pub dq: [f64; 12],
    pub drops: u64,
    pub crc_errors: u64,
}

impl LowSeen {
    /// The torques are the bridge's damping law τ = −kd·dq (Kp = 0, τ_ff = 0) on every joint.
    pub fn looks_damped(&self, kd: f64) -> bool {
        (0..12).all(|j| (self.tau[j] + kd * self.dq[j]).abs() <= 0.3 + 0.3 * self.tau[j].abs())
    }
}

/// A thread with its own iceoryx2 node that records low_state samples and the newest
/// joint_command stamp (ports are `!Send`, so they live on the thread).
pub struct Watcher {
    pub low: Arc<Mutex<Vec<LowSeen>>>,
    pub last_cmd_stamp_ns: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Watcher {
    pub fn start(ipc: &IpcSettings) -> Self {
        let low = Arc::new(Mutex::new(Vec::new()));
        let last = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (l, c, s, mut ipc) = (low.clone(), last.clone(), stop.clone(), ipc.clone());
        ipc.handle_signals = false;
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let bus = kairos_ipc::Bus::new("loopback-watcher", &ipc).unwrap();
            let mut states = bus.subscriber::<kairos_ipc::LowState>().unwrap();
            let mut cmds = bus.subscriber::<kairos_ipc::JointCommand>().unwrap();
            tx.send(()).unwrap();
            while !s.load(Ordering::Relaxed) {
                if let Some(m) = cmds.receive_newest().unwrap() {
                    c.store(m.header.stamp_ns, Ordering::Relaxed);
                }
                let mut any = false;
                while let Some(m) = states.receive().unwrap() {
                    l.lock().unwrap().push(LowSeen {
                        stamp_ns: m.header.stamp_ns,
                        tau: m.tau_est,
                        dq: m.dq,
                        drops: m.drops,
                        crc_errors: m.crc_errors,
                    });
                    any = true;
                }
                if !any {
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
        });
        rx.recv_timeout(Duration::from_secs(10))
            .expect("watcher up");
        Self {
            low,
            last_cmd_stamp_ns: last,
            stop,
            thread: Some(thread),
        }
    }

    pub fn newest(&self) -> Option<LowSeen> {
        self.low.lock().unwrap().last().copied()
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
