//! What the server does, on its state and store: runs and every change of their state, the
//! supervisor, the e-stop at work, the leader driven by hand, the hall's monitor, each agent's session, recordings and
//! robots' log files, the audit trail, tokens kept, replicas and the Foxglove live feed.

pub mod agent_session;
pub mod audit;
pub mod estop;
pub mod foxglove;
pub mod halt;
pub mod hand;
pub mod logins;
pub mod monitor;
pub mod peers;
pub mod record_state;
pub mod recording;
pub mod replicas;
pub mod robot_logs;
pub mod runs;
pub mod supervisor;
pub mod token_book;
