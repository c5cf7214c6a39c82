//! Overhead-video tracks exported by LoggerPro, scored as the thesis does (docs/thesis.md section 8).

use convoy_proto::Vec2;
use serde::{Deserialize, Serialize};

use crate::path::{Polyline, resample_by_index};
use crate::stats::{Summary, round3, summarize};

/// A video CSV that cannot be read, with the line it failed on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct VideoError {
    pub line: usize,
    pub message: String,
}

/// One robot's track in the video: its visible samples, skew corrected, in row order.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoTracks {
    pub tracks: Vec<Vec<Vec2>>,
}

fn parse_cell(cell: &str) -> Option<Result<f64, String>> {
    let c = cell.trim().trim_matches('"').trim();
    if c.is_empty() {
        return None;
    }
    Some(
        c.replace(',', ".")
            .parse::<f64>()
            .map_err(|_| format!("{c:?} is not a number")),
    )
}

/// Parses LoggerPro's export: `;` separated, decimal commas, a quoted header, then a time
/// column and one X/Y pair per robot in convoy order; empty cells where a robot is not visible.
/// Applies the skew correction p = S p_video with S = [[1, cos t], [0, sin t]].
pub fn parse(text: &str, skew_deg: f64) -> Result<VideoTracks, VideoError> {
    let (s, c) = skew_deg.to_radians().sin_cos();
    let mut tracks: Vec<Vec<Vec2>> = Vec::new();
    let mut columns: Option<usize> = None;
    // The csv crate reads the rows: quoted cells (the header's names may hold `;`), blank
    // lines, a ragged last row.
    let mut reader = csv::ReaderBuilder::new()
        .delimiter(b';')
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes());
    for row in reader.records() {
        let row = row.map_err(|e| VideoError {
            line: e.position().map_or(0, |p| p.line() as usize),
            message: e.to_string(),
        })?;
        let line_no = row.position().map_or(0, |p| p.line() as usize);
        if row.iter().all(|c| c.trim().is_empty()) {
            continue;
        }
        let cells: Vec<&str> = row.iter().collect();
        let first = parse_cell(cells[0]);
        let is_header = matches!(first, Some(Err(_))) && columns.is_none();
        if is_header {
            if cells.len() < 3 || !(cells.len() - 1).is_multiple_of(2) {
                return Err(VideoError {
                    line: line_no,
                    message: format!(
                        "expected a time column and X/Y pairs, got {} columns",
                        cells.len()
                    ),
                });
            }
            columns = Some(cells.len());
            tracks = vec![Vec::new(); (cells.len() - 1) / 2];
            continue;
        }
        let Some(width) = columns else {
            return Err(VideoError {
                line: line_no,
                message: "data before the header".into(),
            });
        };
        if let Some(Err(m)) = first {
            return Err(VideoError {
                line: line_no,
                message: m,
            });
        }
        for (k, track) in tracks.iter_mut().enumerate() {
            let x = cells.get(1 + 2 * k).and_then(|v| parse_cell(v));
            let y = cells.get(2 + 2 * k).and_then(|v| parse_cell(v));
            match (x, y) {
                (Some(Ok(x)), Some(Ok(y))) => track.push(Vec2::new(x + y * c, y * s)),
                (Some(Err(m)), _) | (_, Some(Err(m))) => {
                    return Err(VideoError {
                        line: line_no,
                        message: m,
                    });
                }
                _ => {}
            }
        }
        if cells.len() > width {
            return Err(VideoError {
                line: line_no,
                message: format!("{} columns, header has {width}", cells.len()),
            });
        }
    }
    if tracks.is_empty() {
        return Err(VideoError {
            line: 0,
            message: "no header found".into(),
        });
    }
    Ok(VideoTracks { tracks })
}

/// One row of the thesis tables.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PositionRow {
    pub position: usize,
    #[serde(flatten)]
    pub summary: Summary,
}

/// `convoy analyze video --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VideoReport {
    pub tracks: usize,
    pub vs_leader: Vec<PositionRow>,
    pub vs_predecessor: Vec<PositionRow>,
    pub cross_track_vs_leader: Vec<PositionRow>,
}

