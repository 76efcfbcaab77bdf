//! Grasp waypoints (pre-grasp, grasp, lift) and the reachability check.

use std::fmt;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::ik::{IkFailure, IkOptions};
use super::{ArmError, ArmModel, WorkspaceBox};
use crate::grasp::gripper::{GripperPart, GripperProfile};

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
}

impl FrameSource {
    pub fn is_assumed(self) -> bool {
        self == FrameSource::Assumed
    }
}

impl fmt::Display for FrameSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FrameSource::Scene => "camera_to_base of the scene",
            FrameSource::Calibration => "hand-eye calibration (config)",
            FrameSource::Assumed => "ASSUMED from the table plane",
        })
    }
}

/// `12` for 12.0, `12.5` for 12.5: numbers as the operator typed them.
fn num(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The speed a backend sends, in that backend's own unit (with its cap): the card shows
/// this value and the backend sends it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum MotionSpeed {
    /// The simulated arm: this fraction of every joint's (and the jaw's) speed limit.
    SimJointFraction { fraction: f64 },
    /// b-CAP `ExtSpeed`, percent of the controller's maximum; refused above the cap.
    ExtSpeedPercent { percent: f64, cap_percent: f64 },
    /// URScript `movel` tool speed and acceleration; refused above the caps.
    UrTool {
        speed_m_s: f64,
        accel_m_s2: f64,
        speed_cap_m_s: f64,
        accel_cap_m_s2: f64,
    },
    /// Nothing is sent: the ROS node that receives the poses sets the speed.
    RosNode,
}

impl MotionSpeed {
    /// Within its cap and positive, or why not.
    pub fn check(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        match *self {
            MotionSpeed::SimJointFraction { fraction } => {
                if !(positive(fraction) && fraction <= 1.0) {
                    return Err(format!("speed fraction {fraction} outside (0, 1]"));
                }
            }
            MotionSpeed::ExtSpeedPercent {
                percent,
                cap_percent,
            } => {
                if !(positive(cap_percent) && cap_percent <= 100.0) {
                    return Err(format!("speed cap {cap_percent} % outside (0, 100]"));
                }
                if !(positive(percent) && percent <= cap_percent) {
                    return Err(format!(
                        "speed {percent} % outside (0, {cap_percent}] (the configured cap)"
                    ));
                }
            }
            MotionSpeed::UrTool {
                speed_m_s,
                accel_m_s2,
                speed_cap_m_s,
                accel_cap_m_s2,
            } => {
                if !(positive(speed_m_s) && positive(accel_m_s2)) {
                    return Err(format!(
                        "tool speed {speed_m_s} m/s and acceleration {accel_m_s2} m/s^2 must be positive"
                    ));
                }
                if !(positive(speed_cap_m_s) && positive(accel_cap_m_s2)) {
                    return Err(format!(
                        "caps must be positive (speed {speed_cap_m_s}, acceleration {accel_cap_m_s2})"
                    ));
                }
                if speed_m_s > speed_cap_m_s {
                    return Err(format!(
                        "tool speed {speed_m_s} m/s above the cap {speed_cap_m_s} m/s"
                    ));
                }
                if accel_m_s2 > accel_cap_m_s2 {
                    return Err(format!(
                        "tool acceleration {accel_m_s2} m/s^2 above the cap {accel_cap_m_s2} m/s^2"
                    ));
                }
            }
            MotionSpeed::RosNode => {}
        }
        Ok(())
    }
}

impl fmt::Display for MotionSpeed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            MotionSpeed::SimJointFraction { fraction } => write!(
                f,
                "{} % of the joint speed limits (sim)",
                num(fraction * 100.0)
            ),
            MotionSpeed::ExtSpeedPercent {
                percent,
                cap_percent,
            } => write!(
                f,
                "ExtSpeed {} % (b-CAP, cap {} %)",
                num(percent),
                num(cap_percent)
            ),
            MotionSpeed::UrTool {
                speed_m_s,
                accel_m_s2,
                ..
            } => write!(
                f,
                "movel v = {} m/s, a = {} m/s^2",
                num(speed_m_s),
                num(accel_m_s2)
            ),
            MotionSpeed::RosNode => f.write_str("set by the ROS node (none sent)"),
        }
    }
}

