//! The Foxglove port, guarded like the API: a client's WebSocket upgrade must carry a viewer's
//! token (`?token=` in the URL; checks throttled like logins, never logged), be sent to a name
//! this server answers to and come from an allowed Origin (or none); at most `max_clients` at
//! once. Then its bytes pass to the SDK's server on loopback, and a client that stops reading
//! for [`STALL`] is dropped, so no client holds the server's memory.

use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use axum::http::{HeaderMap, HeaderName, HeaderValue};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

use crate::services::logins;
use crate::state::Shared;

/// Clients at once by default (`--foxglove-max-clients`).
pub const MAX_CLIENTS: usize = 8;

/// A client whose socket takes nothing for this long is dropped.
pub const STALL: Duration = Duration::from_secs(5);

/// The kernel's send buffer for a client: what it holds of a client that stopped reading
/// before the client is seen behind (Linux doubles it for its own bookkeeping).
const CLIENT_SEND_BUFFER_BYTES: usize = 64 * 1024;

/// The upgrade request must come whole within this long, and within this many bytes.
const HANDSHAKE: Duration = Duration::from_secs(5);
const HEAD_MAX_BYTES: usize = 16 * 1024;

/// How the Foxglove port is served.
#[derive(Debug, Clone)]
pub struct FoxgloveOptions {
    /// The address it listens on (loopback unless told otherwise).
    pub host: String,
    pub port: u16,
    pub max_clients: usize,
}

/// Starts the live feed and its guarded port (once); the port bound.
pub async fn serve(state: &Shared, opts: &FoxgloveOptions) -> Result<u16, String> {
    let inner = crate::services::foxglove::start(state).await?;
    let listener = TcpListener::bind((opts.host.as_str(), opts.port))
        .await
        .map_err(|e| format!("foxglove port {}:{}: {e}", opts.host, opts.port))?;
    let bound = listener.local_addr().map_err(|e| e.to_string())?.port();
    let gate = Arc::new(Gate {
        state: state.clone(),
        inner,
        clients: AtomicUsize::new(0),
        max_clients: opts.max_clients.max(1),
        refusals: std::sync::Mutex::new((0, None)),
    });
    tokio::spawn(accept(listener, gate));
    tracing::info!(host = %opts.host, port = bound, max_clients = opts.max_clients,
        "foxglove live feed listening (a viewer's token as ?token= in the URL)");
    Ok(bound)
}

/// The port's shared state.
struct Gate {
    state: Shared,
    /// The SDK's own server, on a loopback address of its own.
    inner: SocketAddr,
    clients: AtomicUsize,
    max_clients: usize,
    /// Refusals since the last log line, and when it was: one line every 10 s at most.
    refusals: std::sync::Mutex<(u64, Option<std::time::Instant>)>,
}

/// Refusals are logged as one line this often at most, with their count.
const REFUSALS_LOGGED_EVERY: Duration = Duration::from_secs(10);

/// Holds a client's place; given back when dropped.
struct Place<'a>(&'a Gate);

impl Drop for Place<'_> {
    fn drop(&mut self) {
        self.0.clients.fetch_sub(1, Ordering::SeqCst);
        self.0
            .state
            .metrics
            .foxglove_clients
            .set(self.0.clients.load(Ordering::SeqCst) as i64);
    }
}

