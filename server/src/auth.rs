//! Tokens: the server's own admin token (env `CONVOY_TOKEN`, or generated on first start and
//! stored in `operator.token`), and named tokens in `tokens.json`, each a person's (viewer,
//! operator or admin) or one robot's agent's. The file is re-read when it changes, so
//! `convoy server token add` and `revoke` take effect on a running server. Compared in
//! constant time.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// What a person may do; each role may do everything the ones before it may.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, ToSchema,
)]
#[serde(rename_all = "snake_case")]
#[schema(as = AccessRole)]
pub enum Role {
    /// Sees everything and may press E-STOP: anyone who sees the convoy may stop it.
    Viewer,
    /// Also starts and stops runs, pushes parameters, clears an e-stop, acknowledges alarms.
    Operator,
    /// Also adds and revokes tokens.
    Admin,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Viewer, Role::Operator, Role::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.as_str() == name)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a token lets its holder do.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "role", rename_all = "snake_case")]
pub enum Scope {
    Viewer,
    Operator,
    Admin,
    /// One robot's agent: its own uplink, nothing else.
    Agent {
        robot: String,
    },
}

impl Scope {
    /// A person's scope as a role (None for an agent's).
    pub fn role(&self) -> Option<Role> {
        match self {
            Scope::Viewer => Some(Role::Viewer),
            Scope::Operator => Some(Role::Operator),
            Scope::Admin => Some(Role::Admin),
            Scope::Agent { .. } => None,
        }
    }

    pub fn of_role(role: Role) -> Self {
        match role {
            Role::Viewer => Scope::Viewer,
            Role::Operator => Scope::Operator,
            Role::Admin => Scope::Admin,
        }
    }
}

/// A person whose token was checked: who they are (the token's name, for the audit trail)
/// and what they may do.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Principal {
    pub name: String,
    pub role: Role,
}

/// The name the server's own token (`operator.token` or `CONVOY_TOKEN`) goes by in the audit
/// trail; it is an admin's.
pub const SERVER_TOKEN_NAME: &str = "server-token";

/// One named token.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NamedToken {
    pub name: String,
    #[serde(flatten)]
    pub scope: Scope,
    pub token: String,
}

/// Who a token belongs to, once checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Holder {
    /// The server's own token (env or `operator.token`).
    Server,
    Named {
        name: String,
        scope: Scope,
    },
}

/// What identifies a version of the tokens file, to see that it changed.
type Stamp = Option<(SystemTime, u64, u64)>;

fn stamp(path: &Path) -> Stamp {
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(path).ok()?;
    Some((m.modified().ok()?, m.len(), m.ino()))
}

/// Where the tokens live and what they are.
#[derive(Debug, Clone)]
pub struct Tokens {
    /// The server's operator token; None when only the named tokens were loaded (by the
    /// `convoy server token` commands, which never make one).
    operator: Option<String>,
    named: Vec<NamedToken>,
    file: PathBuf,
    stamp: Stamp,
}

#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("{0}: {1}")]
    Io(String, std::io::Error),
    #[error("{0}: {1}")]
    Parse(String, serde_json::Error),
    #[error("no token named {0}")]
    Unknown(String),
    #[error("a token name is 1 to 64 letters, digits, '-', '_' or '.', not {0:?}")]
    BadName(String),
    #[error("{0:?} is the server's own token's name")]
    Reserved(String),
}

/// A fresh random token (128 bits from the OS, hex).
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

