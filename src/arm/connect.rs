//! `--arm sim | bcap://HOST[:PORT] | urscript://HOST[:PORT] | rosbridge://HOST[:PORT]`.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use super::bcap::{BcapArm, BcapSettings};
use super::model::ArmModel;
use super::rosbridge::{RosbridgeArm, RosbridgeConfig};
use super::sim::SimArm;
use super::urscript::UrScriptArm;
use super::{ArmBackend, ArmPlanning, ArmSettings, WorkspaceBox};

/// Which arm backend to drive, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ArmUrl {
    Sim,
    /// Denso b-CAP (COBOTTA, RC8), TCP 5007 by default.
    Bcap {
        host: String,
        port: u16,
    },
    /// Universal Robots secondary interface, 30002 by default.
    UrScript {
        host: String,
        port: u16,
    },
    /// ROS 2 through rosbridge (WebSocket), 9090 by default.
    Rosbridge {
        host: String,
        port: u16,
    },
}

impl FromStr for ArmUrl {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if s == "sim" {
            return Ok(ArmUrl::Sim);
        }
        let (scheme, rest) = s
            .split_once("://")
            .ok_or_else(|| format!("'{s}': expected sim, bcap://HOST[:PORT], urscript://HOST[:PORT] or rosbridge://HOST[:PORT]"))?;
        let rest = rest.trim_end_matches('/');
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) => (
                h.to_string(),
                Some(
                    p.parse::<u16>()
                        .map_err(|_| format!("'{s}': bad port '{p}'"))?,
                ),
            ),
            None => (rest.to_string(), None),
        };
        if host.is_empty() {
            return Err(format!("'{s}': no host"));
        }
        match scheme {
            "bcap" => Ok(ArmUrl::Bcap {
                host,
                port: port.unwrap_or(5007),
            }),
            "urscript" => Ok(ArmUrl::UrScript {
                host,
                port: port.unwrap_or(30002),
            }),
            "rosbridge" | "ws" => Ok(ArmUrl::Rosbridge {
                host,
                port: port.unwrap_or(9090),
            }),
            other => Err(format!(
                "'{s}': unknown arm scheme '{other}' (sim, bcap, urscript, rosbridge)"
            )),
        }
    }
}

impl fmt::Display for ArmUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ArmUrl::Sim => write!(f, "sim"),
            ArmUrl::Bcap { host, port } => write!(f, "bcap://{host}:{port}"),
            ArmUrl::UrScript { host, port } => write!(f, "urscript://{host}:{port}"),
            ArmUrl::Rosbridge { host, port } => write!(f, "rosbridge://{host}:{port}"),
        }
    }
}

/// The arm model for a backend: the configured one, or when none is named the
/// backend's usual arm (b-CAP: the COBOTTA; the others and the sim: the UR5e).
pub fn model_for(url: &ArmUrl, s: &ArmSettings) -> anyhow::Result<ArmModel> {
    let name = match (url, s.model.as_str()) {
        (ArmUrl::Bcap { .. }, "") => "cobotta",
        (_, "") => "ur5e",
        (_, m) => m,
    };
    if name.ends_with(".toml") {
        ArmModel::load(std::path::Path::new(name))
    } else {
        ArmModel::builtin(name)
    }
}

/// What every backend plans with, from `[arm]`: the model, the workspace box
/// (`workspace`, else the model's) and the waypoint offsets. One value, handed whole to
/// the selected backend, so no backend can plan other waypoints than the card shows.
pub fn planning_for(url: &ArmUrl, s: &ArmSettings) -> anyhow::Result<ArmPlanning> {
    let model = model_for(url, s)?;
    let workspace: WorkspaceBox = s.workspace.unwrap_or(model.workspace);
    for (k, v) in [
        ("pregrasp_m", s.waypoints.pregrasp_m),
        ("lift_m", s.waypoints.lift_m),
    ] {
        anyhow::ensure!(
            v.is_finite() && v >= 0.0,
            "arm.waypoints.{k} must be a non-negative number of metres, got {v}"
        );
    }
    Ok(ArmPlanning::new(model)
        .with_workspace(workspace)
        .with_waypoints(s.waypoints))
}

/// Builds the backend `s.url` names. Nothing is sent yet: call
/// [`ArmBackend::connect_and_identify`] to open the session.
pub fn open(s: &ArmSettings) -> anyhow::Result<Arc<dyn ArmBackend>> {
    let url: ArmUrl = s.url.parse().map_err(|e| anyhow::anyhow!("arm url: {e}"))?;
    let planning = planning_for(&url, s)?;
    Ok(match url {
        ArmUrl::Sim => {
            Arc::new(SimArm::from_planning(planning).with_speed_fraction(s.speed_fraction))
        }
        ArmUrl::Bcap { host, port } => {
            let mut b = BcapSettings::new(&format!("{host}:{port}"));
            b.speed_pct = s.real_speed_percent;
            b.max_speed_pct = s.real_speed_cap_percent;
            b.dry_run = s.dry_run;
            b.tool = s.bcap.tool;
            Arc::new(
                BcapArm::from_planning(b, planning)
                    .map_err(|e| anyhow::anyhow!("[arm] real_speed_percent: {e}"))?,
            )
        }
        ArmUrl::UrScript { host, port } => Arc::new(
            UrScriptArm::from_settings(&host, port, planning, &s.urscript)
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        ),
        ArmUrl::Rosbridge { host, port } => {
            let c = RosbridgeConfig::from_settings(&host, port, &planning.model, &s.rosbridge)
                .map_err(anyhow::Error::msg)?;
            Arc::new(RosbridgeArm::from_planning(c, planning))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_with_default_ports() {
        assert_eq!("sim".parse::<ArmUrl>(), Ok(ArmUrl::Sim));
        assert_eq!(
            "bcap://192.168.0.1".parse::<ArmUrl>(),
            Ok(ArmUrl::Bcap {
                host: "192.168.0.1".into(),
                port: 5007
            })
        );
        assert_eq!(
            "urscript://ur:30003".parse::<ArmUrl>(),
            Ok(ArmUrl::UrScript {
                host: "ur".into(),
                port: 30003
            })
        );
        assert_eq!(
            "rosbridge://localhost"
                .parse::<ArmUrl>()
                .unwrap()
                .to_string(),
            "rosbridge://localhost:9090"
        );
        for bad in ["", "bcap://", "ftp://x", "bcap://h:99999", "robot"] {
            assert!(bad.parse::<ArmUrl>().is_err(), "{bad}");
        }
    }
}
