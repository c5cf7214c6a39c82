//! `convoy server`: the coordinator, and its token administration.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use convoy_server::AppState;
use convoy_server::rules::throttle::ThrottleConfig;
use convoy_server::rules::tokens::Role;
use convoy_server::store::{Store, StoreUrl};

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub(crate) struct ServerArgs {
    #[command(subcommand)]
    cmd: Option<ServerSub>,
    /// Address to listen on; 127.0.0.1 unless told otherwise.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: String,
    /// Database and tokens.
    #[arg(long, default_value = "./convoy-data")]
    data: PathBuf,
    /// Keep runs, records, parameters and events in this PostgreSQL database instead of
    /// `convoy.sqlite` in --data: `postgres://USER@HOST:PORT/DATABASE` (replicas share one).
    #[arg(long, value_parser = store_url)]
    store: Option<StoreUrl>,
    /// Each agent's ceiling on records per second, as a multiple of the LiDAR's scan rate
    /// (10 Hz): past it the server stops acknowledging and the agent's spool holds the rest.
    #[arg(long, default_value_t = 30.0, value_parser = positive)]
    intake_multiple: f64,
    #[command(flatten)]
    foxglove: crate::cmd::server::FoxgloveArgs,
    /// Another origin whose pages may change things (repeatable): the public address of a
    /// reverse proxy in front of this server, e.g. `https://convoy.lab.example`. The
    /// server's own address is always allowed.
    #[arg(long = "allow-origin")]
    allow_origin: Vec<String>,
    /// An origin this server is reached at besides loopback (repeatable), e.g.
    /// `https://convoy.lab.example` or `http://10.0.0.2:8080`'s name: requests must be sent
    /// to a loopback name, an IP address or one of these hosts (a page elsewhere that rebinds
    /// its name to this address is refused); an https one makes the session cookie Secure.
    #[arg(long = "public-origin")]
    public_origin: Vec<String>,
    /// Browser sessions one token may have at once; a login past it ends the oldest.
    #[arg(long, default_value_t = convoy_server::state::sessions::SESSIONS_PER_TOKEN)]
    sessions_per_token: usize,
    /// Failed logins from one address (or for one token name) after which it is locked out;
    /// before that, 5 at once and then 10 a minute are checked.
    #[arg(long, default_value_t = ThrottleConfig::default().lockout_after)]
    login_lockout_after: u32,
    /// How long a lockout lasts, in minutes.
    #[arg(long, default_value_t = ThrottleConfig::default().lockout_s / 60.0, value_parser = positive)]
    login_lockout_minutes: f64,
    /// Also serve `/metrics` without a token on this address (e.g. 127.0.0.1:9100); on the
    /// main address it needs a viewer's token.
    #[arg(long)]
    metrics_bind: Option<String>,
    /// The hall's map for the dashboard: a JSON file `{"walls": [[x0, y0, x1, y1], ...]}`,
    /// metres in the start-line frame (the leader's start at the origin, facing +x).
    #[arg(long)]
    world: Option<PathBuf>,
}

/// The guarded Foxglove port's flags (`convoy server` and `convoy demo`).
#[derive(Debug, Args)]
pub(crate) struct FoxgloveArgs {
    /// Also serve the convoy live over the Foxglove WebSocket protocol on this port (off by
    /// default; docs/recording.md says how to connect).
    #[arg(long)]
    pub(crate) foxglove_port: Option<u16>,
    /// The address the Foxglove server listens on (loopback unless told otherwise).
    #[arg(long, default_value = "127.0.0.1")]
    pub(crate) foxglove_bind: String,
    /// Foxglove clients at once; past it a client is refused (each costs the server memory
    /// and a share of its time).
    #[arg(long, default_value_t = convoy_server::http::foxglove_port::MAX_CLIENTS)]
    pub(crate) foxglove_max_clients: usize,
}

/// Serves the live feed on the guarded Foxglove port (if a port is given, with at most so
/// many clients) and says where.
pub(crate) async fn foxglove_on(
    state: &convoy_server::Shared,
    args: &FoxgloveArgs,
) -> anyhow::Result<()> {
    let Some(port) = args.foxglove_port else {
        return Ok(());
    };
    let host = &args.foxglove_bind;
    let opts = convoy_server::http::foxglove_port::FoxgloveOptions {
        host: host.to_string(),
        port,
        max_clients: args.foxglove_max_clients,
    };
    let bound = convoy_server::http::foxglove_port::serve(state, &opts)
        .await
        .map_err(anyhow::Error::msg)?;
    println!("foxglove: ws://{host}:{bound}/?token=VIEWER_TOKEN (docs/recording.md)");
    Ok(())
}

pub(crate) fn store_url(s: &str) -> Result<StoreUrl, String> {
    StoreUrl::parse(s)
}

fn positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a positive number")),
    }
}

#[derive(Debug, Subcommand)]
enum ServerSub {
    /// People's and agents' tokens.
    #[command(subcommand)]
    Token(TokenCmd),
}

#[derive(Debug, Subcommand)]
enum TokenCmd {
    /// Create (or replace) a named token and print it; a running server takes it at once.
    /// Say what it is for: `--role viewer|operator|admin` (a person) or `--agent ROBOT`.
    Add {
        /// The token's name (for `revoke` and the audit trail), e.g. a person's or the robot's.
        name: String,
        /// A person's token: `viewer` (sees everything, may press E-STOP), `operator` (also
        /// runs, parameters, clearing an e-stop) or `admin` (also tokens).
        #[arg(long, value_parser = role, conflicts_with_all = ["agent", "operator"],
            required_unless_present_any = ["agent", "operator"])]
        role: Option<Role>,
        /// An agent token for this robot: it connects as this robot and no other.
        #[arg(long, conflicts_with = "operator")]
        agent: Option<String>,
        /// The same as `--role operator`.
        #[arg(long)]
        operator: bool,
        #[command(flatten)]
        at: TokenStore,
    },
    /// Remove a named token; a running server refuses it at once and drops an agent using it.
    Revoke {
        name: String,
        #[command(flatten)]
        at: TokenStore,
    },
    /// The named tokens and what each is for (never the tokens themselves).
    List {
        #[command(flatten)]
        at: TokenStore,
    },
}

