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
mod execute;
mod messages;

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::Isometry3;
use serde_json::{Value, json};
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::link::{self, CommandLog, ConnectionState, LinkError, LinkSlot};
pub use super::link::{ControllerInfo, SentCommand};
pub use super::plan::ASSUMED_FRAME_REFUSAL;
use super::plan::{
    ArmPlanning, Delivery, GripperCommand, MotionPlan, MotionSpeed, PoseUnits, PreGraspMove,
    ToolSetting,
};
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
            .map_err(|e| {
                ArmError::Link(LinkError::Connect(format!("connect to {}: {e}", c.url())))
            })?;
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
        link::identify_or_connect(self.is_connected(), || self.identify(), self.connect()).await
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
    ) -> Result<(), crate::arm::link::LinkError> {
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

    async fn send_stop(&self, conn: &client::RosLink) -> Result<(), crate::arm::link::LinkError> {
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
        link::report_halt(events, r)
    }
}

impl ArmBackend for RosbridgeArm {
    fn connection_state(&self) -> Result<(), crate::arm::link::LinkError> {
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
