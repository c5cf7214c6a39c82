//! The API's request and response bodies; their schemas make the OpenAPI document.

use std::collections::BTreeMap;

use convoy_proto::wire::Role;
use convoy_proto::{FollowerParams, FollowerState, Pose2, Preset};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::run::*;
use crate::rules::tokens::Scope;

/// `GET /api/health`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Health {
    pub status: HealthStatus,
    /// Why the server is degraded (the store cannot write: "disk full").
    pub reason: Option<String>,
    /// Since when (Unix seconds).
    pub since_s: Option<f64>,
    /// This server drives a simulation (`convoy demo`).
    pub simulation: bool,
}

/// `ok`, or `degraded`: serving, but the run store cannot write (records are not acknowledged;
/// the agents keep them until it can).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HealthStatus {
    Ok,
    Degraded,
}

/// One robot as `GET /api/robots` lists it: stored, and live when online.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RobotView {
    pub id: String,
    pub online: bool,
    pub role: Option<Role>,
    pub speed_mps: f64,
    pub param_version: u32,
    pub state: Option<FollowerState>,
    pub distance_m: Option<f64>,
    pub cluster_size: Option<i32>,
    /// The follower feeds the robot ahead's relayed speed forward.
    pub relayed: bool,
    pub pose: Option<Pose2>,
    pub clock_offset_s: Option<f64>,
    /// How fast the robot's clock runs against the wall (1 on a robot; a simulated world's
    /// time scale), as its agent measured it; the server's ceilings follow it.
    pub clock_rate: Option<f64>,
    /// Messages refused from this robot's agent since the server started: records or
    /// reports for a run it is not in, a route done it may not report, records past its
    /// ceiling.
    pub refused: u64,
}

/// `POST /api/runs`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateRun {
    /// Leader first, then the followers; each a registered, online robot, once.
    #[schema(min_items = 1)]
    pub order: Vec<String>,
    /// `thesis`, `hand` (an operator drives the leader from the dashboard), or SMR-CL text.
    #[serde(default = "default_route")]
    pub route: String,
    #[serde(default = "default_preset")]
    pub preset: Preset,
    /// A partial FollowerParams applied over the preset, e.g. `{"lookahead_m": 1.0}`.
    #[serde(default)]
    #[schema(value_type = Object)]
    pub params: serde_json::Value,
}

fn default_route() -> String {
    "thesis".into()
}

fn default_preset() -> Preset {
    Preset::Thesis
}

/// A run just created.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Created {
    pub id: String,
}

/// A run's state after a start or a stop.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RunStateView {
    pub id: String,
    pub state: RunState,
}

/// `POST /api/estop`: who was sent the e-stop, and the latch now in force.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Estopped {
    pub estopped: Vec<String>,
    pub latch: crate::rules::latch::Latch,
}

/// `POST /api/runs/{id}/estop`: the run's robots that were sent the e-stop (connected ones).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RunEstopped {
    pub run: String,
    pub estopped: Vec<String>,
}

/// `POST /api/estop` (the body is optional): where the press came from.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct EstopRequest {
    #[serde(default)]
    pub source: Option<crate::rules::latch::EstopSource>,
}

/// `GET /api/estop`: the latch in force, if any.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct EstopView {
    pub latch: Option<crate::rules::latch::Latch>,
}

/// `POST /api/sim/reset`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SimReset {
    pub reset: bool,
}

/// `PUT /api/runs/{id}/params`: the version made.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Pushed {
    pub version: u32,
}

/// One parameter version and who has acknowledged it.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ParamVersionView {
    pub version: u32,
    /// Pushed to this robot only; all when absent.
    pub robot: Option<String>,
    pub params: FollowerParams,
    /// Per robot it was meant for: acknowledged yet.
    pub acked: BTreeMap<String, bool>,
    pub created_at: f64,
}

/// `GET /api/runs/{id}/params`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ParamsView {
    pub preset: Preset,
    pub current: FollowerParams,
    pub history: Vec<ParamVersionView>,
}

/// Which robot a parameter push is for (all when absent).
#[derive(Debug, Clone, Deserialize, IntoParams)]
pub struct RobotQuery {
    pub robot: Option<String>,
}

/// Every error response: a short message, the field it concerns (422), the request id.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    pub error: String,
    pub field: Option<String>,
    pub request_id: Option<String>,
    /// The run that holds a robot the request needs (a start refused with 409).
    pub run: Option<String>,
}