/// Where the tokens are kept: the server's store.
#[derive(Debug, Args)]
struct TokenStore {
    /// The server's data directory (its `convoy.sqlite` holds the tokens).
    #[arg(long, default_value = "./convoy-data")]
    data: PathBuf,
    /// The server's PostgreSQL store instead, as given to `convoy server --store`.
    #[arg(long, value_parser = store_url)]
    store: Option<StoreUrl>,
}

fn role(s: &str) -> Result<Role, String> {
    Role::from_name(s).ok_or_else(|| format!("{s:?} is not a role: viewer, operator or admin"))
}

fn token_cmd(cmd: &TokenCmd) -> anyhow::Result<()> {
    let at = match cmd {
        TokenCmd::Add { at, .. } | TokenCmd::Revoke { at, .. } | TokenCmd::List { at } => at,
    };
    crate::runtime()?.block_on(async {
        let data = &at.data;
        std::fs::create_dir_all(data).with_context(|| data.display().to_string())?;
        let url = at
            .store
            .clone()
            .unwrap_or_else(|| StoreUrl::Sqlite(data.join("convoy.sqlite")));
        let store = Store::connect(&url)
            .await
            .with_context(|| format!("the tokens' store {}", url.shown()))?;
        convoy_server::services::token_book::import_files(&store, data).await?;
        token_in(&store, cmd).await
    })
}

async fn token_in(store: &Store, cmd: &TokenCmd) -> anyhow::Result<()> {
    use convoy_server::rules::tokens::Scope;
    use convoy_server::services::token_book;
    match cmd {
        TokenCmd::Add {
            name, agent, role, ..
        } => {
            let scope = match (agent, role) {
                (Some(robot), _) => Scope::Agent {
                    robot: robot.clone(),
                },
                (None, Some(role)) => Scope::of_role(*role),
                (None, None) => Scope::Operator,
            };
            println!("{}", token_book::add(store, name, scope).await?);
        }
        TokenCmd::Revoke { name, .. } => {
            token_book::revoke(store, name).await?;
            println!("revoked {name}");
        }
        TokenCmd::List { .. } => {
            for t in token_book::load(store).await? {
                match t.scope {
                    Scope::Agent { robot } => println!("{}\tagent of {robot}", t.name),
                    person => {
                        if let Some(role) = person.role() {
                            println!("{}\t{role}", t.name);
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

pub(crate) fn run(args: &ServerArgs) -> anyhow::Result<()> {
    if let Some(ServerSub::Token(cmd)) = &args.cmd {
        return token_cmd(cmd);
    }
    let rt = crate::runtime()?;
    let store = match &args.store {
        Some(url) => Some(
            rt.block_on(Store::connect(url))
                .with_context(|| format!("--store {}", url.shown()))?,
        ),
        None => None,
    };
    let world = match &args.world {
        None => None,
        Some(file) => {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("--world {}", file.display()))?;
            let mut world: convoy_server::model::WorldView = serde_json::from_str(&text)
                .with_context(|| format!("--world {}: not a map", file.display()))?;
            if world.walls.iter().flatten().any(|v| !v.is_finite()) {
                anyhow::bail!(
                    "--world {}: every wall coordinate must be a finite number",
                    file.display()
                );
            }
            world.source = file.display().to_string();
            Some(world)
        }
    };
    let options = convoy_server::ServerOptions {
        operator_token: std::env::var("CONVOY_TOKEN").ok(),
        intake: convoy_server::rules::intake::IntakeConfig::scan_multiple(args.intake_multiple),
        allowed_origins: args.allow_origin.clone(),
        public_origins: args.public_origin.clone(),
        sessions_per_token: args.sessions_per_token,
        login_throttle: ThrottleConfig {
            lockout_after: args.login_lockout_after.max(1),
            lockout_s: args.login_lockout_minutes * 60.0,
            ..ThrottleConfig::default()
        },
        store,
        world,
        ..convoy_server::ServerOptions::default()
    };
    let (state, fresh) = AppState::open_with(&args.data, options).map_err(anyhow::Error::msg)?;
    if let Some(t) = fresh {
        println!(
            "admin token (stored in {}/operator.token): {t}",
            args.data.display()
        );
    }
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(&args.bind)
            .await
            .with_context(|| format!("cannot listen on {}", args.bind))?;
        let addr = listener.local_addr()?;
        println!("convoy server on http://{addr}");
        println!("dashboard: http://{addr}/ (sign in with a token from `convoy server token add NAME --role ROLE`)");
        if let Some(bind) = &args.metrics_bind {
            crate::cmd::server::metrics_on(bind, &state).await?;
        }
        foxglove_on(&state, &args.foxglove).await?;
        convoy_server::serve(listener, state, crate::shutdown_signal()).await?;
        Ok(())
    })
}

/// `--metrics-bind`: `/metrics` without a token on a listener of its own.
pub(crate) async fn metrics_on(bind: &str, state: &convoy_server::Shared) -> anyhow::Result<()> {
    let l = tokio::net::TcpListener::bind(bind)
        .await
        .with_context(|| format!("--metrics-bind: cannot listen on {bind}"))?;
    println!("metrics: http://{}/metrics", l.local_addr()?);
    tokio::spawn(convoy_server::serve_metrics(l, state.clone()));
    Ok(())
}
