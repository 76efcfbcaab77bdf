//! The `rosbridge` backend: grasp poses for a ROS 2 bridge node through rosbridge_suite's
//! WebSocket JSON protocol (`ws://host:9090`, `op` messages; `shared/arm/protocols.md`).
//!
//! * Topic mode (default): `subscribe` to the status topic, `advertise` the pre-grasp
//!   and grasp topics (and the lift and gripper topics when configured) with their
//!   message types, then `publish` the gripper's opening, a `PoseStamped` for each
//!   waypoint (position metres, orientation quaternion x, y, z, w) and the gripper's
//!   close. The motion is then running until the cell says on the status topic how it
//!   ended (`std_msgs/msg/String`: "succeeded"/"done", or "failed: ..."); no word within
//!   the timeout is a failure, never "executed".
//! * Tool: the poses are the TCP's (`pose_of = "tcp"`, frame `tcp_frame`) or the
//!   flange's (`"flange"`: the arm file's flange, UR `tool0`); the action goal names it
//!   in `pose_frame`, the card in its tool line.
//! * Action mode (an action name configured): `send_action_goal` with
//!   `{pre_grasp, grasp, lift: PoseStamped, width_m}` and wait for the matching
//!   `action_result`: success when `result` is true and `status` (if given) is 4
//!   (SUCCEEDED); anything else is a failure with the values shown.
//! * Halt: action mode sends `cancel_action_goal` for the goal; topic mode publishes the
//!   stop message (default `std_msgs/msg/Bool` `{data: true}` on `/qwengrasp/stop`).
//! * Frames: the plan's poses are in the arm model's base frame. UR models use UR's `base`
//!   frame, which is ROS `base_link` turned pi about z, so for them the poses are turned
//!   into `base_link` before publishing ([`RosbridgeConfig::t_frame_base`]).
//! * The WebSocket client ([`client`], shared with the camera) is tokio-tungstenite over
//!   a plain `TcpStream`: text messages, ping/pong, close; no TLS, no extensions.

pub mod client;
mod messages;

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::Isometry3;
use serde_json::{Value, json};
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

pub use super::plan::ASSUMED_FRAME_REFUSAL;
use super::plan::{
    ArmPlanning, Delivery, GripperCommand, MotionPlan, MotionSpeed, PoseUnits, PreGraspMove,
    ToolSetting,
};
use super::session::{self, CommandLog, ConnectionState, LinkSlot};
pub use super::session::{ControllerInfo, SentCommand};
use super::{ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, BoxFuture, WorkspaceBox};
pub use messages::{
    ActionSpec, DEFAULT_PORT, PoseOf, RosbridgeConfig, RosbridgeSettings, TopicSpec, pose_stamped,
};

/// The `rosbridge` backend.
pub struct RosbridgeArm {
    config: RosbridgeConfig,
    planning: ArmPlanning,
    conn: LinkSlot<Value, client::WsWriter>,
    /// The `Server` header of the last handshake.
    server_name: std::sync::Mutex<Option<String>>,
    received: Arc<AtomicU64>,
    next_id: AtomicU64,
    log: CommandLog,
}

impl fmt::Debug for RosbridgeArm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RosbridgeArm")
            .field("url", &self.config.url())
            .field("model", &self.planning.model.name)
            .field("workspace", &self.planning.workspace)
            .field("connected", &self.is_connected())
            .finish()
    }
}

impl RosbridgeArm {
    pub fn new(config: RosbridgeConfig, model: ArmModel, workspace: WorkspaceBox) -> RosbridgeArm {
        RosbridgeArm::from_planning(config, ArmPlanning::new(model).with_workspace(workspace))
    }

    /// A rosbridge arm planning with `planning` (model, workspace, waypoints, IK).
    pub fn from_planning(config: RosbridgeConfig, planning: ArmPlanning) -> RosbridgeArm {
        RosbridgeArm {
            config,
            planning,
            conn: LinkSlot::default(),
            server_name: std::sync::Mutex::new(None),
            received: Arc::new(AtomicU64::new(0)),
            next_id: AtomicU64::new(1),
            log: CommandLog::default(),
        }
    }

