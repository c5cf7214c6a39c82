//! `convoy scip decode` on the real URG-04LX capture, and on a corrupted copy of it.

use crate::common;

use common::{convoy, temp_dir};
use serde_json::Value;

fn capture_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("proto/tests/fixtures/session-vv-pp-ii-bm-gd.txt")
}

fn decode(path: &std::path::Path) -> Vec<Value> {
    let out = convoy(&[
        "scip",
        "decode",
        path.to_str().unwrap_or_default(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

#[test]
fn real_capture_decodes() {
    let replies = decode(&capture_path());
    let gd = replies
        .iter()
        .find(|r| r["command"] == "GD0044072501")
        .cloned()
        .unwrap_or_default();
    assert_eq!(gd["status"], "00");
    assert_eq!(gd["timestamp"], 6_968_830);
    assert_eq!(gd["error"], Value::Null);
    let values = gd["values"].as_array().cloned().unwrap_or_default();
    assert_eq!(values.len(), 682);
    assert_eq!(values[..3], [392, 392, 391]);
    assert_eq!(
        values
            .iter()
            .filter(|v| v.as_u64().is_some_and(|v| v < 20))
            .count(),
        101
    );
    let vv = replies
        .iter()
        .find(|r| r["command"] == "VV")
        .cloned()
        .unwrap_or_default();
    assert_eq!(vv["timestamp"], Value::Null);
}

#[test]
fn checksum_failure_is_reported_and_decoding_goes_on() {
    let text = std::fs::read_to_string(capture_path()).unwrap_or_default();
    // Corrupt one character of the first GD data line.
    let corrupted = text.replacen("06806806706105m", "06806806706105n", 1);
    assert_ne!(text, corrupted);
    let dir = temp_dir("scip-corrupt");
    let path = dir.join("capture.txt");
    std::fs::write(&path, format!("{corrupted}VV\n00P\nVEND:x;O\n\n")).unwrap_or_default();
    let replies = decode(&path);
    let gd = replies
        .iter()
        .find(|r| r["command"] == "GD0044072501")
        .cloned()
        .unwrap_or_default();
    assert!(
        gd["error"].as_str().is_some_and(|e| e.contains("checksum")),
        "{gd}"
    );
    assert_eq!(gd["values"], Value::Null);
    let last = replies.last().cloned().unwrap_or_default();
    assert_eq!(
        last["command"], "VV",
        "decoding went on after the bad reply"
    );
    assert_eq!(last["error"], Value::Null, "{last}");
    let _ = std::fs::remove_dir_all(&dir);
}
