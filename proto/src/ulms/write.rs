//! One scan written as Mobotware's ulmsserver writes it, byte for byte (docs/protocols.md).

use std::io::Write as _;

use super::{Codec, beam_value};
use crate::geom::Pose2;
use crate::scan::ScanGeometry;

/// Where the sensor sits on the robot (`pos3d`, `rot3d`): metres in the robot's frame, and
/// roll (Omega), pitch (Phi) and yaw (Kappa) in radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Mount {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub omega_rad: f64,
    pub phi_rad: f64,
    pub kappa_rad: f64,
}

/// What one scan reply carries.
#[derive(Debug, Clone, Copy)]
pub struct ScanOut<'a> {
    /// The scan's number, counting up.
    pub serial: u64,
    /// When it was taken (Unix seconds).
    pub tod_s: f64,
    pub geometry: ScanGeometry,
    pub ranges_mm: &'a [u32],
    /// `maxValidRange`: the sensor's rated range (m).
    pub max_valid_m: f64,
    /// The robot's odometry pose and the sensor's mount, when the client asked for the pose.
    pub pose: Option<(Pose2, Mount)>,
}

/// C's `%g`: six significant digits, trailing zeros dropped, an exponent when the number is
/// below 1e-4 or from 1e6 on.
pub fn c_g(x: f64) -> String {
    const PRECISION: i32 = 6;
    if x == 0.0 || !x.is_finite() {
        return match x {
            v if v.is_nan() => "nan".into(),
            v if v.is_infinite() => if v > 0.0 { "inf" } else { "-inf" }.into(),
            v if v.is_sign_negative() => "-0".into(),
            _ => "0".into(),
        };
    }
    let sci = format!("{:.*e}", (PRECISION - 1) as usize, x);
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let strip = |s: &str| -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s.to_string()
        }
    };
    if (-4..PRECISION).contains(&exp) {
        strip(&format!("{:.*}", (PRECISION - 1 - exp) as usize, x))
    } else {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", strip(mantissa), exp.abs())
    }
}

/// `tod`: seconds and microseconds, as `%lu.%06lu`.
fn tod(tod_s: f64) -> String {
    let us = (tod_s.max(0.0) * 1e6).round() as u64;
    format!("{}.{:06}", us / 1_000_000, us % 1_000_000)
}

/// Appends `scan` to `out` in `codec`, each piece as ulmsserver sends it.
pub fn write_scan(out: &mut Vec<u8>, scan: &ScanOut<'_>, codec: Codec) {
    let g = &scan.geometry;
    let n = scan.ranges_mm.len();
    let first_deg = g.angle_min_rad.to_degrees();
    let step_deg = g.angle_increment_rad.to_degrees();
    let last_deg = first_deg + step_deg * n.saturating_sub(1) as f64;
    let _ = writeln!(
        out,
        "<scanget serial=\"{}\" interval=\"{}\" count=\"{n}\" tod=\"{}\" unit=\"mm\" min=\"{first_deg:4.2}\" max=\"{last_deg:4.2}\" codec=\"{}\" maxValidRange=\"{}\">",
        scan.serial,
        c_g(step_deg),
        tod(scan.tod_s),
        codec.name(),
        c_g(scan.max_valid_m),
    );
    if let Some((pose, m)) = scan.pose {
        let _ = writeln!(
            out,
            "<pose name=\"robot\" x=\"{:.3}\" y=\"{:.3}\" h=\"{:.3}\"/>",
            pose.x, pose.y, pose.heading_rad
        );
        let _ = writeln!(
            out,
            "<pos3d name=\"device\" x=\"{}\" y=\"{}\" z=\"{}\"/>",
            c_g(m.x_m),
            c_g(m.y_m),
            c_g(m.z_m)
        );
        let _ = writeln!(
            out,
            "<rot3d name=\"device\" Omega=\"{}\" Phi=\"{}\" Kappa=\"{}\"/>",
            c_g(m.omega_rad),
            c_g(m.phi_rad),
            c_g(m.kappa_rad)
        );
    }
    let _ = write!(
        out,
        "<bin size=\"{}\" codec=\"{}\">",
        n * codec.width(),
        codec.name()
    );
    for r in scan.ranges_mm {
        let [low, high] = beam_value(*r).to_le_bytes();
        match codec {
            Codec::Hex => {
                let _ = write!(out, "{low:02x}{high:02x}");
            }
            Codec::Bin => out.extend_from_slice(&[low, high]),
        }
    }
    out.extend_from_slice(b"</bin>\n</scanget>\n");
}
