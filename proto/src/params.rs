//! `FollowerParams`: every number of the thesis follower (docs/thesis.md sections 3-5), presets, validation.

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// Which point of a cluster the follower steers on (docs/thesis.md section 4, step 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Projection {
    /// The cluster centroid itself (what the released code ends up using).
    Centroid,
    /// The report's M' = 1.5 C - 0.5 P_d.
    MPrime,
}

/// How one cluster is chosen among several (docs/thesis.md section 4, step 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Selection {
    /// The released code: range + w_angle |angle - phi| + w_count |N - N_expected|.
    Score,
    /// The report: the cluster whose angle is nearest to phi.
    NearestAngle,
}

/// The discrete speed controller `u[k] = scale * (sum b_i e[k-i] - sum_{i>0} a_i u[k-i]) / a_0`,
/// clamped to `[u_min, u_max]`; the clamped value enters the history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ControllerParams {
    pub b: Vec<f64>,
    pub a: Vec<f64>,
    pub scale: f64,
    pub u_min: f64,
    pub u_max: f64,
}

/// Largest controller order the follower keeps history for.
pub const MAX_CONTROLLER_TAPS: usize = 8;

/// Every tunable number of the follower. Angles in degrees in the wire format, as users think
/// of them; the core converts once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FollowerParams {
    // Perception (section 4).
    /// Beams kept when `range_min_m < r <= range_max_m`.
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// A cluster counts as a robot with `cluster_min <= N <= cluster_max` beams.
    pub cluster_min: u32,
    pub cluster_max: u32,
    /// Clusters further than this from the search angle phi are ignored.
    pub search_window_deg: f64,
    pub selection: Selection,
    pub projection: Projection,
    /// Weights of the released code's selection score.
    pub score_weight_angle: f64,
    pub score_weight_count: f64,
    /// Half the width of the robot ahead, for the expected beam count N_expected(d).
    pub target_half_width_m: f64,
    /// Search-angle filter: `phi = (1-g) phi + g angle`, with the larger gain beyond the threshold.
    pub phi_threshold_deg: f64,
    pub phi_gain_turning: f64,
    pub phi_gain_straight: f64,
    /// Frames a lost target is extrapolated before the follower stops.
    pub fallback_frames: u32,
    /// Emergency stop: a beam within +-`estop_half_angle_deg` with range in (min, max).
    pub estop_half_angle_deg: f64,
    pub estop_range_min_m: f64,
    pub estop_range_max_m: f64,

    // Speed control (section 3).
    pub controller: ControllerParams,
    pub desired_distance_m: f64,

    // Steering (section 5).
    pub lookahead_m: f64,
    /// Below this |theta_err| the curvature is low-pass filtered.
    pub curvature_threshold_deg: f64,
    /// Weight of the new raw curvature in that filter (0.3 in the thesis).
    pub curvature_gain: f64,
    pub wheel_base_m: f64,
    /// Steer on the target seen this many frames ago.
    pub delay_frames: u32,
    /// Wheel speeds are rounded to a multiple of this before they are written: 0.01 m/s is
    /// the thesis program's `motorcmds %.2f %.2f` (docs/thesis.md section 5); 0 writes them as
    /// computed. Sets stored before the field existed read as 0.
    #[serde(default)]
    pub command_resolution_mps: f64,

    /// The path-following follower (preset `v2`); absent in the thesis presets. With it,
    /// `desired_distance_m` is the standstill gap d0 and `controller.u_max` the top speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v2: Option<V2Params>,

    /// The leader of a hand-driven run (`route: "hand"`): how fast the operator may drive it.
    /// Sets stored before the field existed read as the defaults.
    #[serde(default)]
    pub hand: HandParams,

    /// The collision guard beneath the follower (and the leader's route): on in every preset;
    /// `null` (`--no-guard`) turns it off, for exact reproduction of the thesis program.
    #[serde(default = "GuardParams::on")]
    pub guard: Option<GuardParams>,
}

