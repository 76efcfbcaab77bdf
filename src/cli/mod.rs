//! The command line: its clap definitions ([`args`]), the one place where its flags are
//! laid over the config file ([`Overrides`]), and the commands' bodies ([`commands`]).
//! `main.rs` only parses, loads the config, applies the overrides and dispatches; what
//! it prints for an error is [`error_text::one_line`], and a closed stdout
//! ([`output::StdoutClosed`]) ends a command quietly.

pub mod args;
pub mod commands;
pub mod error_text;
pub mod output;
mod overrides;

pub use args::{
    ArmCheckArgs, ArmCommand, AskArgs, CaptureArgs, Cli, Command, ImportKind, PlanArgs, TuiArgs,
};
pub use overrides::Overrides;

use std::path::Path;

use crate::config::AppConfig;

/// The config file (`--config`, else the default places; see [`AppConfig::locate`]) with
/// a command's flags laid over it: flag > config file > default.
pub fn load_config(path: Option<&Path>, overrides: &Overrides) -> anyhow::Result<AppConfig> {
    let mut config = AppConfig::load(path)?;
    overrides.apply(&mut config);
    config.check().map_err(|e| match AppConfig::locate(path) {
        Some(p) => anyhow::anyhow!("config {}: {e}", p.display()),
        None => anyhow::anyhow!("config: {e}"),
    })?;
    Ok(config)
}
