//! `convoy server`: the coordinator, and its token administration.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use convoy_server::AppState;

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
}

#[derive(Debug, Subcommand)]
enum ServerSub {
    /// Agent tokens.
    #[command(subcommand)]
    Token(TokenCmd),
}

#[derive(Debug, Subcommand)]
enum TokenCmd {
    /// Create (or replace) the token of a robot's agent and print it.
    Add {
        robot: String,
        #[arg(long, default_value = "./convoy-data")]
        data: PathBuf,
    },
}

pub(crate) fn run(args: &ServerArgs) -> anyhow::Result<()> {
    if let Some(ServerSub::Token(TokenCmd::Add { robot, data })) = &args.cmd {
        std::fs::create_dir_all(data).with_context(|| data.display().to_string())?;
        let (mut tokens, _) =
            convoy_server::auth::Tokens::load(data, std::env::var("CONVOY_TOKEN").ok())?;
        println!("{}", tokens.add_agent(robot)?);
        return Ok(());
    }
    let (state, fresh) = AppState::open(&args.data, std::env::var("CONVOY_TOKEN").ok())
        .map_err(anyhow::Error::msg)?;
    if let Some(t) = fresh {
        println!(
            "operator token (stored in {}/operator.token): {t}",
            args.data.display()
        );
    }
    let rt = crate::runtime()?;
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(&args.bind)
            .await
            .with_context(|| format!("cannot listen on {}", args.bind))?;
        println!("convoy server on http://{}", listener.local_addr()?);
        convoy_server::serve(listener, state, crate::shutdown_signal()).await?;
        Ok(())
    })
}
