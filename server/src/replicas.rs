//! Acting on the other replicas' news ([`crate::peers`]): their e-stops reach the robots connected here, commands for robots here are sent on, their robots count as reachable while they are alive, and their live news reaches this replica's viewers.

use std::time::{Duration, Instant};

use crate::Shared;
use crate::peers::PeerNews;

/// How often this replica says it is alive (see [`crate::elsewhere::PEER_SILENT`]).
const ALIVE_EVERY: Duration = Duration::from_secs(1);

/// Until the server stops; nothing to do without replicas (a SQLite store).
pub async fn follow(s: Shared) {
    let Some(mut news) = crate::peers::news(&s.store, s.replica) else {
        return;
    };
    let (store, me) = (s.store.clone(), s.replica);
    s.hub.set_forward(Box::new(move |robot, msg| {
        let news = PeerNews::Deliver {
            robot: robot.to_string(),
            msg: Box::new(msg.clone()),
        };
        crate::peers::tell(&store, me, news);
    }));
    let mut alive = tokio::time::interval(ALIVE_EVERY);
    loop {
        tokio::select! {
            _ = alive.tick() => crate::peers::tell(&s.store, s.replica, PeerNews::Alive),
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
        PeerNews::HallEstop { source, by } => crate::estop::on_peer_hall(s, source, &by).await,
        PeerNews::RunEstop { run, robots, by } => crate::estop::on_peer_run(s, &run, robots, &by),
        PeerNews::EstopCleared { by } => crate::estop::on_peer_cleared(s, &by),
        PeerNews::Deliver { robot, msg } => {
            if s.hub.is_online(&robot) {
                s.hub.send(&robot, *msg);
            }
        }
        PeerNews::Presence { robot, online } => s.hub.elsewhere.note(&robot, from, online),
        PeerNews::Alive => {}
        PeerNews::Live { frame } => {
            forget_if_over(s, &frame);
            s.hub.publish_text(frame);
        }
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
