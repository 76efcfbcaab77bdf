//! A confirmed plan carried out over the secondary interface: the generated program sent,
//! its textmsg markers followed in the robot state until the lift, a stopl program to halt.

use nalgebra::Isometry3;
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::packets::Incoming;
use super::*;
use crate::arm::link::{self, LinkError};
use crate::arm::plan::MotionPlan;
use crate::arm::{ArmError, ArmEvent};

impl UrScriptArm {
    pub(super) async fn run(
        &self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> Result<(), ArmError> {
        let fail = |e: ArmError| link::fail(&events, e);
        let conn = link::admit(self, &self.conn, &self.address(), &plan, &events)?;
        if halt.is_cancelled() {
            let _ = events.send(ArmEvent::Halted);
            return Err(ArmError::Halted);
        }
        let text = match self.script(&plan) {
            Ok(t) => t,
            Err(e) => return fail(ArmError::Refused(e.to_string())),
        };
        // The movej from where the arm is to pre-grasp: checked from the joints the
        // controller reports in its robot state; a controller that reports none is
        // named on the pre-grasp step.
        let joints_now = self.status.lock().expect("ur status").joints_rad.clone();
        let path_note = match &joints_now {
            Some(q) => match crate::arm::plan::check_move_to_pre_grasp(&plan, &self.planning, q) {
                Ok(()) => ", joint move from the arm's pose checked".to_string(),
                Err(e) => return fail(e),
            },
            None => ", joint move from the arm's pose NOT checked: the controller sent no joint data (robot state sub-package 1)".to_string(),
        };
        let speed = plan.delivery.speed;
        let mut rx = conn.subscribe();
        let steps: [(&str, &str, &Isometry3<f64>); 4] = [
            ("pre-grasp", "pre-grasp", &plan.pre_grasp),
            ("approach", "approach", &plan.grasp),
            ("close", "close", &plan.grasp),
            ("lift", "lift", &plan.lift),
        ];
        let total = steps.len();
        let mut next = 0usize;
        let emit = |next: &mut usize, upto: usize| {
            while *next <= upto && *next < total {
                let (name, _, t) = steps[*next];
                let p = t.translation.vector;
                let detail = if *next == 2 {
                    format!("gripper to {:.1} mm", plan.width_m * 1e3)
                } else if *next == 0 {
                    format!(
                        "movej to [{}] deg{path_note}, {speed}",
                        plan.q_pre_grasp_rad
                            .iter()
                            .map(|q| format!("{:.1}", q.to_degrees()))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                } else {
                    format!("movel to ({:.3}, {:.3}, {:.3}) m, {speed}", p.x, p.y, p.z)
                };
                let _ = events.send(ArmEvent::Step {
                    index: *next,
                    total,
                    name: name.into(),
                    q_rad: None,
                    detail,
                });
                *next += 1;
            }
        };
        self.record(
            "grasp program",
            plan.waypoints()
                .iter()
                .map(|(w, t, _)| (w.to_string(), **t))
                .collect(),
            &text,
        );
        if let Err(e) = conn.send_bytes(text.as_bytes()).await {
            return fail(e.into());
        }
        emit(&mut next, 0);
        let started_by = tokio::time::Instant::now() + self.start_timeout;
        let mut started = false;
        let mut seen_running = false;
        loop {
            tokio::select! {
                biased;
                _ = halt.cancelled() => {
                    let stop = stop_script(self.halt_accel_m_s2);
                    self.record("stop", Vec::new(), &stop);
                    let sent = conn.send_bytes(stop.as_bytes()).await;
                    return link::report_halt(&events, sent);
                }
                _ = conn.closed().cancelled() => {
                    return fail(ArmError::Link(LinkError::Lost(conn.lost_reason())));
                }
                _ = tokio::time::sleep_until(started_by), if !started => {
                    return fail(ArmError::Failed(format!(
                        "the controller did not start the program within {:.1} s \
                         (Remote Control on the pendant?)",
                        self.start_timeout.as_secs_f64()
                    )));
                }
                r = rx.recv() => {
                    let p = match r {
                        Ok(Incoming::Packet(p)) => p,
                        Err(broadcast::error::RecvError::Lagged(_)) => continue,
                        Err(broadcast::error::RecvError::Closed) => {
                            return fail(ArmError::Link(LinkError::Lost(conn.lost_reason())));
                        }
                    };
                    match p {
                        UrPacket::RobotMessage(m) => {
                            if m.message_type == ROBOT_MESSAGE_RUNTIME_EXCEPTION {
                                return fail(ArmError::Failed(format!(
                                    "runtime exception: {}",
                                    m.text.trim()
                                )));
                            }
                            let Some(at) = m.text.find(MARKER_PREFIX) else { continue };
                            let marker = m.text[at + MARKER_PREFIX.len()..].trim();
                            let marker = marker.trim_end_matches(['"', '\0']);
                            started = true;
                            if marker == "done" {
                                emit(&mut next, total - 1);
                                let _ = events.send(ArmEvent::Done);
                                return Ok(());
                            }
                            if let Some(k) = steps.iter().position(|s| s.1 == marker) {
                                emit(&mut next, k);
                            }
                        }
                        UrPacket::RobotState { mode: Some(m), .. } => {
                            if m.emergency_stopped || m.protective_stopped {
                                return fail(ArmError::Failed(format!(
                                    "controller stopped: {m}"
                                )));
                            }
                            if m.program_running {
                                started = true;
                                seen_running = true;
                            } else if seen_running {
                                emit(&mut next, total - 1);
                                let _ = events.send(ArmEvent::Done);
                                return Ok(());
                            }
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}
