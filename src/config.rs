//! The config file: one section per part (`[vlm]`, `[tui]`, `[arm]`, `[grasp]`, `[camera]`), each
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
    /// The cell's camera (rosbridge); no `url` = none.
    pub camera: crate::camera::CameraSettings,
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
    pub confirm_key: crate::keys::KeyBinding,
    /// Stops a motion in progress.
    pub halt_key: crate::keys::KeyBinding,
    /// A confirm card expires after this long, seconds.
    pub card_expiry_s: f64,
    /// Where the Rerun log goes: auto (a viewer on the default port, else the session's
    /// .rrd in the state folder), off, spawn, connect[=URL], save=FILE.rrd.
    pub rerun: crate::viz::RerunSink,
}

impl Default for TuiSettings {
    fn default() -> Self {
        TuiSettings {
            theme: "dark".into(),
            themes_dir: None,
            confirm_key: crate::keys::KeyBinding::ctrl('y'),
            halt_key: crate::keys::KeyBinding::ctrl('x'),
            card_expiry_s: 30.0,
            rerun: crate::viz::RerunSink::Auto,
        }
    }
}

pub use crate::shipped::state_dir;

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
        let text = std::fs::read_to_string(&path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => anyhow::anyhow!(
                "config {}: no such file; check --config and $QWENGRASP_CONFIG (without either, only an existing $XDG_CONFIG_HOME/qwengrasp/config.toml is read)",
                path.display()
            ),
            _ => anyhow::anyhow!("cannot read config {}: {e}", path.display()),
        })?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Workspace, keys and sinks are read into their types with the file: a bad value
    /// is reported with the file, the line of the key and why.
    #[test]
    fn bad_values_are_reported_with_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        for (text, key, why) in [
            ("[arm]\nworkspace = \"1,2\"\n", "workspace", "6 numbers"),
            (
                "[tui]\nconfirm_key = \"ctrl+blah\"\n",
                "confirm_key",
                "unknown key 'blah'",
            ),
            ("[tui]\nrerun = \"sav\"\n", "rerun", "not a Rerun sink"),
            (
                "[grasp]\nsupport_plane_z_base = 750\n",
                "support_plane_z_base",
                "in metres",
            ),
        ] {
            let path = dir.path().join("config.toml");
            std::fs::write(&path, text).unwrap();
            let e = AppConfig::load(Some(&path)).unwrap_err().to_string();
            assert!(
                e.contains(&path.display().to_string()) && e.contains(key) && e.contains(why),
                "{e}"
            );
        }
        let path = dir.path().join("good.toml");
        std::fs::write(
            &path,
            "[arm]\nworkspace = \"-0.4,0.4,-0.4,0.4,-0.05,0.5\"\n[tui]\nconfirm_key = \"alt+f2\"\nrerun = \"save=/tmp/x.rrd\"\n[grasp]\nsupport_plane_z_base = 0\n",
        )
        .unwrap();
        let c = AppConfig::load(Some(&path)).unwrap();
        assert_eq!(c.arm.workspace.unwrap().z0, -0.05);
        assert_eq!(c.tui.confirm_key.to_string(), "Alt+F2");
        assert_eq!(c.grasp.support_plane_z_base_m(), Some(0.0));
        assert_eq!(AppConfig::default().grasp.support_plane_z_base_m(), None);
        assert_eq!(
            c.tui.rerun,
            crate::viz::RerunSink::Save("/tmp/x.rrd".into())
        );
    }
}
