//! The URScript programs the `urscript` backend sends: the grasp program of a plan and
//! the halt program (`shared/arm/protocols.md`).

use nalgebra::Isometry3;

use super::MARKER_PREFIX;
use crate::arm::plan::{GripperCommand, MotionPlan, MotionSpeed, ToolSetting, gripper_lines};

fn num(x: f64) -> String {
    // 1e-9 m / 1e-9 rad; "-0.000000000" is valid URScript.
    format!("{x:.9}")
}

/// `p[x,y,z,rx,ry,rz]`: metres and an axis-angle vector (angle in [0, pi]), base frame.
pub fn pose_literal(t: &Isometry3<f64>) -> String {
    let p = t.translation.vector;
    let r = t.rotation.scaled_axis();
    format!(
        "p[{},{},{},{},{},{}]",
        num(p.x),
        num(p.y),
        num(p.z),
        num(r.x),
        num(r.y),
        num(r.z)
    )
}

/// `p[x,y,z,rx,ry,rz]` with four decimals, for the card.
pub fn pose_literal_short(t: &Isometry3<f64>) -> String {
    let p = t.translation.vector;
    let r = t.rotation.scaled_axis();
    format!(
        "p[{:.4}, {:.4}, {:.4}, {:.4}, {:.4}, {:.4}]",
        p.x, p.y, p.z, r.x, r.y, r.z
    )
}

/// `[q1,...,q6]`, radians.
pub fn joints_literal(q_rad: &[f64]) -> String {
    let v: Vec<String> = q_rad.iter().map(|q| num(*q)).collect();
    format!("[{}]", v.join(","))
}

/// A plan made for another backend: what of it a UR cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NotUrScript {
    #[error("the plan's speed ({0}) is not a URScript tool speed")]
    Speed(String),
    #[error("gripper {0} is not a URScript gripper")]
    Gripper(String),
    #[error("the plan's tool ({0}) is not a URScript TCP")]
    Tool(String),
    #[error("the pre-grasp has {0} joint values, a UR has 6")]
    Joints(usize),
}

/// The grasp program of `plan`: `preamble`, `set_tcp` with the arm file's TCP (a
/// program cannot rely on the installation's), the open hook, `movej` to the
/// pre-grasp's joint solution (the branch the reach check found, from wherever the arm
/// stands), `movel` to the grasp, the close hook, `movel` to lift, each step announced by
/// `textmsg("qwengrasp: <step>")`; newline-terminated. Speed, acceleration and gripper
/// lines are the plan's (the card's); `Err` when the plan was not made for this backend.
pub fn script(plan: &MotionPlan, preamble: &str) -> Result<String, NotUrScript> {
    let MotionSpeed::UrTool {
        speed_m_s,
        accel_m_s2,
        joint_speed_rad_s,
        joint_accel_rad_s2,
        ..
    } = plan.delivery.speed
    else {
        return Err(NotUrScript::Speed(plan.delivery.speed.to_string()));
    };
    let (open, close) = match &plan.delivery.gripper {
        GripperCommand::UrScript { open, close } => (
            gripper_lines(open, plan.open_width_m),
            gripper_lines(close, plan.width_m),
        ),
        GripperCommand::None => {
            let none = |what: &str, width_m: f64| {
                vec![format!(
                    "# gripper {what} to {:.3} mm: no gripper command configured ([arm.urscript])",
                    width_m * 1e3
                )]
            };
            (none("open", plan.open_width_m), none("close", plan.width_m))
        }
        other => return Err(NotUrScript::Gripper(format!("{other:?}"))),
    };
    let a = num(accel_m_s2);
    let v = num(speed_m_s);
    let mut lines = vec!["def qwengrasp_grasp():".to_string()];
    let mut push = |l: String| lines.push(format!("  {l}"));
    for l in preamble.lines().filter(|l| !l.trim().is_empty()) {
        push(l.trim_end().to_string());
    }
    let marker = |s: &str| format!("textmsg(\"{MARKER_PREFIX}{s}\")");
    let ToolSetting::UrSetTcp { t_flange_tcp } = &plan.delivery.tool else {
        return Err(NotUrScript::Tool(plan.delivery.tool.describe()));
    };
    push(format!("set_tcp({})", pose_literal(t_flange_tcp)));
    push(marker("open"));
    for l in open {
        push(l);
    }
    push(marker("pre-grasp"));
    if plan.q_pre_grasp_rad.len() != 6 {
        return Err(NotUrScript::Joints(plan.q_pre_grasp_rad.len()));
    }
    // movej's speed and acceleration are the leading joint's (rad/s, rad/s^2; URScript
    // manual, movej).
    push(format!(
        "movej({}, a={}, v={})",
        joints_literal(&plan.q_pre_grasp_rad),
        num(joint_accel_rad_s2),
        num(joint_speed_rad_s)
    ));
    push(marker("approach"));
    push(format!(
        "movel({}, a={a}, v={v})",
        pose_literal(&plan.grasp)
    ));
    push(marker("close"));
    for l in close {
        push(l);
    }
    push(marker("lift"));
    push(format!("movel({}, a={a}, v={v})", pose_literal(&plan.lift)));
    push(marker("done"));
    lines.push("end".to_string());
    let mut s = lines.join("\n");
    s.push('\n');
    Ok(s)
}

/// The halt program: abort the running program, decelerate the tool at `accel_m_s2`.
pub fn stop_script(accel_m_s2: f64) -> String {
    format!("def qwengrasp_stop():\n  stopl({})\nend\n", num(accel_m_s2))
}