/// The leader driven by hand: the operator's command is held to these limits and ramped by
/// the leader's agent (which also stops it 0.3 s after the last command). Forward and turning
/// only: the robot behind stands where a reversing leader would go.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct HandParams {
    /// The fastest the operator may drive the leader.
    pub max_speed_mps: f64,
    /// The fastest it may turn.
    pub max_turn_rad_s: f64,
    /// How fast the speed follows the operator's command...
    pub accel_mps2: f64,
    /// ...and the turn rate.
    pub turn_accel_rad_s2: f64,
}

impl Default for HandParams {
    /// 0.3 m/s (the thesis leader's speed on its straights, docs/thesis.md) and 1 rad/s.
    fn default() -> Self {
        Self {
            max_speed_mps: 0.3,
            max_turn_rad_s: 1.0,
            accel_mps2: 0.5,
            turn_accel_rad_s2: 2.0,
        }
    }
}

/// The collision guard (`convoy_follower::guard`): from every beam of a scan and the command
/// about to be written, the largest forward speed after which the robot, commanded to zero at
/// the next scan, stops with its wheels' identified dynamics at least `margin_m` short of every
/// return. The wheel model is the robot's profile's (the thesis G(s) by default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GuardParams {
    /// The robot stops at least this far short of anything its LiDAR sees.
    pub margin_m: f64,
    /// After an intervention, the limit holds until the proposed motion is clear this many
    /// scans in a row...
    pub clear_scans: u32,
    /// ...and then rises at this rate back to the controller's command.
    pub ramp_mps2: f64,
    /// The wheel model commanded to measured speed, (b1 s + b0) / (s^2 + a1 s + a0):
    /// [b1, b0] and [a1, a0], with its dead time.
    pub wheel_num: [f64; 2],
    pub wheel_den: [f64; 2],
    pub dead_time_s: f64,
    /// The command link's worst latency (mean plus jitter) to mrc.
    pub command_latency_s: f64,
}

impl GuardParams {
    /// The default guard for the thesis's G(s) without dead time or link latency.
    pub fn defaults() -> Self {
        let wheel = crate::wheel::WheelModel::THESIS;
        Self {
            margin_m: 0.05,
            clear_scans: 3,
            ramp_mps2: 0.5,
            wheel_num: wheel.num,
            wheel_den: wheel.den,
            dead_time_s: wheel.dead_time_s,
            command_latency_s: 0.0,
        }
    }

    /// On, with the defaults (what a set without a `guard` field gets).
    pub fn on() -> Option<Self> {
        Some(Self::defaults())
    }

    /// The wheel model it stops with.
    pub fn wheel(&self) -> crate::wheel::WheelModel {
        crate::wheel::WheelModel {
            num: self.wheel_num,
            den: self.wheel_den,
            dead_time_s: self.dead_time_s,
        }
    }
}

