//! One description of every `FollowerParams` field: its dotted name, group, unit, range,
//! meaning and the presets that use it. The validation, the server's parameter schema (and
//! so its OpenAPI document), the dashboard's form and docs/parameters.md all read this table.

use serde::Serialize;

use crate::params::{FollowerParams, ParamError, Preset};

/// Where a field belongs (docs/thesis.md sections 3-5, and the v2 follower).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Group {
    /// Section 4: range window, clusters, selection, the search angle, the e-stop zone.
    Perception,
    /// Section 3: the discrete PI-Lead controller and the gap it holds.
    SpeedControl,
    /// Section 5: look-ahead curvature and its filter.
    Steering,
    /// The v2 follower: tracking, path following, time-headway spacing.
    V2,
    /// The collision guard beneath every follower and the leader.
    Guard,
    /// The leader of a hand-driven run.
    Hand,
}

impl Group {
    pub fn title(self) -> &'static str {
        match self {
            Group::Perception => "Perception",
            Group::SpeedControl => "Speed control",
            Group::Steering => "Steering",
            Group::V2 => "v2 follower",
            Group::Guard => "Collision guard",
            Group::Hand => "Hand drive (the leader)",
        }
    }
}

/// What kind of value a field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Kind {
    Number,
    Integer,
    /// One of [`Field::choices`].
    Choice,
    /// A list of numbers (the controller's coefficients).
    Numbers,
}

/// Which follower reads a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum UsedBy {
    /// Both the thesis follower and v2.
    All,
    /// The thesis follower only (presets thesis, thesis-text, thesis-unscaled).
    Thesis,
    /// The v2 follower only.
    V2,
}

impl UsedBy {
    /// Whether a follower run with `preset` reads the field.
    pub fn by(self, preset: Preset) -> bool {
        match self {
            UsedBy::All => true,
            UsedBy::Thesis => preset != Preset::V2,
            UsedBy::V2 => preset == Preset::V2,
        }
    }
}

/// One field of `FollowerParams`.
#[derive(Debug, Clone, Copy, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Field {
    /// Dotted, as in a parameter push: `v2.time_headway_s`.
    pub name: &'static str,
    pub group: Group,
    pub kind: Kind,
    /// SI unit as written in the docs (`m`, `s`, `m/s`, `deg`, `1/s`, ...), "" for a pure
    /// number.
    pub unit: &'static str,
    /// The range a value must lie in; `min_exclusive` when the lower end itself is refused.
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub min_exclusive: bool,
    /// The values a choice may take.
    pub choices: &'static [&'static str],
    pub used_by: UsedBy,
    pub description: &'static str,
    /// The value in a set (None when absent: the v2 fields of a thesis set); numbers only.
    #[serde(skip)]
    #[cfg_attr(feature = "openapi", schema(ignore))]
    pub get: Option<Getter>,
}

/// Reads a number field of a set.
pub type Getter = fn(&FollowerParams) -> Option<f64>;

impl Field {
    /// `[lo, hi] unit` or `(lo, hi] unit`.
    pub fn range_text(&self) -> String {
        let (Some(lo), Some(hi)) = (self.min, self.max) else {
            return String::new();
        };
        let open = if self.min_exclusive { "(" } else { "[" };
        let unit = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        format!("{open}{lo}, {hi}]{unit}")
    }

    /// The value in `p` is a finite number in range, or the error names the field, the range
    /// and the unit.
    pub fn check(&self, p: &FollowerParams) -> Result<(), crate::ParamError> {
        let Some(v) = self.get.and_then(|g| g(p)) else {
            return Ok(());
        };
        let field = self.name.to_string();
        if !v.is_finite() {
            return Err(crate::ParamError {
                field,
                message: "must be a finite number".into(),
            });
        }
        let low = self
            .min
            .is_some_and(|lo| v < lo || (self.min_exclusive && v == lo));
        let high = self.max.is_some_and(|hi| v > hi);
        if low || high {
            return Err(crate::ParamError {
                field,
                message: format!("{v} is outside {}", self.range_text()),
            });
        }
        Ok(())
    }
}

