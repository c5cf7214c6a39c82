//! The simulated convoy: world, dynamics, URG-04LX model, SMR-CL interpreter, lockstep runner.
//!
//! # Layout
//! - [`rng`]: deterministic random numbers (same seed, same run).
//! - [`world`]: walls, robot bodies, ray casting, collisions.
//! - [`dynamics`]: wheel plant G(s), ground truth, encoders and odometry.
//! - [`lidar`]: the URG-04LX model.
//! - [`profile`]: robot profiles (`--robots`) into simulated robots, with their spread.
//! - [`scenario`]: the thesis route and world, the straight route, the start line.
//! - [`engine`]: the world stepping at 100 Hz with every robot's mrc queue; shared by both runners.
//! - [`devices`]: the virtual URG-04LX (PTY) and mrc (TCP) behind which the engine runs in real time.
//! - [`lockstep`]: the runner that calls the follower core directly every 100 ms.
//! - [`recording`]: a lockstep run as a recording (run.mcap), ground truth included.
//! - [`sweep`]: every ordering of the robots over several seeds, in parallel (rayon).

pub mod devices;
pub mod dynamics;
pub mod engine;
pub mod lidar;
pub mod lockstep;
pub mod profile;
pub mod recording;
pub mod rng;
pub mod scenario;
pub mod sweep;
pub mod world;
