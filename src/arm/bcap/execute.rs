//! A confirmed plan carried out over b-CAP: TakeArm, motor, speed, tool, hand and the three
//! moves, each reply checked; Robot_Halt on the same connection.

use nalgebra::Isometry3;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::*;
use crate::arm::link::{self, LinkError};
use crate::arm::plan::{GripperCommand, MotionPlan, MotionSpeed};
use crate::arm::{ArmError, ArmEvent};

impl BcapArm {
    pub(super) async fn run(
        &self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> Result<(), ArmError> {
        let Some(c) = self.connection() else {
            return Err(ArmError::Refused("not connected".into()));
        };
        link::validated(self, &plan, &events)?;
        // The speed and hand speed sent are the plan's (the card's), checked above to be
        // this backend's.
        let (
            MotionSpeed::ExtSpeedPercent {
                percent: speed_pct, ..
            },
            GripperCommand::HandMoveA {
                speed_pct: hand_speed_pct,
            },
        ) = (plan.delivery.speed, &plan.delivery.gripper)
        else {
            return link::fail(
                &events,
                ArmError::Refused("the plan was not made for a b-CAP arm".into()),
            );
        };
        let hand_speed_pct = *hand_speed_pct;
        let s = &self.settings;
        let robot = Variant::I4(c.robot);
        let exec = |command: &str, param: Variant| {
            (
                func::ROBOT_EXECUTE,
                vec![robot.clone(), Variant::str(command), param],
            )
        };
        let hand = |width_m: f64| {
            exec(
                "HandMoveA",
                Variant::ArrayVariant(vec![
                    Variant::R8(width_m * 1e3),
                    Variant::I4(hand_speed_pct),
                ]),
            )
        };
        // The pose sent is the plan's through its tool: the TCP's (tool N) or the
        // flange's (tool 0).
        let mv = |comp: i32, t: &Isometry3<f64>| {
            (
                func::ROBOT_MOVE,
                vec![
                    robot.clone(),
                    Variant::I4(comp),
                    Variant::Bstr(pose_string(&plan.delivery.sent(t))),
                    Variant::str(""),
                ],
            )
        };
        let mv_joints = |q_rad: &[f64]| {
            (
                func::ROBOT_MOVE,
                vec![
                    robot.clone(),
                    Variant::I4(COMP_PTP),
                    Variant::Bstr(joint_string(q_rad)),
                    Variant::str(""),
                ],
            )
        };
        let r = Runner {
            c: &c,
            events: &events,
            halt: &halt,
            settings: s,
        };

        // The joint move from where the arm is to pre-grasp, before anything is taken.
        self.check_move_from_now(&r, &plan).await?;
        // Setup: no step events.
        r.send("take arm", exec("TakeArm", Variant::Empty), None, false)
            .await?;
        if s.dry_run {
            let var = r
                .send(
                    "machine lock",
                    (
                        func::ROBOT_GET_VARIABLE,
                        vec![robot.clone(), Variant::str("@LOCK"), Variant::str("")],
                    ),
                    None,
                    false,
                )
                .await?;
            let Some(h) = var.first().and_then(Variant::as_i32) else {
                let e = format!("Robot_GetVariable(@LOCK) returned {var:?}, not a handle");
                let _ = events.send(ArmEvent::Failed(e.clone()));
                return Err(ArmError::Failed(e));
            };
            r.send(
                "machine lock",
                (
                    func::VARIABLE_PUT_VALUE,
                    vec![Variant::I4(h), Variant::Bool(true)],
                ),
                None,
                false,
            )
            .await?;
        }
        r.send("motor on", exec("Motor", Variant::I4(1)), None, false)
            .await?;
        r.send(
            "external speed",
            exec("ExtSpeed", Variant::R4(speed_pct as f32)),
            None,
            false,
        )
        .await?;
        if self.is_cobotta() {
            r.send(
                "motion preparation",
                exec("MotionPreparation", Variant::Empty),
                None,
                false,
            )
            .await?;
        }

        let tool_note = match self.select_tool(&r, &plan).await {
            Ok(n) => n,
            Err(e) => return Err(e),
        };
        let total = 4;
        let step = |index: usize, name: &str, t: &Isometry3<f64>, extra: String| {
            let v = pose_mm_deg(&plan.delivery.sent(t));
            let _ = events.send(ArmEvent::Step {
                index,
                total,
                name: name.to_string(),
                q_rad: None,
                detail: format!(
                    "tcp = ({:.1}, {:.1}, {:.1}) mm, rpy = ({:.1}, {:.1}, {:.1}) deg{extra}, {}%{}",
                    v[0],
                    v[1],
                    v[2],
                    v[3],
                    v[4],
                    v[5],
                    speed_pct,
                    if s.dry_run { ", machine lock" } else { "" }
                ),
            });
        };
        let open_m = plan.open_width_m;
        step(
            0,
            "pre-grasp",
            &plan.pre_grasp,
            format!(
                ", {}, open {:.1} mm, {tool_note}",
                joint_string(&plan.q_pre_grasp_rad),
                open_m * 1e3
            ),
        );
        r.send("pre-grasp", hand(open_m), None, true).await?;
        r.send(
            "pre-grasp",
            mv_joints(&plan.q_pre_grasp_rad),
            Some(plan.pre_grasp),
            true,
        )
        .await?;
        step(1, "approach", &plan.grasp, String::new());
        r.send(
            "approach",
            mv(COMP_LINE, &plan.grasp),
            Some(plan.grasp),
            true,
        )
        .await?;
        step(
            2,
            "close",
            &plan.grasp,
            format!(", close to {:.1} mm", plan.width_m * 1e3),
        );
        r.send("close", hand(plan.width_m), None, true).await?;
        step(3, "lift", &plan.lift, String::new());
        r.send("lift", mv(COMP_LINE, &plan.lift), Some(plan.lift), true)
            .await?;
        r.send("give arm", exec("GiveArm", Variant::Empty), None, false)
            .await?;
        let _ = events.send(ArmEvent::Done);
        Ok(())
    }
}

/// The speed the settings send, with their cap.
pub(super) fn speed_of(s: &BcapSettings) -> MotionSpeed {
    MotionSpeed::ExtSpeedPercent {
        percent: s.speed_pct,
        cap_percent: s.max_speed_pct,
    }
}

pub(super) struct Runner<'r> {
    pub(super) c: &'r Connection,
    pub(super) events: &'r UnboundedSender<ArmEvent>,
    pub(super) halt: &'r CancellationToken,
    pub(super) settings: &'r BcapSettings,
}