/// Resample each track to 500 points by index; error = distance between i-th points
/// (Table 10 against the leader, Table 11 against the predecessor); plus cross-track.
pub fn report(v: &VideoTracks) -> VideoReport {
    let resampled: Vec<Vec<Vec2>> = v.tracks.iter().map(|t| resample_by_index(t, 500)).collect();
    let pairwise = |a: usize, b: usize| -> Summary {
        let d: Vec<f64> = resampled[a]
            .iter()
            .zip(&resampled[b])
            .map(|(p, q)| p.dist(*q))
            .collect();
        summarize(&d).rounded()
    };
    let leader_path = Polyline::new(v.tracks.first().cloned().unwrap_or_default(), 0.0);
    let rows = |f: &dyn Fn(usize) -> Summary| -> Vec<PositionRow> {
        (1..v.tracks.len())
            .map(|k| PositionRow {
                position: k,
                summary: f(k),
            })
            .collect()
    };
    VideoReport {
        tracks: v.tracks.len(),
        vs_leader: rows(&|k| pairwise(k, 0)),
        vs_predecessor: rows(&|k| pairwise(k, k - 1)),
        cross_track_vs_leader: rows(&|k| {
            let d: Vec<f64> = v.tracks[k]
                .iter()
                .map(|p| leader_path.distance(*p))
                .collect();
            let s = summarize(&d);
            Summary {
                mean: round3(s.mean),
                ..s.rounded()
            }
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_header_cells_may_hold_the_separator() {
        let text = "\"Time (s)\";\"X; robot 1\";\"Y; robot 1\"\n0,1;1,0;2,0\n\n0,2;1,5;\n";
        let v = parse(text, 90.0).unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(v.tracks.len(), 1);
        assert_eq!(
            v.tracks[0].len(),
            1,
            "a robot without both coordinates is not visible"
        );
        assert!((v.tracks[0][0].x - 1.0).abs() < 1e-9 && (v.tracks[0][0].y - 2.0).abs() < 1e-9);
    }

    /// A synthetic export with known answers: the leader on y = 0, follower 1 beside it on
    /// y = 0.1, follower 2 on y = 0.3 and hidden for the first 10 rows.
    fn synthetic(rows: usize) -> String {
        let mut s = String::from(
            "\"Videoanalyse: Tid (s)\";\"Videoanalyse: X (m)\";\"Videoanalyse: Y (m)\";\"Videoanalyse: X 2 (m)\";\"Videoanalyse: Y 2 (m)\";\"Videoanalyse: X 3 (m)\";\"Videoanalyse: Y 3 (m)\"\n",
        );
        for i in 0..rows {
            let t = i as f64 * 0.1;
            let x = i as f64 * 0.01;
            // Robot 3 is not visible on the first 10 rows.
            let third = if i < 10 {
                ";".to_string()
            } else {
                format!("{};{}", fmt(x), fmt(0.3))
            };
            s.push_str(&format!(
                "{};{};{};{};{};{}\n",
                fmt(t),
                fmt(x),
                fmt(0.0),
                fmt(x),
                fmt(0.1),
                third
            ));
        }
        s
    }

    fn fmt(v: f64) -> String {
        format!("{v:.4}").replace('.', ",")
    }

    #[test]
    fn known_answers_without_skew() {
        let v = parse(&synthetic(101), 90.0).unwrap();
        assert_eq!(v.tracks.len(), 3);
        assert_eq!(v.tracks[2].len(), 91);
        let r = report(&v);
        // Follower 1: always 0.1 m beside the leader at the same index.
        assert_eq!(r.vs_leader[0].summary.mean, 0.1);
        assert_eq!(r.vs_leader[0].summary.std, 0.0);
        assert_eq!(r.cross_track_vs_leader[0].summary.mean, 0.1);
        assert_eq!(r.cross_track_vs_leader[1].summary.mean, 0.3);
        // Follower 2 starts 10 rows late: resampled by its own index it spans x 0.1..1.0 while
        // the leader spans 0..1.0, so the along-track part goes from 0.1 m to 0 linearly.
        let s = r.vs_leader[1].summary;
        assert!((s.max - (0.1f64.hypot(0.3))).abs() < 1e-3, "{s:?}");
        assert_eq!(s.min, 0.3);
        assert_eq!(r.vs_predecessor[1].summary.min, 0.2);
    }

    #[test]
    fn skew_correction_shears_x_by_y() {
        let text = "\"t\";\"X\";\"Y\";\"X 2\";\"Y 2\"\n0;0;1;1;1\n";
        let v = parse(text, 87.58).unwrap();
        let p = v.tracks[0][0];
        assert!((p.x - 87.58f64.to_radians().cos()).abs() < 1e-12);
        assert!((p.y - 87.58f64.to_radians().sin()).abs() < 1e-12);
    }

    #[test]
    fn bad_cells_name_the_line() {
        let e = parse("\"t\";\"X\";\"Y\"\n0;abc;1\n", 90.0).unwrap_err();
        assert_eq!(e.line, 2);
        assert!(parse("", 90.0).is_err());
        assert!(parse("\"t\";\"X\"\n", 90.0).is_err());
    }
}
