//! What PostgreSQL's failures mean to an operator, and its URLs shown without their password.

use tokio_postgres::error::SqlState;

/// Why PostgreSQL cannot take writes now, in the operator's words, if the failure is the
/// database's rather than the request's.
pub(super) fn unavailable(e: &tokio_postgres::Error) -> Option<&'static str> {
    if let Some(code) = e.code() {
        return match code {
            c if *c == SqlState::DISK_FULL => Some("disk full"),
            c if *c == SqlState::READ_ONLY_SQL_TRANSACTION => Some("database is read-only"),
            c if *c == SqlState::ADMIN_SHUTDOWN
                || *c == SqlState::CRASH_SHUTDOWN
                || *c == SqlState::CANNOT_CONNECT_NOW =>
            {
                Some("database is restarting")
            }
            c if *c == SqlState::TOO_MANY_CONNECTIONS => Some("database has no free connection"),
            _ => None,
        };
    }
    let io = std::error::Error::source(e).is_some_and(|s| s.is::<std::io::Error>());
    (e.is_closed() || io).then_some("database unreachable")
}

/// A PostgreSQL URL with its password hidden, for logs and errors.
pub(super) fn redacted(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    match rest.split_once('@') {
        Some((user, host)) if user.contains(':') => {
            let name = user.split(':').next().unwrap_or_default();
            format!("{scheme}://{name}:***@{host}")
        }
        _ => url.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_password_is_never_shown() {
        assert_eq!(
            redacted("postgres://convoy:s3cret@db:5432/convoy"),
            "postgres://convoy:***@db:5432/convoy"
        );
        assert_eq!(
            redacted("postgres://root@127.0.0.1:5433/convoy"),
            "postgres://root@127.0.0.1:5433/convoy"
        );
    }
}
