//! Spawning `a1-sim` and `a1-bridge` on 127.0.0.1 as the loopback tests do. Binary paths come
//! from the caller (`env!("CARGO_BIN_EXE_..")` exists only in the binary's own package).

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::process::{ChildGuard, TempFile};

/// The stand pose per leg (hip, thigh, calf) the loopback tests hold.
pub const STAND_LEG: [f64; 3] = [0.0, 0.67, -1.3];
/// A1 weight (N): total mass of configs/a1/a1.urdf times g.
pub const A1_WEIGHT: f64 = 13.741 * 9.81;

/// The repository root (a1-sim and the bridge resolve `configs/..` from there).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `A1_SIM_BIN`, else `a1-sim` in the same folder as `beside` (another binary of this target dir).
pub fn a1_sim_bin(beside: &Path) -> PathBuf {
    match std::env::var_os("A1_SIM_BIN") {
        Some(p) => p.into(),
        None => beside.with_file_name("a1-sim"),
    }
}

/// A free UDP port on 127.0.0.1 (bound and released; racy only against other processes).
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("bind 127.0.0.1:0")
        .port()
}

/// How to start a1-sim.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// "lockstep" or "realtime".
    pub mode: &'static str,
    pub rate_hz: f64,
    /// Simulated seconds; `None` runs until SIGTERM.
    pub duration_s: Option<f64>,
    pub truth_udp: Option<SocketAddr>,
    /// Further arguments, appended.
    pub extra: Vec<String>,
    /// Pipe stderr (take it with `ChildGuard::take_stderr`) instead of inheriting it.
    pub capture_stderr: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            mode: "lockstep",
            rate_hz: 500.0,
            duration_s: None,
            truth_udp: None,
            extra: Vec::new(),
            capture_stderr: false,
        }
    }
}

/// A running a1-sim and the robot address it bound.
pub struct SimProcess {
    pub child: ChildGuard,
    pub addr: SocketAddr,
}

/// Starts a1-sim on 127.0.0.1 (free port) from the repo root and reads its address.
pub fn spawn_a1_sim(bin: &Path, opt: &SimOptions) -> SimProcess {
    assert!(
        bin.exists(),
        "{} missing: cargo build -p kairos-a1-sim (or set A1_SIM_BIN)",
        bin.display()
    );
    let mut cmd = Command::new(bin);
    cmd.current_dir(repo_root())
        .args(["--bind", "127.0.0.1:0", "--mode", opt.mode])
        .args(["--rate", &opt.rate_hz.to_string()]);
    if let Some(d) = opt.duration_s {
        cmd.args(["--duration", &d.to_string()]);
    }
    if let Some(t) = opt.truth_udp {
        cmd.args(["--truth-udp", &t.to_string()]);
    }
    cmd.args(&opt.extra)
        .stdout(Stdio::piped())
        .stderr(if opt.capture_stderr {
            Stdio::piped()
        } else {
            Stdio::inherit()
        });
    let mut child = ChildGuard::spawn("a1-sim", &mut cmd);
    let addr = child.banner_addr();
    SimProcess { child, addr }
}

/// How to start a1-bridge.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    pub robot: SocketAddr,
    /// Local UDP endpoint; port 0 picks a free one.
    pub local: SocketAddr,
    pub iox_prefix: String,
    /// Bridge config TOML written to a temp file and passed as `--config`; `None`: the default.
    pub config_toml: Option<String>,
    /// `--mode` override.
    pub mode: Option<&'static str>,
    pub extra: Vec<String>,
    /// Discard the bridge's stdout (its stderr is inherited).
    pub quiet: bool,
}

impl BridgeOptions {
    pub fn new(robot: SocketAddr, iox_prefix: &str) -> Self {
        Self {
            robot,
            local: "127.0.0.1:0".parse().unwrap(),
            iox_prefix: iox_prefix.into(),
            config_toml: None,
            mode: None,
            extra: Vec::new(),
            quiet: true,
        }
    }

    /// Lockstep config answering each state with the command computed from it.
    pub fn lockstep(mut self, command_wait_ms: f64) -> Self {
        self.config_toml = Some(lockstep_bridge_toml(command_wait_ms));
        self
    }
}

/// The bridge config of the lockstep loopback tests.
pub fn lockstep_bridge_toml(command_wait_ms: f64) -> String {
    format!(
        "mode = \"lockstep\"\n[lockstep]\ncommand_wait_ms = {command_wait_ms:?}\nmax_command_age_ms = 0.0\n"
    )
}

/// A running bridge; its temp config is removed with it.
pub struct BridgeProcess {
    pub child: ChildGuard,
    _config: Option<TempFile>,
}

/// Starts a1-bridge from the repo root.
pub fn spawn_bridge(bin: &Path, opt: &BridgeOptions) -> BridgeProcess {
    let config = opt
        .config_toml
        .as_deref()
        .map(|t| TempFile::new("bridge", "toml", t));
    let mut cmd = Command::new(bin);
    cmd.current_dir(repo_root());
    if let Some(c) = &config {
        cmd.arg("--config").arg(c.path());
    }
    if let Some(m) = opt.mode {
        cmd.args(["--mode", m]);
    }
    cmd.args(["--local", &opt.local.to_string()])
        .args(["--robot", &opt.robot.to_string()])
        .args(["--iox-prefix", &opt.iox_prefix])
        .args(&opt.extra)
        .stdout(if opt.quiet {
            Stdio::null()
        } else {
            Stdio::inherit()
        })
        .stderr(Stdio::inherit());
    BridgeProcess {
        child: ChildGuard::spawn("a1-bridge", &mut cmd),
        _config: config,
    }
}
