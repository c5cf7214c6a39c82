//! `convoy params`: every follower parameter with its unit, range and meaning, from the one
//! table the server validates with (`--markdown`: docs/parameters.md).

use clap::Args;
use convoy_proto::Preset;
use convoy_proto::fields::FIELDS;

#[derive(Debug, Args)]
pub(crate) struct ParamsArgs {
    /// The docs page (docs/parameters.md) instead of the table.
    #[arg(long)]
    markdown: bool,
    /// Only the fields this preset's follower reads (thesis, thesis-text, thesis-unscaled, v2).
    #[arg(long)]
    preset: Option<String>,
}

pub(crate) fn run(args: &ParamsArgs) -> anyhow::Result<()> {
    if args.markdown {
        print!("{}", convoy_proto::fields::markdown());
        return Ok(());
    }
    let preset = args
        .preset
        .as_deref()
        .map(Preset::from_name)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--preset: {}", e.message))?;
    for f in FIELDS
        .iter()
        .filter(|f| preset.is_none_or(|p| f.used_by.by(p)))
    {
        let value = preset
            .and_then(|p| f.get.and_then(|g| g(&p.params())))
            .map_or(String::new(), |v| format!("= {v}"));
        println!(
            "{:<30} {:<7} {:<18} {:<8} {}",
            f.name,
            f.unit,
            f.range_text(),
            value,
            f.description
        );
    }
    Ok(())
}