impl FollowerParams {
    /// Checks every field against its range in [`FIELDS`], then what ties
    /// fields together and the controller's stability; the error names the field and the limit.
    pub fn validate(&self) -> Result<(), ParamError> {
        for f in FIELDS {
            f.check(self)?;
        }
        if self.range_max_m <= self.range_min_m {
            return Err(ParamError::new(
                "range_max_m",
                format!(
                    "{} must be greater than range_min_m ({})",
                    self.range_max_m, self.range_min_m
                ),
            ));
        }
        if self.cluster_max < self.cluster_min {
            return Err(ParamError::new(
                "cluster_max",
                format!(
                    "{} must be in [cluster_min ({}), 1024]",
                    self.cluster_max, self.cluster_min
                ),
            ));
        }
        if self.estop_range_max_m < self.estop_range_min_m {
            return Err(ParamError::new(
                "estop_range_max_m",
                "must not be less than estop_range_min_m",
            ));
        }
        if let Some(g) = &self.guard {
            g.wheel()
                .check()
                .map_err(|m| ParamError::new("guard.wheel_num", m))?;
        }
        self.controller.validate()
    }
}

/// docs/parameters.md: every field by group, with its unit, range, presets and meaning
/// (`convoy params --markdown` prints it; a test keeps the committed page equal to it).
pub fn markdown() -> String {
    let mut out = String::from(
        "# Follower parameters\n\n\
         Generated from `proto/src/fields.rs` by `convoy params --markdown`: the same table the \
         server validates pushes with, the OpenAPI document describes `FollowerParams` with, \
         and the dashboard builds its form from. Section numbers are those of docs/thesis.md. \
         \"Used by\" says which follower reads the field: `thesis` (presets thesis, \
         thesis-text, thesis-unscaled), `v2`, or `all`. The guard's fields are absent when \
         it is off (`\"guard\": null`, `convoy sim --no-guard`).\n",
    );
    for group in [
        Group::Perception,
        Group::SpeedControl,
        Group::Steering,
        Group::V2,
        Group::Guard,
        Group::Hand,
    ] {
        out.push_str(&format!(
            "\n## {}\n\n| field | unit | range | used by | meaning |\n|---|---|---|---|---|\n",
            group.title()
        ));
        for f in FIELDS.iter().filter(|f| f.group == group) {
            let range = match f.kind {
                Kind::Choice => f.choices.join(", "),
                Kind::Numbers => "list of numbers".into(),
                _ => f.range_text(),
            };
            let used = match f.used_by {
                UsedBy::All => "all",
                UsedBy::Thesis => "thesis",
                UsedBy::V2 => "v2",
            };
            out.push_str(&format!(
                "| `{}` | {} | {} | {} | {} |\n",
                f.name, f.unit, range, used, f.description
            ));
        }
    }
    out
}

/// The field named `name`.
pub fn field(name: &str) -> Option<&'static Field> {
    FIELDS.iter().find(|f| f.name == name)
}

const fn num(
    name: &'static str,
    group: Group,
    unit: &'static str,
    (min, max): (f64, f64),
    used_by: UsedBy,
    description: &'static str,
    get: fn(&FollowerParams) -> Option<f64>,
) -> Field {
    Field {
        name,
        group,
        kind: Kind::Number,
        unit,
        min: Some(min),
        max: Some(max),
        min_exclusive: false,
        choices: &[],
        used_by,
        description,
        get: Some(get),
    }
}

const fn int(
    name: &'static str,
    group: Group,
    unit: &'static str,
    (min, max): (f64, f64),
    used_by: UsedBy,
    description: &'static str,
    get: fn(&FollowerParams) -> Option<f64>,
) -> Field {
    Field {
        kind: Kind::Integer,
        ..num(name, group, unit, (min, max), used_by, description, get)
    }
}

const fn other(
    name: &'static str,
    group: Group,
    kind: Kind,
    choices: &'static [&'static str],
    used_by: UsedBy,
    description: &'static str,
) -> Field {
    Field {
        name,
        group,
        kind,
        unit: "",
        min: None,
        max: None,
        min_exclusive: false,
        choices,
        used_by,
        description,
        get: None,
    }
}

/// A guard field's value (none when the guard is off).
fn guard(p: &FollowerParams, f: fn(&crate::GuardParams) -> f64) -> Option<f64> {
    p.guard.as_ref().map(f)
}

/// A v2 field's value.
fn v2(p: &FollowerParams, f: fn(&crate::V2Params) -> f64) -> Option<f64> {
    p.v2.as_ref().map(f)
}

use Group::{Guard, Hand, Perception, SpeedControl, Steering, V2 as V2Group};
use UsedBy::{All, Thesis, V2};

