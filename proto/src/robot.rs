//! The robot's geometry, defined once: footprint, wheel base, LiDAR mount and the rear plate
//! another robot's LiDAR sees (docs/thesis.md section 1). Every crate and the dashboard (through
//! `GET /api/robot`) take these numbers from here.

use serde::Serialize;

use crate::geom::Footprint;

/// One kind of robot, in its own frame (origin at the wheel-axle midpoint, x forward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RobotGeometry {
    pub name: &'static str,
    /// The body's outline.
    pub footprint: Footprint,
    /// Distance between the wheels' contact points.
    pub wheel_base_m: f64,
    /// The LiDAR's position ahead of the axle (on the centre line).
    pub lidar_x_m: f64,
    /// What another robot's LiDAR sees of this one at the laser's height: its rear plate.
    pub plate: Footprint,
}

/// The DTU SMR: body 0.28 x 0.37 m from x = -0.12 to x = +0.25, wheel base 0.26 m, URG-04LX
/// at x = +0.255 m. The plate is 0.26 m wide and 0.05 m deep: calibrated on thesis test A,
/// where clusters hold 0.93 of N_expected(0.28 m) at every bearing up to 60 deg, i.e. the
/// sides of the chassis do not return at the laser's height.
pub const SMR: RobotGeometry = RobotGeometry {
    name: "SMR",
    footprint: Footprint {
        rear_m: 0.12,
        front_m: 0.25,
        half_width_m: 0.14,
    },
    wheel_base_m: 0.26,
    lidar_x_m: 0.255,
    plate: Footprint {
        rear_m: 0.12,
        front_m: -0.07,
        half_width_m: 0.13,
    },
};
