//! How a backend delivers a plan besides its poses ([`Delivery`]): the speed in the
//! backend's own unit, the gripper commands, the pose units, the tool the controller
//! is told of (and so whose pose is sent) and the move to the pre-grasp. The card
//! renders this value and the backend sends it.

use std::fmt;

use nalgebra::Isometry3;
use serde::Serialize;

/// `12` for 12.0, `12.5` for 12.5: numbers as the operator typed them.
fn num(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The fastest pre-grasp `movej` joint speed accepted, rad/s (60 degrees/s).
pub const UR_JOINT_SPEED_CAP_RAD_S: f64 = 1.05;
/// The largest `movej` joint acceleration accepted, rad/s^2 (URScript's default 1.4).
pub const UR_JOINT_ACCEL_CAP_RAD_S2: f64 = 1.4;

/// The speed a backend sends, in that backend's own unit (with its cap): the card shows
/// this value and the backend sends it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum MotionSpeed {
    /// The simulated arm: this fraction of every joint's (and the jaw's) speed limit.
    SimJointFraction { fraction: f64 },
    /// b-CAP `ExtSpeed`, percent of the controller's maximum; refused above the cap.
    ExtSpeedPercent { percent: f64, cap_percent: f64 },
    /// URScript `movel` tool speed and acceleration, and the pre-grasp `movej`'s joint
    /// speed and acceleration; refused above the caps.
    UrTool {
        speed_m_s: f64,
        accel_m_s2: f64,
        speed_cap_m_s: f64,
        accel_cap_m_s2: f64,
        joint_speed_rad_s: f64,
        joint_accel_rad_s2: f64,
    },
    /// Nothing is sent: the ROS node that receives the poses sets the speed.
    RosNode,
}

/// Why a motion speed is not one to send (each with its numbers).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SpeedError {
    #[error("speed fraction {fraction} outside (0, 1]")]
    Fraction { fraction: f64 },
    #[error("speed cap {cap_percent} % outside (0, 100]")]
    CapPercent { cap_percent: f64 },
    #[error("speed {percent} % outside (0, {cap_percent}] (the configured cap)")]
    Percent { percent: f64, cap_percent: f64 },
    #[error(
        "movej joint speed {joint_speed_rad_s} rad/s and acceleration {joint_accel_rad_s2} rad/s^2 must be positive and at most {UR_JOINT_SPEED_CAP_RAD_S} rad/s and {UR_JOINT_ACCEL_CAP_RAD_S2} rad/s^2"
    )]
    Joint {
        joint_speed_rad_s: f64,
        joint_accel_rad_s2: f64,
    },
    #[error("tool speed {speed_m_s} m/s and acceleration {accel_m_s2} m/s^2 must be positive")]
    Tool { speed_m_s: f64, accel_m_s2: f64 },
    #[error("caps must be positive (speed {speed_cap_m_s}, acceleration {accel_cap_m_s2})")]
    Caps {
        speed_cap_m_s: f64,
        accel_cap_m_s2: f64,
    },
    #[error("tool speed {speed_m_s} m/s above the cap {speed_cap_m_s} m/s")]
    ToolSpeedAboveCap { speed_m_s: f64, speed_cap_m_s: f64 },
    #[error("tool acceleration {accel_m_s2} m/s^2 above the cap {accel_cap_m_s2} m/s^2")]
    ToolAccelAboveCap {
        accel_m_s2: f64,
        accel_cap_m_s2: f64,
    },
}