/// Every field, in the order of the form and the docs.
pub const FIELDS: &[Field] = &[
    num(
        "range_min_m",
        Perception,
        "m",
        (0.02, 5.6),
        All,
        "Beams at or nearer than this are ignored (the URG-04LX measures from 0.02 m).",
        |p| Some(p.range_min_m),
    ),
    num(
        "range_max_m",
        Perception,
        "m",
        (0.02, 5.6),
        All,
        "Beams beyond this are ignored; more than range_min_m.",
        |p| Some(p.range_max_m),
    ),
    int(
        "cluster_min",
        Perception,
        "beams",
        (1.0, 1024.0),
        Thesis,
        "A cluster with fewer beams is not a robot.",
        |p| Some(f64::from(p.cluster_min)),
    ),
    int(
        "cluster_max",
        Perception,
        "beams",
        (1.0, 1024.0),
        All,
        "A cluster with more beams is not a robot; at least cluster_min.",
        |p| Some(f64::from(p.cluster_max)),
    ),
    num(
        "search_window_deg",
        Perception,
        "deg",
        (0.0, 180.0),
        Thesis,
        "Clusters further than this from the search angle phi are ignored.",
        |p| Some(p.search_window_deg),
    ),
    other(
        "selection",
        Perception,
        Kind::Choice,
        &["score", "nearest_angle"],
        Thesis,
        "How one cluster is chosen: the released code's score, or the report's nearest angle to phi.",
    ),
    other(
        "projection",
        Perception,
        Kind::Choice,
        &["centroid", "m_prime"],
        Thesis,
        "The point steered on: the cluster centroid (the released code) or the report's M' = 1.5 C - 0.5 P_d.",
    ),
    num(
        "score_weight_angle",
        Perception,
        "m/rad",
        (0.0, 100.0),
        Thesis,
        "Weight of |angle - phi| in the selection score (range + w_angle |angle - phi| + w_count |N - N_expected|).",
        |p| Some(p.score_weight_angle),
    ),
    num(
        "score_weight_count",
        Perception,
        "m/beam",
        (0.0, 100.0),
        Thesis,
        "Weight of |N - N_expected| in the selection score.",
        |p| Some(p.score_weight_count),
    ),
    num(
        "target_half_width_m",
        Perception,
        "m",
        (0.01, 1.0),
        Thesis,
        "Half the width of the robot ahead, for the expected beam count N_expected(d).",
        |p| Some(p.target_half_width_m),
    ),
    num(
        "phi_threshold_deg",
        Perception,
        "deg",
        (0.0, 90.0),
        Thesis,
        "Beyond this target angle the search angle follows with the turning gain.",
        |p| Some(p.phi_threshold_deg),
    ),
    num(
        "phi_gain_turning",
        Perception,
        "",
        (0.0, 1.0),
        Thesis,
        "Search-angle filter gain beyond the threshold: phi = (1 - g) phi + g angle.",
        |p| Some(p.phi_gain_turning),
    ),
    num(
        "phi_gain_straight",
        Perception,
        "",
        (0.0, 1.0),
        Thesis,
        "Search-angle filter gain within the threshold.",
        |p| Some(p.phi_gain_straight),
    ),
    int(
        "fallback_frames",
        Perception,
        "frames",
        (0.0, 100.0),
        Thesis,
        "Frames a lost target is extrapolated before the follower stops.",
        |p| Some(f64::from(p.fallback_frames)),
    ),
    num(
        "estop_half_angle_deg",
        Perception,
        "deg",
        (0.0, 90.0),
        All,
        "Emergency stop zone: beams within +- this angle of straight ahead ...",
        |p| Some(p.estop_half_angle_deg),
    ),
    num(
        "estop_range_min_m",
        Perception,
        "m",
        (0.0, 1.0),
        All,
        "... and with a range above this ...",
        |p| Some(p.estop_range_min_m),
    ),
    num(
        "estop_range_max_m",
        Perception,
        "m",
        (0.0, 1.0),
        All,
        "... and at most this stop the robot; not less than estop_range_min_m.",
        |p| Some(p.estop_range_max_m),
    ),
    num(
        "desired_distance_m",
        SpeedControl,
        "m",
        (0.05, 5.0),
        All,
        "The gap held (thesis); for v2 the standstill gap d0 of d = d0 + h v.",
        |p| Some(p.desired_distance_m),
    ),
    other(
        "controller.b",
        SpeedControl,
        Kind::Numbers,
        &[],
        Thesis,
        "Numerator coefficients b0, b1, ... of the discrete controller (1 to 8).",
    ),
    other(
        "controller.a",
        SpeedControl,
        Kind::Numbers,
        &[],
        Thesis,
        "Denominator coefficients a0, a1, ... (1 to 8, a0 not zero; poles inside the unit circle).",
    ),
    Field {
        min_exclusive: true,
        ..num(
            "controller.scale",
            SpeedControl,
            "",
            (0.0, 10.0),
            Thesis,
            "The factor on the controller's output and history (0.3 in the released code).",
            |p| Some(p.controller.scale),
        )
    },
    num(
        "controller.u_min",
        SpeedControl,
        "m/s",
        (-1.0, 1.0),
        Thesis,
        "The lowest speed command.",
        |p| Some(p.controller.u_min),
    ),
    Field {
        min_exclusive: true,
        ..num(
            "controller.u_max",
            SpeedControl,
            "m/s",
            (-1.0, 1.0),
            All,
            "The highest speed command (v2: the top speed); more than u_min.",
            |p| Some(p.controller.u_max),
        )
    },
    num(
        "lookahead_m",
        Steering,
        "m",
        (0.05, 10.0),
        Thesis,
        "Look-ahead distance of the pure-pursuit-like curvature.",
        |p| Some(p.lookahead_m),
    ),
    num(
        "curvature_threshold_deg",
        Steering,
        "deg",
        (0.0, 90.0),
        Thesis,
        "Below this heading error the curvature is low-pass filtered.",
        |p| Some(p.curvature_threshold_deg),
    ),
    num(
        "curvature_gain",
        Steering,
        "",
        (0.0, 1.0),
        Thesis,
        "Weight of the new raw curvature in that filter (0.3 in the thesis).",
        |p| Some(p.curvature_gain),
    ),
    num(
        "wheel_base_m",
        Steering,
        "m",
        (0.05, 2.0),
        All,
        "Distance between the wheels, for the wheel-speed split.",
        |p| Some(p.wheel_base_m),
    ),
    int(
        "delay_frames",
        Steering,
        "frames",
        (0.0, 50.0),
        Thesis,
        "Steer on the target seen this many frames ago.",
        |p| Some(f64::from(p.delay_frames)),
    ),
    num(
        "command_resolution_mps",
        Steering,
        "m/s",
        (0.0, 0.1),
        All,
        "Wheel speeds are rounded to a multiple of this before they are written (0.01: the thesis program's motorcmds %.2f %.2f; 0: as computed).",
        |p| Some(p.command_resolution_mps),
    ),
    num(
        "v2.lidar_x_m",
        V2Group,
        "m",
        (-1.0, 1.0),
        V2,
        "The LiDAR's position ahead of the wheel axle (URG-04LX on an SMR: 0.255 m).",
        |p| v2(p, |v| v.lidar_x_m),
    ),
    num(
        "v2.lidar_y_m",
        V2Group,
        "m",
        (-0.2, 0.2),
        V2,
        "The LiDAR's position left of the centre line (mounting calibration).",
        |p| v2(p, |v| v.lidar_y_m),
    ),
    num(
        "v2.lidar_yaw_deg",
        V2Group,
        "deg",
        (-10.0, 10.0),
        V2,
        "How far the LiDAR's zero direction is turned counter-clockwise from forward.",
        |p| v2(p, |v| v.lidar_yaw_deg),
    ),
    num(
        "v2.rear_offset_m",
        V2Group,
        "m",
        (-1.0, 1.0),
        V2,
        "The robot ahead's rear plate lies this far behind its axle.",
        |p| v2(p, |v| v.rear_offset_m),
    ),
    num(
        "v2.time_headway_s",
        V2Group,
        "s",
        (0.0, 5.0),
        V2,
        "Time headway h of the spacing policy d = d0 + h v (own speed).",
        |p| v2(p, |v| v.time_headway_s),
    ),
    num(
        "v2.spacing_gain_per_s",
        V2Group,
        "1/s",
        (0.0, 10.0),
        V2,
        "Speed command per metre of spacing error.",
        |p| v2(p, |v| v.spacing_gain_per_s),
    ),
    num(
        "v2.spacing_integral_per_s2",
        V2Group,
        "1/s²",
        (0.0, 10.0),
        V2,
        "Integral gain on the spacing error.",
        |p| v2(p, |v| v.spacing_integral_per_s2),
    ),
    num(
        "v2.integral_limit_mps",
        V2Group,
        "m/s",
        (0.0, 1.0),
        V2,
        "The integral's limit (anti-windup).",
        |p| v2(p, |v| v.integral_limit_mps),
    ),
    num(
        "v2.speed_feedforward",
        V2Group,
        "",
        (0.0, 1.0),
        V2,
        "Weight of the predecessor's estimated speed as feedforward (0 none, 1 all).",
        |p| v2(p, |v| v.speed_feedforward),
    ),
    num(
        "v2.lateral_gain_per_m2",
        V2Group,
        "1/m²",
        (0.0, 100.0),
        V2,
        "Path tracking: curvature per metre of lateral error.",
        |p| v2(p, |v| v.lateral_gain_per_m2),
    ),
    num(
        "v2.heading_gain_per_m",
        V2Group,
        "1/m",
        (0.0, 50.0),
        V2,
        "Path tracking: curvature per unit sin(heading error).",
        |p| v2(p, |v| v.heading_gain_per_m),
    ),
    num(
        "v2.preview_s",
        V2Group,
        "s",
        (0.0, 2.0),
        V2,
        "Path curvature is taken this far ahead in time (actuator lag plus delay).",
        |p| v2(p, |v| v.preview_s),
    ),
    num(
        "v2.accel_noise_mps2",
        V2Group,
        "m/s²",
        (0.001, 100.0),
        V2,
        "Kalman filter: white-acceleration density of the robot ahead.",
        |p| v2(p, |v| v.accel_noise_mps2),
    ),
    num(
        "v2.measurement_sd_m",
        V2Group,
        "m",
        (0.0001, 1.0),
        V2,
        "Kalman filter: standard deviation of a rear-plate measurement.",
        |p| v2(p, |v| v.measurement_sd_m),
    ),
    num(
        "v2.gate_m",
        V2Group,
        "m",
        (0.01, 2.0),
        V2,
        "A measurement further than this from the prediction is not the robot ahead.",
        |p| v2(p, |v| v.gate_m),
    ),
    num(
        "v2.coast_s",
        V2Group,
        "s",
        (0.0, 10.0),
        V2,
        "Unseen this long, the follower stops (it keeps the track and resumes on sight).",
        |p| v2(p, |v| v.coast_s),
    ),
    num(
        "v2.coast_speed_fraction",
        V2Group,
        "",
        (0.0, 1.0),
        V2,
        "Speed limit while unseen, as a fraction of the estimated speed, falling to 0 at coast_s.",
        |p| v2(p, |v| v.coast_speed_fraction),
    ),
    num(
        "v2.accel_limit_mps2",
        V2Group,
        "m/s²",
        (0.01, 10.0),
        V2,
        "Acceleration limit of the speed command.",
        |p| v2(p, |v| v.accel_limit_mps2),
    ),
    num(
        "v2.relay_feedforward",
        V2Group,
        "",
        (0.0, 1.0),
        V2,
        "Weight of the robot ahead's relayed speed command as feedforward while fresh (0: LiDAR alone).",
        |p| v2(p, |v| v.relay_feedforward),
    ),
    num(
        "v2.relay_max_age_s",
        V2Group,
        "s",
        (0.0, 5.0),
        V2,
        "A relayed speed older than this is not used.",
        |p| v2(p, |v| v.relay_max_age_s),
    ),
    num(
        "guard.margin_m",
        Guard,
        "m",
        (0.0, 1.0),
        All,
        "The robot stops at least this far short of anything its LiDAR sees (footprint to return).",
        |p| guard(p, |g| g.margin_m),
    ),
    int(
        "guard.clear_scans",
        Guard,
        "scans",
        (1.0, 100.0),
        All,
        "After an intervention the limit holds until the commanded motion is clear this many scans in a row.",
        |p| guard(p, |g| f64::from(g.clear_scans)),
    ),
    num(
        "guard.ramp_mps2",
        Guard,
        "m/s²",
        (0.01, 10.0),
        All,
        "Then the limit rises at this rate back to the controller's command.",
        |p| guard(p, |g| g.ramp_mps2),
    ),
    other(
        "guard.wheel_num",
        Guard,
        Kind::Numbers,
        &[],
        All,
        "Wheel model it stops with, numerator [b1, b0] of (b1 s + b0) / (s² + a1 s + a0): the robot's profile's (the thesis G(s): [0, 21.1]).",
    ),
    other(
        "guard.wheel_den",
        Guard,
        Kind::Numbers,
        &[],
        All,
        "Wheel model's denominator [a1, a0] (the thesis G(s): [5.705, 20.58]).",
    ),
    num(
        "guard.dead_time_s",
        Guard,
        "s",
        (0.0, 1.0),
        All,
        "Wheel model's dead time.",
        |p| guard(p, |g| g.dead_time_s),
    ),
    num(
        "guard.command_latency_s",
        Guard,
        "s",
        (0.0, 1.0),
        All,
        "The command link's worst latency to mrc (mean plus jitter).",
        |p| guard(p, |g| g.command_latency_s),
    ),
    num(
        "hand.max_speed_mps",
        Hand,
        "m/s",
        (0.0, 0.5),
        All,
        "The fastest the operator may drive the leader of a hand-driven run (forward only).",
        |p| Some(p.hand.max_speed_mps),
    ),
    num(
        "hand.max_turn_rad_s",
        Hand,
        "rad/s",
        (0.0, 3.0),
        All,
        "The fastest the operator may turn it.",
        |p| Some(p.hand.max_turn_rad_s),
    ),
    num(
        "hand.accel_mps2",
        Hand,
        "m/s²",
        (0.05, 2.0),
        All,
        "How fast its speed follows the operator's command (a stop on release is at once).",
        |p| Some(p.hand.accel_mps2),
    ),
    num(
        "hand.turn_accel_rad_s2",
        Hand,
        "rad/s²",
        (0.1, 10.0),
        All,
        "How fast its turn rate follows the command.",
        |p| Some(p.hand.turn_accel_rad_s2),
    ),
];

