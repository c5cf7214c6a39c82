//! Named tokens kept in the store: read into the server's [`crate::rules::tokens::Tokens`], added and revoked (by the API, or by `convoy server token` from another process: a running server sees it within [`crate::TOKEN_WATCH`]), the server's own token in `operator.token` (env `CONVOY_TOKEN`, or generated on first start), and the token files of an older convoy moved in.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use convoy_proto::clock::unix_now_s;

use crate::rules::tokens::{NamedToken, Scope, TokenError};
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

/// The server's own token: `from_env` if given, else `operator.token` in `dir`, else a new
/// one written there; and whether it was made just now (so the caller prints it, once).
pub fn operator_token(dir: &Path, from_env: Option<String>) -> Result<(String, bool), TokenError> {
    let op_file = dir.join("operator.token");
    let io = |e| TokenError::Io(op_file.display().to_string(), e);
    if let Some(t) = from_env.filter(|t| !t.trim().is_empty()) {
        return Ok((t.trim().to_string(), false));
    }
    match std::fs::read_to_string(&op_file) {
        Ok(t) if !t.trim().is_empty() => Ok((t.trim().to_string(), false)),
        _ => {
            let t = crate::rules::tokens::generate().map_err(io)?;
            write_private(&op_file, &t).map_err(io)?;
            Ok((t, true))
        }
    }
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

/// Written (mode 0600) to `path`.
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
