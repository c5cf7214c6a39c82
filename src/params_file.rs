//! A parameter set from a preset name and an optional JSON file of overrides.

use std::path::PathBuf;

use anyhow::Context;
use convoy_proto::{FollowerParams, Preset};

/// The preset's parameters with the file's partial FollowerParams merged over them.
pub fn load_params(preset: &str, file: Option<&PathBuf>) -> anyhow::Result<FollowerParams> {
    let preset = Preset::from_name(preset)?;
    let overrides = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{} is not valid JSON", path.display()))?
        }
        None => serde_json::Value::Null,
    };
    FollowerParams::from_preset_and_overrides(preset, &overrides).context("invalid parameters")
}
