//! Child processes killed and reaped when dropped, and a process's memory as /proc tells it.

/// A child process, killed and reaped when dropped, so none outlives what started it.
#[derive(Debug)]
pub struct Killed(pub std::process::Child);

impl Killed {
    /// The process has ended.
    pub fn exited(&mut self) -> bool {
        !matches!(self.0.try_wait(), Ok(None))
    }

    pub fn id(&self) -> u32 {
        self.0.id()
    }
}

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A `kB` line of /proc/PID/status (`VmRSS:`, `VmHWM:`), in kB (Linux; None elsewhere).
pub fn status_kb(pid: u32, key: &str) -> Option<f64> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix(key))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}