/// What drives the gripper, as the backend sends it.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum GripperCommand {
    /// The simulated jaw.
    Sim,
    /// b-CAP `Robot_Execute(robot, "HandMoveA", [width_mm, speed_pct])`.
    HandMoveA { speed_pct: i32 },
    /// URScript lines; `{width_m}` and `{width_mm}` are replaced by the jaw gap.
    UrScript { open: String, close: String },
    /// rosbridge: `{data: width_m}` published on a topic after the grasp pose.
    RosTopic { topic: String, msg_type: String },
    /// rosbridge action mode: `width_m` in the goal; the action server drives the gripper.
    RosActionGoal { action: String },
    /// Nothing is sent: the gripper does not move.
    None,
}

/// A URScript gripper template with the jaw gap filled in, one line per entry.
pub fn gripper_lines(template: &str, width_m: f64) -> Vec<String> {
    let text = template
        .replace("{width_mm}", &format!("{:.3}", width_m * 1e3))
        .replace("{width_m}", &format!("{width_m:.6}"));
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(str::to_string)
        .collect()
}

impl GripperCommand {
    /// What will be sent to open to `open_m` before the approach and close to `close_m`.
    pub fn describe(&self, open_m: f64, close_m: f64) -> String {
        let (o, c) = (open_m * 1e3, close_m * 1e3);
        match self {
            GripperCommand::Sim => format!("simulated jaw: open {o:.1} mm, close to {c:.1} mm"),
            GripperCommand::HandMoveA { speed_pct } => {
                format!("HandMoveA open {o:.1} mm, close {c:.1} mm ({speed_pct} %)")
            }
            GripperCommand::UrScript { open, close } => format!(
                "open `{}`, close `{}`",
                gripper_lines(open, open_m).join("; "),
                gripper_lines(close, close_m).join("; ")
            ),
            GripperCommand::RosTopic { topic, msg_type } => {
                format!("publish {{data: {close_m}}} on {topic} ({msg_type})")
            }
            GripperCommand::RosActionGoal { action } => {
                format!("width_m = {close_m} in the goal to {action}")
            }
            GripperCommand::None => "none configured (the gripper will not move)".into(),
        }
    }
}

/// How a backend writes a pose: the card shows the waypoints in the unit they are sent.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseUnits {
    /// Metres and roll-pitch-yaw degrees, base frame (the sim arm).
    Metres,
    /// b-CAP `P(x, y, z, rx, ry, rz)`: millimetres and degrees, base frame.
    BcapMmDeg,
    /// URScript `p[x, y, z, rx, ry, rz]`: metres and an axis-angle vector in radians.
    UrAxisAngle,
    /// `PoseStamped` in `frame_id` (`t_frame_base` maps the base frame into it): metres
    /// and a quaternion (x, y, z, w).
    Ros {
        frame_id: String,
        t_frame_base: Isometry3<f64>,
    },
}

/// Millimetres and degrees as b-CAP sends them in its pose string
/// ([`PoseUnits::BcapMmDeg`]): `[x, y, z, rx, ry, rz]`.
pub fn pose_mm_deg(t: &Isometry3<f64>) -> [f64; 6] {
    let p = t.translation.vector * 1e3;
    let (rx, ry, rz) = t.rotation.euler_angles();
    [
        p.x,
        p.y,
        p.z,
        rx.to_degrees(),
        ry.to_degrees(),
        rz.to_degrees(),
    ]
}

impl PoseUnits {
    /// The pose as it goes on the wire (the frame the backend publishes in).
    pub fn sent_pose(&self, t_base_tcp: &Isometry3<f64>) -> Isometry3<f64> {
        match self {
            PoseUnits::Ros { t_frame_base, .. } => t_frame_base * t_base_tcp,
            _ => *t_base_tcp,
        }
    }

