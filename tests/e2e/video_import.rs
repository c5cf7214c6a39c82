//! `convoy analyze video` on a synthetic LoggerPro export with known answers.

use crate::common;

use common::{convoy, convoy_json, f, temp_dir};

fn comma(v: f64) -> String {
    format!("{v:.4}").replace('.', ",")
}

#[test]
fn synthetic_export_gives_known_tables() {
    // Leader on y = 0; follower 1 beside it on y = 0.2; follower 2 on y = -0.1, hidden on
    // the last 20 rows. Recorded on a square whose corner measured 60 degrees, so the
    // exported coordinates are sheared: p_video = S^-1 p.
    let t = 60f64.to_radians();
    let to_video = |x: f64, y: f64| (x - y / t.tan(), y / t.sin());
    let mut csv = String::from(
        "\"Videoanalyse: Tid (s)\";\"Videoanalyse: X (m)\";\"Videoanalyse: Y (m)\";\"Videoanalyse: X 2 (m)\";\"Videoanalyse: Y 2 (m)\";\"Videoanalyse: X 3 (m)\";\"Videoanalyse: Y 3 (m)\"\n",
    );
    for i in 0..200 {
        let x = i as f64 * 0.02;
        let (lx, ly) = to_video(x, 0.0);
        let (ax, ay) = to_video(x, 0.2);
        let third = if i >= 180 {
            ";".to_string()
        } else {
            let (bx, by) = to_video(x, -0.1);
            format!("{};{}", comma(bx), comma(by))
        };
        csv.push_str(&format!(
            "{};{};{};{};{};{}\n",
            comma(i as f64 / 30.0),
            comma(lx),
            comma(ly),
            comma(ax),
            comma(ay),
            third
        ));
    }
    let dir = temp_dir("video");
    let file = dir.join("testX.csv");
    std::fs::write(&file, csv).unwrap_or_default();
    let r = convoy_json(&[
        "analyze",
        "video",
        file.to_str().unwrap_or_default(),
        "--skew-deg",
        "60",
        "--json",
    ]);
    assert_eq!(r["tracks"], 3);
    let vs_leader = &r["vs_leader"];
    assert_eq!(vs_leader[0]["position"], 1);
    assert!((f(&vs_leader[0], &["mean"]) - 0.2).abs() < 1e-3, "{r}");
    assert!(f(&vs_leader[0], &["std"]).abs() < 1e-3, "{r}");
    // Follower 2 covers x in [0, 3.58] in 180 rows, the leader [0, 3.98] in 200: resampled by
    // index, the along-track offset grows linearly from 0 to 0.4 m.
    let s = &vs_leader[1];
    assert!((f(s, &["min"]) - 0.1).abs() < 1e-3, "{r}");
    assert!((f(s, &["max"]) - 0.4f64.hypot(0.1)).abs() < 2e-3, "{r}");
    assert!(
        (f(&r["vs_predecessor"][1], &["min"]) - 0.3).abs() < 1e-3,
        "{r}"
    );
    assert!(
        (f(&r["cross_track_vs_leader"][0], &["mean"]) - 0.2).abs() < 1e-3,
        "{r}"
    );
    assert!(
        (f(&r["cross_track_vs_leader"][1], &["max"]) - 0.1).abs() < 1e-3,
        "{r}"
    );

    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "\"t\";\"X\";\"Y\"\n0;1,0;zz\n").unwrap_or_default();
    let out = convoy(&[
        "analyze",
        "video",
        bad.to_str().unwrap_or_default(),
        "--skew-deg",
        "90",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 2"));
    let _ = std::fs::remove_dir_all(&dir);
}
