//! A confirmed plan carried out: in topic mode the poses and the gripper on their topics,
//! each waypoint awaited on the status topic; in action mode one goal to the configured
//! action. Halting cancels.

use nalgebra::Isometry3;
use serde_json::{Value, json};
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::*;
use crate::arm::link::{self, LinkError};
use crate::arm::plan::{MotionPlan, PoseUnits, ToolSetting};
use crate::arm::{ArmError, ArmEvent};

impl RosbridgeArm {
    pub(super) async fn run(
        &self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> Result<(), ArmError> {
        let fail = |e: ArmError| link::fail(&events, e);
        let conn = link::admit(self, &self.conn, &self.config.url(), &plan, &events)?;
        if halt.is_cancelled() {
            return self.halted(&conn, None, &events).await;
        }
        // The frame and poses are the plan's (the card's), checked above to be this
        // backend's.
        let PoseUnits::Ros { frame_id: fid, .. } = &plan.delivery.poses else {
            return fail(ArmError::Refused(
                "the plan was not made for a rosbridge arm".into(),
            ));
        };
        // The poses of the plan's tool frame (TCP or flange), in the frame_id's frame.
        let pre = plan.delivery.sent(&plan.pre_grasp);
        let grasp = plan.delivery.sent(&plan.grasp);
        let lift = plan.delivery.sent(&plan.lift);
        let pose_frame = match &plan.delivery.tool {
            ToolSetting::RosFrame { frame, .. } => frame.clone(),
            other => {
                return fail(ArmError::Refused(format!(
                    "tool {} is not a rosbridge pose frame",
                    other.describe()
                )));
            }
        };
        if let Some(a) = &self.config.action {
            let id = self.id("goal");
            let goal = json!({
                "op": "send_action_goal",
                "id": id,
                "action": a.name,
                "action_type": a.action_type,
                "feedback": true,
                "args": {
                    "pre_grasp": pose_stamped(&pre, fid),
                    "grasp": pose_stamped(&grasp, fid),
                    "lift": pose_stamped(&lift, fid),
                    "width_m": plan.width_m,
                    "open_width_m": plan.open_width_m,
                    "pose_frame": pose_frame,
                },
            });
            let mut rx = conn.subscribe();
            let poses = vec![
                ("pre-grasp".to_string(), pre),
                ("grasp".to_string(), grasp),
                ("lift".to_string(), lift),
            ];
            if let Err(e) = self
                .send_logged(&conn, format!("send_action_goal {}", a.name), poses, goal)
                .await
            {
                return fail(e.into());
            }
            let _ = events.send(ArmEvent::Step {
                index: 0,
                total: 1,
                name: "grasp goal".into(),
                q_rad: None,
                detail: format!("goal {id} sent to {}", a.name),
            });
            let deadline = tokio::time::sleep(a.result_timeout);
            tokio::pin!(deadline);
            loop {
                tokio::select! {
                    biased;
                    _ = halt.cancelled() => {
                        return self.halted(&conn, Some((&id, &a.name)), &events).await;
                    }
                    _ = conn.closed().cancelled() => return fail(ArmError::Link(LinkError::Lost(conn.lost_reason()))),
                    _ = &mut deadline => {
                        let _ = self.send_logged(&conn, format!("cancel_action_goal {}", a.name), vec![],
                            json!({"op": "cancel_action_goal", "id": id, "action": a.name})).await;
                        return fail(ArmError::Failed(format!(
                            "no action_result within {:.0} s (goal cancelled)",
                            a.result_timeout.as_secs_f64()
                        )));
                    }
                    r = rx.recv() => {
                        let v = match r {
                            Ok(v) => v,
                            Err(broadcast::error::RecvError::Lagged(_)) => continue,
                            Err(broadcast::error::RecvError::Closed) => {
                                return fail(ArmError::Link(LinkError::Lost(conn.lost_reason())));
                            }
                        };
                        if v.get("id").and_then(Value::as_str) != Some(id.as_str()) {
                            continue;
                        }
                        match v.get("op").and_then(Value::as_str) {
                            Some("action_feedback") => {
                                let _ = events.send(ArmEvent::Step {
                                    index: 0,
                                    total: 1,
                                    name: "grasp goal".into(),
                                    q_rad: None,
                                    detail: format!("feedback {}", v.get("values").unwrap_or(&Value::Null)),
                                });
                            }
                            Some("action_result") => {
                                let ok = v.get("result").and_then(Value::as_bool).unwrap_or(false);
                                let status = v.get("status").and_then(Value::as_i64);
                                let values = v.get("values").cloned().unwrap_or(Value::Null);
                                if ok && status.is_none_or(|s| s == 4) {
                                    let _ = events.send(ArmEvent::Done);
                                    return Ok(());
                                }
                                let what = match status {
                                    Some(4) => "succeeded".to_string(),
                                    Some(5) => "canceled".to_string(),
                                    Some(6) => "aborted".to_string(),
                                    Some(s) => format!("status {s}"),
                                    None => "failed".to_string(),
                                };
                                return fail(ArmError::Failed(format!(
                                    "action {}: {what} (result {ok}): {values}", a.name
                                )));
                            }
                            _ => {}
                        }
                    }
                }
            }
        }
        // Topic mode.
        let c = &self.config;
        // The cell's word on the motion: subscribed before anything is published.
        let mut status_rx = conn.subscribe();
        let sub = json!({"op": "subscribe", "id": self.id("status"), "topic": c.status.topic, "type": c.status.msg_type});
        if let Err(e) = self
            .send_logged(&conn, format!("subscribe {}", c.status.topic), vec![], sub)
            .await
        {
            return fail(e.into());
        }
        let mut topics = vec![
            (c.pregrasp_topic.clone(), c.pose_type.clone()),
            (c.grasp_topic.clone(), c.pose_type.clone()),
            (c.lift_topic.clone(), c.pose_type.clone()),
        ];
        if let Some(g) = &c.gripper {
            topics.push((g.topic.clone(), g.msg_type.clone()));
        }
        for (topic, ty) in &topics {
            let v =
                json!({"op": "advertise", "id": self.id("advertise"), "topic": topic, "type": ty});
            if let Err(e) = self
                .send_logged(&conn, format!("advertise {topic}"), vec![], v)
                .await
            {
                return fail(e.into());
            }
        }
        let mut steps: Vec<(String, String, Value, Option<Isometry3<f64>>)> = Vec::new();
        if let Some(g) = &c.gripper {
            // Open before the approach, as the other backends do.
            steps.push((
                "open".into(),
                g.topic.clone(),
                json!({"data": plan.open_width_m}),
                None,
            ));
        }
        steps.extend([
            (
                "pre-grasp".into(),
                c.pregrasp_topic.clone(),
                pose_stamped(&pre, fid),
                Some(pre),
            ),
            (
                "grasp".into(),
                c.grasp_topic.clone(),
                pose_stamped(&grasp, fid),
                Some(grasp),
            ),
        ]);
        if let Some(g) = &c.gripper {
            steps.push((
                "close".into(),
                g.topic.clone(),
                json!({"data": plan.width_m}),
                None,
            ));
        }
        steps.push((
            "lift".into(),
            c.lift_topic.clone(),
            pose_stamped(&lift, fid),
            Some(lift),
        ));
        let total = steps.len();
        for (index, (name, topic, msg, pose)) in steps.into_iter().enumerate() {
            if halt.is_cancelled() {
                return self.halted(&conn, None, &events).await;
            }
            if conn.closed().is_cancelled() {
                return fail(ArmError::Link(LinkError::Lost(conn.lost_reason())));
            }
            let detail = match &pose {
                Some(t) => {
                    let p = t.translation.vector;
                    format!(
                        "publish {topic}: ({:.3}, {:.3}, {:.3}) m in {fid}",
                        p.x, p.y, p.z
                    )
                }
                None => format!("publish {topic}: {msg}"),
            };
            let _ = events.send(ArmEvent::Step {
                index,
                total,
                name: name.clone(),
                q_rad: None,
                detail,
            });
            let v = json!({"op": "publish", "topic": topic, "msg": msg});
            let poses = pose.map(|t| vec![(name.clone(), t)]).unwrap_or_default();
            if let Err(e) = self
                .send_logged(&conn, format!("publish {topic}"), poses, v)
                .await
            {
                return fail(e.into());
            }
        }
        // A word that came before the lift pose went out is not about this motion (a
        // latched status topic repeats the last one on subscribe): dropped.
        while status_rx.try_recv().is_ok() {}
        let r = self
            .await_status(&conn, &mut status_rx, &events, &halt, total)
            .await;
        let unsub = json!({"op": "unsubscribe", "topic": c.status.topic});
        let _ = self
            .send_logged(
                &conn,
                format!("unsubscribe {}", c.status.topic),
                vec![],
                unsub,
            )
            .await;
        r
    }

    /// Topic mode after the last pose: running until the cell's status topic says how
    /// it ended (then Done, or Failed with its words); the halt publishes the stop; no
    /// word within the timeout is a failure (and the stop is published).
    pub(super) async fn await_status(
        &self,
        conn: &client::RosLink,
        rx: &mut broadcast::Receiver<Value>,
        events: &UnboundedSender<ArmEvent>,
        halt: &CancellationToken,
        total: usize,
    ) -> Result<(), ArmError> {
        let c = &self.config;
        let _ = events.send(ArmEvent::Step {
            index: total - 1,
            total,
            name: "running".into(),
            q_rad: None,
            detail: format!(
                "published; running until the cell reports on {} (Ctrl+X publishes {})",
                c.status.topic, c.stop.topic
            ),
        });
        let deadline = tokio::time::sleep(c.status_timeout);
        tokio::pin!(deadline);
        loop {
            tokio::select! {
                biased;
                _ = halt.cancelled() => return self.halted(conn, None, events).await,
                _ = conn.closed().cancelled() => {
                    return link::fail(events, ArmError::Failed(format!(
                        "{} while the motion was running: its end was not reported",
                        conn.lost_reason()
                    )));
                }
                _ = &mut deadline => {
                    let _ = self.send_stop(conn).await;
                    return link::fail(events, ArmError::Failed(format!(
                        "no word on {} within {:.0} s: not known to be executed (stop published on {})",
                        c.status.topic,
                        c.status_timeout.as_secs_f64(),
                        c.stop.topic
                    )));
                }
                r = rx.recv() => {
                    let v = match r {
                        Ok(v) => v,
                        Err(broadcast::error::RecvError::Lagged(_)) => continue,
                        Err(broadcast::error::RecvError::Closed) => {
                            return link::fail(events, ArmError::Link(LinkError::Lost(conn.lost_reason())));
                        }
                    };
                    if v.get("op").and_then(Value::as_str) != Some("publish")
                        || v.get("topic").and_then(Value::as_str) != Some(c.status.topic.as_str())
                    {
                        continue;
                    }
                    let word = v["msg"]["data"].as_str().unwrap_or("").trim().to_string();
                    let lower = word.to_ascii_lowercase();
                    if lower == "succeeded" || lower == "done" || lower == "success" {
                        let _ = events.send(ArmEvent::Done);
                        return Ok(());
                    }
                    if lower.starts_with("fail") || lower.starts_with("abort") || lower.starts_with("cancel") || lower.starts_with("error") {
                        return link::fail(events, ArmError::Failed(format!(
                            "the cell reported on {}: {word}", c.status.topic
                        )));
                    }
                    // Anything else is progress.
                    let _ = events.send(ArmEvent::Step {
                        index: total - 1,
                        total,
                        name: "running".into(),
                        q_rad: None,
                        detail: format!("{}: {word}", c.status.topic),
                    });
                }
            }
        }
    }
}
