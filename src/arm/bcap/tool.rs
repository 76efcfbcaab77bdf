//! The b-CAP backend's tool and joint targets: `Robot_Change("ToolN")` with the check of
//! the controller's tool definition against the arm file, `J(...)` positions, and the
//! arm's joints now (`CurJnt`) for the check of the joint move to pre-grasp.

use nalgebra::Isometry3;

use super::execute::Runner;
use super::{BcapArm, Variant, func};
use crate::arm::plan::{MotionPlan, ToolSetting, pose_mm_deg};
use crate::arm::{ArmError, link};

/// `"J(j1, .., jn)"`, degrees, six decimals: a joint-type position.
pub fn joint_string(q_rad: &[f64]) -> String {
    let v: Vec<String> = q_rad
        .iter()
        .map(|q| format!("{:.6}", q.to_degrees()))
        .collect();
    format!("J({})", v.join(", "))
}

/// Parses a tool definition as a controller reports it: `"P(x, y, z, rx, ry, rz)"`
/// (or without the `P`) or six numbers, millimetres and degrees.
pub fn parse_tool_def(v: &Variant) -> Option<[f64; 6]> {
    let nums: Vec<f64> = match v {
        Variant::Bstr(s) => s
            .trim()
            .trim_start_matches(['P', 'p'])
            .trim_matches(['(', ')'])
            .split(',')
            .map(|t| t.trim().parse::<f64>().ok())
            .collect::<Option<Vec<_>>>()?,
        Variant::ArrayR8(a) => a.clone(),
        Variant::ArrayVariant(a) => a.iter().map(Variant::as_f64).collect::<Option<Vec<_>>>()?,
        _ => return None,
    };
    (nums.len() >= 6).then(|| std::array::from_fn(|i| nums[i]))
}

/// The joint angles of a `CurJnt` reply, degrees: an array of doubles, J1 first (RC8
/// answers 8, the unused axes 0; DENSORobot/denso_robot_ros `bcap_core` `bCapCurJnt`).
pub fn parse_joints_deg(v: &Variant) -> Option<Vec<f64>> {
    match v {
        Variant::ArrayR8(a) => Some(a.clone()),
        Variant::ArrayVariant(a) => a.iter().map(Variant::as_f64).collect(),
        _ => None,
    }
}

impl BcapArm {
    /// Reads the arm's joints now (`Robot_Execute(robot, "CurJnt", "")`) and checks the
    /// joint move from there to the plan's pre-grasp
    /// ([`crate::arm::plan::check_move_to_pre_grasp`]); a reply that is not the arm's
    /// joints refuses the motion. Before anything is taken or moved.
    pub(super) async fn check_move_from_now(
        &self,
        r: &Runner<'_>,
        plan: &MotionPlan,
    ) -> Result<(), ArmError> {
        let robot = Variant::I4(r.c.robot);
        let reply = r
            .send(
                "current joints",
                (
                    func::ROBOT_EXECUTE,
                    vec![robot, Variant::str("CurJnt"), Variant::str("")],
                ),
                None,
                false,
            )
            .await?;
        let n = plan.q_pre_grasp_rad.len();
        let q_now: Option<Vec<f64>> = reply
            .first()
            .and_then(parse_joints_deg)
            .filter(|v| v.len() >= n && v[..n].iter().all(|d| d.is_finite()))
            .map(|v| v[..n].iter().map(|d| d.to_radians()).collect());
        let Some(q_now) = q_now else {
            return link::fail(
                r.events,
                ArmError::Refused(format!(
                    "CurJnt answered {reply:?}, not the arm's {n} joint angles: the joint move to pre-grasp cannot be checked, nothing was moved"
                )),
            );
        };
        match crate::arm::plan::check_move_to_pre_grasp(plan, &self.planning, &q_now) {
            Ok(()) => Ok(()),
            Err(e) => link::fail(r.events, e),
        }
    }

    /// Makes the plan's tool active (`Robot_Change "ToolN"`) and, for a tool other than
    /// the flange, checks the controller's definition of it against the arm file's
    /// TCP; what the step line says about it.
    pub(super) async fn select_tool(
        &self,
        r: &Runner<'_>,
        plan: &MotionPlan,
    ) -> Result<String, ArmError> {
        let robot = Variant::I4(r.c.robot);
        let number = match &plan.delivery.tool {
            ToolSetting::BcapFlange { .. } => 0,
            ToolSetting::BcapTool { number } => *number,
            other => {
                return link::fail(
                    r.events,
                    ArmError::Refused(format!("tool {} is not a b-CAP tool", other.describe())),
                );
            }
        };
        r.send(
            "tool",
            (
                func::ROBOT_CHANGE,
                vec![robot.clone(), Variant::str(&format!("Tool{number}"))],
            ),
            None,
            false,
        )
        .await?;
        if number == 0 {
            return Ok("tool 0 (flange poses)".into());
        }
        let reported =
            r.c.client
                .call(
                    func::ROBOT_EXECUTE,
                    vec![
                        robot,
                        Variant::str("GetToolDef"),
                        Variant::I4(number as i32),
                    ],
                )
                .await;
        let want = pose_mm_deg(&self.planning.model.gripper.t_flange_tcp);
        match reported
            .ok()
            .as_ref()
            .and_then(|v| v.first())
            .and_then(parse_tool_def)
        {
            None => Ok(format!(
                "tool {number} (its definition not reported by the controller: it must be the arm file's TCP, ({:.1}, {:.1}, {:.1}) mm)",
                want[0], want[1], want[2]
            )),
            Some(got) => {
                let t_got = Isometry3::from_parts(
                    nalgebra::Translation3::new(got[0] / 1e3, got[1] / 1e3, got[2] / 1e3),
                    nalgebra::UnitQuaternion::from_euler_angles(
                        got[3].to_radians(),
                        got[4].to_radians(),
                        got[5].to_radians(),
                    ),
                );
                let t_want = &self.planning.model.gripper.t_flange_tcp;
                let off_mm = (t_got.translation.vector - t_want.translation.vector).norm() * 1e3;
                let off_deg = t_got.rotation.angle_to(&t_want.rotation).to_degrees();
                if off_mm > 1.0 || off_deg > 0.5 {
                    return link::fail(
                        r.events,
                        ArmError::Refused(format!(
                            "controller tool {number} is P({:.1}, {:.1}, {:.1}, {:.1}, {:.1}, {:.1}), {off_mm:.1} mm / {off_deg:.1} deg off the arm file's TCP P({:.1}, {:.1}, {:.1}, {:.1}, {:.1}, {:.1}): nothing moved; fix the tool definition or [arm.bcap] tool",
                            got[0],
                            got[1],
                            got[2],
                            got[3],
                            got[4],
                            got[5],
                            want[0],
                            want[1],
                            want[2],
                            want[3],
                            want[4],
                            want[5]
                        )),
                    );
                }
                Ok(format!("tool {number} (checked against the arm file)"))
            }
        }
    }
}
