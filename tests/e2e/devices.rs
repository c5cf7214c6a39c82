//! Agents on real PTYs and TCP sockets against the virtual devices: the faults an agent must
//! survive (LiDAR unplugged, mrc socket dropped, SIGTERM), and its start errors.

use crate::common;

use std::time::{Duration, Instant};

use common::{Killed, two_robots, wait_for};

use convoy_agent::runtime::{self, AgentConfig};
use convoy_proto::Preset;
use convoy_sim::devices::VirtualWorld;
use tokio::sync::watch;

fn follower_config(world: &VirtualWorld) -> AgentConfig {
    convoy_lab::virtual_convoy::agent_config(&world.endpoints()[1], false, Preset::Thesis.params())
}

fn follower_command(world: &VirtualWorld) -> (f64, f64) {
    world.with_engine(|e| e.robots[1].command())
}

/// The follower's agent (robot 1), once it drives; its stop, and the task.
async fn driving_follower(
    world: &VirtualWorld,
) -> (
    watch::Sender<bool>,
    tokio::task::JoinHandle<Result<runtime::AgentReport, runtime::AgentError>>,
) {
    let (stop_tx, mut stop_rx) = watch::channel(false);
    let agent = tokio::spawn(runtime::run(follower_config(world), async move {
        let _ = stop_rx.changed().await;
    }));
    assert!(
        wait_for(Duration::from_secs(30), || follower_command(world).0 > 0.05).await,
        "the follower never drove"
    );
    (stop_tx, agent)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lidar_unplugged_stops_the_robot_and_the_agent_resumes() {
    let world = two_robots(1.0, "unplug").await;
    let (stop_tx, agent) = driving_follower(&world).await;

    let unplugged_at = world.time_s();
    world.unplug_lidar(1);
    assert!(
        wait_for(Duration::from_secs(2), || follower_command(&world)
            == (0.0, 0.0))
        .await,
        "not stopped"
    );
    let stopped_after = world.time_s() - unplugged_at;
    eprintln!("stopped {stopped_after:.3} s of simulated time after the unplug");
    assert!(
        stopped_after <= 0.3,
        "stopped {stopped_after:.3} s of simulated time after the unplug"
    );
    // Stays stopped while blind: checked on every poll through 0.5 s of simulated time.
    let blind_from = world.time_s();
    let mut moved = false;
    let passed = wait_for(Duration::from_secs(30), || {
        moved |= follower_command(&world) != (0.0, 0.0);
        world.time_s() - blind_from >= 0.5
    })
    .await;
    assert!(passed, "the simulation did not advance 0.5 s");
    assert!(!moved, "the follower drove while its LiDAR was unplugged");

    world
        .plug_lidar(1)
        .unwrap_or_else(|e| panic!("replug: {e}"));
    assert!(
        wait_for(Duration::from_secs(30), || follower_command(&world).0
            > 0.05)
        .await,
        "did not resume"
    );
    let _ = stop_tx.send(true);
    let report = agent
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        report.lidar_losses >= 1 && report.lidar_stops >= 1,
        "{report:?}"
    );
    assert!(
        wait_for(Duration::from_millis(500), || follower_command(&world)
            == (0.0, 0.0))
        .await,
        "stopped again when the agent stopped"
    );
}

