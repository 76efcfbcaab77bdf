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
    /// Sends the plan on the confirm card; a Ctrl chord or a function key, never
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

/// Absolute ceilings no config can pass: the caps of `[arm]` and `[arm.urscript]` may be
/// set lower, never higher. A real arm at these speeds is still a collaborative-speed
/// motion that a person can stop (the hardware e-stop stays authoritative).
pub mod ceilings {
    /// b-CAP `ExtSpeed`, percent of the controller's maximum.
    pub const BCAP_SPEED_PERCENT: f64 = 50.0;
    /// URScript `movel` tool speed, m/s.
    pub const UR_TOOL_SPEED_M_S: f64 = 0.5;
    /// URScript `movel` tool acceleration, m/s^2.
    pub const UR_TOOL_ACCEL_M_S2: f64 = 2.5;
}

pub use crate::setting::SettingError;

/// A number of the config outside its documented range: the key, its value and the
/// range (`lo_open`: the range excludes `lo`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: must be a number in {}{lo}, {hi}]", if *lo_open { "(" } else { "[" })]
pub struct OutOfRange {
    pub key: &'static str,
    pub value: f64,
    pub lo: f64,
    pub lo_open: bool,
    pub hi: f64,
}

/// One number of the config against its documented range.
fn in_range(key: &'static str, v: f64, lo: f64, lo_open: bool, hi: f64) -> Result<(), OutOfRange> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        Err(OutOfRange {
            key,
            value: v,
            lo,
            lo_open,
            hi,
        })
    }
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

    /// Every number of the config in its documented range (finite; the caps under the
    /// [`ceilings`]): the first one that is not, with its key, value and range. Checked
    /// when the config is read and the flags laid over it, so a bad one stops the start.
    pub fn check(&self) -> Result<(), OutOfRange> {
        use crate::arm::delivery::{UR_JOINT_ACCEL_CAP_RAD_S2, UR_JOINT_SPEED_CAP_RAD_S};
        let a = &self.arm;
        let u = &a.urscript;
        let v = &self.vlm;
        let c = &self.camera;
        let r = &a.rosbridge;
        let checks: Vec<(&'static str, f64, f64, bool, f64)> = vec![
            (
                "tui.card_expiry_s",
                self.tui.card_expiry_s,
                1.0,
                false,
                600.0,
            ),
            ("arm.speed_fraction", a.speed_fraction, 0.0, true, 1.0),
            (
                "arm.real_speed_cap_percent",
                a.real_speed_cap_percent,
                0.0,
                true,
                ceilings::BCAP_SPEED_PERCENT,
            ),
            (
                "arm.real_speed_percent",
                a.real_speed_percent,
                0.0,
                true,
                a.real_speed_cap_percent.min(ceilings::BCAP_SPEED_PERCENT),
            ),
            (
                "arm.waypoints.pregrasp_m",
                a.waypoints.pregrasp_m,
                0.0,
                false,
                0.5,
            ),
            ("arm.waypoints.lift_m", a.waypoints.lift_m, 0.0, false, 0.5),
            (
                "arm.urscript.speed_cap_m_s",
                u.speed_cap_m_s,
                0.0,
                true,
                ceilings::UR_TOOL_SPEED_M_S,
            ),
            (
                "arm.urscript.accel_cap_m_s2",
                u.accel_cap_m_s2,
                0.0,
                true,
                ceilings::UR_TOOL_ACCEL_M_S2,
            ),
            (
                "arm.urscript.speed_m_s",
                u.speed_m_s,
                0.0,
                true,
                u.speed_cap_m_s.min(ceilings::UR_TOOL_SPEED_M_S),
            ),
            (
                "arm.urscript.accel_m_s2",
                u.accel_m_s2,
                0.0,
                true,
                u.accel_cap_m_s2.min(ceilings::UR_TOOL_ACCEL_M_S2),
            ),
            (
                "arm.urscript.joint_speed_rad_s",
                u.joint_speed_rad_s,
                0.0,
                true,
                UR_JOINT_SPEED_CAP_RAD_S,
            ),
            (
                "arm.urscript.joint_accel_rad_s2",
                u.joint_accel_rad_s2,
                0.0,
                true,
                UR_JOINT_ACCEL_CAP_RAD_S2,
            ),
            (
                "arm.rosbridge.action_timeout_s",
                r.action_timeout_s,
                0.0,
                true,
                3600.0,
            ),
            (
                "arm.rosbridge.status_timeout_s",
                r.status_timeout_s,
                0.0,
                true,
                3600.0,
            ),
            ("vlm.timeout_s", v.timeout_s, 0.0, true, 3600.0),
            (
                "vlm.first_byte_timeout_s",
                v.first_byte_timeout_s,
                0.0,
                true,
                3600.0,
            ),
            ("vlm.retry_budget_s", v.retry_budget_s, 0.0, false, 3600.0),
            ("vlm.retries", f64::from(v.retries), 0.0, false, 20.0),
            (
                "vlm.max_tokens",
                f64::from(v.max_tokens),
                1.0,
                false,
                1_000_000.0,
            ),
            ("camera.timeout_s", c.timeout_s, 0.0, true, 600.0),
            (
                "camera.pair_tolerance_ms",
                c.pair_tolerance_ms,
                0.0,
                true,
                10_000.0,
            ),
            ("camera.tf_wait_s", c.tf_wait_s, 0.0, true, 600.0),
            ("arm.bcap.tool", f64::from(a.bcap.tool), 0.0, false, 63.0),
            (
                "arm.assumed_base.base_offset_m (length)",
                a.assumed_base.map_or(0.25, |b| b.base_offset_m.norm()),
                0.0,
                false,
                2.0,
            ),
        ];
        for (key, value, lo, lo_open, hi) in checks {
            in_range(key, value, lo, lo_open, hi)?;
        }
        Ok(())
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

    /// Issue 29: every number is checked when the config is read: out of range, not a
    /// number or infinite, it is one line with the key, the value and the range, and
    /// the caps cannot pass the absolute ceilings.
    #[test]
    fn numbers_out_of_range_are_refused_with_key_value_and_range() {
        for (text, key) in [
            ("[arm]\nspeed_fraction = nan\n", "arm.speed_fraction = NaN"),
            ("[arm]\nspeed_fraction = 150\n", "arm.speed_fraction = 150"),
            ("[arm]\nspeed_fraction = -5\n", "arm.speed_fraction = -5"),
            ("[tui]\ncard_expiry_s = inf\n", "tui.card_expiry_s = inf"),
            (
                "[tui]\ncard_expiry_s = 1e19\n",
                "tui.card_expiry_s = 10000000000000000000",
            ),
            (
                "[arm]\nreal_speed_cap_percent = 90\n",
                "arm.real_speed_cap_percent = 90",
            ),
            (
                "[arm.urscript]\nspeed_cap_m_s = 2.0\n",
                "arm.urscript.speed_cap_m_s = 2",
            ),
            ("[camera]\ntf_wait_s = -1\n", "camera.tf_wait_s = -1"),
        ] {
            let c: AppConfig = toml::from_str(text).unwrap();
            let range = c.check().unwrap_err();
            assert!(key.starts_with(&format!("{} = ", range.key)), "{range:?}");
            let e = range.to_string();
            assert!(
                e.starts_with(key) && e.contains("must be a number in"),
                "{text}: {e}"
            );
            assert!(!e.contains('\n'), "{e}");
        }
        AppConfig::default().check().unwrap();
    }
}
