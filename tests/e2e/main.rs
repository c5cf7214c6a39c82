//! The workspace's end-to-end tests, one binary (a module a concern): the real `convoy` binary,
//! virtual devices on pseudo-terminals and TCP, a real server, browser and PostgreSQL.
//! `cargo test --test e2e MODULE::` runs one module.

mod common;

mod access_edges;
mod api_fuzz;
mod browser;
mod crash_durability;
mod deadman;
mod demo;
mod devices;
mod devices_vs_lockstep;
mod disk_full;
mod doctor;
mod drawn_route;
mod foxglove_live;
mod hand;
mod intake_flood;
mod lab;
mod layout;
mod metrics;
mod mrc_flood;
mod odometry_tables;
mod recording;
mod replica_failover;
mod reproduce_thesis;
mod scip_decode;
mod server_e2e;
mod smr_programs;
mod tcp_lidar;
mod thesis_replay;
mod tokens_live;
mod ulms;
mod v2_follower;
mod video_import;
