//! How a simulated follower's series compare with a real one's: the thesis's per-step logs
//! (`full_logN.csv`, `control_logN.csv`) and our records read into the same steps, and their
//! distributions.

use convoy_proto::{FollowerRecord, FollowerState};
use serde::Serialize;

use crate::stats;

/// Table 10 (thesis section 8.3.2): the video metric per position, test A.
pub const TABLE_10_TEST_A_M: [f64; 3] = [0.192, 0.368, 0.614];
/// Table 10, the mean of tests A, B and C per position.
pub const TABLE_10_MEAN_ABC_M: [f64; 3] = [
    (0.192 + 0.192 + 0.260) / 3.0,
    (0.368 + 0.336 + 0.443) / 3.0,
    (0.614 + 0.674 + 0.710) / 3.0,
];
/// The steady e[0] the thesis measured following at 0.2 m/s with the scaled controller
/// (section 6.1.2; docs/thesis.md section 3).
pub const STEADY_E0_AT_0_2_M: f64 = 0.2217;

/// One control step of a follower, as both logs have it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The target's distance and angle; None when lost or on a fallback frame.
    pub target: Option<(f64, f64)>,
    pub cluster_size: Option<u32>,
    pub velocity_cmd_mps: f64,
    pub v_left_mps: f64,
    pub v_right_mps: f64,
}

/// A log that cannot be read, with the line.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("line {line}: {message}")]
    Row { line: usize, message: String },
    #[error("the full log has {full} rows and the control log {control}")]
    Lengths { full: usize, control: usize },
    #[error("missing column {0}")]
    Column(String),
}

/// One row of both logs: the full log's named columns, then the control log's.
pub type PairedRow = (Vec<f64>, Vec<f64>);

/// The named columns of both of a follower's logs (full and control), row by row; the two
/// must have as many rows.
pub fn paired_columns(
    full_csv: &str,
    full_names: &[&str],
    control_csv: &str,
    control_names: &[&str],
) -> Result<Vec<PairedRow>, LogError> {
    let full = columns(full_csv, full_names)?;
    let control = columns(control_csv, control_names)?;
    if full.len() != control.len() {
        return Err(LogError::Lengths {
            full: full.len(),
            control: control.len(),
        });
    }
    Ok(full.into_iter().zip(control).collect())
}

/// The thesis program's two logs of one follower, row by row.
pub fn read_thesis_logs(full_csv: &str, control_csv: &str) -> Result<Vec<Step>, LogError> {
    let rows = paired_columns(
        full_csv,
        &["Angle", "Distance", "ClusterSize", "Velocity_cmd"],
        control_csv,
        &["v_l", "v_r"],
    )?;
    Ok(rows
        .iter()
        .map(|(f, c)| {
            let (angle, distance, cluster) = (f[0], f[1], f[2]);
            let lost = distance == -1.0 || cluster == -1.0;
            Step {
                target: (!lost).then_some((distance, angle)),
                cluster_size: (cluster > 0.0).then_some(cluster as u32),
                velocity_cmd_mps: f[3],
                v_left_mps: c[0],
                v_right_mps: c[1],
            }
        })
        .collect())
}

/// The named columns of a CSV with a header, as numbers.
pub fn columns(text: &str, names: &[&str]) -> Result<Vec<Vec<f64>>, LogError> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::trim)
        .collect();
    let idx: Vec<usize> = names
        .iter()
        .map(|n| {
            header
                .iter()
                .position(|h| h == n)
                .ok_or_else(|| LogError::Column((*n).to_string()))
        })
        .collect::<Result<_, _>>()?;
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| {
            let cells: Vec<&str> = l.split(',').collect();
            idx.iter()
                .map(|&i| {
                    let cell = cells.get(i).map_or("", |c| c.trim());
                    cell.parse::<f64>().map_err(|_| LogError::Row {
                        line: k + 2,
                        message: format!("{cell:?} is not a number"),
                    })
                })
                .collect()
        })
        .collect()
}

