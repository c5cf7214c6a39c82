//! Acting on the other replicas' news ([`crate::services::peers`]): their e-stops reach the robots connected here, commands for robots here are sent on, their robots count as reachable while they are alive, and their live news reaches this replica's viewers; frames about robots here go to them while they have viewers.

use std::time::{Duration, Instant};

use crate::services::peers::PeerNews;
use crate::state::Shared;

/// How often this replica says it is alive (see [`crate::rules::elsewhere::PEER_SILENT`]).
const ALIVE_EVERY: Duration = Duration::from_secs(1);

/// How long frames for the other replicas' viewers gather into one NOTIFY.
pub const FRAMES_WINDOW: Duration = Duration::from_millis(50);

/// Frames waiting to go to the other replicas; past this they are dropped (the viewers there
/// miss a frame, the server's memory does not grow).
const FRAMES_QUEUE: usize = 4096;

/// Until the server stops; nothing to do without replicas (a SQLite store).
pub async fn follow(s: Shared) {
    let Some(mut news) = crate::services::peers::news(&s.store, s.replica) else {
        return;
    };
    let (store, me) = (s.store.clone(), s.replica);
    s.hub.set_forward(Box::new(move |robot, msg| {
        let news = PeerNews::Deliver {
            robot: robot.to_string(),
            msg: Box::new(msg.clone()),
        };
        crate::services::peers::tell(&store, me, news);
    }));
    let (to_peers, frames) = tokio::sync::mpsc::channel(FRAMES_QUEUE);
    s.hub.set_to_peers(to_peers);
    tokio::spawn(pass_on(s.clone(), frames));
    let mut alive = tokio::time::interval(ALIVE_EVERY);
    loop {
        tokio::select! {
            _ = alive.tick() => {
                let viewers = s.hub.live_clients() > 0;
                crate::services::peers::tell(&s.store, s.replica, PeerNews::Alive { viewers });
                s.hub.note_peers_watching();
            }
            n = news.recv() => {
                let Some((from, n)) = n else { return };
                s.hub.elsewhere.heard(from, Instant::now());
                act(&s, from, n).await;
            }
        }
    }
}

async fn act(s: &Shared, from: u64, news: PeerNews) {
    match news {
        PeerNews::HallEstop { source, by } => {
            crate::services::estop::on_peer_hall(s, source, &by).await
        }
        PeerNews::RunEstop { run, robots, by } => {
            crate::services::estop::on_peer_run(s, &run, robots, &by)
        }
        PeerNews::EstopCleared { by } => crate::services::estop::on_peer_cleared(s, &by),
        PeerNews::EstopRobots { since_s, robots } => {
            crate::services::estop::on_peer_latch(s, since_s, &robots);
        }
        PeerNews::Deliver { robot, msg } => {
            if s.hub.is_online(&robot) {
                s.hub.send(&robot, *msg);
            }
        }
        PeerNews::Presence { robot, online } => s.hub.elsewhere.note(&robot, from, online),
        PeerNews::Alive { viewers } => {
            s.hub.elsewhere.watched(from, viewers);
            s.hub.note_peers_watching();
        }
        PeerNews::Frames { frames } => {
            for f in frames {
                s.hub.publish_text(f);
            }
        }
        PeerNews::Live { frame } => {
            forget_if_over(s, &frame);
            s.hub.publish_text(frame);
        }
    }
}

/// Frames about robots here, gathered for up to [`FRAMES_WINDOW`] (or as many as one NOTIFY
/// carries) and told to the other replicas together.
async fn pass_on(s: Shared, mut frames: tokio::sync::mpsc::Receiver<axum::extract::ws::Utf8Bytes>) {
    // Room for the envelope and for the escaping of quotes inside frames.
    let budget = crate::services::peers::MAX_PAYLOAD * 3 / 4;
    let mut next = None;
    loop {
        let first = match next.take() {
            Some(f) => f,
            None => match frames.recv().await {
                Some(f) => f,
                None => return,
            },
        };
        let deadline = tokio::time::Instant::now() + FRAMES_WINDOW;
        let mut size = first.len();
        let mut group = vec![first.as_str().to_string()];
        while let Ok(Some(f)) = tokio::time::timeout_at(deadline, frames.recv()).await {
            if size + f.len() > budget {
                next = Some(f);
                break;
            }
            size += f.len();
            group.push(f.as_str().to_string());
        }
        crate::services::peers::tell(&s.store, s.replica, PeerNews::Frames { frames: group });
    }
}

/// A run that ended on another replica (finished, aborted) no longer holds its robots here
/// (this replica may have run it before, or taken it over).
fn forget_if_over(s: &Shared, frame: &str) {
    #[derive(serde::Deserialize)]
    struct RunStateFrame {
        #[serde(rename = "type")]
        kind: String,
        run: String,
        state: crate::model::RunState,
    }
    let Ok(f) = serde_json::from_str::<RunStateFrame>(frame) else {
        return;
    };
    if f.kind == "run_state" && f.state.is_over() {
        if let Ok(mut running) = s.running.lock() {
            running.remove(&f.run);
        }
        if let Ok(mut done) = s.route_done.lock() {
            done.remove(&f.run);
        }
    }
}
