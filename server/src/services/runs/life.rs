//! A run's life as an operator drives it: created (its order, route and parameters checked,
//! the route against the walls), started (its robots taken in the store, followers armed
//! first, then the leader), stopped and resumed; each audited.

use convoy_proto::clock::unix_now_s;
use convoy_proto::params::FollowerParams;
use convoy_proto::wire::{EventKind, Role, ServerMsg};

use super::params::checked;
use super::{
    RunError, current_params, find_run, role_in, route_text, set_state, set_state_because,
};
use crate::model::{CreateRun, Hold, LiveMsg, RunRow, RunState};
use crate::rules::tokens::Principal;
use crate::services::audit;
use crate::state::Shared;
use crate::store::EventRow;

/// The order names known, online robots, each once: 422 for an order that cannot be (empty,
/// a robot twice), 409 for a robot that is not registered or not online (the state of the
/// hall, which the request cannot know).
fn check_order(order: &[String], known: &[String], s: &Shared) -> Result<(), RunError> {
    if order.is_empty() {
        return Err(RunError::invalid(
            "order is empty: name the leader first, then the followers",
            "order",
        ));
    }
    for (i, r) in order.iter().enumerate() {
        if order[..i].contains(r) {
            let problem = format!("robot {r} appears twice in the order");
            return Err(RunError::invalid(problem, "order"));
        } else if !known.contains(r) {
            return Err(RunError::RobotUnavailable(format!("unknown robot {r}")));
        } else if !s.hub.is_reachable(r) {
            return Err(RunError::RobotUnavailable(format!("robot {r} is offline")));
        }
    }
    Ok(())
}

/// 422 when the hall's map is known and the route's plan (from the leader's start, when the
/// map knows it) brings the robot's footprint within `margin_m` of a wall: the statement and the wall
/// named, before any robot moves.
async fn route_fits(
    s: &Shared,
    route: &str,
    leader: Option<&String>,
    margin_m: f64,
) -> Result<(), RunError> {
    let text = route.to_string();
    fits_named(s, route, leader, margin_m, move |statement| {
        convoy_proto::smrcl::statement_text(&text, statement).map_or_else(
            || "the start".to_string(),
            |(line, t)| format!("statement {statement} (line {line}, `{t}`)"),
        )
    })
    .await
}

/// A program to be saved as a route: it parses, and keeps clear of the hall's walls from
/// `leader`'s start with the guard's `margin_m` (422 naming the statement otherwise).
pub async fn program_fits(
    s: &Shared,
    program: &str,
    leader: Option<&String>,
    margin_m: f64,
) -> Result<(), RunError> {
    convoy_proto::smrcl::parse_program(program)
        .map_err(|e| RunError::invalid(format!("route does not parse: {e}"), "program"))?;
    route_fits(s, program, leader, margin_m).await
}

/// [`route_fits`] for a route drawn as waypoints: the segment or turn of the drawing named.
pub async fn drawn_fits(
    s: &Shared,
    drawn: &convoy_proto::smrcl::Drawn,
    leader: Option<&String>,
    margin_m: f64,
) -> Result<(), RunError> {
    let d = drawn.clone();
    fits_named(s, &drawn.program, leader, margin_m, move |statement| {
        d.piece(statement).to_string()
    })
    .await
}

/// The route's plan against the hall's walls, the misfit's place named by `name` (statement
/// number to text).
async fn fits_named(
    s: &Shared,
    route: &str,
    leader: Option<&String>,
    margin_m: f64,
    name: impl Fn(usize) -> String + Send + 'static,
) -> Result<(), RunError> {
    let Some(world) = s.world.as_ref() else {
        return Ok(());
    };
    let start = leader
        .and_then(|l| world.starts.get(l))
        .map_or_else(convoy_proto::Pose2::default, |p| {
            convoy_proto::Pose2::new(p[0], p[1], p[2])
        });
    let walls: Vec<_> = world
        .walls
        .iter()
        .map(|w| {
            (
                convoy_proto::Vec2::new(w[0], w[1]),
                convoy_proto::Vec2::new(w[2], w[3]),
            )
        })
        .collect();
    let text = route.to_string();
    let misfit = tokio::task::spawn_blocking(move || {
        let program = convoy_proto::smrcl::parse_program(&text).ok()?;
        let robot = convoy_proto::robot::SMR;
        let plan = convoy_proto::smrcl::plan(program, robot.wheel_base_m);
        let m =
            convoy_proto::smrcl::first_misfit(&plan, start, &walls, &robot.footprint, margin_m)?;
        Some(format!(
            "the route does not fit the hall: {}",
            m.describe(&name(m.statement), margin_m)
        ))
    })
    .await
    .map_err(|e| RunError::Internal(e.to_string()))?;
    match misfit {
        Some(message) => Err(RunError::invalid(message, "route")),
        None => Ok(()),
    }
}

