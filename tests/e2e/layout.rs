//! The layout holds: the follower core pulls in no async runtime, serial port or WebSocket
//! crate, the robot's build (no default features) no server, SQLite or zip, and no two source
//! files of a crate import each other, directly or around a circle (and at most two of the
//! server's run back up its floors), and docs/architecture.md's
//! codemap names every module of every crate.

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
    // server/src's floors: rules < model, error < store < state < services < http < lib.rs.
    let back_up: usize = text
        .lines()
        .find_map(|l| l.strip_suffix(" server imports back up its floors"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no back-up count in {text}"));
    assert!(
        back_up <= 2,
        "{back_up} server imports run back up its floors:\n{text}"
    );
}

/// The modules of the crate whose sources are in `src` (relative to the workspace), as paths
/// (`smrcl::deadman`): every .rs file but lib.rs, main.rs and unit-test files (`tests.rs`).
fn modules_on_disk(src: &Path) -> std::collections::BTreeSet<String> {
    let mut out = std::collections::BTreeSet::new();
    let mut dirs = vec![src.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                dirs.push(path);
                continue;
            }
            let Ok(rel) = path.strip_prefix(src) else {
                continue;
            };
            let rel = rel.to_string_lossy().replace('\\', "/");
            let Some(stem) = rel.strip_suffix(".rs") else {
                continue;
            };
            if ["lib", "main"].contains(&stem) || stem == "tests" || stem.ends_with("/tests") {
                continue;
            }
            let module = stem.strip_suffix("/mod").unwrap_or(stem);
            out.insert(module.replace('/', "::"));
        }
    }
    out
}

/// docs/architecture.md's codemap: per crate's source folder, the modules it names.
fn codemap() -> Vec<(String, std::collections::BTreeSet<String>)> {
    let doc = std::fs::read_to_string(Path::new(ROOT).join("docs/architecture.md"))
        .unwrap_or_else(|e| panic!("docs/architecture.md: {e}"));
    let section = doc
        .split("\n## Codemap\n")
        .nth(1)
        .and_then(|s| s.split("\n## ").next())
        .unwrap_or_else(|| panic!("docs/architecture.md has no ## Codemap section"));
    let mut crates: Vec<(String, std::collections::BTreeSet<String>)> = Vec::new();
    for line in section.lines() {
        if let Some(heading) = line.strip_prefix("### ") {
            // ### `convoy-proto`: `proto/src/`
            let dir = heading
                .rsplit('`')
                .nth(1)
                .unwrap_or_else(|| panic!("codemap heading without a folder: {line}"));
            crates.push((dir.trim_end_matches('/').to_string(), Default::default()));
        } else if let Some(row) = line.strip_prefix("| `") {
            let module = row.split('`').next().unwrap_or_default();
            let Some((_, modules)) = crates.last_mut() else {
                panic!("codemap row before any crate: {line}")
            };
            modules.insert(module.to_string());
        }
    }
    crates
}

#[test]
fn the_codemap_names_every_module_and_only_those() {
    let map = codemap();
    let manifest = std::fs::read_to_string(Path::new(ROOT).join("Cargo.toml"))
        .unwrap_or_else(|e| panic!("Cargo.toml: {e}"));
    let members: Vec<&str> = manifest
        .lines()
        .find_map(|l| l.strip_prefix("members = ["))
        .unwrap_or_else(|| panic!("Cargo.toml has no members line"))
        .trim_end_matches(']')
        .split(',')
        .map(|m| m.trim().trim_matches('"'))
        .collect();
    let mut folders: Vec<String> = members.iter().map(|m| format!("{m}/src")).collect();
    folders.push("src".into());
    let named: Vec<&String> = map.iter().map(|(dir, _)| dir).collect();
    for folder in &folders {
        assert!(
            named.contains(&folder),
            "docs/architecture.md's codemap has no crate for {folder}/ (it has {named:?})"
        );
    }
    for (dir, modules) in &map {
        let on_disk = modules_on_disk(&Path::new(ROOT).join(dir));
        let missing: Vec<&String> = on_disk.difference(modules).collect();
        let gone: Vec<&String> = modules.difference(&on_disk).collect();
        assert!(
            missing.is_empty() && gone.is_empty(),
            "docs/architecture.md's codemap of {dir}/: not named {missing:?}; named but not there {gone:?}"
        );
    }
}