/// A LiDAR that stalls (still plugged in, answering, but sending no scan for 2 s, as a machine
/// too busy for its simulated world did to all four of `convoy demo`'s): the robot stops, and
/// the agent opens the same port again and resumes once scans come. Before the agent closed
/// its old link first, the port's exclusive lock (its own) kept every reopen out.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_lidar_stops_the_robot_and_the_agent_resumes_on_the_same_port() {
    let world = two_robots(1.0, "stall").await;
    let (stop_tx, agent) = driving_follower(&world).await;
    world.stall_lidar(1, true);
    assert!(
        wait_for(Duration::from_secs(5), || follower_command(&world)
            == (0.0, 0.0))
        .await,
        "not stopped while its LiDAR stalled"
    );
    let stalled_from = world.time_s();
    let passed = wait_for(Duration::from_secs(30), || {
        world.time_s() - stalled_from >= 2.0
    })
    .await;
    assert!(passed, "the simulation did not advance 2 s");
    world.stall_lidar(1, false);
    assert!(
        wait_for(Duration::from_secs(30), || follower_command(&world).0
            > 0.05)
        .await,
        "did not resume on the same port"
    );
    let _ = stop_tx.send(true);
    let report = agent
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(report.lidar_losses >= 1, "{report:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dropped_mrc_socket_reconnects_and_resumes() {
    let world = two_robots(2.0, "mrc-drop").await;
    let (stop_tx, agent) = driving_follower(&world).await;
    let queued_before = world.with_engine(|e| e.mrc[1].len());
    world.drop_mrc_connections(1);
    // New motorcmds arrive on a new connection.
    assert!(
        wait_for(Duration::from_secs(30), || world
            .with_engine(|e| e.mrc[1].len())
            > queued_before + 20)
        .await,
        "no commands after the drop"
    );
    assert!(
        wait_for(Duration::from_secs(30), || follower_command(&world).0 > 0.0).await,
        "the follower does not drive again after the reconnect"
    );
    let _ = stop_tx.send(true);
    let report = agent
        .await
        .unwrap_or_else(|e| panic!("{e}"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(report.mrc_reconnects >= 1, "{report:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_leaves_the_robot_commanded_to_zero() {
    let world = two_robots(2.0, "sigterm").await;
    let ep = world.endpoints()[1].clone();
    let log_dir = common::temp_dir("sigterm-logs");
    let mut child = Killed(
        std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
            .args(["agent", "--robot", "smr8", "--lidar"])
            .arg(&ep.lidar)
            .args(["--mrc", &ep.mrc.to_string()])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn agent: {e}")),
    );
    assert!(
        wait_for(Duration::from_secs(20), || follower_command(&world).0
            > 0.05)
        .await,
        "the follower never drove"
    );
    let status = std::process::Command::new("kill")
        .args(["-TERM", &child.0.id().to_string()])
        .status();
    assert!(status.is_ok_and(|s| s.success()));
    let mut exited = None;
    let until = Instant::now() + Duration::from_secs(5);
    while exited.is_none() && Instant::now() < until {
        exited = child.0.try_wait().ok().flatten();
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let exited = exited.unwrap_or_else(|| panic!("agent did not exit on SIGTERM"));
    assert!(exited.success(), "{exited:?}");
    assert!(
        wait_for(Duration::from_millis(500), || follower_command(&world)
            == (0.0, 0.0))
        .await
    );
    assert!(world.with_engine(|e| e.mrc[1].is_done()), "queue flushed");
    let _ = std::fs::remove_dir_all(&log_dir);
}

/// Runs `convoy agent` with `args` and returns (success, stderr lines).
fn agent_fails(args: &[&str]) -> (bool, Vec<String>) {
    let out = common::convoy(&[&["agent", "--robot", "smr8"][..], args].concat());
    let err = String::from_utf8_lossy(&out.stderr)
        .lines()
        .map(String::from)
        .collect();
    (out.status.success(), err)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agent_start_errors_are_one_clear_line() {
    let world = two_robots(1.0, "errors").await;
    let ep = world.endpoints()[1].clone();
    let lidar = ep.lidar.to_string_lossy().into_owned();
    let mrc = ep.mrc.to_string();
    let (lidar2, mrc2) = (lidar.clone(), mrc.clone());
    let results = tokio::task::spawn_blocking(move || {
        let wrong_path = agent_fails(&["--lidar", "/dev/does-not-exist", "--mrc", &mrc2]);
        let refused = agent_fails(&["--lidar", &lidar2, "--mrc", "127.0.0.1:1"]);
        (wrong_path, refused)
    })
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    for ((ok, lines), needle) in [
        (results.0, "no such device"),
        (results.1, "connection refused"),
    ] {
        assert!(!ok);
        assert_eq!(lines.len(), 1, "{lines:?}");
        assert!(lines[0].contains(needle), "{lines:?}");
    }

    // Busy: another process holds the port.
    let mut holder = Killed(
        std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
            .args(["agent", "--robot", "smr8", "--lidar", &lidar, "--mrc", &mrc])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("{e}")),
    );
    assert!(
        wait_for(Duration::from_secs(20), || follower_command(&world).0
            > 0.05)
        .await,
        "first agent never drove"
    );
    let busy =
        tokio::task::spawn_blocking(move || agent_fails(&["--lidar", &lidar, "--mrc", &mrc]))
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    assert!(!busy.0);
    assert_eq!(busy.1.len(), 1, "{:?}", busy.1);
    assert!(busy.1[0].contains("busy"), "{:?}", busy.1);
    let _ = holder.0.kill();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scip_probe_reads_the_sensor_description() {
    let world = two_robots(1.0, "probe").await;
    let lidar = world.endpoints()[1].lidar.clone();
    let out = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_convoy"))
            .arg("scip")
            .arg("probe")
            .arg(&lidar)
            .output()
    })
    .await
    .unwrap_or_else(|e| panic!("{e}"))
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(v["pp"]["AMIN"], "44");
    assert_eq!(v["pp"]["AFRT"], "384");
    assert_eq!(v["vv"]["FIRM"], "3.1.04(02/Aug./2007)");
    assert!(v["ii"]["TIME"].as_str().is_some_and(|t| t.len() == 6));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mrc_link_evals_streams_and_queues() {
    let world = two_robots(1.0, "mrc-link").await;
    let addr = world.endpoints()[1].mrc.to_string();
    let (mut w, mut rx) = convoy_agent::mrc::connect(&addr)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let mut odometry = 0;
    let v = w
        .eval(&mut rx, &["$odox", "$odoy", "$time"], |l| {
            if matches!(l, convoy_proto::smrcl::Reply::Odometry(_)) {
                odometry += 1;
            }
        })
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(v.len(), 3);
    assert!(
        (v[2] - world.epoch_s() - world.time_s()).abs() < 0.5,
        "{v:?}"
    );
    w.write(
        &convoy_proto::smrcl::Request::statement("fwd 0.1")
            .unwrap_or(convoy_proto::smrcl::Request::Empty),
    )
    .await
    .unwrap_or_else(|e| panic!("{e}"));
    let mut queued = false;
    let until = Instant::now() + Duration::from_secs(2);
    while !(queued && odometry > 0) && Instant::now() < until {
        if let Ok(Some(l)) = tokio::time::timeout(Duration::from_millis(200), rx.recv()).await {
            queued |= matches!(l, convoy_proto::smrcl::Reply::Queued(_));
            odometry += usize::from(matches!(l, convoy_proto::smrcl::Reply::Odometry(_)));
        }
    }
    assert!(queued, "no IDnn queued");
    assert!(odometry > 0, "the odometry stream is subscribed on connect");
}
