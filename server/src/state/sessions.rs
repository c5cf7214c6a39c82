//! Browsers signed in: their sessions kept in the store by their id's digest, the ones in use
//! remembered here for a while.

use std::collections::HashMap;
use std::sync::Mutex;

use crate::error::ApiError;
use crate::store::Store;
use crate::store::StoreError;

/// A session lasts this long from its login.
pub const SESSION_TTL_S: f64 = 12.0 * 3600.0;

/// A session looked up lately: its token's name, when it ends, and when the store was last
/// asked about it.
#[derive(Debug, Clone)]
struct Cached {
    name: String,
    expires_s: f64,
    checked: std::time::Instant,
}

/// A session known here is asked about in the store again after this long, so a logout on
/// another replica ends it here too.
pub const SESSION_RECHECK: std::time::Duration = std::time::Duration::from_secs(5);

/// Why a session could not be made or ended.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("no entropy for a session id: {0}")]
    Entropy(#[from] std::io::Error),
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> Self {
        match e {
            SessionError::Store(e) => ApiError::from(e),
            e => ApiError::Internal(e.to_string()),
        }
    }
}

/// Sessions one token may have at once by default: a login past it ends that token's oldest.
pub const SESSIONS_PER_TOKEN: usize = 10;

/// The logged-in sessions: kept in the store (by their random id's SHA-256 digest), so a
/// restart logs nobody out and every replica knows them; the ones in use are remembered here
/// for [`SESSION_RECHECK`], and while the store cannot answer.
#[derive(Debug)]
pub struct Sessions {
    cache: Mutex<HashMap<String, Cached>>,
    /// Sessions per token at most ([`SESSIONS_PER_TOKEN`] unless told).
    per_token: usize,
}

impl Default for Sessions {
    fn default() -> Self {
        Self::new(SESSIONS_PER_TOKEN)
    }
}

impl Sessions {
    /// At most `per_token` sessions a token (at least one).
    pub fn new(per_token: usize) -> Self {
        Self {
            cache: Mutex::default(),
            per_token: per_token.max(1),
        }
    }

    fn cache(&self) -> std::sync::MutexGuard<'_, HashMap<String, Cached>> {
        self.cache.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A new session for the token named `name`; its id. That token's oldest sessions past
    /// the newest [`Self::new`]`(per_token)` end.
    pub async fn create(
        &self,
        store: &Store,
        name: &str,
        now_s: f64,
    ) -> Result<String, SessionError> {
        let id = crate::rules::tokens::generate()? + &crate::rules::tokens::generate()?;
        let digest = crate::rules::tokens::sha256_hex(&id);
        let expires_s = now_s + SESSION_TTL_S;
        let evicted = store
            .add_session(
                digest.clone(),
                name.to_string(),
                expires_s,
                now_s,
                self.per_token,
            )
            .await?;
        let mut cache = self.cache();
        cache.retain(|d, s| s.expires_s > now_s && !evicted.contains(d));
        let checked = std::time::Instant::now();
        let name = name.to_string();
        cache.insert(
            digest,
            Cached {
                name,
                expires_s,
                checked,
            },
        );
        Ok(id)
    }

    /// The token name of a live session: as remembered if asked lately, else as the store
    /// says (or, while it cannot answer, as remembered).
    pub async fn lookup(&self, store: &Store, id: &str, now_s: f64) -> Option<String> {
        let digest = crate::rules::tokens::sha256_hex(id);
        let known = self.cache().get(&digest).cloned();
        if let Some(c) = &known
            && c.checked.elapsed() < SESSION_RECHECK
        {
            return (c.expires_s > now_s).then(|| c.name.clone());
        }
        match store.session(digest.clone(), now_s).await {
            Ok(Some((name, expires_s))) => {
                let checked = std::time::Instant::now();
                let c = Cached {
                    name: name.clone(),
                    expires_s,
                    checked,
                };
                self.cache().insert(digest, c);
                Some(name)
            }
            Ok(None) => {
                self.cache().remove(&digest);
                None
            }
            Err(e) => {
                tracing::debug!(error = %e, "session not looked up in the store; as remembered");
                known.filter(|c| c.expires_s > now_s).map(|c| c.name)
            }
        }
    }

    /// Ends a session (here at once; on other replicas within [`SESSION_RECHECK`]).
    pub async fn remove(&self, store: &Store, id: &str) -> Result<(), SessionError> {
        self.revoke(store, &crate::rules::tokens::sha256_hex(id))
            .await
    }

    /// Ends the session whose id has this digest (an admin's revocation), as [`Self::remove`].
    pub async fn revoke(&self, store: &Store, id_sha256: &str) -> Result<(), SessionError> {
        self.cache().remove(id_sha256);
        store.remove_session(id_sha256.to_string()).await?;
        Ok(())
    }
}