/// A parameter push: the FollowerParams fields to change (at least one; objects merge), over
/// the set in force, e.g. `{"lookahead_m": 1.0}`.
#[derive(Debug, Clone, Deserialize)]
#[serde(transparent)]
pub struct ParamsPatch(pub serde_json::Map<String, serde_json::Value>);

impl utoipa::PartialSchema for ParamsPatch {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::ObjectBuilder::new()
            .min_properties(Some(1))
            .description(Some(
                "The FollowerParams fields to change (at least one), e.g. {\"lookahead_m\": 1.0}",
            ))
            .into()
    }
}

impl utoipa::ToSchema for ParamsPatch {}

/// What a token is for, as the tokens API names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TokenKind {
    Viewer,
    Operator,
    Admin,
    /// One robot's agent (`robot` names it).
    Agent,
}

impl TokenKind {
    pub fn as_str(self) -> &'static str {
        match self {
            TokenKind::Viewer => "viewer",
            TokenKind::Operator => "operator",
            TokenKind::Admin => "admin",
            TokenKind::Agent => "agent",
        }
    }
}

/// One named token as `GET /api/tokens` lists it (the token itself is never shown again).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenView {
    pub name: String,
    pub role: TokenKind,
    /// The robot of an agent token.
    pub robot: Option<String>,
}

impl From<(String, Scope)> for TokenView {
    fn from((name, scope): (String, Scope)) -> Self {
        let (role, robot) = match scope {
            Scope::Viewer => (TokenKind::Viewer, None),
            Scope::Operator => (TokenKind::Operator, None),
            Scope::Admin => (TokenKind::Admin, None),
            Scope::Agent { robot } => (TokenKind::Agent, Some(robot)),
        };
        Self { name, role, robot }
    }
}

/// `POST /api/tokens`: a person's token by role, or a robot's agent's. A name is 1 to 64
/// letters, digits, '-', '_' or '.'.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(tag = "role", rename_all = "snake_case", deny_unknown_fields)]
pub enum AddToken {
    Viewer {
        #[schema(pattern = r"^[A-Za-z0-9._-]{1,64}$")]
        name: String,
    },
    Operator {
        #[schema(pattern = r"^[A-Za-z0-9._-]{1,64}$")]
        name: String,
    },
    Admin {
        #[schema(pattern = r"^[A-Za-z0-9._-]{1,64}$")]
        name: String,
    },
    /// One robot's agent: it connects as `robot` and no other.
    Agent {
        #[schema(pattern = r"^[A-Za-z0-9._-]{1,64}$")]
        name: String,
        #[schema(pattern = r"^[A-Za-z0-9._-]{1,64}$")]
        robot: String,
    },
}

impl AddToken {
    /// Its name and what it is for.
    pub fn into_parts(self) -> (String, Scope) {
        match self {
            AddToken::Viewer { name } => (name, Scope::Viewer),
            AddToken::Operator { name } => (name, Scope::Operator),
            AddToken::Admin { name } => (name, Scope::Admin),
            AddToken::Agent { name, robot } => (name, Scope::Agent { robot }),
        }
    }
}

/// A token just made: shown once.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct NewToken {
    pub name: String,
    pub role: TokenKind,
    pub robot: Option<String>,
    pub token: String,
}

/// One parameter group, in the form's order.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ParamGroup {
    pub id: convoy_proto::fields::Group,
    pub title: &'static str,
}

/// `GET /api/params/schema`: every FollowerParams field (name, group, unit, range, meaning,
/// which follower reads it) and, per preset, the fields it uses. The dashboard's form and
/// its messages are built from this; the OpenAPI document's FollowerParams carries the same.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ParamSchema {
    pub groups: Vec<ParamGroup>,
    pub fields: Vec<convoy_proto::fields::Field>,
    /// Per preset name, the fields its follower reads.
    pub used_by_preset: BTreeMap<String, Vec<&'static str>>,
}

impl ParamSchema {
    pub fn new() -> Self {
        use convoy_proto::fields::{FIELDS, Group};
        Self {
            groups: [
                Group::Perception,
                Group::SpeedControl,
                Group::Steering,
                Group::V2,
                Group::Guard,
            ]
            .into_iter()
            .map(|id| ParamGroup {
                id,
                title: id.title(),
            })
            .collect(),
            fields: FIELDS.to_vec(),
            used_by_preset: Preset::ALL
                .into_iter()
                .map(|p| {
                    let used = FIELDS.iter().filter(|f| f.used_by.by(p)).map(|f| f.name);
                    (p.name().to_string(), used.collect())
                })
                .collect(),
        }
    }
}

