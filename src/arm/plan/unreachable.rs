//! Why a grasp cannot be executed, as a type with a name for programs, and the refusals of
//! real arms.

use nalgebra::Point3;

use super::*;
use crate::arm::WorkspaceBox;
use crate::arm::ik::IkFailure;

/// Why a grasp cannot be executed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unreachable {
    #[error("width {:.1} mm above the gripper's {:.1} mm opening", width_m * 1e3, max_m * 1e3)]
    TooWide { width_m: f64, max_m: f64 },
    #[error("invalid width {width_m} m")]
    BadWidth { width_m: f64 },
    /// A point of the TCP or the gripper's body at a waypoint (or on the straight
    /// segment between two) lies outside the box.
    #[error("{part} at {at}: ({:.3}, {:.3}, {:.3}) m is outside the workspace box {workspace}", p_base_m.x, p_base_m.y, p_base_m.z)]
    OutsideWorkspace {
        /// "pre-grasp", "grasp (open)", "pre-grasp -> grasp (open)", ...
        at: String,
        /// "TCP", "palm", "finger (+x)", "finger (-x)".
        part: String,
        p_base_m: Point3<f64>,
        workspace: WorkspaceBox,
    },
    #[error("IK failed for {waypoint}: {failure}")]
    IkFailed {
        waypoint: Waypoint,
        failure: IkFailure,
    },
    /// The backend will not send it at all (an assumed frame to a real arm, a speed above
    /// the cap...).
    #[error("refused: {0}")]
    Refused(String),
}

impl Unreachable {
    /// The cause as a name for a program to match (`"kind"` of the plan JSON's
    /// `arm.reach`), beside the sentence.
    pub fn kind(&self) -> &'static str {
        match self {
            Unreachable::TooWide { .. } => "too_wide",
            Unreachable::BadWidth { .. } => "bad_width",
            Unreachable::OutsideWorkspace { .. } => "outside_workspace",
            Unreachable::IkFailed { .. } => "ik_failed",
            Unreachable::Refused(_) => "refused",
        }
    }
}

/// Why a real arm refuses a grasp in a base frame assumed from the table.
pub const ASSUMED_FRAME_REFUSAL: &str = "assumed frame: calibrate camera_to_base first";

/// Why a real arm refuses a grasp whose `camera_to_base` is in a frame it cannot tie
/// to its own.
pub const UNTIED_FRAME_REFUSAL: &str = "the scene's camera_to_base is in a frame the arm file does not tie to the arm's base frame: capture it in the arm's frame ([camera] base_frame) or add [arm.base_in_ros] to the arm file";
