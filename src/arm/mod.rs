//! Arm backends: the simulated arm (`sim`, the default) behind the [`ArmBackend`] trait.
//!
//! Frames and units: every pose is `t_<to>_<from>` (`t_base_tcp` maps TCP-frame points
//! into the arm's base frame), metres and radians. The TCP frame is the grasp frame G of
//! [`crate::grasp::gripper`]: origin between the pads, z = approach (from the gripper
//! toward the object), x = closing axis.
//!
//! * [`ArmModel`]: the arm description (`models/arms/*.toml`), FK and IK.
//! * [`plan_grasp`] / [`ArmBackend::check`]: pre-grasp, grasp, lift waypoints and their
//!   joint solutions, or why not ([`Reach`]).
//! * [`assumed_t_base_cam`]: a base frame for scenes without a calibration.
//! * [`SimArm`]: executes a [`MotionPlan`] in simulated time, reporting [`ArmEvent`]s.

pub mod bcap;
pub mod body;
pub mod connect;
pub mod delivery;
pub mod frames;
pub mod ik;
pub mod kinematics;
pub mod link;
pub mod model;
pub mod plan;
pub mod rosbridge;
pub mod sim;
pub mod urscript;

use std::fmt;
use std::str::FromStr;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

pub use frames::{AssumedBaseOffset, BaseFrame, assumed_t_base_cam};
pub use ik::{IkFailure, IkOptions, IkSolution};
pub use model::{ArmBaseFrame, ArmModel, BaseTie, GripperSpec, Joint};
pub use plan::{
    ArmPlanning, Delivery, FrameSource, GripperCommand, MotionPlan, MotionSpeed, PoseUnits,
    PreGraspMove, Reach, ToolSetting, UNTIED_FRAME_REFUSAL, Unreachable, Waypoint, WaypointOffsets,
    plan_grasp,
};
pub use sim::SimArm;

pub use futures_util::future::BoxFuture;

/// An axis-aligned box in the arm's base frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceBox {
    pub x0: f64,
    pub x1: f64,
    pub y0: f64,
    pub y1: f64,
    pub z0: f64,
    pub z1: f64,
}

/// A workspace box whose `axis` bounds are not finite and increasing, metres.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("{axis}0 ({lo}) must be below {axis}1 ({hi})")]
pub struct WorkspaceError {
    pub axis: char,
    pub lo: f64,
    pub hi: f64,
}

impl WorkspaceBox {
    /// A box with `x0 < x1`, `y0 < y1`, `z0 < z1`, all finite.
    pub fn new(
        x0: f64,
        x1: f64,
        y0: f64,
        y1: f64,
        z0: f64,
        z1: f64,
    ) -> Result<Self, WorkspaceError> {
        for (lo, hi, axis) in [(x0, x1, 'x'), (y0, y1, 'y'), (z0, z1, 'z')] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(WorkspaceError { axis, lo, hi });
            }
        }
        Ok(WorkspaceBox {
            x0,
            x1,
            y0,
            y1,
            z0,
            z1,
        })
    }

    /// True when `p_base` (base frame) is inside, faces included.
    pub fn contains(&self, p_base: &Point3<f64>) -> bool {
        (self.x0..=self.x1).contains(&p_base.x)
            && (self.y0..=self.y1).contains(&p_base.y)
            && (self.z0..=self.z1).contains(&p_base.z)
    }
}

impl FromStr for WorkspaceBox {
    type Err = String;

    /// `X0,X1,Y0,Y1,Z0,Z1` in metres.
    fn from_str(s: &str) -> Result<Self, String> {
        let v: Vec<f64> = s
            .split(',')
            .map(|t| {
                t.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("workspace box {s:?}: {:?} is not a number", t.trim()))
            })
            .collect::<Result<_, _>>()?;
        if v.len() != 6 {
            return Err(format!(
                "workspace box {s:?}: expected X0,X1,Y0,Y1,Z0,Z1 (6 numbers), got {}",
                v.len()
            ));
        }
        WorkspaceBox::new(v[0], v[1], v[2], v[3], v[4], v[5])
            .map_err(|e| format!("workspace box {s:?}: {e}"))
    }
}

