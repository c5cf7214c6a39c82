//! WebSockets: the agent uplink (`/api/agents/ws`, agent token; the session itself is in
//! [`crate::services::agent_session`]) and the live feed for browsers (`/api/live/ws`, operator token).

use axum::Extension;
use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::HeaderMap;
use axum::http::header::AUTHORIZATION;
use axum::response::{IntoResponse, Response};
use futures_util::SinkExt;
use std::time::Duration;
use tokio::time::Instant;

use crate::error::ApiError;
use crate::rules::controls::ConnId;
use crate::rules::tokens::Principal;
use crate::state::Shared;
use serde::Deserialize;

/// The live feed for browsers (WebSocket): telemetry, run and parameter changes, beams. The
/// page may send [`PageMsg`]s: beams on or off, and, an operator's, the controls of a
/// hand-driven run taken, released and its leader driven. The token may be given as `?token=`.
#[utoipa::path(get, path = "/api/live/ws", tag = "live",
    responses((status = 101, description = "switching to the WebSocket"),
        (status = 400, body = crate::model::ErrorBody), (status = 401, body = crate::model::ErrorBody)))]
pub async fn live_ws(
    State(s): State<Shared>,
    Extension(who): Extension<Principal>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    let conn = s
        .next_conn
        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let page = Page {
        conn,
        who,
        headers,
        beams: false,
    };
    ws.on_upgrade(move |socket| live(socket, s, page))
}

/// What a page may send on the live WebSocket.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum PageMsg {
    /// Send the followers' LiDAR points (or stop).
    Beams {
        on: bool,
    },
    /// Take the controls of a hand-driven run (an operator's; one at a time).
    TakeControls {
        run: String,
    },
    ReleaseControls {
        run: String,
    },
    /// Drive the leader: sent 10-20 times a second while a key or stick is held; the
    /// leader stops 0.3 s after the last (its agent's dead-man), at once on a zero command.
    Teleop {
        run: String,
        v_mps: f64,
        omega_rad_s: f64,
    },
}

/// One page on the live feed: its connection's number, who opened it (and the headers that
/// proved it, checked again while it holds controls), whether it asked for beams.
struct Page {
    conn: ConnId,
    who: Principal,
    headers: HeaderMap,
    beams: bool,
}

async fn live(mut socket: WebSocket, s: Shared, mut page: Page) {
    let mut rx = s.hub.subscribe();
    let why = live_loop(&mut socket, &s, &mut rx, &mut page).await;
    crate::services::hand::conn_gone(&s, &page.who, page.conn, why).await;
    if page.beams {
        s.hub.want_beams(false);
    }
}

/// While a page holds controls, its sign-in is checked this often: a session that ended
/// (logged out, expired, its token revoked) stops what it drives.
const CONTROLS_RECHECK: Duration = Duration::from_secs(1);

/// A page's message: beams switched, the controls taken or released, a command passed on; a
/// refusal is told to that page alone.
async fn on_page(socket: &mut WebSocket, s: &Shared, page: &mut Page, text: &str) -> bool {
    use crate::services::hand;
    let Ok(msg) = serde_json::from_str::<PageMsg>(text) else {
        return true;
    };
    let (run, result) = match msg {
        PageMsg::Beams { on } => {
            if on != page.beams {
                page.beams = on;
                s.hub.want_beams(on);
            }
            return true;
        }
        PageMsg::TakeControls { run } => {
            let r = hand::take(s, &page.who, page.conn, &run).await;
            (run, r)
        }
        PageMsg::ReleaseControls { run } => {
            hand::release(s, &page.who, page.conn, &run, "released on the page").await;
            return true;
        }
        PageMsg::Teleop {
            run,
            v_mps,
            omega_rad_s,
        } => {
            let r = hand::command(s, &page.who, page.conn, &run, v_mps, omega_rad_s);
            (run, r)
        }
    };
    let Err(e) = result else {
        return true;
    };
    let reply =
        serde_json::json!({"type": "controls_refused", "run": run, "message": e.to_string()});
    socket
        .send(Message::Text(reply.to_string().into()))
        .await
        .is_ok()
}

/// Why a page's feed ended when its connection did.
const GONE: &str = "the page's connection closed";

/// Frames written to a browser before one flush, at most.
const LIVE_WRITE_BATCH: usize = 256;

/// A browser's socket is flushed at most this often: a frame waits at most this long for the
/// ones that follow it. A hall of a thousand robots makes ten thousand frames a second, and a
/// flush per frame was a system call each (with the viewer's read on the other end): 8 % of
/// the server's CPU for one viewer at 1000 agents (`perf`). A screen shows a frame every
/// 16 ms; a frame alone (the last flush longer ago) goes at once.
const LIVE_FLUSH_EVERY: Duration = Duration::from_millis(4);

