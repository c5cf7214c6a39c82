//! The API port against a crowd, as a real `convoy server` over real TCP: 256 connections
//! from eight source addresses guessing logins for 10 s are checked at most 5 at once and 10 a
//! minute per source and per token name, get a lockout message, and leave one log line per
//! source; 3,000 logins leave at most the sessions a token may have, which an admin lists and
//! ends, the cookie Secure for a public https origin; a request sent to a foreign name (DNS
//! rebinding) is refused.

use crate::common;

use std::collections::HashMap;
use std::net::Ipv4Addr;
use std::time::{Duration, Instant};

use common::Killed;
use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

const ADMIN: &str = "admin-secret-of-the-edges-test";

/// `convoy server` on a free port with `extra` flags, its log in `dir/server.log`; its port.
async fn server(dir: &std::path::Path, extra: &[&str]) -> (Killed, u16) {
    let log = std::fs::File::create(dir.join("server.log")).unwrap_or_else(|e| panic!("{e}"));
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"));
    cmd.args(["server", "--bind", "127.0.0.1:0", "--data"])
        .arg(dir.join("data"))
        .args(extra)
        .env("CONVOY_TOKEN", ADMIN)
        .env("RUST_LOG", "info")
        .stderr(log);
    let (child, addr) = common::spawn_listening(cmd);
    (child, addr.port())
}

/// One keep-alive HTTP/1.1 connection from a chosen loopback address.
struct Conn {
    io: BufReader<TcpStream>,
    port: u16,
}

/// A response: status, headers (lower-case names), body.
struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
    body: String,
}

impl Answer {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

impl Conn {
    async fn from(source: Ipv4Addr, port: u16) -> Self {
        let sock = tokio::net::TcpSocket::new_v4().unwrap_or_else(|e| panic!("{e}"));
        sock.bind((source, 0).into())
            .unwrap_or_else(|e| panic!("bind {source}: {e}"));
        let s = sock
            .connect((Ipv4Addr::LOCALHOST, port).into())
            .await
            .unwrap_or_else(|e| panic!("connect from {source}: {e}"));
        Self {
            io: BufReader::new(s),
            port,
        }
    }

    /// Sends a request with `headers` (a Host of 127.0.0.1 unless one is given).
    async fn call(
        &mut self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: &str,
    ) -> Answer {
        let mut req = format!("{method} {path} HTTP/1.1\r\n");
        if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("host")) {
            req += &format!("Host: 127.0.0.1:{}\r\n", self.port);
        }
        for (k, v) in headers {
            req += &format!("{k}: {v}\r\n");
        }
        req += &format!(
            "Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
            body.len()
        );
        self.io
            .get_mut()
            .write_all(req.as_bytes())
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let mut line = String::new();
        self.io
            .read_line(&mut line)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        let status = line
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let mut headers = Vec::new();
        loop {
            line.clear();
            self.io
                .read_line(&mut line)
                .await
                .unwrap_or_else(|e| panic!("{e}"));
            let l = line.trim_end();
            if l.is_empty() {
                break;
            }
            if let Some((k, v)) = l.split_once(':') {
                headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
            }
        }
        let len: usize = headers
            .iter()
            .find(|(k, _)| k == "content-length")
            .and_then(|(_, v)| v.parse().ok())
            .unwrap_or(0);
        let mut body = vec![0u8; len];
        self.io
            .read_exact(&mut body)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
        Answer {
            status,
            headers,
            body: String::from_utf8_lossy(&body).into_owned(),
        }
    }
}