impl Runner<'_> {
    /// Sends one command and waits for its final reply, sending Robot_Halt at once when
    /// `halt` fires meanwhile.
    pub(super) async fn send(
        &self,
        step: &str,
        (function, args): (i32, Vec<Variant>),
        pose_m: Option<Isometry3<f64>>,
        long: bool,
    ) -> Result<Vec<Variant>, ArmError> {
        if self.halt.is_cancelled() {
            return self.halt_now().await;
        }
        let name = codec::function_name(function);
        let command = args
            .get(1)
            .and_then(Variant::as_str)
            .filter(|_| function == func::ROBOT_EXECUTE)
            .map(|c| format!("{name}({c})"))
            .unwrap_or(name);
        let timeout = if long {
            self.settings.move_timeout
        } else {
            self.settings.call_timeout
        };
        let reply = async {
            self.c
                .client
                .start(function, args, pose_m)
                .await?
                .reply(timeout)
                .await
        };
        let result = tokio::select! {
            biased;
            _ = self.halt.cancelled() => return self.halt_now().await,
            r = reply => r,
        };
        match result {
            Ok(v) => Ok(v),
            Err(e) => {
                let msg = match &e {
                    BcapError::ConnectionLost(why) => {
                        format!("connection lost during {step} ({command}: {why})")
                    }
                    BcapError::Remote { code, .. } => {
                        format!("{command} failed with 0x{:08X} during {step}", *code as u32)
                    }
                    other => format!("{command} during {step}: {other}"),
                };
                let _ = self.events.send(ArmEvent::Failed(msg.clone()));
                Err(match e {
                    BcapError::ConnectionLost(_) => ArmError::Link(LinkError::Lost(msg)),
                    _ => ArmError::Failed(msg),
                })
            }
        }
    }

    pub(super) async fn halt_now(&self) -> Result<Vec<Variant>, ArmError> {
        let sent = self
            .c
            .client
            .call(
                func::ROBOT_HALT,
                vec![Variant::I4(self.c.robot), Variant::str("")],
            )
            .await;
        if let Err(e) = sent {
            // The operator asked for a stop: report it, and that the halt did not get
            // through (the hardware stop stays authoritative).
            let _ = self
                .events
                .send(ArmEvent::Failed(format!("Robot_Halt not confirmed: {e}")));
        }
        let _ = self.events.send(ArmEvent::Halted);
        Err(ArmError::Halted)
    }
}