impl Default for ParamSchema {
    fn default() -> Self {
        Self::new()
    }
}

/// The hall as the dashboard draws it, in the start-line frame (the leader's start at the
/// origin facing +x, metres): its walls, and where it came from.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WorldView {
    /// Wall segments `[x0, y0, x1, y1]`.
    pub walls: Vec<[f64; 4]>,
    /// What drew them: "simulation", a file name; empty when no map was given.
    #[serde(default)]
    pub source: String,
    /// Where robots stand at their start (`[x, y, heading_rad]`), when known (a simulation's
    /// lanes): a run's route is checked against the walls from its leader's; else from the
    /// origin.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub starts: BTreeMap<String, [f64; 3]>,
}

/// A route the server knows by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RouteName {
    /// The thesis's route (docs/thesis.md).
    Thesis,
}

/// Which named route to plan (a run's own route: `GET /api/runs/{id}/plan`).
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PlanQuery {
    #[param(inline)]
    pub route: RouteName,
}

/// A waypoint of a drawn route (m), in the leader's start frame: x ahead, y left.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub x_m: f64,
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub y_m: f64,
}

impl<'de> Deserialize<'de> for Waypoint {
    /// An object `{x_m, y_m}` only (serde would take `[x, y]` too, which the schema does not
    /// allow).
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Fields {
            x_m: f64,
            y_m: f64,
        }
        let v = serde_json::Value::deserialize(d)?;
        if !v.is_object() {
            return Err(serde::de::Error::custom(
                "a waypoint is an object {\"x_m\": .., \"y_m\": ..}",
            ));
        }
        let f: Fields = serde_json::from_value(v).map_err(serde::de::Error::custom)?;
        Ok(Self {
            x_m: f.x_m,
            y_m: f.y_m,
        })
    }
}

/// `POST /api/routes/draw`: waypoints to turn into a route.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DrawRoute {
    #[schema(min_items = 1, max_items = 200)]
    pub waypoints: Vec<Waypoint>,
    /// The leader's speed.
    #[serde(default = "default_draw_speed")]
    #[schema(minimum = 0.05, maximum = 0.4)]
    pub speed_mps: f64,
    /// Every turn's radius, at least the 0.3 m the thesis's followers followed.
    #[serde(default = "default_draw_radius")]
    #[schema(minimum = 0.3, maximum = 1000.0)]
    pub radius_m: f64,
    /// The leader that will drive it: the route is checked from where the hall's map puts it.
    #[serde(default)]
    pub leader: Option<String>,
}

impl DrawRoute {
    /// The ranges the schema states (a drawing that cannot be driven is another matter: the
    /// answer's `refused`): the message and the field.
    pub fn check(&self) -> Result<(), (String, &'static str)> {
        use convoy_proto::smrcl::{MAX_REACH_M, MAX_WAYPOINTS, MIN_RADIUS_M, SPEED_RANGE_MPS};
        if !(1..=MAX_WAYPOINTS).contains(&self.waypoints.len()) {
            return Err((
                format!(
                    "{} waypoints: give 1 to {MAX_WAYPOINTS}",
                    self.waypoints.len()
                ),
                "waypoints",
            ));
        }
        if let Some(i) = self
            .waypoints
            .iter()
            .position(|w| w.x_m.abs() > MAX_REACH_M || w.y_m.abs() > MAX_REACH_M)
        {
            return Err((
                format!(
                    "waypoint {} is farther than {MAX_REACH_M} m from the start",
                    i + 1
                ),
                "waypoints",
            ));
        }
        if !(SPEED_RANGE_MPS.0..=SPEED_RANGE_MPS.1).contains(&self.speed_mps) {
            return Err((
                format!(
                    "speed_mps {} is outside [{}, {}]",
                    self.speed_mps, SPEED_RANGE_MPS.0, SPEED_RANGE_MPS.1
                ),
                "speed_mps",
            ));
        }
        if !(MIN_RADIUS_M..=MAX_REACH_M).contains(&self.radius_m) {
            return Err((
                format!(
                    "radius_m {} is outside [{MIN_RADIUS_M}, {MAX_REACH_M}]",
                    self.radius_m
                ),
                "radius_m",
            ));
        }
        Ok(())
    }
}