fn source(i: usize) -> Ipv4Addr {
    Ipv4Addr::new(127, 0, 0, 1 + (i % 8) as u8)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crowd_guessing_logins_is_checked_a_few_times_a_minute_and_logged_once() {
    let dir = common::temp_dir("login-crowd");
    let (server, port) = server(&dir, &["--login-lockout-after", "6"]).await;
    let window = Duration::from_secs(10);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..256 {
        tasks.push(tokio::spawn(async move {
            let mut c = Conn::from(source(i), port).await;
            let mut seen = Vec::new();
            let mut n = 0;
            while started.elapsed() < window {
                let mut login = json!({"token": format!("guess-{i}-{n}")});
                if i % 2 == 0 {
                    login["name"] = json!("alice");
                }
                let a = c.call("POST", "/api/login", &[], &login.to_string()).await;
                seen.push((a.status, a.body.contains("locked out")));
                n += 1;
            }
            (i, seen)
        }));
    }
    let mut checked_by_source: HashMap<Ipv4Addr, usize> = HashMap::new();
    let (mut named_checked, mut throttled, mut locked, mut other) = (0, 0, 0, 0);
    let mut answered = std::collections::HashSet::new();
    for t in tasks {
        let (i, seen) = t.await.unwrap_or_else(|e| panic!("{e}"));
        if !seen.is_empty() {
            answered.insert(source(i));
        }
        for (status, lockout) in seen {
            match status {
                401 => {
                    *checked_by_source.entry(source(i)).or_default() += 1;
                    named_checked += usize::from(i % 2 == 0);
                }
                429 => {
                    throttled += 1;
                    locked += usize::from(lockout);
                }
                _ => other += 1,
            }
        }
    }
    let elapsed_s = started.elapsed().as_secs_f64();
    drop(server);
    // The bucket: 5 at once, then one every 6 s.
    let most = 5 + (elapsed_s / 6.0).floor() as usize + 1;
    println!(
        "{elapsed_s:.1} s: checked per source {checked_by_source:?}, naming alice {named_checked}, \
         throttled {throttled} (locked-out answers {locked}), other {other}"
    );
    assert_eq!(other, 0, "every guess is a 401 or a 429");
    assert_eq!(answered.len(), 8, "every source was answered");
    // A source naming no token name meets only its own bucket: its first 5 are checked. (The
    // ones naming alice share hers, so one of them may have none.)
    for i in (1..8).step_by(2) {
        let n = checked_by_source.get(&source(i)).copied().unwrap_or(0);
        assert!(n >= 5, "{}: only {n} checked", source(i));
    }
    for (src, n) in &checked_by_source {
        assert!(
            *n <= most,
            "{src}: {n} guesses checked in {elapsed_s:.1} s (at most {most})"
        );
    }
    assert!(
        named_checked <= most,
        "alice: {named_checked} guesses checked (at most {most})"
    );
    // The crowd asked on, far more than was checked (a count of guesses, not a speed: a busy
    // machine answers fewer in the window).
    let checked: usize = checked_by_source.values().sum();
    assert!(
        throttled > 10 * checked,
        "the crowd asked on: {throttled} throttled, {checked} checked"
    );
    assert!(locked > 0, "a lockout message after 6 failures");

    let log = std::fs::read_to_string(dir.join("server.log")).unwrap_or_default();
    let mut lines_by_key: HashMap<String, usize> = HashMap::new();
    for l in log.lines().filter(|l| l.contains("logins refused")) {
        let key = l
            .split("key=")
            .nth(1)
            .map(|k| k.split_whitespace().take(2).collect::<Vec<_>>().join(" "));
        *lines_by_key.entry(key.unwrap_or_default()).or_default() += 1;
    }
    println!("log lines of refused logins by key: {lines_by_key:?}");
    assert!(!lines_by_key.is_empty(), "the failures are logged");
    assert!(
        lines_by_key.values().all(|&n| n == 1),
        "one line per source (and name) a minute: {lines_by_key:?}"
    );
    assert!(
        log.contains("locked out after too many failed logins"),
        "the lockout is logged"
    );
    assert!(!log.contains("guess-"), "no guessed token in the log");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn logins_keep_at_most_ten_sessions_a_token_and_an_admin_ends_one() {
    let dir = common::temp_dir("sessions-cap");
    let (_server, port) = server(&dir, &["--public-origin", "https://convoy.lab.example"]).await;
    let login = json!({"token": ADMIN}).to_string();
    let started = Instant::now();
    let mut tasks = Vec::new();
    for k in 0..4 {
        let login = login.clone();
        tasks.push(tokio::spawn(async move {
            let mut c = Conn::from(Ipv4Addr::LOCALHOST, port).await;
            let mut cookies = Vec::new();
            for _ in 0..750 {
                let a = c.call("POST", "/api/login", &[], &login).await;
                assert_eq!(a.status, 200, "connection {k}: {}", a.body);
                cookies.push(a.header("set-cookie").unwrap_or_default().to_string());
            }
            cookies
        }));
    }
    let mut cookies = Vec::new();
    for t in tasks {
        cookies.extend(t.await.unwrap_or_else(|e| panic!("{e}")));
    }
    println!("3000 logins in {:.1} s", started.elapsed().as_secs_f64());
    assert_eq!(cookies.len(), 3000);
    assert!(
        cookies
            .iter()
            .all(|c| c.contains("; Secure") && c.contains("HttpOnly")),
        "an https public origin makes the cookie Secure: {}",
        cookies[0]
    );
    let pair = |c: &str| c.split(';').next().unwrap_or_default().to_string();

    let mut c = Conn::from(Ipv4Addr::LOCALHOST, port).await;
    let bearer = format!("Bearer {ADMIN}");
    let listed = c
        .call("GET", "/api/sessions", &[("Authorization", &bearer)], "")
        .await;
    assert_eq!(listed.status, 200, "{}", listed.body);
    let sessions: Vec<Value> = serde_json::from_str(&listed.body).unwrap_or_default();
    println!("sessions after 3000 logins: {}", sessions.len());
    assert_eq!(
        sessions.len(),
        10,
        "at most 10 sessions a token: {}",
        listed.body
    );
    let first = c
        .call("GET", "/api/me", &[("Cookie", &pair(&cookies[0]))], "")
        .await;
    assert_eq!(first.status, 401, "the oldest session was ended");

    // Exactly ten of the 3000 cookies still sign in; an admin ends one of them (any listed):
    // nine do.
    let mut alive = Vec::new();
    for cookie in &cookies {
        let pair = pair(cookie);
        if c.call("GET", "/api/me", &[("Cookie", &pair)], "")
            .await
            .status
            == 200
        {
            alive.push(pair);
        }
    }
    assert_eq!(
        alive.len(),
        10,
        "the sessions kept are the ones that sign in"
    );
    let id = sessions[0]["id_sha256"].as_str().unwrap_or_default();
    let revoked = c
        .call(
            "DELETE",
            &format!("/api/sessions/{id}"),
            &[("Authorization", &bearer)],
            "",
        )
        .await;
    assert_eq!(revoked.status, 204, "{}", revoked.body);
    let mut still = 0;
    for pair in &alive {
        still += usize::from(
            c.call("GET", "/api/me", &[("Cookie", pair)], "")
                .await
                .status
                == 200,
        );
    }
    assert_eq!(still, 9, "the revoked session is refused at once");
    let listed = c
        .call("GET", "/api/sessions", &[("Authorization", &bearer)], "")
        .await;
    let sessions: Vec<Value> = serde_json::from_str(&listed.body).unwrap_or_default();
    assert_eq!(sessions.len(), 9);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_sent_to_a_foreign_name_is_refused() {
    let dir = common::temp_dir("foreign-host");
    let (_server, port) = server(&dir, &["--public-origin", "https://convoy.lab.example"]).await;
    let mut c = Conn::from(Ipv4Addr::LOCALHOST, port).await;
    let bearer = format!("Bearer {ADMIN}");
    // DNS rebinding: a page on evil.example pointed at this address sends its own name.
    let foreign = c
        .call("GET", "/api/health", &[("Host", "evil.example")], "")
        .await;
    assert_eq!(foreign.status, 403, "{}", foreign.body);
    assert!(foreign.body.contains("--public-origin"), "{}", foreign.body);
    let foreign = c
        .call(
            "GET",
            "/api/robots",
            &[("Host", "evil.example:8080"), ("Authorization", &bearer)],
            "",
        )
        .await;
    assert_eq!(foreign.status, 403, "{}", foreign.body);
    for host in ["convoy.lab.example", "localhost", "127.0.0.1"] {
        let a = c.call("GET", "/api/health", &[("Host", host)], "").await;
        assert_eq!(a.status, 200, "{host}: {}", a.body);
    }
}