impl fmt::Display for WorkspaceBox {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{},{},{}",
            self.x0, self.x1, self.y0, self.y1, self.z0, self.z1
        )
    }
}

/// Simulated or a real arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmMode {
    Sim,
    Real,
}

/// Progress of an execution.
#[derive(Debug, Clone, PartialEq)]
pub enum ArmEvent {
    /// Step `index` (0-based) of `total` has started: `name` ("pre-grasp", "approach",
    /// "close", "lift") and a human-readable `detail` (joints, TCP position, duration).
    Step {
        index: usize,
        total: usize,
        name: String,
        detail: String,
        /// The joint angles this step moves to (radians), when the backend knows them
        /// (the sim arm; a real controller solves its own IK): the viewer draws the arm.
        q_rad: Option<Vec<f64>>,
    },
    Done,
    /// Stopped by the halt token; no further steps follow.
    Halted,
    Failed(String),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmError {
    #[error("halted by the operator")]
    Halted,
    #[error("invalid plan: {0}")]
    InvalidPlan(String),
    #[error("refused: {0}")]
    Refused(String),
    #[error("arm failure: {0}")]
    Failed(String),
    /// The link to the controller failed (not connected, lost, send failed).
    #[error("arm failure: {0}")]
    Link(#[from] link::LinkError),
}

/// An arm that can check and execute grasps. `execute` never blocks the caller's event
/// loop: it is a future, reports progress on `events` and stops at once when `halt`
/// is cancelled (an [`ArmEvent::Halted`] event, then `Err(ArmError::Halted)`).
///
/// A backend says what it plans with ([`ArmBackend::planning`]) and how it sends a plan
/// ([`ArmBackend::delivery`]); [`ArmBackend::check`] and [`ArmBackend::validate`] are
/// the same for every backend, so the plan on the card is the plan every backend sends.
pub trait ArmBackend: Send + Sync {
    /// "sim", ...
    fn name(&self) -> &str;
    fn mode(&self) -> ArmMode;
    /// The model (with its gripper body), workspace box, waypoint offsets and IK options.
    fn planning(&self) -> &ArmPlanning;
    /// The speed (in this backend's unit), gripper commands and pose units it sends.
    fn delivery(&self) -> Delivery;
    /// The kinematic model the backend plans with (for drawing the arm).
    fn model(&self) -> &ArmModel {
        &self.planning().model
    }
    /// Can the grasp `t_base_grasp` (grasp frame G in the base frame) with jaw gap
    /// `width_m` be executed? `frame`: where the base frame came from; a real backend
    /// refuses an assumed one. The plan carries this backend's delivery.
    fn check(&self, t_base_grasp: &Isometry3<f64>, width_m: f64, frame: FrameSource) -> Reach {
        if self.mode() == ArmMode::Real
            && let Some(why) = frame.real_refusal()
        {
            return Reach::refused(why, frame);
        }
        let delivery = self.delivery();
        if let Err(e) = delivery.speed.check() {
            return Reach::refused(&e.to_string(), frame);
        }
        let mut notes = Vec::new();
        if frame.is_assumed() {
            notes.push("assumed frame: no camera-to-base calibration".to_string());
        }
        if frame == FrameSource::Untied {
            notes.push(UNTIED_FRAME_REFUSAL.to_string());
        }
        let plan = plan_grasp(self.planning(), t_base_grasp, width_m, frame, delivery);
        Reach::of(plan, frame, notes)
    }
    /// What `execute` checks before sending anything ([`plan::validate_for`]).
    fn validate(&self, plan: &MotionPlan) -> Result<(), ArmError> {
        plan::validate_for(
            plan,
            self.planning(),
            &self.delivery(),
            self.mode() == ArmMode::Real,
        )
    }
    /// Whether the session with the controller is open: `Err` says why not (never opened,
    /// or lost and why). The sim arm is always connected. Cheap: the terminal polls it.
    fn connection_state(&self) -> Result<(), link::LinkError> {
        Ok(())
    }
    /// Connects (real arms: opens the session) and says who answered; moves nothing.
    fn connect_and_identify<'a>(&'a self) -> BoxFuture<'a, Result<String, ArmError>> {
        Box::pin(async move { Ok(format!("{} ({:?})", self.name(), self.mode())) })
    }
    /// Executes a plan step by step, reporting each step; `halt` stops it at once (Halted).
    /// Sends nothing unless [`ArmBackend::validate`] passes.
    fn execute<'a>(
        &'a self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> BoxFuture<'a, Result<(), ArmError>>;
}

