//! Grasp waypoints (pre-grasp, grasp, lift) and the reachability check.

mod unreachable;

use std::fmt;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

pub use super::delivery::{
    Delivery, GripperCommand, MotionSpeed, PoseUnits, PreGraspMove, ToolSetting,
    UR_JOINT_ACCEL_CAP_RAD_S2, UR_JOINT_SPEED_CAP_RAD_S, gripper_lines, pose_mm_deg,
};
use super::ik::IkOptions;
use super::{ArmError, ArmModel, WorkspaceBox};
use crate::grasp::gripper::{GripperPart, GripperProfile};

pub use unreachable::{ASSUMED_FRAME_REFUSAL, UNTIED_FRAME_REFUSAL, Unreachable};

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

/// Where the base frame of a grasp came from. Carried by the plan to the backend, so a
/// real arm refuses a guessed frame at `execute` too, not only in `check`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameSource {
    /// The scene's `camera_to_base`.
    Scene,
    /// `[arm.calibration]` of the config (hand-eye calibration).
    Calibration,
    /// Assumed from the support plane ([`super::assumed_t_base_cam`]): a guess.
    Assumed,
    /// The scene's `camera_to_base`, in a named frame (`base_frame` of scene.json) that
    /// the arm file does not tie to the arm's base frame: planned in, never sent.
    Untied,
}

impl FrameSource {
    pub fn is_assumed(self) -> bool {
        self == FrameSource::Assumed
    }

    /// Why a real arm does not move in this frame; `None` for a known one.
    pub fn real_refusal(self) -> Option<&'static str> {
        match self {
            FrameSource::Assumed => Some(ASSUMED_FRAME_REFUSAL),
            FrameSource::Untied => Some(UNTIED_FRAME_REFUSAL),
            FrameSource::Scene | FrameSource::Calibration => None,
        }
    }
}

impl fmt::Display for FrameSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FrameSource::Scene => "camera_to_base of the scene",
            FrameSource::Calibration => "hand-eye calibration (config)",
            FrameSource::Assumed => "ASSUMED from the table plane",
            FrameSource::Untied => {
                "camera_to_base in a frame the arm file does not tie to its base"
            }
        })
    }
}

/// What a backend plans with: the arm model (with its gripper body), the workspace box,
/// the waypoint offsets and the IK options. Built once from the config
/// ([`super::connect::open`]) and handed to whichever backend is selected, so every
/// backend plans the same waypoints the card shows.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmPlanning {
    pub model: ArmModel,
    pub workspace: WorkspaceBox,
    pub offsets: WaypointOffsets,
    pub ik: IkOptions,
}

impl ArmPlanning {
    /// The model's own workspace box, default waypoints and IK options.
    pub fn new(model: ArmModel) -> ArmPlanning {
        ArmPlanning {
            workspace: model.workspace,
            model,
            offsets: WaypointOffsets::default(),
            ik: IkOptions::default(),
        }
    }

    pub fn with_workspace(mut self, workspace: WorkspaceBox) -> ArmPlanning {
        self.workspace = workspace;
        self
    }

    pub fn with_waypoints(mut self, offsets: WaypointOffsets) -> ArmPlanning {
        self.offsets = offsets;
        self
    }
}

