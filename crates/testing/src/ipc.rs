//! iceoryx2 test prefixes that leave nothing behind in /dev/shm or /tmp/iceoryx2.

use std::path::PathBuf;

use kairos_ipc::{CommandMode, IpcSettings, JointCommand, prefix_files};

/// Unique per-process, per-call iceoryx2 prefix; on drop removes every file of the prefix.
/// Declare it before the `Bus`es and child processes of the test so it drops last.
pub struct IpcTestPrefix {
    settings: IpcSettings,
}

impl IpcTestPrefix {
    pub fn new(tag: &str) -> Self {
        Self {
            settings: IpcSettings::unique_for_test(tag),
        }
    }

    pub fn settings(&self) -> &IpcSettings {
        &self.settings
    }

    pub fn iox_prefix(&self) -> &str {
        &self.settings.iox_prefix
    }

    /// Files of this prefix now present.
    pub fn files(&self) -> Vec<PathBuf> {
        prefix_files(&self.settings)
    }

    /// Removes the prefix's files now; returns how many.
    pub fn remove_files(&self) -> usize {
        self.files()
            .into_iter()
            .filter(|f| std::fs::remove_file(f).is_ok())
            .count()
    }
}

impl std::ops::Deref for IpcTestPrefix {
    type Target = IpcSettings;
    fn deref(&self) -> &IpcSettings {
        &self.settings
    }
}

impl Drop for IpcTestPrefix {
    fn drop(&mut self) {
        self.remove_files();
    }
}

/// A position command holding `leg` on every leg with gains `kp`, `kd`.
pub fn hold_command(leg: [f64; 3], kp: f64, kd: f64) -> JointCommand {
    let mut c = JointCommand::default();
    for j in 0..12 {
        c.q_des[j] = leg[j % 3];
        c.kp[j] = kp;
        c.kd[j] = kd;
    }
    c.mode = CommandMode::Position as u8;
    c
}