impl MotionSpeed {
    /// Within its cap and positive, or why not.
    pub fn check(&self) -> Result<(), SpeedError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        match *self {
            MotionSpeed::SimJointFraction { fraction } => {
                if !(positive(fraction) && fraction <= 1.0) {
                    return Err(SpeedError::Fraction { fraction });
                }
            }
            MotionSpeed::ExtSpeedPercent {
                percent,
                cap_percent,
            } => {
                if !(positive(cap_percent) && cap_percent <= 100.0) {
                    return Err(SpeedError::CapPercent { cap_percent });
                }
                if !(positive(percent) && percent <= cap_percent) {
                    return Err(SpeedError::Percent {
                        percent,
                        cap_percent,
                    });
                }
            }
            MotionSpeed::UrTool {
                speed_m_s,
                accel_m_s2,
                speed_cap_m_s,
                accel_cap_m_s2,
                joint_speed_rad_s,
                joint_accel_rad_s2,
            } => {
                if !(positive(joint_speed_rad_s)
                    && positive(joint_accel_rad_s2)
                    && joint_speed_rad_s <= UR_JOINT_SPEED_CAP_RAD_S
                    && joint_accel_rad_s2 <= UR_JOINT_ACCEL_CAP_RAD_S2)
                {
                    return Err(SpeedError::Joint {
                        joint_speed_rad_s,
                        joint_accel_rad_s2,
                    });
                }
                if !(positive(speed_m_s) && positive(accel_m_s2)) {
                    return Err(SpeedError::Tool {
                        speed_m_s,
                        accel_m_s2,
                    });
                }
                if !(positive(speed_cap_m_s) && positive(accel_cap_m_s2)) {
                    return Err(SpeedError::Caps {
                        speed_cap_m_s,
                        accel_cap_m_s2,
                    });
                }
                if speed_m_s > speed_cap_m_s {
                    return Err(SpeedError::ToolSpeedAboveCap {
                        speed_m_s,
                        speed_cap_m_s,
                    });
                }
                if accel_m_s2 > accel_cap_m_s2 {
                    return Err(SpeedError::ToolAccelAboveCap {
                        accel_m_s2,
                        accel_cap_m_s2,
                    });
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
                joint_speed_rad_s,
                joint_accel_rad_s2,
                ..
            } => write!(
                f,
                "movel v = {} m/s, a = {} m/s^2; movej v = {} rad/s, a = {} rad/s^2",
                num(speed_m_s),
                num(accel_m_s2),
                num(joint_speed_rad_s),
                num(joint_accel_rad_s2)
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

/// What the controller is told about the tool, and so whose pose each sent pose is.
/// A controller moves its *active* TCP to a Cartesian target: unless the program sets
/// it, that is whatever the installation holds (often the flange), so every backend
/// says which it relies on and the card shows it.
#[derive(Debug, Clone, PartialEq)]
pub enum ToolSetting {
    /// The simulated arm moves the plan's TCP.
    Sim,
    /// URScript `set_tcp(p[...])` with the arm file's flange-to-TCP before the first
    /// move: the active TCP is the plan's, whatever the installation holds.
    UrSetTcp { t_flange_tcp: Isometry3<f64> },
    /// b-CAP `Robot_Change("ToolN")` before the first move: the controller's tool N is
    /// the plan's TCP (its definition checked against the arm file where the
    /// controller reports it); TCP poses are sent.
    BcapTool { number: u32 },
    /// b-CAP tool 0 (`Robot_Change("Tool0")`, the flange): flange poses are sent, the
    /// plan's TCP pose times the arm file's TCP-to-flange.
    BcapFlange { t_flange_tcp: Isometry3<f64> },
    /// rosbridge: the poses are those of the named frame (the flange `tool0`, or a TCP
    /// frame the receiving node knows); `t_tcp_frame` maps that frame into the TCP.
    RosFrame {
        frame: String,
        t_tcp_frame: Isometry3<f64>,
    },
}

impl ToolSetting {
    /// The pose sent for the TCP pose `t_base_tcp` (base frame).
    pub fn sent_pose(&self, t_base_tcp: &Isometry3<f64>) -> Isometry3<f64> {
        match self {
            ToolSetting::BcapFlange { t_flange_tcp } => t_base_tcp * t_flange_tcp.inverse(),
            ToolSetting::RosFrame { t_tcp_frame, .. } => t_base_tcp * t_tcp_frame,
            ToolSetting::Sim | ToolSetting::UrSetTcp { .. } | ToolSetting::BcapTool { .. } => {
                *t_base_tcp
            }
        }
    }

    /// One line for the card.
    pub fn describe(&self) -> String {
        match self {
            ToolSetting::Sim => "the simulated gripper's TCP".into(),
            ToolSetting::UrSetTcp { t_flange_tcp } => format!(
                "set_tcp({}) before the first move (the arm file's TCP; the installation's is not used)",
                super::urscript::pose_literal_short(t_flange_tcp)
            ),
            ToolSetting::BcapTool { number } => {
                format!("controller tool {number} (Robot_Change \"Tool{number}\"): TCP poses sent")
            }
            ToolSetting::BcapFlange { t_flange_tcp } => {
                let p = t_flange_tcp.translation.vector * 1e3;
                format!(
                    "tool 0 (Robot_Change \"Tool0\", the flange): flange poses sent, TCP ({:.1}, {:.1}, {:.1}) mm off the flange",
                    p.x, p.y, p.z
                )
            }
            ToolSetting::RosFrame { frame, .. } => format!("poses of frame '{frame}'"),
        }
    }
}

/// How a backend moves to the pre-grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PreGraspMove {
    /// To the joint solution the reach check found (URScript `movej([...])`, b-CAP
    /// `J(...)`, the sim arm): the arm arrives on the checked branch, from wherever
    /// it stands.
    Joints,
    /// A pose only (rosbridge): the receiving node plans the move.
    Pose,
}

/// How a backend delivers a plan besides its poses: the speed, the gripper commands,
/// the pose units, the tool and the move to the pre-grasp. A backend's `check` puts its
/// own into every plan, the card renders it, and `execute` refuses a plan whose
/// delivery is not the backend's.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    pub speed: MotionSpeed,
    pub gripper: GripperCommand,
    pub poses: PoseUnits,
    pub tool: ToolSetting,
    pub pre_grasp: PreGraspMove,
}

impl Delivery {
    /// The pose on the wire for the TCP pose `t_base_tcp`: the tool's frame, in the
    /// frame the backend sends in.
    pub fn sent(&self, t_base_tcp: &Isometry3<f64>) -> Isometry3<f64> {
        self.poses.sent_pose(&self.tool.sent_pose(t_base_tcp))
    }

    /// The pose as it is sent, in the backend's unit, for the operator.
    pub fn show(&self, t_base_tcp: &Isometry3<f64>) -> String {
        self.poses.show(&self.tool.sent_pose(t_base_tcp))
    }
}