/// `workspace = "X0,X1,Y0,Y1,Z0,Z1"` in the config file.
mod workspace_text {
    use serde::{Deserialize, Deserializer, Serializer};

    use super::WorkspaceBox;

    pub fn serialize<S: Serializer>(w: &Option<WorkspaceBox>, s: S) -> Result<S::Ok, S::Error> {
        match w {
            Some(b) => s.serialize_some(&b.to_string()),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<WorkspaceBox>, D::Error> {
        Option::<String>::deserialize(d)?
            .map(|t| t.parse().map_err(serde::de::Error::custom))
            .transpose()
    }
}

/// The `[arm.bcap]` section.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcapToolSettings {
    /// The controller's tool number made active before moving (`Robot_Change "ToolN"`):
    /// 0 = the flange (flange poses are sent); N > 0 must be defined on the controller
    /// as the arm file's TCP (checked where the controller reports it).
    pub tool: u32,
}

/// The `[arm]` section of the config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmSettings {
    /// A built-in arm name (`models/arms/<name>.toml`) or a path to an arm file; empty =
    /// the backend's usual arm (b-CAP: cobotta, else ur5e).
    pub model: String,
    /// `X0,X1,Y0,Y1,Z0,Z1` (metres, base frame); absent = the arm file's box. Read
    /// into a box with the config, so a bad one is reported with the file.
    #[serde(with = "workspace_text")]
    pub workspace: Option<WorkspaceBox>,
    /// Fraction of the joint velocity limits the simulated arm moves at, (0, 1].
    pub speed_fraction: f64,
    pub waypoints: WaypointOffsets,
    /// Absent: the arm file's `assumed_base_distance_m`.
    pub assumed_base: Option<AssumedBaseOffset>,
    /// Hand-eye calibration for scenes without `camera_to_base`.
    pub calibration: Option<frames::Calibration>,
    /// `sim`, `bcap://HOST[:PORT]`, `urscript://HOST[:PORT]`, `rosbridge://HOST[:PORT]`.
    pub url: String,
    /// Speed of a real arm, percent of its maximum (b-CAP ExtSpeed); refused above the cap.
    pub real_speed_percent: f64,
    pub real_speed_cap_percent: f64,
    /// b-CAP: run with the controller's machine lock (`@LOCK`): the program runs, the
    /// motors do not move.
    pub dry_run: bool,
    /// `[arm.urscript]`: gripper hooks, tool speed and caps of the UR backend.
    pub urscript: urscript::UrScriptSettings,
    /// `[arm.bcap]`: the controller tool the b-CAP backend makes active.
    pub bcap: BcapToolSettings,
    /// `[arm.rosbridge]`: topics, action and frame of the rosbridge backend.
    pub rosbridge: rosbridge::RosbridgeSettings,
}

impl Default for ArmSettings {
    fn default() -> Self {
        ArmSettings {
            model: String::new(),
            workspace: None,
            speed_fraction: 0.5,
            waypoints: WaypointOffsets::default(),
            assumed_base: None,
            calibration: None,
            url: "sim".into(),
            real_speed_percent: 10.0,
            real_speed_cap_percent: 25.0,
            dry_run: false,
            urscript: urscript::UrScriptSettings::default(),
            bcap: BcapToolSettings::default(),
            rosbridge: rosbridge::RosbridgeSettings::default(),
        }
    }
}