async fn accept(listener: TcpListener, gate: Arc<Gate>) {
    loop {
        match listener.accept().await {
            Ok((sock, peer)) => {
                let gate = gate.clone();
                tokio::spawn(async move { gate.client(sock, peer.ip()).await });
            }
            Err(e) => {
                tracing::warn!(error = %e, "foxglove port: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Why an upgrade was refused: the status line and what the client is told.
#[derive(Debug)]
struct Refusal {
    status: &'static str,
    message: String,
    retry_after_s: Option<f64>,
}

impl Refusal {
    fn new(status: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            retry_after_s: None,
        }
    }

    fn response(&self) -> String {
        let retry = self
            .retry_after_s
            .map(|s| format!("Retry-After: {:.0}\r\n", s.ceil().max(1.0)))
            .unwrap_or_default();
        format!(
            "HTTP/1.1 {}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\n{retry}Connection: close\r\n\r\n{}",
            self.status,
            self.message.len(),
            self.message
        )
    }
}

/// A client's upgrade request as read: its headers, the token from its URL, and the request
/// head to pass on with the token taken out.
struct Upgrade {
    headers: HeaderMap,
    token: Option<String>,
    head: Vec<u8>,
    /// Bytes read past the head (the client's first frames).
    rest: Vec<u8>,
}

impl Gate {
    async fn client(&self, mut sock: TcpStream, source: IpAddr) {
        let _ = sock.set_nodelay(true);
        let _ = socket2::SockRef::from(&sock).set_send_buffer_size(CLIENT_SEND_BUFFER_BYTES);
        let taken = self.clients.fetch_add(1, Ordering::SeqCst) + 1;
        let place = Place(self);
        self.state.metrics.foxglove_clients.set(taken as i64);
        let checked = match tokio::time::timeout(HANDSHAKE, read_upgrade(&mut sock)).await {
            Ok(Ok(up)) => self.check(&up, source, taken).await.map(|()| up),
            Ok(Err(r)) => Err(r),
            Err(_) => Err(Refusal::new(
                "408 Request Timeout",
                "no upgrade request within 5 s",
            )),
        };
        let up = match checked {
            Ok(up) => up,
            Err(r) => {
                self.state.metrics.foxglove_refused.inc();
                self.log_refusal(source, &r);
                let _ = sock.write_all(r.response().as_bytes()).await;
                let _ = sock.shutdown().await;
                return;
            }
        };
        let Ok(inner) = TcpStream::connect(self.inner).await else {
            let r = Refusal::new("503 Service Unavailable", "the live feed is not running");
            let _ = sock.write_all(r.response().as_bytes()).await;
            return;
        };
        let _ = inner.set_nodelay(true);
        if pass(sock, inner, &up).await == Ended::Stalled {
            self.state.metrics.foxglove_dropped.inc();
            tracing::info!(source = %source, "foxglove client dropped: it took nothing for 5 s");
        }
        drop(place);
    }

    /// Logs a refusal (never the token): the first, then one line every
    /// [`REFUSALS_LOGGED_EVERY`] with the number refused since.
    fn log_refusal(&self, source: IpAddr, r: &Refusal) {
        let mut seen = self.refusals.lock().unwrap_or_else(|e| e.into_inner());
        seen.0 += 1;
        if seen
            .1
            .is_some_and(|at| at.elapsed() < REFUSALS_LOGGED_EVERY)
        {
            return;
        }
        let refused = std::mem::take(&mut seen.0);
        seen.1 = Some(std::time::Instant::now());
        drop(seen);
        tracing::info!(source = %source, status = r.status, why = %r.message, refused,
            "foxglove clients refused (this one's reason; the count since the last line)");
    }

    /// Whether the upgrade may go on: room, its Host and Origin, a viewer's token.
    async fn check(&self, up: &Upgrade, source: IpAddr, taken: usize) -> Result<(), Refusal> {
        if taken > self.max_clients {
            return Err(Refusal::new(
                "503 Service Unavailable",
                format!(
                    "{} Foxglove clients are connected, the most this server takes (--foxglove-max-clients)",
                    self.max_clients
                ),
            ));
        }
        crate::http::access::check_host_and_origin(&self.state, &up.headers)
            .map_err(|why| Refusal::new("403 Forbidden", why))?;
        let Some(token) = up.token.as_deref() else {
            return Err(Refusal::new(
                "401 Unauthorized",
                "a viewer's token is needed: connect to ws://HOST:PORT/?token=TOKEN",
            ));
        };
        let keys = logins::keys(Some(source), None);
        logins::admit(&self.state, &keys).map_err(|t| Refusal {
            status: "429 Too Many Requests",
            message: t.message,
            retry_after_s: Some(t.retry_after_s),
        })?;
        let who = self.state.look_up_token(|t| t.person(token)).await;
        logins::checked(&self.state, &keys, who.is_some());
        if who.is_none() {
            return Err(Refusal::new("401 Unauthorized", "not a person's token"));
        }
        Ok(())
    }
}

/// Reads the upgrade request's head (the token taken out of its URL).
async fn read_upgrade(sock: &mut TcpStream) -> Result<Upgrade, Refusal> {
    let mut buf = Vec::with_capacity(2048);
    let mut chunk = [0u8; 2048];
    loop {
        let n = sock
            .read(&mut chunk)
            .await
            .map_err(|e| Refusal::new("400 Bad Request", e.to_string()))?;
        if n == 0 {
            return Err(Refusal::new(
                "400 Bad Request",
                "closed before the upgrade request",
            ));
        }
        buf.extend_from_slice(&chunk[..n]);
        let mut headers = [httparse::EMPTY_HEADER; 64];
        let mut req = httparse::Request::new(&mut headers);
        match req.parse(&buf) {
            Ok(httparse::Status::Complete(len)) => return upgrade_of(&req, &buf, len),
            Ok(httparse::Status::Partial) if buf.len() < HEAD_MAX_BYTES => {}
            Ok(httparse::Status::Partial) => {
                return Err(Refusal::new(
                    "431 Request Header Fields Too Large",
                    "request head over 16 KiB",
                ));
            }
            Err(e) => {
                return Err(Refusal::new(
                    "400 Bad Request",
                    format!("not an HTTP request: {e}"),
                ));
            }
        }
    }
}

/// The parsed request as an [`Upgrade`]: the head rebuilt with the URL's `token` left out.
fn upgrade_of(req: &httparse::Request<'_, '_>, buf: &[u8], len: usize) -> Result<Upgrade, Refusal> {
    let bad = |m: &str| Refusal::new("400 Bad Request", m.to_string());
    let (method, target) = req
        .method
        .zip(req.path)
        .ok_or_else(|| bad("no request line"))?;
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let mut token = None;
    let mut kept = Vec::new();
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        match pair.split_once('=') {
            Some(("token", t)) => token = Some(t.to_string()),
            _ => kept.push(pair),
        }
    }
    let target = if kept.is_empty() {
        path.to_string()
    } else {
        format!("{path}?{}", kept.join("&"))
    };
    let mut head = format!("{method} {target} HTTP/1.1\r\n").into_bytes();
    let mut headers = HeaderMap::new();
    for h in req.headers.iter() {
        head.extend_from_slice(h.name.as_bytes());
        head.extend_from_slice(b": ");
        head.extend_from_slice(h.value);
        head.extend_from_slice(b"\r\n");
        if let (Ok(k), Ok(v)) = (
            HeaderName::from_bytes(h.name.as_bytes()),
            HeaderValue::from_bytes(h.value),
        ) {
            headers.append(k, v);
        }
    }
    head.extend_from_slice(b"\r\n");
    Ok(Upgrade {
        headers,
        token,
        head,
        rest: buf[len..].to_vec(),
    })
}

/// How a passed-on client ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ended {
    Closed,
    /// It took nothing for [`STALL`].
    Stalled,
}

/// Passes the client's bytes to the SDK's server and back until either closes, or the client
/// stops reading for [`STALL`].
async fn pass(client: TcpStream, inner: TcpStream, up: &Upgrade) -> Ended {
    let (mut from_client, mut to_client) = client.into_split();
    let (mut from_inner, mut to_inner) = inner.into_split();
    if to_inner.write_all(&up.head).await.is_err() || to_inner.write_all(&up.rest).await.is_err() {
        return Ended::Closed;
    }
    let up_link = async {
        let _ = tokio::io::copy(&mut from_client, &mut to_inner).await;
        Ended::Closed
    };
    let down_link = async {
        let mut buf = vec![0u8; 32 * 1024];
        loop {
            let n = match from_inner.read(&mut buf).await {
                Ok(0) | Err(_) => return Ended::Closed,
                Ok(n) => n,
            };
            match tokio::time::timeout(STALL, to_client.write_all(&buf[..n])).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => return Ended::Closed,
                Err(_) => return Ended::Stalled,
            }
        }
    };
    tokio::select! {
        e = up_link => e,
        e = down_link => e,
    }
}
