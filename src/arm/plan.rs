//! Grasp waypoints (pre-grasp, grasp, lift) and the reachability check.

use std::fmt;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::ik::{IkFailure, IkOptions};
use super::{ArmModel, WorkspaceBox};

/// How far the waypoints sit from the grasp, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WaypointOffsets {
    /// Pre-grasp: this far back along the approach axis (TCP -z) from the grasp.
    pub pregrasp_m: f64,
    /// Lift: the grasp raised this far along base +z.
    pub lift_m: f64,
}

impl Default for WaypointOffsets {
    fn default() -> Self {
        WaypointOffsets {
            pregrasp_m: 0.10,
            lift_m: 0.15,
        }
    }
}

/// The three arm waypoints of a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Waypoint {
    PreGrasp,
    Grasp,
    Lift,
}

impl fmt::Display for Waypoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Waypoint::PreGrasp => "pre-grasp",
            Waypoint::Grasp => "grasp",
            Waypoint::Lift => "lift",
        })
    }
}

/// The TCP poses of a grasp's waypoints (base frame), before IK.
pub fn waypoint_poses(
    t_base_grasp: &Isometry3<f64>,
    offsets: &WaypointOffsets,
) -> [(Waypoint, Isometry3<f64>); 3] {
    let pre = t_base_grasp * Isometry3::translation(0.0, 0.0, -offsets.pregrasp_m);
    let lift = Isometry3::translation(0.0, 0.0, offsets.lift_m) * t_base_grasp;
    [
        (Waypoint::PreGrasp, pre),
        (Waypoint::Grasp, *t_base_grasp),
        (Waypoint::Lift, lift),
    ]
}

/// A checked grasp: TCP poses in the base frame (`t_base_tcp`, already turned by 180
/// degrees about the approach axis when `flipped` says so) and a joint solution for each.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionPlan {
    pub pre_grasp: Isometry3<f64>,
    pub grasp: Isometry3<f64>,
    pub lift: Isometry3<f64>,
    /// Jaw gap to close to, metres.
    pub width_m: f64,
    /// Joint angles (radians) at pre-grasp, grasp and lift.
    pub q_pre_grasp_rad: Vec<f64>,
    pub q_grasp_rad: Vec<f64>,
    pub q_lift_rad: Vec<f64>,
    /// True when the grasp was turned 180 degrees about its approach axis (a parallel
    /// gripper's grasp is symmetric) because only that orientation solved.
    pub flipped: bool,
}

impl MotionPlan {
    /// The waypoints in order with their poses and joints.
    pub fn waypoints(&self) -> [(Waypoint, &Isometry3<f64>, &[f64]); 3] {
        [
            (Waypoint::PreGrasp, &self.pre_grasp, &self.q_pre_grasp_rad),
            (Waypoint::Grasp, &self.grasp, &self.q_grasp_rad),
            (Waypoint::Lift, &self.lift, &self.q_lift_rad),
        ]
    }
}