fn read_named(file: &Path) -> Result<Vec<NamedToken>, TokenError> {
    match std::fs::read_to_string(file) {
        Ok(text) => serde_json::from_str(&text)
            .map_err(|e| TokenError::Parse(file.display().to_string(), e)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(TokenError::Io(file.display().to_string(), e)),
    }
}

/// 1 to 64 letters, digits, '-', '_' or '.'.
pub fn valid_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

impl Tokens {
    /// Loads the tokens from `dir`; returns whether the operator token was generated just now
    /// (so the caller prints it, once).
    pub fn load(dir: &Path, from_env: Option<String>) -> Result<(Self, bool), TokenError> {
        let io = |p: &Path| {
            let p = p.display().to_string();
            move |e| TokenError::Io(p, e)
        };
        let op_file = dir.join("operator.token");
        let (operator, generated) = match from_env.filter(|t| !t.trim().is_empty()) {
            Some(t) => (t.trim().to_string(), false),
            None => match std::fs::read_to_string(&op_file) {
                Ok(t) if !t.trim().is_empty() => (t.trim().to_string(), false),
                _ => {
                    let t = generate().map_err(io(&op_file))?;
                    write_private(&op_file, &t).map_err(io(&op_file))?;
                    (t, true)
                }
            },
        };
        let mut tokens = Self::named_only(dir)?;
        tokens.operator = Some(operator);
        Ok((tokens, generated))
    }

    /// The named tokens of `dir` alone, for adding, revoking and listing them: the operator
    /// token is neither read nor made.
    pub fn named_only(dir: &Path) -> Result<Self, TokenError> {
        let file = dir.join("tokens.json");
        let mut tokens = Self {
            operator: None,
            named: read_named(&file)?,
            stamp: stamp(&file),
            file,
        };
        tokens.import_legacy(&dir.join("agent-tokens.json"))?;
        Ok(tokens)
    }

    /// The server's operator token ("" when not loaded).
    pub fn operator(&self) -> &str {
        self.operator.as_deref().unwrap_or("")
    }

    /// Agent tokens of an older convoy (`agent-tokens.json`, robot to token) become named
    /// agent tokens, once; the old file is removed.
    fn import_legacy(&mut self, legacy: &Path) -> Result<(), TokenError> {
        let Ok(text) = std::fs::read_to_string(legacy) else {
            return Ok(());
        };
        let old: std::collections::BTreeMap<String, String> = serde_json::from_str(&text)
            .map_err(|e| TokenError::Parse(legacy.display().to_string(), e))?;
        for (robot, token) in old {
            if !self.named.iter().any(|t| t.name == robot) {
                self.named.push(NamedToken {
                    name: robot.clone(),
                    scope: Scope::Agent { robot },
                    token,
                });
            }
        }
        self.save()?;
        std::fs::remove_file(legacy)
            .map_err(|e| TokenError::Io(legacy.display().to_string(), e))?;
        tracing::info!(file = %self.file.display(), "agent tokens moved to the named tokens file");
        Ok(())
    }

    /// Whether the tokens file changed since it was read (one `stat`).
    pub fn changed(&self) -> bool {
        stamp(&self.file) != self.stamp
    }

    /// Re-reads the tokens file if it changed since it was read; true if it did. A file that
    /// does not parse (mid-edit by hand) leaves the tokens as they were, and says so.
    pub fn refresh(&mut self) -> bool {
        let now = stamp(&self.file);
        if now == self.stamp {
            return false;
        }
        match read_named(&self.file) {
            Ok(named) => {
                self.named = named;
                self.stamp = now;
                tracing::info!(file = %self.file.display(), tokens = self.named.len(), "tokens reloaded");
                true
            }
            Err(e) => {
                tracing::error!(error = %e, "tokens file unreadable; the tokens in force stay");
                self.stamp = now;
                false
            }
        }
    }

    /// Adds (or replaces) a named token and saves the file; returns the token.
    pub fn add(&mut self, name: &str, scope: Scope) -> Result<String, TokenError> {
        if !valid_name(name) {
            return Err(TokenError::BadName(name.to_string()));
        }
        if name == SERVER_TOKEN_NAME {
            return Err(TokenError::Reserved(name.to_string()));
        }
        let token = generate().map_err(|e| TokenError::Io("/dev/urandom".into(), e))?;
        self.named.retain(|t| t.name != name);
        self.named.push(NamedToken {
            name: name.to_string(),
            scope,
            token: token.clone(),
        });
        self.save()?;
        Ok(token)
    }

    /// An agent token for `robot`, named after it.
    pub fn add_agent(&mut self, robot: &str) -> Result<String, TokenError> {
        self.add(
            robot,
            Scope::Agent {
                robot: robot.to_string(),
            },
        )
    }

    /// Removes a named token and saves the file.
    pub fn revoke(&mut self, name: &str) -> Result<(), TokenError> {
        let before = self.named.len();
        self.named.retain(|t| t.name != name);
        if self.named.len() == before {
            return Err(TokenError::Unknown(name.to_string()));
        }
        self.save()
    }

    /// The named tokens (name and scope; the token itself is not shown again).
    pub fn list(&self) -> Vec<(String, Scope)> {
        self.named
            .iter()
            .map(|t| (t.name.clone(), t.scope.clone()))
            .collect()
    }

    /// Written whole to a new file and renamed over the old one, so a server reading it never
    /// sees half a file.
    fn save(&mut self) -> Result<(), TokenError> {
        let io = |e| TokenError::Io(self.file.display().to_string(), e);
        let text = serde_json::to_string_pretty(&self.named)
            .map_err(|e| TokenError::Parse(self.file.display().to_string(), e))?;
        write_private_atomic(&self.file, &text).map_err(io)?;
        self.stamp = stamp(&self.file);
        Ok(())
    }

    /// Who holds `token`, if anyone. Every entry is compared, so the time taken does not
    /// say which one matched.
    pub fn holder(&self, token: &str) -> Option<Holder> {
        let mut found = self
            .operator
            .as_deref()
            .is_some_and(|op| constant_time_eq(token, op))
            .then_some(Holder::Server);
        for t in &self.named {
            if constant_time_eq(token, &t.token) && found.is_none() {
                found = Some(Holder::Named {
                    name: t.name.clone(),
                    scope: t.scope.clone(),
                });
            }
        }
        found
    }

    /// The person holding `token` (None for an agent's token or no token).
    pub fn person(&self, token: &str) -> Option<Principal> {
        match self.holder(token)? {
            Holder::Server => Some(Principal {
                name: SERVER_TOKEN_NAME.into(),
                role: Role::Admin,
            }),
            Holder::Named { name, scope } => scope.role().map(|role| Principal { name, role }),
        }
    }

    /// The person a named token (or the server's own) belongs to now: a session checks this on
    /// every request, so a revoked token or a changed role takes effect at once.
    pub fn person_named(&self, name: &str) -> Option<Principal> {
        if name == SERVER_TOKEN_NAME {
            return self.operator.as_ref().map(|_| Principal {
                name: name.into(),
                role: Role::Admin,
            });
        }
        let t = self.named.iter().find(|t| t.name == name)?;
        t.scope.role().map(|role| Principal {
            name: name.into(),
            role,
        })
    }

    /// Whether `token` is a person's with at least `role`.
    pub fn allows(&self, token: &str, role: Role) -> bool {
        self.person(token).is_some_and(|p| p.role >= role)
    }

    /// The robot an agent token belongs to, and the token's name.
    pub fn agent_for(&self, token: &str) -> Option<(String, String)> {
        match self.holder(token)? {
            Holder::Named {
                name,
                scope: Scope::Agent { robot },
            } => Some((robot, name)),
            _ => None,
        }
    }

    /// Whether the agent token named `name` still exists for `robot`.
    pub fn agent_token_valid(&self, name: &str, robot: &str) -> bool {
        self.named.iter().any(|t| {
            t.name == name
                && t.scope
                    == Scope::Agent {
                        robot: robot.into(),
                    }
        })
    }
}

/// Written whole (mode 0600) to a new file and renamed over `path`.
pub fn write_private_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".new");
    let tmp = PathBuf::from(tmp);
    write_private(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    std::io::Write::write_all(&mut f, format!("{text}\n").as_bytes())?;
    f.sync_all()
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

    #[test]
    fn another_process_adding_and_revoking_is_seen_on_refresh() {
        let dir = std::env::temp_dir().join(format!("convoy-tokens-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let (mut server, _) =
            Tokens::load(&dir, Some("op".into())).unwrap_or_else(|e| panic!("{e}"));
        let (mut cli, _) = Tokens::load(&dir, Some("op".into())).unwrap_or_else(|e| panic!("{e}"));
        let agent = cli.add_agent("smr8").unwrap_or_else(|e| panic!("{e}"));
        let alice = cli
            .add("alice", Scope::Operator)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(server.agent_for(&agent), None);
        assert!(server.refresh());
        assert_eq!(
            server.agent_for(&agent),
            Some(("smr8".into(), "smr8".into()))
        );
        assert!(server.allows(&alice, Role::Operator) && server.allows("op", Role::Admin));
        assert!(!server.allows(&alice, Role::Admin));
        // An agent token is no person's, and an operator's no agent's.
        assert_eq!(server.person(&agent), None);
        assert_eq!(server.agent_for(&alice), None);
        cli.revoke("alice").unwrap_or_else(|e| panic!("{e}"));
        assert!(server.refresh());
        assert_eq!(server.person(&alice), None);
        assert_eq!(server.person_named("alice"), None);
        assert!(!server.refresh(), "nothing changed since");
        assert!(matches!(cli.revoke("alice"), Err(TokenError::Unknown(_))));
        assert!(matches!(
            cli.add("a b", Scope::Operator),
            Err(TokenError::BadName(_))
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