/// The v2 follower: the predecessor tracked by a Kalman filter in the follower's odometry
/// frame from a fit of its rear plate, its path kept as breadcrumbs and tracked with curvature
/// feedforward, and a constant time-headway gap `d0 + h v` held with integral action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct V2Params {
    /// The LiDAR's position ahead of the wheel axle (URG-04LX on an SMR: 0.255 m).
    pub lidar_x_m: f64,
    /// The LiDAR's position to the left of the robot's centre line (its mounting calibration).
    #[serde(default)]
    pub lidar_y_m: f64,
    /// How far the LiDAR's zero direction is turned (counter-clockwise) from the robot's
    /// forward: its mounting calibration, from the robot's profile.
    #[serde(default)]
    pub lidar_yaw_deg: f64,
    /// The robot ahead's visible rear plate lies this far behind its axle.
    pub rear_offset_m: f64,
    /// Time headway h of the spacing policy d = d0 + h v (own speed).
    pub time_headway_s: f64,
    /// Speed command per metre of spacing error.
    pub spacing_gain_per_s: f64,
    /// Integral gain on the spacing error, and the integral's limit (anti-windup).
    pub spacing_integral_per_s2: f64,
    pub integral_limit_mps: f64,
    /// Weight of the predecessor's estimated speed as feedforward (0 = none, 1 = all).
    pub speed_feedforward: f64,
    /// Path tracking: curvature per metre of lateral error, and per unit sin(heading error).
    pub lateral_gain_per_m2: f64,
    pub heading_gain_per_m: f64,
    /// Path curvature is taken this far ahead in time (actuator lag plus delay).
    pub preview_s: f64,
    /// Kalman filter: white-acceleration density and measurement standard deviation.
    pub accel_noise_mps2: f64,
    pub measurement_sd_m: f64,
    /// A measurement further than this from the prediction is not the robot ahead.
    pub gate_m: f64,
    /// Unseen for this long, the follower stops (it keeps the track and resumes on sight).
    pub coast_s: f64,
    /// Speed limit while unseen, as a fraction of the estimated speed, falling to zero at coast_s.
    pub coast_speed_fraction: f64,
    /// Acceleration limit of the speed command.
    pub accel_limit_mps2: f64,
    /// Weight of the robot ahead's own speed command, relayed through the server, as
    /// feedforward while it is fresh (passed through 1 / (1 + h s)); 0 = LiDAR alone.
    #[serde(default)]
    pub relay_feedforward: f64,
    /// A relayed speed older than this is not used (LiDAR alone until the next one).
    #[serde(default = "default_relay_max_age_s")]
    pub relay_max_age_s: f64,
}

fn default_relay_max_age_s() -> f64 {
    0.3
}

impl V2Params {
    /// Where the LiDAR sits in the robot's frame (x forward of the axle, y left).
    pub fn lidar_position_m(&self) -> crate::geom::Vec2 {
        crate::geom::Vec2::new(self.lidar_x_m, self.lidar_y_m)
    }

    pub fn defaults() -> Self {
        Self {
            lidar_x_m: crate::robot::SMR.lidar_x_m,
            lidar_y_m: 0.0,
            lidar_yaw_deg: 0.0,
            rear_offset_m: crate::robot::SMR.footprint.rear_m,
            time_headway_s: 0.5,
            spacing_gain_per_s: 1.0,
            spacing_integral_per_s2: 0.5,
            integral_limit_mps: 0.3,
            speed_feedforward: 0.5,
            lateral_gain_per_m2: 4.0,
            heading_gain_per_m: 4.0,
            preview_s: 0.3,
            accel_noise_mps2: 1.0,
            measurement_sd_m: 0.005,
            gate_m: 0.1,
            coast_s: 2.0,
            coast_speed_fraction: 1.0,
            accel_limit_mps2: 1.0,
            relay_feedforward: 1.0,
            relay_max_age_s: default_relay_max_age_s(),
        }
    }
}

/// The named parameter sets; on the wire by [`Preset::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Preset {
    /// The released C program.
    Thesis,
    /// The report's text: M' projection, nearest-angle selection.
    ThesisText,
    /// Controller (4.5) without the 0.3 factor: oscillates between the clamps.
    ThesisUnscaled,
    /// The path-following follower ([`V2Params`]).
    V2,
}

/// By name, with the message of [`Preset::from_name`] for an unknown one.
impl<'de> Deserialize<'de> for Preset {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Preset::from_name(&name).map_err(|e| serde::de::Error::custom(e.message))
    }
}