fn default_draw_speed() -> f64 {
    0.3
}

fn default_draw_radius() -> f64 {
    0.5
}

/// The longest program a saved route may hold.
pub const ROUTE_MAX_BYTES: usize = 64 * 1024;

/// `POST /api/routes`: an SMR-CL program saved under a name (a drawn route's, or any).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SaveRoute {
    /// 1 to 64 letters, digits, '-', '_' or '.' (not `draw`); a name already saved is refused.
    #[schema(pattern = r"^(?!draw$)[A-Za-z0-9._-]{1,64}$")]
    pub name: String,
    /// SMR-CL, at most 64 KiB; it must parse and, where the hall's map is known, keep clear of
    /// its walls.
    #[schema(max_length = 65536)]
    pub program: String,
    /// The leader it is checked from (where the hall's map puts it); else the origin.
    #[serde(default)]
    pub leader: Option<String>,
}

impl SaveRoute {
    /// The name's and the program's form; the message and the field.
    pub fn check(&self) -> Result<(), (String, &'static str)> {
        let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
        if self.name.is_empty() || self.name.len() > 64 || !self.name.chars().all(ok) {
            return Err((
                "a route's name is 1 to 64 letters, digits, '-', '_' or '.'".into(),
                "name",
            ));
        }
        // `POST /api/routes/draw` is the drawing's own.
        if self.name == "draw" {
            return Err(("\"draw\" is not a route's name".into(), "name"));
        }
        if self.program.len() > ROUTE_MAX_BYTES {
            return Err((
                format!("the program is over {ROUTE_MAX_BYTES} bytes"),
                "program",
            ));
        }
        Ok(())
    }
}

/// A saved route as listed: its name, who saved it and when, and its plan's length and time.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RouteView {
    pub name: String,
    pub saved_s: f64,
    pub saved_by: String,
    pub length_m: f64,
    pub duration_s: f64,
    /// The SMR-CL (also `GET /api/routes/{name}/route.smr`).
    pub program: String,
}

/// `POST /api/runs/{id}/route`: the path the run's leader drove, saved as a route.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SaveDrivenRoute {
    /// As a saved route's name.
    #[schema(pattern = r"^(?!draw$)[A-Za-z0-9._-]{1,64}$")]
    pub name: String,
    /// The speed the route drives at.
    #[serde(default = "default_draw_speed")]
    #[schema(minimum = 0.05, maximum = 0.4)]
    pub speed_mps: f64,
    /// The tightest turn the route makes: a turn the leader drove tighter is driven at this
    /// radius. By default the tightest a follower follows, which an operator's turns at the
    /// `hand` limits (0.3 m/s, 1 rad/s) reach.
    #[serde(default = "default_driven_radius")]
    #[schema(minimum = 0.3, maximum = 1000.0)]
    pub radius_m: f64,
}

fn default_driven_radius() -> f64 {
    convoy_proto::smrcl::MIN_RADIUS_M
}

/// `POST /api/routes`'s answer: the route as saved, or why it was not (nothing saved).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SavedRouteView {
    pub route: Option<RouteView>,
    /// The program does not parse (the line), or passes a wall closer than v2's guard margin
    /// (the statement and the wall).
    pub refused: Option<String>,
}

/// A drawn route: its SMR-CL (what `POST /api/runs` takes as `route`, and a `.smr` file) and
/// its plan, checked against the hall's walls; or why it cannot be driven.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct DrawnRouteView {
    pub program: Option<String>,
    pub plan: Option<PlanView>,
    /// Why the drawing cannot be driven, naming the waypoint, the segment or the turn: two
    /// waypoints in one place, a segment too short for its turns, a turn back on itself, a
    /// segment or turn that passes a wall closer than v2's guard margin.
    pub refused: Option<String>,
    /// The hall's map was known, so the walls were checked.
    pub walls_checked: bool,
}

/// `GET /api/plan`: the path the route drives on an ideal robot from the leader's start.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PlanView {
    /// `[x, y]` every 2 cm, start-line frame.
    pub points_m: Vec<[f64; 2]>,
    pub length_m: f64,
    pub duration_s: f64,
    /// The route ends by itself (else it was cut off after 600 s).
    pub complete: bool,
}
