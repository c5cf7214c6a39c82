//! `convoy scip decode`: decode a raw sensor-side SCIP byte capture, one line per reply.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use convoy_agent::lidar::{LidarLink, LidarSource};
use convoy_proto::scip::Decoder;
use serde_json::json;

#[derive(Debug, Subcommand)]
pub(crate) enum ScipCmd {
    /// Open a URG (serial device or tcp:HOST:PORT), switch it to SCIP 2.0, print VV/PP/II as JSON.
    Probe { device: String },
    /// Decode a capture of what the sensor sent; a reply failing its checksum is reported and skipped.
    Decode {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

fn probe(device: &str) -> anyhow::Result<()> {
    let rt = crate::runtime()?;
    let source = LidarSource::parse(device).map_err(anyhow::Error::msg)?;
    let info = rt.block_on(async {
        let mut link = LidarLink::open(&source).await?;
        link.stop().await;
        Ok::<_, convoy_agent::lidar::LidarError>(link.info)
    })?;
    let obj = |kv: &[(String, String)]| {
        kv.iter()
            .map(|(k, v)| (k.clone(), json!(v)))
            .collect::<serde_json::Map<String, serde_json::Value>>()
    };
    println!(
        "{}",
        json!({"vv": obj(&info.vv), "pp": obj(&info.pp), "ii": obj(&info.ii)})
    );
    Ok(())
}

pub(crate) fn run(cmd: &ScipCmd) -> anyhow::Result<()> {
    let (file, json) = match cmd {
        ScipCmd::Probe { device } => return probe(device),
        ScipCmd::Decode { file, json } => (file, json),
    };
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let mut decoder = Decoder::new();
    decoder.push(&bytes);
    while let Some(reply) = decoder.next_reply() {
        let line = match &reply {
            Ok(r) => json!({
                "command": r.command,
                "status": r.status,
                "timestamp": r.timestamp,
                "values": if r.info.is_empty() { json!(r.values) } else { json!(null) },
                "info": if r.info.is_empty() { json!(null) } else { json!(r.info.iter().map(|(k, v)| (k.clone(), json!(v))).collect::<serde_json::Map<String, serde_json::Value>>()) },
                "error": null,
            }),
            Err(f) => json!({
                "command": f.command,
                "status": f.status,
                "timestamp": null,
                "values": null,
                "error": f.error.to_string(),
            }),
        };
        if *json {
            println!("{line}");
        } else {
            match &reply {
                Ok(r) if !r.info.is_empty() => {
                    println!("{} [{}]", r.command, r.status);
                    for (k, v) in &r.info {
                        println!("  {k}: {v}");
                    }
                }
                Ok(r) => println!(
                    "{} [{}] timestamp {} ms, {} values ({} error codes)",
                    r.command,
                    r.status,
                    r.timestamp.map_or("-".into(), |t| t.to_string()),
                    r.values.len(),
                    r.values.iter().filter(|v| **v < 20).count()
                ),
                Err(f) => println!("{}: {}", f.command, f.error),
            }
        }
    }
    Ok(())
}
