//! The layout holds: the follower core pulls in no async runtime, serial port or WebSocket
//! crate, the robot's build (no default features) no server, SQLite or zip, and no two source
//! files of a crate import each other, directly or around a circle.

use std::path::Path;
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// `cargo tree` of one package's normal dependencies, one crate a line.
fn cargo_tree(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO"))
        .arg("tree")
        .args(args)
        .args(["-e", "normal", "--prefix", "none"])
        .current_dir(ROOT)
        .output()
        .unwrap_or_else(|e| panic!("cargo tree: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn the_follower_core_has_no_io_dependencies() {
    let tree = cargo_tree(&["-p", "convoy-follower"]);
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
    let tree = cargo_tree(&["-p", "convoy", "--no-default-features"]);
    assert!(tree.contains("convoy-agent"), "{tree}");
    for banned in [
        "axum",
        "rusqlite",
        "tokio-postgres",
        "zip",
        "convoy-server",
        "convoy-sim",
    ] {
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
