//! `convoy demo` in a test: started on a free port with its own data, asked over plain HTTP,
//! stopped with SIGINT.

use std::io::{BufRead, BufReader, Read, Write};
use std::time::{Duration, Instant};

/// One HTTP/1.1 request on a fresh connection: status and body bytes (0 if it failed).
pub fn request(port: u16, path: &str, token: &str, method: &str, body: &str) -> (u16, Vec<u8>) {
    let (status, _, body) = exchange(port, path, token, method, body);
    (status, body)
}

/// [`request`] with the response's head too (status line and headers, as sent).
pub fn exchange(
    port: u16,
    path: &str,
    token: &str,
    method: &str,
    body: &str,
) -> (u16, String, Vec<u8>) {
    let Ok(mut s) = std::net::TcpStream::connect(("127.0.0.1", port)) else {
        return (0, String::new(), Vec::new());
    };
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAuthorization: Bearer {token}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    if s.write_all(req.as_bytes()).is_err() {
        return (0, String::new(), Vec::new());
    }
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let Some(split) = out.windows(4).position(|w| w == b"\r\n\r\n") else {
        return (0, String::new(), Vec::new());
    };
    let head = String::from_utf8_lossy(&out[..split]).into_owned();
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = &out[split + 4..];
    let chunked = head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked");
    let body = if chunked {
        dechunk(body)
    } else {
        body.to_vec()
    };
    (status, head, body)
}

/// A chunked body's bytes (what is cut short ends it).
fn dechunk(mut rest: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = rest.windows(2).position(|w| w == b"\r\n") {
        let size = std::str::from_utf8(&rest[..eol])
            .ok()
            .and_then(|t| usize::from_str_radix(t.split(';').next().unwrap_or("").trim(), 16).ok());
        let Some(size) = size.filter(|&n| n > 0) else {
            break;
        };
        let start = eol + 2;
        let Some(chunk) = rest.get(start..start + size) else {
            out.extend_from_slice(&rest[start.min(rest.len())..]);
            break;
        };
        out.extend_from_slice(chunk);
        rest = rest.get(start + size + 2..).unwrap_or_default();
    }
    out
}

/// [`request`] with the body as text.
pub fn get(port: u16, path: &str, token: &str, method: &str, body: &str) -> (u16, String) {
    let (status, bytes) = request(port, path, token, method, body);
    (status, String::from_utf8_lossy(&bytes).into_owned())
}

/// How many robots in `/api/robots` satisfy `pred`, polled until `want` do or `secs` pass.
pub fn robots_where(
    port: u16,
    want: usize,
    secs: u64,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> usize {
    let until = Instant::now() + Duration::from_secs(secs);
    loop {
        let (_, robots) = get(port, "/api/robots", "demo-token", "GET", "");
        let v: serde_json::Value = serde_json::from_str(&robots).unwrap_or_default();
        let n = v
            .as_array()
            .map_or(0, |a| a.iter().filter(|r| pred(r)).count());
        if n == want || Instant::now() > until {
            return n;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// One demo at a time: each runs four simulated robots and their agents in real time (or four
/// times it), and two at once on a busy machine would starve each other's control loops.
static ONE_DEMO: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn one_demo() -> std::sync::MutexGuard<'static, ()> {
    ONE_DEMO
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `convoy demo` on a free port with its own data; it has printed the dashboard's URL.
pub fn start_demo(dir: &std::path::Path) -> (super::Killed, u16) {
    let (demo, port, _) = start_demo_with(dir, &["--time-scale", "2"]);
    (demo, port)
}

/// `convoy demo` with `extra` arguments; also the lines it printed before the dashboard's URL.
pub fn start_demo_with(dir: &std::path::Path, extra: &[&str]) -> (super::Killed, u16, Vec<String>) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or(0);
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
        .args([
            "demo",
            "--port",
            &port.to_string(),
            "--token",
            "demo-token",
            "--data",
        ])
        .arg(dir.join("data"))
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .stderr(demo_log(dir))
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let stdout = child.stdout.take().unwrap_or_else(|| panic!("no stdout"));
    let demo = super::Killed(child);
    let mut before = Vec::new();
    let mut url = String::new();
    for line in BufReader::new(stdout).lines().map_while(Result::ok) {
        if line.starts_with("dashboard:") {
            url = line;
            break;
        }
        before.push(line);
    }
    assert_eq!(
        url,
        format!("dashboard: http://127.0.0.1:{port}/#token=demo-token")
    );
    (demo, port, before)
}

/// The demo's own log (its stderr) in `dir`: a test that fails leaves its directory, and
/// this file says what the server and the agents did.
fn demo_log(dir: &std::path::Path) -> std::process::Stdio {
    let path = dir.join("demo.log");
    println!("demo log: {}", path.display());
    std::fs::File::create(&path).map_or_else(|_| std::process::Stdio::null(), Into::into)
}

/// `convoy demo` at `time_scale` with its four robots online (60 s at most).
pub fn four_online(dir: &std::path::Path, time_scale: &str) -> (super::Killed, u16) {
    let (demo, port, _) = start_demo_with(dir, &["--time-scale", time_scale]);
    assert_eq!(robots_where(port, 4, 60, |r| r["online"] == true), 4);
    (demo, port)
}

/// The contacts the simulated hall's ground truth saw so far (the demo logs each, in
/// `dir/demo.log`).
pub fn contacts(dir: &std::path::Path) -> usize {
    let path = dir.join("demo.log");
    let log = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        !log.is_empty(),
        "{} is empty: the demo logged nothing",
        path.display()
    );
    log.matches("collision in the simulated hall").count()
}

/// SIGINT, and the demo exits cleanly within 10 s.
pub fn stop_demo(mut demo: super::Killed) {
    let child = &mut demo.0;
    let _ = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let until = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Ok(Some(s)) = child.try_wait() {
            break Some(s);
        }
        if Instant::now() > until {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.is_some_and(|s| s.success()), "{status:?}");
}

/// Stops run `id` as an operator does (200 expected).
pub fn stop_run(port: u16, id: &str) {
    let (st, body) = get(
        port,
        &format!("/api/runs/{id}/stop"),
        "demo-token",
        "POST",
        "",
    );
    assert_eq!(st, 200, "stop {id}: {body}");
}

/// Creates a run with `body` (CreateRun JSON) and starts it; its id.
pub fn start_run(port: u16, body: &str) -> String {
    let (st, created) = get(port, "/api/runs", "demo-token", "POST", body);
    assert_eq!(st, 201, "{created}");
    let id = serde_json::from_str::<serde_json::Value>(&created).unwrap_or_default()["id"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let (st, started) = get(
        port,
        &format!("/api/runs/{id}/start"),
        "demo-token",
        "POST",
        "",
    );
    assert_eq!(st, 200, "{started}");
    id
}
