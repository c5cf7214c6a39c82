//! The virtual `ulmsserver`: the robot's scans resampled to the thesis's 512-beam layout and
//! written as Mobotware's ulmsserver writes them (`convoy_proto::ulms`), in HEX or BIN, with
//! the pose when asked, to every client that sent `scanpush cmd='scanget ...'` (once for a
//! plain `scanget`), ten times a second.

use std::sync::Arc;

use convoy_proto::ScanGeometry;
use convoy_proto::ulms::{Mount, ScanOut, ScanRequest, write_scan};
use tokio::sync::mpsc;

use crate::engine::Engine;

/// Which URG reading (index into the 682 of steps 44..725) each beam of `to` reads: the
/// nearest step, as the laser server's fixed layout picks from the sensor's finer one.
pub fn resample_indices(from: &ScanGeometry, to: &ScanGeometry) -> Vec<usize> {
    (0..to.count)
        .map(|i| {
            let angle = to.angle_min_rad + to.angle_increment_rad * i as f64;
            let k = ((angle - from.angle_min_rad) / from.angle_increment_rad).round();
            (k.max(0.0) as usize).min(from.count.saturating_sub(1))
        })
        .collect()
}

/// A client of the virtual ulmsserver and how it wants its scans.
#[derive(Debug)]
pub(super) struct Subscriber {
    pub tx: mpsc::Sender<Arc<[u8]>>,
    /// Every scan (`scanpush`), or the next one only (`scanget`).
    pub push: bool,
    pub req: ScanRequest,
}

/// Robot `i`'s scan as the virtual ulmsserver writes it: 512 beams from the URG's readings,
/// the time on mrc's clock, and (when asked) the robot's odometry pose and the sensor's mount
/// from the robot's profile.
fn reply(
    engine: &Engine,
    i: usize,
    beams_mm: &[u32],
    serial: u64,
    epoch_s: f64,
    req: ScanRequest,
) -> Arc<[u8]> {
    let pose = req.pose.then(|| {
        let robot = engine.robots.get(i);
        let offset = robot.map(|r| r.spec.lidar.offset).unwrap_or_default();
        let mount = Mount {
            x_m: engine.lidar.mount_x_m + offset.x_m,
            y_m: offset.y_m,
            kappa_rad: offset.yaw_deg.to_radians(),
            ..Mount::default()
        };
        (robot.map(|r| r.odom).unwrap_or_default(), mount)
    });
    let mut out = Vec::with_capacity(2600);
    write_scan(
        &mut out,
        &ScanOut {
            serial,
            tod_s: epoch_s + engine.time_s(),
            geometry: ScanGeometry::thesis_512(),
            ranges_mm: beams_mm,
            max_valid_m: MAX_VALID_M,
            pose,
        },
        req.codec,
    );
    out.into()
}

/// The URG-04LX's rated range, which ulmsserver gives as `maxValidRange` (m).
const MAX_VALID_M: f64 = 4.0;

/// Sends robot `i`'s scan (its URG readings `urg_mm`) to every subscriber, each in the way it
/// asked; a client that does not read loses scans, a closed one or one that asked for a single
/// scan is dropped.
pub(super) fn publish(
    engine: &Engine,
    i: usize,
    urg_mm: &[u32],
    resample: &[usize],
    serial: u64,
    epoch_s: f64,
    subs: &mut Vec<Subscriber>,
) {
    let beams: Vec<u32> = resample
        .iter()
        .map(|k| urg_mm.get(*k).copied().unwrap_or(0))
        .collect();
    let mut written: Vec<(ScanRequest, Arc<[u8]>)> = Vec::new();
    subs.retain(|s| {
        let bytes = match written.iter().find(|(r, _)| *r == s.req) {
            Some((_, b)) => b.clone(),
            None => {
                let b = reply(engine, i, &beams, serial, epoch_s, s.req);
                written.push((s.req, b.clone()));
                b
            }
        };
        let sent = s.tx.try_send(bytes);
        s.push && !matches!(sent, Err(mpsc::error::TrySendError::Closed(_)))
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_512_beams_read_the_nearest_urg_steps() {
        let idx = resample_indices(&ScanGeometry::urg04lx(), &ScanGeometry::thesis_512());
        assert_eq!(idx.len(), 512);
        // -90 deg is step 384 - 256 = 128, index 84; straight ahead (beam 250, 0 deg) step 384.
        assert_eq!(idx[0], 84);
        assert_eq!(idx[250], 384 - 44);
        assert!(idx.windows(2).all(|w| w[1] >= w[0]));
    }
}