impl Preset {
    pub const ALL: [Preset; 4] = [
        Preset::Thesis,
        Preset::ThesisText,
        Preset::ThesisUnscaled,
        Preset::V2,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Thesis => "thesis",
            Preset::ThesisText => "thesis-text",
            Preset::ThesisUnscaled => "thesis-unscaled",
            Preset::V2 => "v2",
        }
    }

    pub fn from_name(name: &str) -> Result<Self, ParamError> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| ParamError {
                field: "preset".into(),
                message: format!(
                    "unknown preset {name:?}; known: {}",
                    Self::ALL.map(Preset::name).join(", ")
                ),
            })
    }

    pub fn params(self) -> FollowerParams {
        let thesis = FollowerParams::thesis();
        match self {
            Preset::Thesis => thesis,
            Preset::ThesisText => FollowerParams {
                projection: Projection::MPrime,
                selection: Selection::NearestAngle,
                ..thesis
            },
            Preset::ThesisUnscaled => FollowerParams {
                controller: ControllerParams {
                    scale: 1.0,
                    ..thesis.controller.clone()
                },
                ..thesis
            },
            Preset::V2 => FollowerParams {
                // Tracking replaces the search window: clusters anywhere ahead are candidates.
                search_window_deg: 120.0,
                range_max_m: 1.5,
                cluster_max: 300,
                fallback_frames: 0,
                // The start line's gap, so a convoy starts without a spacing error.
                desired_distance_m: 0.385,
                controller: ControllerParams {
                    u_max: 0.5,
                    ..thesis.controller.clone()
                },
                // The agent writes four decimals; the real mrc takes them as given.
                command_resolution_mps: 0.0,
                v2: Some(V2Params::defaults()),
                ..thesis
            },
        }
    }
}

/// A parameter set that cannot be used, naming the offending field.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[error("{field}: {message}")]
pub struct ParamError {
    pub field: String,
    pub message: String,
}