#[cfg(test)]
mod tests {
    use super::*;

    /// Every leaf of a full set (thesis fields and v2's) is described once, and nothing else.
    #[test]
    fn the_table_names_every_field_once() {
        let full = serde_json::to_value(Preset::V2.params()).unwrap_or_default();
        let mut leaves = Vec::new();
        for (k, v) in full.as_object().into_iter().flatten() {
            match v.as_object() {
                Some(inner) => leaves.extend(inner.keys().map(|s| format!("{k}.{s}"))),
                None => leaves.push(k.clone()),
            }
        }
        let mut named: Vec<String> = FIELDS.iter().map(|f| f.name.to_string()).collect();
        leaves.sort();
        named.sort();
        assert_eq!(leaves, named);
    }

    #[test]
    fn every_number_reads_its_value_and_every_preset_is_in_range() {
        for preset in Preset::ALL {
            let p = preset.params();
            for f in FIELDS {
                assert!(f.check(&p).is_ok(), "{} {}", preset.name(), f.name);
                let value = f.get.and_then(|g| g(&p));
                let json = serde_json::to_value(&p).unwrap_or_default();
                let at = f.name.split('.').fold(&json, |v, k| &v[k]);
                if let Some(v) = value {
                    assert_eq!(
                        at.as_f64(),
                        Some(v),
                        "{}: the accessor reads the field",
                        f.name
                    );
                }
            }
        }
    }

    #[test]
    fn docs_parameters_md_is_the_table() {
        let committed = include_str!("../../docs/parameters.md");
        assert!(
            committed == markdown(),
            "docs/parameters.md is out of date: run `convoy params --markdown > docs/parameters.md`"
        );
    }

    #[test]
    fn out_of_range_names_the_field_range_and_unit() {
        let mut p = Preset::V2.params();
        if let Some(v2) = p.v2.as_mut() {
            v2.time_headway_s = 7.0;
        }
        let e = p
            .validate()
            .err()
            .unwrap_or_else(|| panic!("7 s is refused"));
        assert_eq!(
            (e.field.as_str(), e.message.as_str()),
            ("v2.time_headway_s", "7 is outside [0, 5] s")
        );
        let mut p = Preset::Thesis.params();
        p.controller.scale = 0.0;
        let e = p.validate().err().unwrap_or_else(|| panic!("0 is refused"));
        assert_eq!(e.message, "0 is outside (0, 10]");
    }
}