    pub fn with_waypoints(mut self, offsets: super::WaypointOffsets) -> Self {
        self.planning.offsets = offsets;
        self
    }

    pub fn config(&self) -> &RosbridgeConfig {
        &self.config
    }

    pub fn model(&self) -> &ArmModel {
        &self.planning.model
    }

    pub fn workspace(&self) -> &WorkspaceBox {
        &self.planning.workspace
    }

    pub fn is_connected(&self) -> bool {
        self.conn.current().is_some()
    }

    /// Opens the WebSocket (replacing an old one). Moves nothing.
    pub async fn connect(&self) -> Result<ControllerInfo, ArmError> {
        let c = &self.config;
        let opened = client::open(&c.endpoint(), c.connect_timeout, self.received.clone())
            .await
            .map_err(|e| ArmError::Failed(format!("connect to {}: {e}", c.url())))?;
        *self.server_name.lock().expect("server name") = opened.server_name;
        self.conn.set(opened.link);
        Ok(self.identify())
    }

    /// Closes the connection (a close frame, then the socket).
    pub async fn disconnect(&self) {
        if let Some(c) = self.conn.take() {
            client::close(&c).await;
        }
    }

    /// What was learned: the handshake's `Server` header, the mode and topics.
    pub fn identify(&self) -> ControllerInfo {
        let identity = self
            .server_name
            .lock()
            .expect("server name")
            .as_deref()
            .map(|s| format!("WebSocket server {s}"));
        let mut notes = Vec::new();
        match &self.config.action {
            Some(a) => notes.push(format!("action {} ({})", a.name, a.action_type)),
            None => notes.push(format!(
                "topics {} and {} ({}, frame {})",
                self.config.pregrasp_topic,
                self.config.grasp_topic,
                self.config.pose_type,
                self.config.frame_id
            )),
        }
        notes.push(format!(
            "{} messages received",
            self.received.load(Ordering::Relaxed)
        ));
        let state = match self.conn.state() {
            ConnectionState::NotConnected => Some("not connected".to_string()),
            ConnectionState::Lost(why) => Some(format!("disconnected: {why}")),
            ConnectionState::Open => Some("connected (WebSocket open)".to_string()),
        };
        ControllerInfo {
            backend: "rosbridge".into(),
            address: self.config.url(),
            identity,
            state,
            notes,
        }
    }

    /// `qwengrasp arm check`: connects when not connected and reports.
    pub async fn check_connection(&self) -> Result<ControllerInfo, ArmError> {
        session::identify_or_connect(self.is_connected(), || self.identify(), self.connect()).await
    }

    /// Every message sent so far, oldest first.
    pub fn sent(&self) -> Vec<SentCommand> {
        self.log.all()
    }

    fn id(&self, what: &str) -> String {
        format!(
            "qwengrasp_{what}_{}",
            self.next_id.fetch_add(1, Ordering::Relaxed)
        )
    }

    async fn send_logged(
        &self,
        conn: &client::RosLink,
        label: String,
        poses: Vec<(String, Isometry3<f64>)>,
        v: Value,
    ) -> Result<(), crate::arm::session::LinkError> {
        self.log.record(label, poses, v.to_string());
        client::send(conn, &v).await
    }

    /// Topic mode's stop: advertises and publishes the stop message at once.
    pub async fn stop(&self) -> Result<(), ArmError> {
        let conn = self
            .conn
            .current()
            .ok_or_else(|| ArmError::Failed("stop: not connected".into()))?;
        self.send_stop(&conn).await.map_err(ArmError::from)
    }

