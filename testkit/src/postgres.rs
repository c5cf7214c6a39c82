//! A throwaway PostgreSQL cluster for tests (scripts/dev-postgres.sh).

/// A throwaway PostgreSQL cluster from `scripts/dev-postgres.sh`, stopped (and its directory
/// removed) when dropped.
#[derive(Debug)]
pub struct DevPostgres {
    pub url: String,
}

/// `scripts/dev-postgres.sh` of the workspace, found above this crate.
fn dev_postgres_script() -> std::path::PathBuf {
    let mut dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    loop {
        let script = dir.join("scripts/dev-postgres.sh");
        if script.exists() {
            return script;
        }
        dir = dir
            .parent()
            .unwrap_or_else(|| panic!("scripts/dev-postgres.sh not found above the crate"));
    }
}

impl DevPostgres {
    /// Starts a cluster. None, with a message, only where PostgreSQL is not installed and CI
    /// is unset; in CI a missing PostgreSQL fails the test (`.ci/run` installs it).
    pub fn start(test: &str) -> Option<Self> {
        let out = std::process::Command::new("bash")
            .arg(dev_postgres_script())
            .output()
            .unwrap_or_else(|e| panic!("running dev-postgres.sh: {e}"));
        let stderr = String::from_utf8_lossy(&out.stderr);
        if !out.status.success() {
            let missing = stderr.contains("initdb not found");
            if missing && std::env::var_os("CI").is_none() {
                eprintln!(
                    "SKIPPED {test}: PostgreSQL is not installed (scripts/install-test-deps.sh installs it)"
                );
                return None;
            }
            panic!("dev-postgres.sh failed: {stderr}");
        }
        let url = String::from_utf8_lossy(&out.stdout).trim().to_string();
        assert!(
            url.starts_with("postgres://"),
            "dev-postgres.sh printed {url:?}"
        );
        Some(Self { url })
    }

    /// `restart`, `down` or `up` (scripts/dev-postgres.sh): the cluster restarted, stopped
    /// with its data kept, started again.
    pub fn control(&self, what: &str) {
        let st = std::process::Command::new("bash")
            .arg(dev_postgres_script())
            .args([what, &self.url])
            .status()
            .unwrap_or_else(|e| panic!("dev-postgres.sh {what}: {e}"));
        assert!(st.success(), "dev-postgres.sh {what} failed");
    }
}

impl Drop for DevPostgres {
    fn drop(&mut self) {
        let _ = std::process::Command::new("bash")
            .arg(dev_postgres_script())
            .args(["stop", &self.url])
            .status();
    }
}
