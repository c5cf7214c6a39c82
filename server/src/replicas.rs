//! Acting on the other replicas' news ([`crate::peers`]): their e-stops reach the robots connected here, their parameter pushes too, and their live news this replica's viewers.

use crate::Shared;
use crate::peers::PeerNews;

/// Until the server stops; nothing to do without replicas (a SQLite store).
pub async fn follow(s: Shared) {
    let Some(mut news) = crate::peers::news(&s.store, s.replica) else {
        return;
    };
    while let Some(n) = news.recv().await {
        match n {
            PeerNews::HallEstop { source, by } => crate::estop::on_peer_hall(&s, source, &by).await,
            PeerNews::RunEstop { run, robots, by } => {
                crate::estop::on_peer_run(&s, &run, robots, &by);
            }
            PeerNews::EstopCleared { by } => crate::estop::on_peer_cleared(&s, &by),
            PeerNews::Params {
                run,
                version,
                robots,
                params,
            } => crate::runs::send_params(&s, &run, version, &robots, &params),
            PeerNews::Live { frame } => s.hub.publish_text(frame),
        }
    }
}
