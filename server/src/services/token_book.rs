//! Named tokens kept in the store: read into the server's [`crate::rules::tokens::Tokens`], added and revoked (by the API, or by `convoy server token` from another process: a running server sees it within [`crate::services::token_book::TOKEN_WATCH`]), the server's own token in `operator.token` (env `CONVOY_TOKEN`, or generated on first start), and the token files of an older convoy moved in.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use convoy_proto::clock::unix_now_s;

use crate::rules::tokens::{NamedToken, Scope, TokenError, Tokens};
use crate::state::AppState;
use crate::store::{Store, StoreError, TokenRow};

/// Why a token could not be added, revoked or read.
#[derive(Debug, thiserror::Error)]
pub enum BookError {
    #[error(transparent)]
    Token(#[from] TokenError),
    #[error("tokens: {0}")]
    Store(#[from] StoreError),
}

/// A token as the store keeps it (the scope as JSON).
pub fn row_of(t: &NamedToken) -> TokenRow {
    TokenRow {
        name: t.name.clone(),
        scope: serde_json::to_string(&t.scope).unwrap_or_default(),
        token_sha256: t.token_sha256.clone(),
    }
}

/// A token from the store; a scope this convoy cannot read is an error naming the token.
pub fn named_of(row: &TokenRow) -> Result<NamedToken, TokenError> {
    let scope = serde_json::from_str(&row.scope)
        .map_err(|e| TokenError::Parse(format!("token {}", row.name), e))?;
    Ok(NamedToken {
        name: row.name.clone(),
        scope,
        token_sha256: row.token_sha256.clone(),
    })
}

/// The named tokens in the store.
pub async fn load(store: &Store) -> Result<Vec<NamedToken>, BookError> {
    let rows = store.tokens().await?;
    Ok(rows.iter().map(named_of).collect::<Result<_, _>>()?)
}

/// Adds (or replaces) the token named `name`; the token, to hand out once (only its digest
/// is kept).
pub async fn add(store: &Store, name: &str, scope: Scope) -> Result<String, BookError> {
    let (entry, token) = NamedToken::fresh(name, scope)?;
    store.put_token(row_of(&entry), unix_now_s()).await?;
    Ok(token)
}

/// Removes the token named `name`.
pub async fn revoke(store: &Store, name: &str) -> Result<(), BookError> {
    if store.remove_token(name.to_string()).await? {
        Ok(())
    } else {
        Err(TokenError::Unknown(name.to_string()).into())
    }
}

/// Moves the token files an older convoy kept in `dir` (`tokens.json`, `agent-tokens.json`)
/// into the store, where a token of the same name already there wins; each file is renamed
/// `*.imported` once its tokens are stored. How many tokens were moved.
pub async fn import_files(store: &Store, dir: &Path) -> Result<usize, BookError> {
    let (named, files) = tokens_in_files(dir)?;
    if files.is_empty() {
        return Ok(0);
    }
    let have: HashSet<String> = store.tokens().await?.into_iter().map(|t| t.name).collect();
    let mut moved = 0;
    for t in named.into_iter().filter(|t| !have.contains(&t.name)) {
        store.put_token(row_of(&t), unix_now_s()).await?;
        moved += 1;
    }
    for f in files {
        let mut to = f.clone().into_os_string();
        to.push(".imported");
        std::fs::rename(&f, &to).map_err(|e| TokenError::Io(f.display().to_string(), e))?;
        tracing::info!(file = %f.display(), moved, "tokens moved from the file into the store");
    }
    Ok(moved)
}

/// A named token as an older convoy kept it in `tokens.json`: the token itself.
#[derive(Debug, Deserialize)]
struct FileToken {
    name: String,
    #[serde(flatten)]
    scope: Scope,
    token: String,
}

/// The named tokens an older convoy kept in files of `dir` (`tokens.json`, and before it
/// `agent-tokens.json`, robot to token), as digests, with the files they came from.
pub fn tokens_in_files(dir: &Path) -> Result<(Vec<NamedToken>, Vec<PathBuf>), TokenError> {
    let read = |p: &Path| match std::fs::read_to_string(p) {
        Ok(text) => Ok(Some(text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(TokenError::Io(p.display().to_string(), e)),
    };
    let parse = |p: &Path| {
        let p = p.display().to_string();
        move |e| TokenError::Parse(p, e)
    };
    let (mut named, mut files) = (Vec::<NamedToken>::new(), Vec::new());
    let file = dir.join("tokens.json");
    if let Some(text) = read(&file)? {
        let old: Vec<FileToken> = serde_json::from_str(&text).map_err(parse(&file))?;
        named.extend(
            old.into_iter()
                .map(|t| NamedToken::of(&t.name, t.scope, &t.token)),
        );
        files.push(file);
    }
    let legacy = dir.join("agent-tokens.json");
    if let Some(text) = read(&legacy)? {
        let old: std::collections::BTreeMap<String, String> =
            serde_json::from_str(&text).map_err(parse(&legacy))?;
        for (robot, token) in old {
            if !named.iter().any(|t| t.name == robot) {
                let scope = Scope::Agent {
                    robot: robot.clone(),
                };
                named.push(NamedToken::of(&robot, scope, &token));
            }
        }
        files.push(legacy);
    }
    Ok((named, files))
}

/// Token misses read the store at most this often.
pub const TOKEN_MISS_RELOAD: std::time::Duration = std::time::Duration::from_millis(100);

/// How often the named tokens are read from the store again: the longest a token added or
/// revoked elsewhere (another replica, `convoy server token`) takes to be in force here.
pub const TOKEN_WATCH: std::time::Duration = std::time::Duration::from_millis(500);

impl AppState {
    /// `look` in the tokens in force; finding nothing, once more after they are next read
    /// from the store, so a token just added by another process (or replica) works on its
    /// first request. Misses share reads, at most one per [`TOKEN_MISS_RELOAD`], so a stream
    /// of wrong tokens costs the store little.
    pub async fn look_up_token<T>(&self, look: impl Fn(&Tokens) -> Option<T>) -> Option<T> {
        if let Some(found) = look(&self.tokens()) {
            return Some(found);
        }
        let missed = std::time::Instant::now();
        let _turn = self.token_miss_turn.lock().await;
        let read_at = self.tokens_read_at.lock().ok().and_then(|at| *at);
        if read_at.is_none_or(|at| at < missed) {
            let since = read_at.map_or(TOKEN_MISS_RELOAD, |at| at.elapsed());
            tokio::time::sleep(TOKEN_MISS_RELOAD.saturating_sub(since)).await;
            if self.reload_tokens().await.is_err() {
                return None;
            }
        }
        look(&self.tokens())
    }

    /// Reads the named tokens from the store into force, and disconnects agents whose token
    /// is gone.
    pub async fn reload_tokens(&self) -> Result<(), BookError> {
        if let Ok(mut at) = self.tokens_read_at.lock() {
            *at = Some(std::time::Instant::now());
        }
        let named = load(&self.store).await?;
        let mut tokens = self.tokens.write().unwrap_or_else(|e| e.into_inner());
        if tokens.set_named(named) {
            self.hub
                .kick_revoked(|name, robot| tokens.agent_token_valid(name, robot));
        }
        Ok(())
    }

    /// Adds (or replaces) a named token, in force at once; the token, to hand out once.
    pub async fn add_token(
        &self,
        name: &str,
        scope: crate::rules::tokens::Scope,
    ) -> Result<String, BookError> {
        let token = add(&self.store, name, scope).await?;
        self.reload_tokens().await?;
        Ok(token)
    }

    /// An agent token for `robot`, named after it.
    pub async fn add_agent_token(&self, robot: &str) -> Result<String, BookError> {
        let scope = crate::rules::tokens::Scope::Agent {
            robot: robot.to_string(),
        };
        self.add_token(robot, scope).await
    }

    /// Revokes a named token: refused at once, and an agent using it is disconnected.
    pub async fn revoke_token(&self, name: &str) -> Result<(), BookError> {
        revoke(&self.store, name).await?;
        self.reload_tokens().await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_goes_to_the_store_and_back_as_it_was() {
        let scope = Scope::Agent {
            robot: "smr8".into(),
        };
        let (t, _) = NamedToken::fresh("smr8", scope).unwrap_or_else(|e| panic!("{e}"));
        let row = row_of(&t);
        assert_eq!(row.scope, r#"{"role":"agent","robot":"smr8"}"#);
        assert_eq!(named_of(&row).ok(), Some(t));
        let bad = TokenRow {
            scope: "{}".into(),
            ..row
        };
        assert!(matches!(named_of(&bad), Err(TokenError::Parse(..))));
    }
}