/// Forwards the live feed; the client may send `{"type": "beams", "on": bool}`. Frames that
/// come within [`LIVE_FLUSH_EVERY`] of the last flush are written together and flushed once;
/// a browser that falls [`crate::state::hub::LIVE_QUEUE`] frames behind loses the oldest (counted
/// in the log).
async fn live_loop(
    socket: &mut WebSocket,
    s: &Shared,
    rx: &mut tokio::sync::broadcast::Receiver<Utf8Bytes>,
    page: &mut Page,
) -> &'static str {
    use tokio::sync::broadcast::error::{RecvError, TryRecvError};
    let mut lost = 0u64;
    let mut flushed_at: Option<Instant> = None;
    let mut recheck = tokio::time::interval(CONTROLS_RECHECK);
    loop {
        tokio::select! {
            _ = recheck.tick() => {
                let holds = s.controls.lock().unwrap_or_else(|e| e.into_inner()).holds_any(page.conn);
                if holds && !crate::http::access::still_signed_in(s, &page.headers, &page.who).await {
                    return "the operator's session ended";
                }
            },
            msg = rx.recv() => {
                if let Some(wait) = flushed_at
                    .and_then(|at| (at + LIVE_FLUSH_EVERY).checked_duration_since(Instant::now()))
                {
                    tokio::time::sleep(wait).await;
                }
                let mut next = msg;
                let mut fed = 0;
                loop {
                    match next {
                        Ok(text) => {
                            if socket.feed(Message::Text(text)).await.is_err() {
                                return GONE;
                            }
                            fed += 1;
                        }
                        Err(RecvError::Lagged(n)) => {
                            lost += n;
                            tracing::debug!(lost = n, total = lost, "a live client fell behind; oldest frames dropped");
                        }
                        Err(RecvError::Closed) => return "the server is stopping",
                    }
                    if fed >= LIVE_WRITE_BATCH {
                        break;
                    }
                    next = match rx.try_recv() {
                        Ok(t) => Ok(t),
                        Err(TryRecvError::Lagged(n)) => Err(RecvError::Lagged(n)),
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Closed) => Err(RecvError::Closed),
                    };
                }
                if socket.flush().await.is_err() {
                    return GONE;
                }
                flushed_at = Some(Instant::now());
            },
            incoming = socket.recv() => match incoming {
                Some(Ok(Message::Text(t))) => {
                    if !on_page(socket, s, page, &t).await {
                        return GONE;
                    }
                }
                Some(Ok(_)) => {}
                _ => return GONE,
            },
        }
    }
}

/// The read buffer of an agent's socket, and the most one read takes. Its messages are
/// small (telemetry ~400 B, a batch of records up to tens of KB, which grows the buffer as
/// needed and takes several reads); tungstenite zeroes this much on every read, including
/// the one that finds nothing more: the default 128 KiB was a tenth of the server's CPU with
/// 1000 agents (`perf`) and held 128 MB, 8 KiB still 3.4 %.
const AGENT_READ_BUFFER_BYTES: usize = 2 * 1024;

/// An agent's token, for clients that cannot set the Authorization header.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
pub struct TokenQuery {
    pub token: Option<String>,
}

/// The agent uplink (WebSocket, an agent's token): hello, telemetry, log records with
/// sequence numbers (acknowledged once durable), parameter acknowledgements.
#[utoipa::path(get, path = "/api/agents/ws", tag = "live", params(TokenQuery),
    responses((status = 101, description = "switching to the WebSocket"),
        (status = 400, body = crate::model::ErrorBody), (status = 401, body = crate::model::ErrorBody)))]
pub async fn agent_ws(
    State(s): State<Shared>,
    headers: HeaderMap,
    Query(q): Query<TokenQuery>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let token = headers
        .get(AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(|t| t.trim().to_string())
        .or(q.token);
    // The token is checked before anything else, so a bad one is always a 401.
    let found = match token {
        Some(t) => s.look_up_token(|tokens| tokens.agent_for(&t)).await,
        None => None,
    };
    let Some((robot, token_name)) = found else {
        return ApiError::Unauthorized.into_response();
    };
    match ws {
        Ok(ws) => ws
            .max_message_size(crate::services::agent_session::AGENT_MESSAGE_MAX_BYTES)
            .read_buffer_size(AGENT_READ_BUFFER_BYTES)
            .on_upgrade(move |socket| {
                crate::services::agent_session::run(socket, s, robot, token_name)
            }),
        Err(e) => e.into_response(),
    }
}
