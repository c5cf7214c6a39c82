//! The layout holds: the follower core pulls in no async runtime, serial port or WebSocket
//! crate, the robot's build (no default features) no server, SQLite or zip, and no two source
//! files of a crate import each other, directly or around a circle.

use std::path::Path;
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

#[test]
fn the_follower_core_has_no_io_dependencies() {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree",
            "-p",
            "convoy-follower",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .current_dir(ROOT)
        .output()
        .unwrap_or_else(|e| panic!("cargo tree: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    assert!(tree.contains("convoy-proto"), "{tree}");
    for banned in [
        "tokio",
        "mio",
        "serialport",
        "tungstenite",
        "axum",
        "rusqlite",
    ] {
        let found: Vec<&str> = tree.lines().filter(|l| l.starts_with(banned)).collect();
        assert!(found.is_empty(), "convoy-follower depends on {found:?}");
    }
}

#[test]
fn the_robot_build_has_no_server_sqlite_or_zip() {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree",
            "-p",
            "convoy",
            "--no-default-features",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .current_dir(ROOT)
        .output()
        .unwrap_or_else(|e| panic!("cargo tree: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    assert!(tree.contains("convoy-agent"), "{tree}");
    for banned in ["axum", "rusqlite", "zip", "convoy-server", "convoy-sim"] {
        let found: Vec<&str> = tree
            .lines()
            .filter(|l| l.split_whitespace().next() == Some(banned))
            .collect();
        assert!(found.is_empty(), "the robot build depends on {found:?}");
    }
}

#[test]
fn no_source_files_import_each_other() {
    let out = Command::new("python3")
        .arg(Path::new(ROOT).join("scripts/import-cycles.py"))
        .output()
        .unwrap_or_else(|e| panic!("python3: {e}"));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("0 import circles"),
        "{text}"
    );
}
