//! Tokens (pure, but for the OS's entropy in a fresh one): roles and scopes, the server's own
//! admin token and the named tokens, each a person's (viewer, operator or admin) or one robot's
//! agent's, known by their SHA-256 digests and compared in constant time. Where they are kept
//! is the token book's (`token_book`).

use std::io::Read;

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

/// One named token as the server holds it: the SHA-256 digest of the token (hex), never the
/// token itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NamedToken {
    pub name: String,
    pub scope: Scope,
    pub token_sha256: String,
}

impl NamedToken {
    /// A new random token named `name` for `scope`: the entry to keep and the token, to hand
    /// out once.
    pub fn fresh(name: &str, scope: Scope) -> Result<(Self, String), TokenError> {
        if !valid_name(name) {
            return Err(TokenError::BadName(name.to_string()));
        }
        if name == SERVER_TOKEN_NAME {
            return Err(TokenError::Reserved(name.to_string()));
        }
        let token = generate().map_err(|e| TokenError::Io("/dev/urandom".into(), e))?;
        Ok((Self::of(name, scope, &token), token))
    }

    pub(crate) fn of(name: &str, scope: Scope, token: &str) -> Self {
        Self {
            name: name.to_string(),
            scope,
            token_sha256: sha256_hex(token),
        }
    }
}

/// The SHA-256 digest of `text`, hex.
pub fn sha256_hex(text: &str) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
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

/// The tokens in force: the server's own, and the named ones as last read from the store
/// (kept in step by the server).
#[derive(Debug, Clone, Default)]
pub struct Tokens {
    /// The server's operator token; None where only the named tokens matter.
    operator: Option<String>,
    named: Vec<NamedToken>,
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

/// 1 to 64 letters, digits, '-', '_' or '.'.
pub fn valid_name(name: &str) -> bool {
    (1..=64).contains(&name.len())
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

impl Tokens {
    /// The server's own token and no named ones yet.
    pub fn with_operator(operator: String) -> Self {
        Self {
            operator: Some(operator),
            named: Vec::new(),
        }
    }

    /// The server's operator token ("" when there is none).
    pub fn operator(&self) -> &str {
        self.operator.as_deref().unwrap_or("")
    }

    /// Puts `named` in force; whether anything changed.
    pub fn set_named(&mut self, named: Vec<NamedToken>) -> bool {
        if named == self.named {
            return false;
        }
        self.named = named;
        true
    }

    /// The named tokens (name and scope; the token itself is not shown again).
    pub fn list(&self) -> Vec<(String, Scope)> {
        self.named
            .iter()
            .map(|t| (t.name.clone(), t.scope.clone()))
            .collect()
    }

    /// Who holds `token`, if anyone. Every entry is compared, so the time taken does not
    /// say which one matched.
    pub fn holder(&self, token: &str) -> Option<Holder> {
        let mut found = self
            .operator
            .as_deref()
            .is_some_and(|op| constant_time_eq(token, op))
            .then_some(Holder::Server);
        let digest = sha256_hex(token);
        for t in &self.named {
            if constant_time_eq(&digest, &t.token_sha256) && found.is_none() {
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
    fn tokens_are_known_by_their_digest_and_scope() {
        let (agent, agent_token) = NamedToken::fresh(
            "smr8",
            Scope::Agent {
                robot: "smr8".into(),
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let (alice, alice_token) =
            NamedToken::fresh("alice", Scope::Operator).unwrap_or_else(|e| panic!("{e}"));
        assert_ne!(
            agent.token_sha256, agent_token,
            "the token itself is not kept"
        );
        let mut t = Tokens::with_operator("op".into());
        assert_eq!(t.agent_for(&agent_token), None);
        assert!(t.set_named(vec![agent.clone(), alice]));
        assert!(!t.set_named(t.named.clone()), "nothing changed");
        assert_eq!(
            t.agent_for(&agent_token),
            Some(("smr8".into(), "smr8".into()))
        );
        assert!(t.allows(&alice_token, Role::Operator) && t.allows("op", Role::Admin));
        assert!(!t.allows(&alice_token, Role::Admin));
        // An agent token is no person's, and an operator's no agent's.
        assert_eq!(t.person(&agent_token), None);
        assert_eq!(t.agent_for(&alice_token), None);
        assert!(t.set_named(vec![agent]));
        assert_eq!(t.person(&alice_token), None);
        assert_eq!(t.person_named("alice"), None);
        assert!(matches!(
            NamedToken::fresh("a b", Scope::Operator),
            Err(TokenError::BadName(_))
        ));
        assert!(matches!(
            NamedToken::fresh(SERVER_TOKEN_NAME, Scope::Operator),
            Err(TokenError::Reserved(_))
        ));
    }

    #[test]
    fn sha256_of_a_known_text() {
        assert_eq!(
            sha256_hex("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