    /// The pose in this backend's unit, for the operator.
    pub fn show(&self, t_base_tcp: &Isometry3<f64>) -> String {
        match self {
            PoseUnits::Metres => {
                let p = t_base_tcp.translation.vector;
                let (r, pi, y) = t_base_tcp.rotation.euler_angles();
                format!(
                    "({:.3}, {:.3}, {:.3}) m rpy ({:.0}, {:.0}, {:.0}) deg",
                    p.x,
                    p.y,
                    p.z,
                    r.to_degrees(),
                    pi.to_degrees(),
                    y.to_degrees()
                )
            }
            PoseUnits::BcapMmDeg => {
                let v = pose_mm_deg(t_base_tcp);
                format!(
                    "P({:.1}, {:.1}, {:.1}, {:.1}, {:.1}, {:.1}) mm/deg",
                    v[0], v[1], v[2], v[3], v[4], v[5]
                )
            }
            PoseUnits::UrAxisAngle => {
                let p = t_base_tcp.translation.vector;
                let r = t_base_tcp.rotation.scaled_axis();
                format!(
                    "p[{:.4}, {:.4}, {:.4}, {:.4}, {:.4}, {:.4}] m/rad",
                    p.x, p.y, p.z, r.x, r.y, r.z
                )
            }
            PoseUnits::Ros { frame_id, .. } => {
                let t = self.sent_pose(t_base_tcp);
                let p = t.translation.vector;
                let q = t.rotation.quaternion();
                format!(
                    "({:.4}, {:.4}, {:.4}) m q ({:.4}, {:.4}, {:.4}, {:.4}) in {frame_id}",
                    p.x, p.y, p.z, q.i, q.j, q.k, q.w
                )
            }
        }
    }
}

/// How a backend delivers a plan besides its poses: the speed, the gripper commands and
/// the pose units. A backend's `check` puts its own into every plan, the card renders
/// it, and `execute` refuses a plan whose delivery is not the backend's.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    pub speed: MotionSpeed,
    pub gripper: GripperCommand,
    pub poses: PoseUnits,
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
    let inside = |at: &str, t: &Isometry3<f64>, gap_m: f64| -> Result<(), Unreachable> {
        for b in body.collision_boxes(gap_m, 0.0) {
            for c in b.corners() {
                let p = t * c;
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
    };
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
                inside(at, &t, gap)?;
            }
        }
    }
    Ok(())
}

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

/// Why a real arm refuses a grasp in a base frame assumed from the table.
pub const ASSUMED_FRAME_REFUSAL: &str = "assumed frame: calibrate camera_to_base first";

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
        check_body_in_workspace(&path, &model.gripper.body, &planning.workspace)?;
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
            Ok(MotionPlan {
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
    plan.delivery.speed.check().map_err(ArmError::Refused)?;
    if real && plan.frame.is_assumed() {
        return Err(ArmError::Refused(ASSUMED_FRAME_REFUSAL.into()));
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
    check_body_in_workspace(
        &plan.body_path(),
        &planning.model.gripper.body,
        &planning.workspace,
    )
    .map_err(|e| ArmError::InvalidPlan(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A square palm turned 90 degrees about the approach between two waypoints: both
    /// ends fit a box 1.1 palm half-widths wide, the turn's middle (45 degrees, 1.41
    /// half-widths) does not: the straight segments are checked, not only the ends.
    #[test]
    fn the_segment_between_waypoints_is_checked() {
        let mut body = GripperProfile::default_parallel();
        body.palm_size_m = [0.1, 0.1, 0.04];
        body.max_opening_m = 0.02;
        body.finger_thickness_m = 0.01;
        let a = Isometry3::identity();
        let b = Isometry3::rotation(Vector3::z() * std::f64::consts::FRAC_PI_2);
        let ws = WorkspaceBox::new(-0.055, 0.055, -0.055, 0.055, -1.0, 1.0).unwrap();
        assert!(check_body_in_workspace(&[("a", &a, 0.02)], &body, &ws).is_ok());
        assert!(check_body_in_workspace(&[("b", &b, 0.02)], &body, &ws).is_ok());
        match check_body_in_workspace(&[("a", &a, 0.02), ("b", &b, 0.02)], &body, &ws) {
            Err(Unreachable::OutsideWorkspace { at, part, .. }) => {
                assert_eq!((at.as_str(), part.as_str()), ("a -> b", "palm"))
            }
            other => panic!("{other:?}"),
        }
    }
}