/// Creates a run from `req`: order, route and parameters checked; it waits to be started.
/// Its id.
pub async fn create(s: &Shared, who: &Principal, req: CreateRun) -> Result<String, RunError> {
    let known: Vec<String> = s.store.robots().await?.into_iter().map(|r| r.id).collect();
    check_order(&req.order, &known, s)?;
    // A hand-driven leader has no route to check: the operator drives it, within the guard.
    let by_hand = req.route == convoy_proto::wire::HAND_ROUTE;
    if !by_hand {
        convoy_proto::smrcl::parse_program(route_text(&req.route))
            .map_err(|e| RunError::invalid(format!("route does not parse: {e}"), "route"))?;
    }
    let params = checked(FollowerParams::from_preset_and_overrides(
        req.preset,
        &req.params,
    ))?;
    let margin_m = params.guard.map_or(0.0, |g| g.margin_m);
    if !by_hand {
        route_fits(s, route_text(&req.route), req.order.first(), margin_m).await?;
    }
    let id = format!(
        "run-{}",
        crate::rules::tokens::generate()
            .map_err(|e| RunError::Internal(e.to_string()))?
            .get(..12)
            .unwrap_or("0")
    );
    let now = unix_now_s();
    let run = RunRow {
        id: id.clone(),
        state: RunState::Created,
        order: req.order,
        route: req.route,
        preset: req.preset,
        created_at: now,
        started_at: None,
        finished_at: None,
    };
    s.store.insert_run(run.clone()).await?;
    s.store.add_params(id.clone(), None, params, now).await?;
    s.store
        .add_event(
            EventRow::new(Some(id.clone()), EventKind::Created, "")
                .at(now)
                .by(who.name.clone()),
        )
        .await?;
    let what = format!(
        "order {}, preset {}",
        run.order.join(","),
        run.preset.name()
    );
    audit::record(s.store(), who, Some(&id), "create run", what).await;
    crate::services::peers::share(s, &LiveMsg::Run { run });
    Ok(id)
}

/// Starts a created run: its robots taken for it in the store, then followers armed first
/// and the leader last; a start that cannot reach them aborts the run.
pub async fn start(s: &Shared, who: &Principal, id: &str) -> Result<(), RunError> {
    crate::services::estop::refuse_while_latched(s)
        .map_err(|e| RunError::Conflict(e.to_string()))?;
    let run = find_run(s.store(), id).await?;
    if run.state != RunState::Created {
        return Err(RunError::Conflict(format!(
            "run {id} is {}, only a created run can start",
            run.state.as_str()
        )));
    }
    if let Some(r) = run.order.iter().find(|r| !s.hub.is_reachable(r)) {
        return Err(RunError::invalid(format!("robot {r} is offline"), "order"));
    }
    super::start(s, &run).await?;
    if let Err(e) = arm(s, &run).await {
        let why = format!("its robots could not be started: {e}");
        set_state_because(s, &run, RunState::Aborted, &why).await?;
        return Err(e);
    }
    audit::record(s.store(), who, Some(id), "start run", String::new()).await;
    Ok(())
}

/// Sends the run's robots their start, followers first, each with its parameters in force.
async fn arm(s: &Shared, run: &RunRow) -> Result<(), RunError> {
    let id = &run.id;
    s.hub.begin_run(id, &run.order);
    for robot in run.order.iter().rev() {
        let (version, params) = current_params(s.store(), id, Some(robot)).await?;
        let role = role_in(run, robot);
        s.hub.send(
            robot,
            ServerMsg::StartRun {
                run: id.clone(),
                role,
                route: (role == Role::Leader).then(|| route_text(&run.route).to_string()),
                params,
                version,
                resume: false,
            },
        );
    }
    Ok(())
}

/// Stops a run: every robot stops; the run is aborted (a run already over stays as it is).
/// The state it is in.
pub async fn stop(s: &Shared, who: &Principal, id: &str) -> Result<RunState, RunError> {
    let run = find_run(s.store(), id).await?;
    if run.state.is_over() {
        return Ok(run.state);
    }
    for robot in &run.order {
        s.hub.send(
            robot,
            ServerMsg::StopRun {
                run: id.to_string(),
            },
        );
    }
    set_state(s, &run, RunState::Aborted).await?;
    audit::record(s.store(), who, Some(id), "stop run", String::new()).await;
    Ok(RunState::Aborted)
}

/// Resumes a held run once every robot of it is online again; the hold lifted.
pub async fn resume(s: &Shared, who: &Principal, id: &str) -> Result<Hold, RunError> {
    let run = find_run(s.store(), id).await?;
    if run.state != RunState::Running {
        return Err(RunError::Conflict(format!(
            "run {id} is {}, not running",
            run.state.as_str()
        )));
    }
    let hold = crate::services::halt::resume(s, &run.id, &run.order)
        .await
        .map_err(|e| RunError::Conflict(e.to_string()))?;
    let detail = format!(
        "held since {:.1} ({}: {})",
        hold.since_s, hold.robot, hold.cause
    );
    audit::record(s.store(), who, Some(id), "resume run", detail).await;
    Ok(hold)
}