/// A checked grasp, ready to send: TCP poses in the base frame (`t_base_tcp`, already
/// turned by 180 degrees about the approach axis when `flipped` says so), a joint
/// solution for each, where the base frame came from, and how the backend will send it.
/// The confirm card is drawn from this value and `execute` sends this value.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionPlan {
    pub pre_grasp: Isometry3<f64>,
    pub grasp: Isometry3<f64>,
    pub lift: Isometry3<f64>,
    /// Jaw gap to open to before the approach, metres (the gripper's full opening).
    pub open_width_m: f64,
    /// Jaw gap to close to, metres.
    pub width_m: f64,
    /// Joint angles (radians) at pre-grasp, grasp and lift.
    pub q_pre_grasp_rad: Vec<f64>,
    pub q_grasp_rad: Vec<f64>,
    pub q_lift_rad: Vec<f64>,
    /// True when the grasp was turned 180 degrees about its approach axis (a parallel
    /// gripper's grasp is symmetric) because only that orientation solved.
    pub flipped: bool,
    /// Where the base frame came from; real backends refuse [`FrameSource::Assumed`].
    pub frame: FrameSource,
    pub delivery: Delivery,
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

    /// The motion as the gripper's body goes through it: (step, TCP pose, jaw gap) at
    /// each waypoint and gripper change, in order; consecutive entries are joined by
    /// straight TCP segments (the approach and the lift are `movel`/`MOVE L`).
    pub fn body_path(&self) -> [(&'static str, &Isometry3<f64>, f64); 4] {
        body_path(
            [&self.pre_grasp, &self.grasp, &self.lift],
            self.open_width_m,
            self.width_m,
        )
    }

    /// The waypoints' joints in path order with the jaw gap at each (as
    /// [`MotionPlan::body_path`]).
    pub fn joint_path(&self) -> [(&'static str, &[f64], f64); 4] {
        [
            ("pre-grasp", &self.q_pre_grasp_rad, self.open_width_m),
            ("grasp (open)", &self.q_grasp_rad, self.open_width_m),
            ("grasp (closed)", &self.q_grasp_rad, self.width_m),
            ("lift", &self.q_lift_rad, self.width_m),
        ]
    }
}

/// See [`MotionPlan::body_path`]: open at pre-grasp and on the approach, closed at the
/// grasp and on the lift.
fn body_path(
    [pre, grasp, lift]: [&Isometry3<f64>; 3],
    open_m: f64,
    closed_m: f64,
) -> [(&'static str, &Isometry3<f64>, f64); 4] {
    [
        ("pre-grasp", pre, open_m),
        ("grasp (open)", grasp, open_m),
        ("grasp (closed)", grasp, closed_m),
        ("lift", lift, closed_m),
    ]
}

/// The gripper's body (palm and both fingers, at each step's jaw gap) must stay inside
/// `workspace` at every waypoint and along the straight segments between them (sampled
/// every 5 mm and 2 degrees); the TCP points are checked first for a plainer message.
pub fn check_body_in_workspace(
    plan_path: &[(&'static str, &Isometry3<f64>, f64)],
    body: &GripperProfile,
    workspace: &WorkspaceBox,
) -> Result<(), Unreachable> {
    for (at, t, _) in plan_path {
        let p = Point3::from(t.translation.vector);
        if !workspace.contains(&p) {
            return Err(Unreachable::OutsideWorkspace {
                at: at.to_string(),
                part: "TCP".into(),
                p_base_m: p,
                workspace: *workspace,
            });
        }
    }
    along(plan_path, |at, t, gap| {
        gripper_in_workspace(body, workspace, t, gap, at)
    })
}

/// The gripper's palm and fingers at TCP pose `t_base_tcp`, jaws `gap_m` apart, inside
/// `workspace` (every box corner); `at` names the step in the error.
pub(super) fn gripper_in_workspace(
    body: &GripperProfile,
    workspace: &WorkspaceBox,
    t_base_tcp: &Isometry3<f64>,
    gap_m: f64,
    at: &str,
) -> Result<(), Unreachable> {
    for b in body.collision_boxes(gap_m, 0.0) {
        for c in b.corners() {
            let p = t_base_tcp * c;
            if !workspace.contains(&p) {
                return Err(Unreachable::OutsideWorkspace {
                    at: at.to_string(),
                    part: match b.part {
                        GripperPart::Palm => "palm",
                        GripperPart::FingerPositiveX => "finger (+x)",
                        GripperPart::FingerNegativeX => "finger (-x)",
                    }
                    .into(),
                    p_base_m: p,
                    workspace: *workspace,
                });
            }
        }
    }
    Ok(())
}

/// Calls `check(step, TCP pose, jaw gap)` at every waypoint of `plan_path` and along the
/// straight segments between them (every 5 mm and 2 degrees); the first error stops it.
fn along(
    plan_path: &[(&'static str, &Isometry3<f64>, f64)],
    mut check: impl FnMut(&str, &Isometry3<f64>, f64) -> Result<(), Unreachable>,
) -> Result<(), Unreachable> {
    for w in plan_path.windows(2) {
        let ((a_at, a, a_gap), (b_at, b, b_gap)) = (w[0], w[1]);
        let dist = (b.translation.vector - a.translation.vector).norm();
        let angle = a.rotation.angle_to(&b.rotation);
        let n = ((dist / 0.005)
            .ceil()
            .max((angle / 2f64.to_radians()).ceil()) as usize)
            .max(1);
        let between = format!("{a_at} -> {b_at}");
        for k in 0..=n {
            let t = a.lerp_slerp(b, k as f64 / n as f64);
            let at = match k {
                0 => a_at,
                k if k == n => b_at,
                _ => between.as_str(),
            };
            // The jaw moves only at a fixed TCP (the close): its gap between the two is
            // inside the hull of both, so both ends cover it.
            for gap in [a_gap, b_gap] {
                check(at, &t, gap)?;
            }
        }
    }
    Ok(())
}

/// The whole tool along a plan: the gripper's body and the adapter up to the flange
/// along the TCP path ([`check_body_in_workspace`]), and, where the joints are known
/// (`joints`: the waypoints' solutions in path order), the wrist's links at each
/// waypoint and along the joint interpolation between them ([`super::body`]; for the
/// straight approach and lift this approximates the path the controller follows: the
/// TCP strays up to 9 mm from the straight line on the UR5e's table grasps, measured in
/// `tests/workspace_tool.rs`).
pub fn check_tool_in_workspace(
    plan_path: &[(&'static str, &Isometry3<f64>, f64)],
    joints: &[(&'static str, &[f64], f64)],
    model: &ArmModel,
    workspace: &WorkspaceBox,
) -> Result<(), Unreachable> {
    check_body_in_workspace(plan_path, &model.gripper.body, workspace)?;
    along(plan_path, |at, t, _| {
        super::body::check_adapter(model, workspace, t, at)
    })?;
    for (at, q, gap) in joints {
        super::body::check_at_joints(model, workspace, q, *gap, at)?;
    }
    for w in joints.windows(2) {
        let ((a_at, a, gap), (b_at, b, _)) = (w[0], w[1]);
        super::body::check_joint_move(model, workspace, a, b, gap, &format!("{a_at} -> {b_at}"))?;
    }
    Ok(())
}

/// What the joint move to pre-grasp is called in a refusal.
pub const MOVE_TO_PRE_GRASP: &str = "arm's pose now -> pre-grasp";

/// The joint move from the arm's joints at confirm (`q_now_rad`, as the controller
/// reports them) to the plan's pre-grasp (a `movej` / PTP move, linear in the joints):
/// the open gripper, the adapter and the wrist inside the workspace box at every
/// sample ([`super::body::check_joint_move`]). Checked by each backend before its first
/// motion command.
pub fn check_move_to_pre_grasp(
    plan: &MotionPlan,
    planning: &ArmPlanning,
    q_now_rad: &[f64],
) -> Result<(), ArmError> {
    super::body::check_joint_move(
        &planning.model,
        &planning.workspace,
        q_now_rad,
        &plan.q_pre_grasp_rad,
        plan.open_width_m,
        MOVE_TO_PRE_GRASP,
    )
    .map_err(|e| {
        ArmError::Refused(format!(
            "the joint move from where the arm is now to pre-grasp is refused, nothing was moved: {e}"
        ))
    })
}

/// The verdict of a reachability check.
#[derive(Debug, Clone, PartialEq)]
pub struct Reach {
    /// The plan, or why there is none.
    pub plan: Result<MotionPlan, Unreachable>,
    /// Where the grasp's base frame came from.
    pub frame: FrameSource,
    /// Remarks for the operator ("assumed frame", "turned 180 degrees about the approach axis").
    pub notes: Vec<String>,
}

impl Reach {
    /// The verdict for a plan (or its failure), with `notes` and a note when the grasp
    /// had to be turned about its approach axis.
    pub fn of(
        plan: Result<MotionPlan, Unreachable>,
        frame: FrameSource,
        mut notes: Vec<String>,
    ) -> Reach {
        if let Ok(p) = &plan
            && p.flipped
        {
            notes.push("grasp turned 180 degrees about the approach axis".to_string());
        }
        Reach { plan, frame, notes }
    }

    /// A real arm's answer to a grasp in an assumed frame: it never moves in a guess.
    pub fn refused_assumed_frame() -> Reach {
        Reach::refused(ASSUMED_FRAME_REFUSAL, FrameSource::Assumed)
    }

    /// A grasp the backend refuses outright, and why.
    pub fn refused(reason: &str, frame: FrameSource) -> Reach {
        Reach {
            plan: Err(Unreachable::Refused(reason.to_string())),
            frame,
            notes: vec![reason.to_string()],
        }
    }

    pub fn is_reachable(&self) -> bool {
        self.plan.is_ok()
    }

    /// The base frame is a guess.
    pub fn assumed_frame(&self) -> bool {
        self.frame.is_assumed()
    }

    /// The reason it is not reachable, as text.
    pub fn reason(&self) -> Option<String> {
        self.plan.as_ref().err().map(|e| e.to_string())
    }
}

/// Checks a grasp `t_base_grasp` (grasp frame G: z approach, x closing axis; base
/// frame, from `frame`) with jaw gap `width_m` against the gripper's opening, the
/// workspace box (the gripper's body at every waypoint and along the straight segments)
/// and the arm's IK (pre-grasp from the seeds; the grasp and the lift followed along
/// their straight moves from the waypoint before, [`ArmModel::solve_straight`]). When
/// the grasp as given fails IK, the grasp turned 180 degrees about its approach axis
/// is tried too. The plan carries `frame` and `delivery` to the backend.
pub fn plan_grasp(
    planning: &ArmPlanning,
    t_base_grasp: &Isometry3<f64>,
    width_m: f64,
    frame: FrameSource,
    delivery: Delivery,
) -> Result<MotionPlan, Unreachable> {
    let model = &planning.model;
    let ik = &planning.ik;
    let offsets = &planning.offsets;
    if !width_m.is_finite() || width_m < 0.0 {
        return Err(Unreachable::BadWidth { width_m });
    }
    if width_m > model.gripper.max_opening_m + 1e-9 {
        return Err(Unreachable::TooWide {
            width_m,
            max_m: model.gripper.max_opening_m,
        });
    }
    let open_width_m = model.gripper.max_opening_m;
    {
        // The body is symmetric about the approach: the turned grasp below has the same.
        let [(_, pre), (_, grasp), (_, lift)] = waypoint_poses(t_base_grasp, offsets);
        let path = body_path([&pre, &grasp, &lift], open_width_m, width_m);
        check_tool_in_workspace(&path, &[], model, &planning.workspace)?;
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
            // The approach and the lift are straight moves: followed step by step from
            // the waypoint before, not solved on their own (which may land on another
            // branch, and the joints would swing between waypoints).
            let q_grasp = model
                .solve_straight(&pre, &q_pre, &grasp, ik)
                .map_err(at(Waypoint::Grasp))?
                .q_rad;
            let q_lift = model
                .solve_straight(&grasp, &q_grasp, &lift, ik)
                .map_err(at(Waypoint::Lift))?
                .q_rad;
            let plan = MotionPlan {
                pre_grasp: pre,
                grasp,
                lift,
                open_width_m,
                width_m,
                q_pre_grasp_rad: q_pre,
                q_grasp_rad: q_grasp,
                q_lift_rad: q_lift,
                flipped,
                frame,
                delivery: delivery.clone(),
            };
            // The wrist at the solved joints (the flipped grasp turns it elsewhere).
            check_tool_in_workspace(&[], &plan.joint_path(), model, &planning.workspace)?;
            Ok(plan)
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

/// The checks every backend makes on a plan before sending anything (defence in depth:
/// the plan may have been made long ago, or by other code): the delivery is this
/// backend's (speed, gripper, pose units, within the caps), a real arm never moves in an
/// assumed frame, the width fits the gripper, the poses are finite, and the gripper's
/// body stays in the workspace box along the whole path.
pub fn validate_for(
    plan: &MotionPlan,
    planning: &ArmPlanning,
    delivery: &Delivery,
    real: bool,
) -> Result<(), ArmError> {
    if plan.delivery != *delivery {
        return Err(ArmError::Refused(format!(
            "the plan was made for other arm settings (speed {}, gripper {:?}); plan it again",
            plan.delivery.speed, plan.delivery.gripper
        )));
    }
    plan.delivery
        .speed
        .check()
        .map_err(|e| ArmError::Refused(e.to_string()))?;
    if real && let Some(why) = plan.frame.real_refusal() {
        return Err(ArmError::Refused(why.into()));
    }
    let max = planning.model.gripper.max_opening_m;
    for (what, w) in [("width", plan.width_m), ("opening", plan.open_width_m)] {
        if !(w.is_finite() && w >= 0.0 && w <= max + 1e-9) {
            return Err(ArmError::InvalidPlan(format!(
                "{what} {w} m outside 0 ... {max} m"
            )));
        }
    }
    for (w, t, _) in plan.waypoints() {
        let finite = t.translation.vector.iter().all(|v| v.is_finite())
            && t.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(ArmError::InvalidPlan(format!("{w}: pose is not finite")));
        }
    }
    check_tool_in_workspace(
        &plan.body_path(),
        &plan.joint_path(),
        &planning.model,
        &planning.workspace,
    )
    .map_err(|e| ArmError::InvalidPlan(e.to_string()))
}

#[cfg(test)]
mod tests;
