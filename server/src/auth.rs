//! Tokens: one operator token (env `CONVOY_TOKEN`, or generated on first start and stored),
//! and one token per robot's agent, all in the data directory; compared in constant time.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Where the tokens live and what they are.
#[derive(Debug, Clone)]
pub struct Tokens {
    pub operator: String,
    pub agents: BTreeMap<String, String>,
    agents_file: PathBuf,
}

/// A fresh random token (128 bits, hex).
pub fn generate() -> std::io::Result<String> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Equal in time independent of where the strings differ (`subtle`; only the length, which
/// is no secret, may end the comparison early).
pub fn constant_time_eq(a: &str, b: &str) -> bool {
    use subtle::ConstantTimeEq;
    a.as_bytes().ct_eq(b.as_bytes()).into()
}

impl Tokens {
    /// Loads the tokens from `dir`; returns whether the operator token was generated just now
    /// (so the caller prints it, once).
    pub fn load(dir: &Path, from_env: Option<String>) -> std::io::Result<(Self, bool)> {
        let op_file = dir.join("operator.token");
        let (operator, generated) = match from_env.filter(|t| !t.trim().is_empty()) {
            Some(t) => (t.trim().to_string(), false),
            None => match std::fs::read_to_string(&op_file) {
                Ok(t) if !t.trim().is_empty() => (t.trim().to_string(), false),
                _ => {
                    let t = generate()?;
                    write_private(&op_file, &t)?;
                    (t, true)
                }
            },
        };
        let agents_file = dir.join("agent-tokens.json");
        let agents = match std::fs::read_to_string(&agents_file) {
            Ok(text) => serde_json::from_str(&text)
                .map_err(|e| std::io::Error::other(format!("{}: {e}", agents_file.display())))?,
            Err(_) => BTreeMap::new(),
        };
        Ok((
            Self {
                operator,
                agents,
                agents_file,
            },
            generated,
        ))
    }

    /// Adds (or replaces) a robot's agent token and saves the file.
    pub fn add_agent(&mut self, robot: &str) -> std::io::Result<String> {
        let t = generate()?;
        self.agents.insert(robot.to_string(), t.clone());
        let text = serde_json::to_string_pretty(&self.agents).map_err(std::io::Error::other)?;
        write_private(&self.agents_file, &text)?;
        Ok(t)
    }

    pub fn is_operator(&self, token: &str) -> bool {
        constant_time_eq(token, &self.operator)
    }

    /// The robot a token belongs to.
    pub fn agent_for(&self, token: &str) -> Option<String> {
        // Every entry is compared, so timing does not say which robot matched.
        let mut found = None;
        for (robot, t) in &self.agents {
            if constant_time_eq(token, t) {
                found = Some(robot.clone());
            }
        }
        found
    }
}

fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    std::io::Write::write_all(&mut f, format!("{text}\n").as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_time_compare() {
        assert!(constant_time_eq("abc", "abc"));
        assert!(!constant_time_eq("abc", "abd"));
        assert!(!constant_time_eq("abc", "abcd"));
        assert!(!constant_time_eq("", "a"));
    }
}