    async fn send_stop(
        &self,
        conn: &client::RosLink,
    ) -> Result<(), crate::arm::session::LinkError> {
        let s = &self.config.stop;
        let adv = json!({"op": "advertise", "id": self.id("advertise"), "topic": s.topic, "type": s.msg_type});
        self.send_logged(conn, format!("advertise {}", s.topic), vec![], adv)
            .await?;
        let msg = json!({"op": "publish", "topic": s.topic, "msg": self.config.stop_msg});
        self.send_logged(conn, format!("publish {}", s.topic), vec![], msg)
            .await
    }

    /// Halt: `cancel_action_goal` for a goal, else the stop message; then Halted.
    async fn halted(
        &self,
        conn: &client::RosLink,
        goal: Option<(&str, &str)>,
        events: &UnboundedSender<ArmEvent>,
    ) -> Result<(), ArmError> {
        let r = match goal {
            Some((id, action)) => {
                let v = json!({"op": "cancel_action_goal", "id": id, "action": action});
                self.send_logged(conn, format!("cancel_action_goal {action}"), vec![], v)
                    .await
            }
            None => self.send_stop(conn).await,
        };
        session::report_halt(events, r)
    }

    async fn run(
        &self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> Result<(), ArmError> {
        let fail = |e: ArmError| session::fail(&events, e);
        let conn = session::admit(self, &self.conn, &self.config.url(), &plan, &events)?;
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
                    _ = conn.closed().cancelled() => return fail(ArmError::Failed(conn.lost_reason())),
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
                                return fail(ArmError::Failed(conn.lost_reason()));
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
                return fail(ArmError::Failed(conn.lost_reason()));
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
    async fn await_status(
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
                    return session::fail(events, ArmError::Failed(format!(
                        "{} while the motion was running: its end was not reported",
                        conn.lost_reason()
                    )));
                }
                _ = &mut deadline => {
                    let _ = self.send_stop(conn).await;
                    return session::fail(events, ArmError::Failed(format!(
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
                            return session::fail(events, ArmError::Failed(conn.lost_reason()));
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
                        return session::fail(events, ArmError::Failed(format!(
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

impl ArmBackend for RosbridgeArm {
    fn connection_state(&self) -> Result<(), crate::arm::session::LinkError> {
        self.conn.state().into_result()
    }
    fn planning(&self) -> &ArmPlanning {
        &self.planning
    }

    fn delivery(&self) -> Delivery {
        let c = &self.config;
        Delivery {
            speed: MotionSpeed::RosNode,
            gripper: match (&c.action, &c.gripper) {
                (Some(a), _) => GripperCommand::RosActionGoal {
                    action: a.name.clone(),
                },
                (None, Some(g)) => GripperCommand::RosTopic {
                    topic: g.topic.clone(),
                    msg_type: g.msg_type.clone(),
                },
                (None, None) => GripperCommand::None,
            },
            poses: PoseUnits::Ros {
                frame_id: c.frame_id.clone(),
                t_frame_base: c.t_frame_base,
            },
            tool: match c.pose_of {
                PoseOf::Tcp => ToolSetting::RosFrame {
                    frame: c.tcp_frame.clone(),
                    t_tcp_frame: Isometry3::identity(),
                },
                PoseOf::Flange => ToolSetting::RosFrame {
                    frame: self.planning.model.flange_frame.clone(),
                    t_tcp_frame: self.planning.model.gripper.t_flange_tcp.inverse(),
                },
            },
            pre_grasp: PreGraspMove::Pose,
        }
    }

    fn name(&self) -> &str {
        "rosbridge"
    }

    fn mode(&self) -> ArmMode {
        ArmMode::Real
    }

    fn connect_and_identify<'a>(&'a self) -> BoxFuture<'a, Result<String, ArmError>> {
        Box::pin(async move { Ok(self.check_connection().await?.to_string()) })
    }

    fn execute<'a>(
        &'a self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> BoxFuture<'a, Result<(), ArmError>> {
        Box::pin(self.run(plan, events, halt))
    }
}