impl ParamError {
    pub fn new(field: &str, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

fn err(field: &str, message: impl Into<String>) -> ParamError {
    ParamError::new(field, message)
}

/// The thesis program's wheel-speed resolution: `motorcmds %.2f %.2f`.
pub const THESIS_COMMAND_RESOLUTION_MPS: f64 = 0.01;

impl FollowerParams {
    /// A wheel speed as the follower writes it: rounded to the nearest multiple of
    /// `command_resolution_mps` (half away from zero, as C's `%.2f` does for the values a
    /// wheel takes), or as computed when that is 0.
    pub fn written_mps(&self, v_mps: f64) -> f64 {
        let r = self.command_resolution_mps;
        if r > 0.0 {
            (v_mps / r).round() * r
        } else {
            v_mps
        }
    }

    /// The released thesis program (docs/thesis.md sections 3-5).
    pub fn thesis() -> Self {
        Self {
            range_min_m: 0.15,
            range_max_m: 1.0,
            cluster_min: 20,
            cluster_max: 140,
            search_window_deg: 50.0,
            selection: Selection::Score,
            projection: Projection::Centroid,
            score_weight_angle: 0.2,
            score_weight_count: 0.2,
            target_half_width_m: crate::robot::SMR.footprint.half_width_m,
            phi_threshold_deg: 10.0,
            phi_gain_turning: 0.3,
            phi_gain_straight: 0.1,
            fallback_frames: 5,
            estop_half_angle_deg: 10.0,
            estop_range_min_m: 0.05,
            estop_range_max_m: 0.15,
            controller: ControllerParams {
                b: vec![23.0548, -32.0138, 11.0703],
                a: vec![1.0, -0.3182, -0.6818],
                scale: 0.3,
                u_min: 0.0,
                u_max: 0.4,
            },
            desired_distance_m: 0.25,
            lookahead_m: 0.8,
            curvature_threshold_deg: 15.0,
            curvature_gain: 0.3,
            wheel_base_m: crate::robot::SMR.wheel_base_m,
            delay_frames: 5,
            command_resolution_mps: THESIS_COMMAND_RESOLUTION_MPS,
            v2: None,
            hand: HandParams::default(),
            guard: GuardParams::on(),
        }
    }

    /// A preset with a partial JSON object applied over it, validated.
    pub fn from_preset_and_overrides(
        preset: Preset,
        overrides: &Value,
    ) -> Result<Self, ParamError> {
        preset.params().with_overrides(overrides)
    }

    /// This set with a partial JSON object merged over it (objects merge, other values replace), validated.
    pub fn with_overrides(&self, overrides: &Value) -> Result<Self, ParamError> {
        if !overrides.is_object() && !overrides.is_null() {
            return Err(err("params", "parameter overrides must be a JSON object"));
        }
        let mut merged = serde_json::to_value(self).map_err(|e| err("params", e.to_string()))?;
        merge(&mut merged, overrides);
        let params: FollowerParams = serde_json::from_value(merged)
            .map_err(|e| err(&self.bad_override(overrides), e.to_string()))?;
        params.validate()?;
        Ok(params)
    }

    /// The dotted name of the first override that does not deserialize on its own over this set
    /// (an unknown key, or a value of the wrong type), for error messages.
    fn bad_override(&self, overrides: &Value) -> String {
        let mut leaves = Vec::new();
        leaf_paths(overrides, &mut Vec::new(), &mut leaves);
        let base = serde_json::to_value(self).unwrap_or(Value::Null);
        leaves
            .into_iter()
            .find(|(path, leaf)| {
                let mut one = base.clone();
                merge(&mut one, &nest(path, leaf));
                serde_json::from_value::<FollowerParams>(one).is_err()
            })
            .map_or_else(|| "params".to_string(), |(path, _)| path.join("."))
    }
}

impl ControllerParams {
    /// Coefficients of the characteristic polynomial of the implemented recursion
    /// `a_0 u[k] + scale (a_1 u[k-1] + ...)`, highest power first.
    pub fn effective_denominator(&self) -> Vec<f64> {
        self.a
            .iter()
            .enumerate()
            .map(|(i, a)| if i == 0 { *a } else { self.scale * a })
            .collect()
    }

    /// The poles of the implemented recursion.
    pub fn poles(&self) -> Vec<crate::poly::Complex> {
        crate::poly::roots(&self.effective_denominator())
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        if self.b.is_empty() || self.b.len() > MAX_CONTROLLER_TAPS {
            return Err(err(
                "controller.b",
                format!("needs 1 to {MAX_CONTROLLER_TAPS} coefficients"),
            ));
        }
        if self.a.is_empty() || self.a.len() > MAX_CONTROLLER_TAPS {
            return Err(err(
                "controller.a",
                format!("needs 1 to {MAX_CONTROLLER_TAPS} coefficients"),
            ));
        }
        if let Some(v) = self
            .b
            .iter()
            .chain(&self.a)
            .find(|v| !v.is_finite() || v.abs() > 1e6)
        {
            return Err(err(
                "controller",
                format!("coefficient {v} is not a finite number below 1e6"),
            ));
        }
        if self.a[0].abs() < 1e-9 {
            return Err(err("controller.a", "a[0] must not be zero"));
        }
        // The ranges of scale, u_min and u_max are checked with the other fields'.
        if self.u_max <= self.u_min {
            return Err(err(
                "controller.u_max",
                format!("{} must be in (u_min ({}), 1] m/s", self.u_max, self.u_min),
            ));
        }
        // Inside the unit circle; a single pole at 1 (an integrator) is allowed.
        const INTEGRATOR_TOL: f64 = 1e-3;
        let poles = self.poles();
        let mut integrators = 0;
        for p in &poles {
            let at_one = (p.re - 1.0).abs() < INTEGRATOR_TOL && p.im.abs() < INTEGRATOR_TOL;
            if at_one {
                integrators += 1;
            } else if p.abs() >= 1.0 {
                return Err(err(
                    "controller.a",
                    format!(
                        "pole {:.4}{:+.4}i has magnitude {:.4}; every pole must lie inside the unit circle (an integrator at 1 is allowed)",
                        p.re,
                        p.im,
                        p.abs()
                    ),
                ));
            }
        }
        if integrators > 1 {
            return Err(err(
                "controller.a",
                "more than one pole at z = 1 (only one integrator is allowed)",
            ));
        }
        Ok(())
    }
}

/// Every non-object value of `v` with its key path.
fn leaf_paths(v: &Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, Value)>) {
    match v {
        Value::Object(m) if !m.is_empty() => {
            for (k, child) in m {
                path.push(k.clone());
                leaf_paths(child, path, out);
                path.pop();
            }
        }
        _ if !path.is_empty() => out.push((path.clone(), v.clone())),
        _ => {}
    }
}

/// `{"a": {"b": leaf}}` from `["a", "b"]`.
fn nest(path: &[String], leaf: &Value) -> Value {
    path.iter().rev().fold(leaf.clone(), |inner, key| {
        let mut m = serde_json::Map::new();
        m.insert(key.clone(), inner);
        Value::Object(m)
    })
}

fn merge(base: &mut Value, patch: &Value) {
    match (base, patch) {
        (Value::Object(b), Value::Object(p)) => {
            for (k, v) in p {
                match b.get_mut(k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (_, Value::Null) => {}
        (b, p) => *b = p.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_named_on_the_wire() {
        for p in Preset::ALL {
            let json = serde_json::to_value(p).unwrap_or_default();
            assert_eq!(json, serde_json::Value::from(p.name()));
            assert_eq!(serde_json::from_value::<Preset>(json).ok(), Some(p));
        }
        let bad = serde_json::from_str::<Preset>("\"nope\"").map_err(|e| e.to_string());
        assert!(bad.is_err_and(|e| e.contains("unknown preset")));
    }
    use serde_json::json;

    #[test]
    fn presets_validate() {
        for p in Preset::ALL {
            p.params()
                .validate()
                .unwrap_or_else(|e| panic!("{}: {e}", p.name()));
        }
    }

    #[test]
    fn scaled_controller_moves_integrator_to_half() {
        let poles = Preset::Thesis.params().controller.poles();
        let max = poles.iter().map(|p| p.re).fold(f64::MIN, f64::max);
        assert!((max - 0.5025).abs() < 1e-3, "{poles:?}");
        let unscaled = Preset::ThesisUnscaled.params().controller.poles();
        assert!(unscaled.iter().any(|p| (p.re - 1.0).abs() < 1e-3));
    }

    #[test]
    fn partial_override_gives_full_set() {
        let p = FollowerParams::from_preset_and_overrides(
            Preset::Thesis,
            &json!({"lookahead_m": 1.2, "controller": {"scale": 0.5}}),
        )
        .unwrap();
        assert_eq!(p.lookahead_m, 1.2);
        assert_eq!(p.controller.scale, 0.5);
        assert_eq!(p.controller.b, Preset::Thesis.params().controller.b);
        assert_eq!(p.desired_distance_m, 0.25);
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            (json!({"range_min_m": -1.0}), "range_min_m"),
            (json!({"range_max_m": 0.1}), "range_max_m"),
            (json!({"cluster_max": 5}), "cluster_max"),
            (
                json!({"controller": {"a": [1.0, -5.0, 6.0]}}),
                "controller.a",
            ),
            (json!({"controller": {"u_max": -1.0}}), "controller.u_max"),
            (json!({"lookahed_m": 1.0}), "lookahed_m"),
            (json!({"delay_frames": -1}), "delay_frames"),
            (json!({"controller": {"scale": "big"}}), "controller.scale"),
            (json!({"controller": {"gain": 1.0}}), "controller.gain"),
            (json!({"projection": "sideways"}), "projection"),
        ];
        for (patch, field) in cases {
            let e = Preset::Thesis.params().with_overrides(&patch).unwrap_err();
            assert_eq!(e.field, field, "{patch}: {e}");
        }
    }

    #[test]
    fn json_names_are_stable() {
        let v = serde_json::to_value(Preset::Thesis.params()).unwrap();
        for k in [
            "range_min_m",
            "range_max_m",
            "cluster_min",
            "cluster_max",
            "lookahead_m",
            "desired_distance_m",
            "delay_frames",
            "fallback_frames",
            "wheel_base_m",
        ] {
            assert!(v.get(k).is_some(), "{k}");
        }
        for k in ["b", "a", "scale", "u_min", "u_max"] {
            assert!(v["controller"].get(k).is_some(), "controller.{k}");
        }
    }
}
