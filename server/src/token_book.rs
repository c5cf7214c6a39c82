//! Named tokens kept in the store: read into the server's [`crate::auth::Tokens`], added and revoked (by the API, or by `convoy server token` from another process: a running server sees it within [`crate::TOKEN_WATCH`]), and the token files of an older convoy moved in.

use std::collections::HashSet;
use std::path::Path;

use convoy_proto::clock::unix_now_s;

use crate::auth::{NamedToken, Scope, TokenError};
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
    let (named, files) = crate::auth::tokens_in_files(dir)?;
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
