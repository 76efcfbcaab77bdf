//! The config file: one section per part (`[vlm]`, `[tui]`, `[arm]`, `[grasp]`), each
//! section's type owned by its module; this module only reads and locates the file.

use serde::{Deserialize, Serialize};

/// The config file (TOML). Looked up at `--config`, else `$QWENGRASP_CONFIG`, else
/// `$XDG_CONFIG_HOME/qwengrasp/config.toml` (`~/.config/...`); absent = defaults.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AppConfig {
    /// The model endpoint; no `endpoint` = the offline grounder.
    pub vlm: crate::vlm::VlmSettings,
    /// Folder of the prompt files (default: see [`crate::vlm::prompts::Prompts::find`]).
    pub prompts_dir: Option<std::path::PathBuf>,
    pub tui: TuiSettings,
    pub arm: crate::arm::ArmSettings,
    pub grasp: crate::grasp::GraspSettings,
}

/// The `[tui]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TuiSettings {
    /// A theme in the themes folder: dark, light, high-contrast.
    pub theme: String,
    pub themes_dir: Option<std::path::PathBuf>,
    /// Sends the plan on the confirm card; a Ctrl/Alt chord or a function key, never
    /// Enter or a printable key.
    pub confirm_key: String,
    /// Stops a motion in progress.
    pub halt_key: String,
    /// A confirm card expires after this long, seconds.
    pub card_expiry_s: f64,
    /// Where the Rerun log goes: auto (a viewer on the default port, else the session's
    /// .rrd in the state folder), off, spawn, connect[=URL], save=FILE.rrd.
    pub rerun: String,
}

impl Default for TuiSettings {
    fn default() -> Self {
        TuiSettings {
            theme: "dark".into(),
            themes_dir: None,
            confirm_key: "ctrl+y".into(),
            halt_key: "ctrl+x".into(),
            card_expiry_s: 30.0,
            rerun: "auto".into(),
        }
    }
}

/// The XDG state folder of this app (`$XDG_STATE_HOME/qwengrasp`, else
/// `~/.local/state/qwengrasp`): transcripts, exports, recordings.
pub fn state_dir() -> std::path::PathBuf {
    std::env::var_os("XDG_STATE_HOME")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".local/state"))
        })
        .unwrap_or_else(std::env::temp_dir)
        .join("qwengrasp")
}

impl AppConfig {
    /// The config file to read, if any.
    pub fn locate(explicit: Option<&std::path::Path>) -> Option<std::path::PathBuf> {
        if let Some(p) = explicit {
            return Some(p.to_path_buf());
        }
        if let Some(p) = std::env::var_os("QWENGRASP_CONFIG") {
            return Some(p.into());
        }
        let base = std::env::var_os("XDG_CONFIG_HOME")
            .map(std::path::PathBuf::from)
            .or_else(|| {
                std::env::var_os("HOME").map(|h| std::path::PathBuf::from(h).join(".config"))
            })?;
        let p = base.join("qwengrasp").join("config.toml");
        p.is_file().then_some(p)
    }

    /// Reads the config; errors name the file and the problem (unknown keys included).
    pub fn load(explicit: Option<&std::path::Path>) -> anyhow::Result<AppConfig> {
        let Some(path) = Self::locate(explicit) else {
            return Ok(AppConfig::default());
        };
        let text = std::fs::read_to_string(&path)
            .map_err(|e| anyhow::anyhow!("cannot read config {}: {e}", path.display()))?;
        toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "config {}: {}",
                path.display(),
                e.to_string()
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        })
    }
}