/// Our follower records as the same steps (both programs log every step from their start).
pub fn from_records(records: &[FollowerRecord]) -> Vec<Step> {
    records
        .iter()
        .map(|r| {
            let seen = matches!(r.state, FollowerState::Tracking) && r.cluster_size > 0;
            Step {
                target: (seen && r.distance_m >= 0.0).then_some((r.distance_m, r.angle_deg)),
                cluster_size: (r.cluster_size > 0).then_some(r.cluster_size as u32),
                velocity_cmd_mps: r.velocity_cmd_mps,
                v_left_mps: r.v_left_mps,
                v_right_mps: r.v_right_mps,
            }
        })
        .collect()
}

/// Mean, spread and percentiles of one series.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Distribution {
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
    pub p5: f64,
    pub p50: f64,
    pub p95: f64,
}

impl Distribution {
    pub fn of(values: &[f64]) -> Self {
        let sorted = stats::sorted(values);
        Self {
            n: sorted.len(),
            mean: stats::mean(&sorted),
            sd: stats::std(&sorted),
            p5: stats::quantile_sorted(&sorted, 0.05),
            p50: stats::quantile_sorted(&sorted, 0.5),
            p95: stats::quantile_sorted(&sorted, 0.95),
        }
    }
}

/// The distributions of one follower's series.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SeriesStats {
    pub distance_m: Distribution,
    pub angle_deg: Distribution,
    pub cluster_size: Distribution,
    pub velocity_cmd_mps: Distribution,
    pub v_left_mps: Distribution,
    pub v_right_mps: Distribution,
    /// Share of steps without a target (lost or fallback).
    pub unseen_fraction: f64,
}

impl SeriesStats {
    pub fn of(steps: &[Step]) -> Self {
        let seen: Vec<(f64, f64)> = steps.iter().filter_map(|s| s.target).collect();
        let pick = |f: fn(&Step) -> f64| Distribution::of(&steps.iter().map(f).collect::<Vec<_>>());
        let clusters: Vec<f64> = steps
            .iter()
            .filter_map(|s| s.cluster_size.map(f64::from))
            .collect();
        Self {
            distance_m: Distribution::of(&seen.iter().map(|t| t.0).collect::<Vec<_>>()),
            angle_deg: Distribution::of(&seen.iter().map(|t| t.1).collect::<Vec<_>>()),
            cluster_size: Distribution::of(&clusters),
            velocity_cmd_mps: pick(|s| s.velocity_cmd_mps),
            v_left_mps: pick(|s| s.v_left_mps),
            v_right_mps: pick(|s| s.v_right_mps),
            unseen_fraction: if steps.is_empty() {
                0.0
            } else {
                (steps.len() - seen.len()) as f64 / steps.len() as f64
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FULL: &str = "Time,Angle,Distance,Robot_X,Robot_Y,Robot_Heading_deg,Centroid_X,Centroid_Y,ClusterSize,Velocity_cmd\n\
        1.0,-1.62,0.385,0,0,0,0.385,-0.011,105,0.400\n\
        1.1,-1.00,-1.000,0,0,0,0,0,0,0.000\n\
        1.2,2.00,0.400,0,0,0,0.4,0.0,-1,0.160\n";
    const CONTROL: &str = "Time,v_l,v_r,u0,u1,u2,e0,e1,e2\n1.0,0.401,0.399,0.4,0,0,0,0,0\n1.1,0,0,0,0,0,0,0,0\n1.2,0.161,0.159,0.16,0,0,0,0,0\n";

    #[test]
    fn thesis_logs_read_into_steps_with_lost_and_fallback_frames_unseen() {
        let steps = read_thesis_logs(FULL, CONTROL).unwrap();
        assert_eq!(steps.len(), 3);
        assert_eq!(steps[0].target, Some((0.385, -1.62)));
        assert_eq!((steps[1].target, steps[2].target), (None, None));
        assert_eq!(steps[0].cluster_size, Some(105));
        let s = SeriesStats::of(&steps);
        assert!((s.unseen_fraction - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.velocity_cmd_mps.mean - 0.56 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn bad_logs_name_the_line_or_column() {
        let bad = FULL.replace(",105,", ",many,");
        let e = read_thesis_logs(&bad, CONTROL).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        let e = read_thesis_logs("Time,Angle\n", CONTROL)
            .unwrap_err()
            .to_string();
        assert!(e.contains("Distance"), "{e}");
        let short = CONTROL.lines().take(2).collect::<Vec<_>>().join("\n");
        assert!(matches!(
            read_thesis_logs(FULL, &short),
            Err(LogError::Lengths { .. })
        ));
    }
}