/// Why a grasp cannot be executed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unreachable {
    #[error("width {:.1} mm above the gripper's {:.1} mm opening", width_m * 1e3, max_m * 1e3)]
    TooWide { width_m: f64, max_m: f64 },
    #[error("invalid width {width_m} m")]
    BadWidth { width_m: f64 },
    #[error("{waypoint} at ({:.3}, {:.3}, {:.3}) m is outside the workspace box {workspace}", p_base_m.x, p_base_m.y, p_base_m.z)]
    OutsideWorkspace {
        waypoint: Waypoint,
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

/// Why a real arm refuses a grasp in a base frame assumed from the table.
pub const ASSUMED_FRAME_REFUSAL: &str = "assumed frame: calibrate camera_to_base first";

/// The verdict of a reachability check.
#[derive(Debug, Clone, PartialEq)]
pub struct Reach {
    /// The plan, or why there is none.
    pub plan: Result<MotionPlan, Unreachable>,
    /// The grasp pose was given in an assumed base frame (no calibration).
    pub assumed_frame: bool,
    /// Remarks for the operator ("assumed frame", "turned 180 degrees about the approach axis").
    pub notes: Vec<String>,
}

impl Reach {
    /// The verdict for a plan (or its failure), with `notes` and a note when the grasp
    /// had to be turned about its approach axis.
    pub fn of(
        plan: Result<MotionPlan, Unreachable>,
        assumed_frame: bool,
        mut notes: Vec<String>,
    ) -> Reach {
        if let Ok(p) = &plan
            && p.flipped
        {
            notes.push("grasp turned 180 degrees about the approach axis".to_string());
        }
        Reach {
            plan,
            assumed_frame,
            notes,
        }
    }

    /// A real arm's answer to a grasp in an assumed frame: it never moves in a guess.
    pub fn refused_assumed_frame() -> Reach {
        Reach::refused(ASSUMED_FRAME_REFUSAL, true)
    }

    /// A grasp the backend refuses outright, and why.
    pub fn refused(reason: &str, assumed_frame: bool) -> Reach {
        Reach {
            plan: Err(Unreachable::Refused(reason.to_string())),
            assumed_frame,
            notes: vec![reason.to_string()],
        }
    }

    pub fn is_reachable(&self) -> bool {
        self.plan.is_ok()
    }

    /// The reason it is not reachable, as text.
    pub fn reason(&self) -> Option<String> {
        self.plan.as_ref().err().map(|e| e.to_string())
    }
}

/// Checks a grasp `t_base_grasp` (grasp frame G: z approach, x closing axis; base
/// frame) with jaw gap `width_m` against the gripper's opening, the workspace box (all
/// three waypoints) and the arm's IK (pre-grasp first, the grasp and lift seeded from
/// the previous waypoint). When the grasp as given fails IK, the grasp turned 180 degrees
/// about its approach axis is tried too.
pub fn plan_grasp(
    model: &ArmModel,
    workspace: &WorkspaceBox,
    offsets: &WaypointOffsets,
    t_base_grasp: &Isometry3<f64>,
    width_m: f64,
    ik: &IkOptions,
) -> Result<MotionPlan, Unreachable> {
    if !width_m.is_finite() || width_m < 0.0 {
        return Err(Unreachable::BadWidth { width_m });
    }
    if width_m > model.gripper.max_opening_m + 1e-9 {
        return Err(Unreachable::TooWide {
            width_m,
            max_m: model.gripper.max_opening_m,
        });
    }
    for (waypoint, t) in waypoint_poses(t_base_grasp, offsets) {
        let p = Point3::from(t.translation.vector);
        if !workspace.contains(&p) {
            return Err(Unreachable::OutsideWorkspace {
                waypoint,
                p_base_m: p,
                workspace: *workspace,
            });
        }
    }
    let flip = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    );
    let mut first_err = None;
    for flipped in [false, true] {
        let g = if flipped {
            t_base_grasp * flip
        } else {
            *t_base_grasp
        };
        let [(_, pre), (_, grasp), (_, lift)] = waypoint_poses(&g, offsets);
        let attempt = (|| {
            let at = |waypoint| move |failure| Unreachable::IkFailed { waypoint, failure };
            let q_pre = model
                .solve_ik(&pre, None, ik)
                .map_err(at(Waypoint::PreGrasp))?
                .q_rad;
            let q_grasp = model
                .solve_ik(&grasp, Some(&q_pre), ik)
                .map_err(at(Waypoint::Grasp))?
                .q_rad;
            let q_lift = model
                .solve_ik(&lift, Some(&q_grasp), ik)
                .map_err(at(Waypoint::Lift))?
                .q_rad;
            Ok(MotionPlan {
                pre_grasp: pre,
                grasp,
                lift,
                width_m,
                q_pre_grasp_rad: q_pre,
                q_grasp_rad: q_grasp,
                q_lift_rad: q_lift,
                flipped,
            })
        })();
        match attempt {
            Ok(p) => return Ok(p),
            Err(e) => {
                // Beyond the reach bound: the flipped pose is no nearer.
                let beyond =
                    matches!(&e, Unreachable::IkFailed { failure, .. } if failure.beyond_reach);
                first_err.get_or_insert(e);
                if beyond {
                    break;
                }
            }
        }
    }
    Err(first_err.expect("at least one attempt"))
}
