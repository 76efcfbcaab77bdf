//! The `urscript` backend: a Universal Robots controller driven over the secondary
//! interface (TCP 30002, `shared/arm/protocols.md`).
//!
//! * Motion: one URScript program per grasp, `def qwengrasp_grasp(): ... end`:
//!   `set_tcp(p[...])` with the arm file's flange-to-TCP first (a controller moves its
//!   *active* TCP to a pose; a program cannot assume the installation's), `movej([q1..q6],
//!   a=A, v=V)` to the pre-grasp joint solution of the reach check, `movel(p[x,y,z,rx,ry,rz],
//!   a=A, v=V)` for the grasp and the lift (TCP poses in UR's Base frame, the arm file's
//!   base: ROS base_link turned pi about z; metres, rotation as an axis-angle vector in
//!   radians), the gripper hooks (configurable script lines) and
//!   `textmsg("qwengrasp: <step>")` markers. Sources: the URScript manual (set_tcp,
//!   movej, movel: "pose: target pose ... in base frame"), ur_description's ur_macro.xacro.
//! * State: the secondary interface streams packets framed as a 4-byte big-endian length
//!   (header included) and a 1-byte type: 16 "robot state" (sub-packages; robot mode data
//!   is parsed), 20 "robot message" (version message, text messages, runtime exceptions).
//!   Progress is reported from the `textmsg` markers echoed back as robot messages and
//!   from the robot mode data's "program running" flag.
//! * Halt: a new program `def qwengrasp_stop(): stopl(A) end` on the same socket. Sending a
//!   program over 30002 aborts the running one, and `stopl` decelerates the tool along the
//!   path at `A` m/s^2. (The dashboard's `stop` would need a second connection to 29999
//!   that may not be open or allowed; this socket is already open.)
//! * Safety: grasps in an assumed base frame are refused, so are waypoints outside the
//!   workspace box and speeds above the tool speed cap. The hardware e-stop stays
//!   authoritative; e-Series controllers run external scripts only in Remote Control.

mod execute;
mod packets;
mod script;

use std::fmt;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use tokio::net::TcpStream;
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio_util::sync::CancellationToken;

use super::link::{self, CommandLog, ConnectionState, Link, LinkError, LinkSlot};
pub use super::link::{ControllerInfo, SentCommand};
use super::plan::{
    ArmPlanning, Delivery, GripperCommand, MotionPlan, MotionSpeed, PoseUnits, PreGraspMove,
    ToolSetting, WaypointOffsets,
};
use super::{ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, BoxFuture, WorkspaceBox};
use packets::{Incoming, UrStatus, read_loop};
pub use packets::{
    MAX_PACKET, MSG_ROBOT_MESSAGE, MSG_ROBOT_STATE, ROBOT_MESSAGE_RUNTIME_EXCEPTION,
    ROBOT_MESSAGE_TEXT, ROBOT_MESSAGE_VERSION, ROBOT_MODE_DATA, RobotMessage, RobotModeData,
    UrPacket, UrVersion, parse_packet,
};
pub use script::{
    NotUrScript, joints_literal, pose_literal, pose_literal_short, script, stop_script,
};

/// The secondary interface's port.
pub const DEFAULT_PORT: u16 = 30002;

/// The reason text of a grasp refused because its base frame is a guess.
pub use super::plan::ASSUMED_FRAME_REFUSAL;

/// Prefix of the `textmsg` markers in the generated programs.
pub const MARKER_PREFIX: &str = "qwengrasp: ";

/// Tool speed and acceleration of the `movel`s, joint speed and acceleration of the
/// pre-grasp `movej`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrMotionLimits {
    /// Tool speed, m/s.
    pub speed_m_s: f64,
    /// Tool acceleration, m/s^2.
    pub accel_m_s2: f64,
    /// The leading joint's speed on the `movej`, rad/s.
    pub joint_speed_rad_s: f64,
    /// The leading joint's acceleration on the `movej`, rad/s^2.
    pub joint_accel_rad_s2: f64,
}

impl Default for UrMotionLimits {
    fn default() -> Self {
        UrMotionLimits {
            speed_m_s: 0.05,
            accel_m_s2: 0.5,
            joint_speed_rad_s: 0.35,
            joint_accel_rad_s2: 0.7,
        }
    }
}

/// URScript lines that drive the gripper. `{width_m}` and `{width_mm}` are replaced by
/// the jaw gap; several lines may be separated by `\n`. Both empty: none configured (the
/// program carries comments and the card says so).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GripperHooks {
    /// Before the pre-grasp move, with the gripper's full opening.
    pub open: String,
    /// At the grasp, with the plan's width.
    pub close: String,
}

impl GripperHooks {
    /// No gripper command: the gripper does not move.
    pub fn none() -> GripperHooks {
        GripperHooks::default()
    }

    /// Robotiq's URCap call (`rq_move_and_wait_mm`); the URCap's definitions must be
    /// part of the program (see [`UrScriptSettings::preamble`]).
    pub fn robotiq() -> GripperHooks {
        GripperHooks {
            open: "rq_move_and_wait_mm({width_mm})".into(),
            close: "rq_move_and_wait_mm({width_mm})".into(),
        }
    }

    /// What the plan carries: the hooks, or [`GripperCommand::None`] when both are empty.
    pub fn command(&self) -> GripperCommand {
        if self.open.trim().is_empty() && self.close.trim().is_empty() {
            GripperCommand::None
        } else {
            GripperCommand::UrScript {
                open: self.open.clone(),
                close: self.close.clone(),
            }
        }
    }
}

/// The `[arm.urscript]` section: the gripper hooks, the program preamble, the `movel`
/// speed and acceleration and their caps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UrScriptSettings {
    /// URScript run before the pre-grasp to open the gripper (`{width_m}`, `{width_mm}`),
    /// e.g. `rq_move_and_wait_mm({width_mm})`; empty (and `gripper_close` empty) = none
    /// configured.
    pub gripper_open: String,
    /// URScript run at the grasp to close the gripper to the plan's width.
    pub gripper_close: String,
    /// Lines at the top of every generated program (e.g. the Robotiq URCap's function
    /// definitions, which a program sent over 30002 does not have otherwise).
    pub preamble: String,
    /// Tool speed of the `movel`s, m/s.
    pub speed_m_s: f64,
    /// Tool acceleration of the `movel`s, m/s^2.
    pub accel_m_s2: f64,
    /// The pre-grasp `movej`'s joint speed (rad/s, at most 1.05) and acceleration
    /// (rad/s^2, at most 1.4).
    pub joint_speed_rad_s: f64,
    pub joint_accel_rad_s2: f64,
    /// Speeds and accelerations above these are refused.
    pub speed_cap_m_s: f64,
    pub accel_cap_m_s2: f64,
}

impl Default for UrScriptSettings {
    fn default() -> Self {
        let l = UrMotionLimits::default();
        UrScriptSettings {
            gripper_open: String::new(),
            gripper_close: String::new(),
            preamble: String::new(),
            speed_m_s: l.speed_m_s,
            accel_m_s2: l.accel_m_s2,
            joint_speed_rad_s: l.joint_speed_rad_s,
            joint_accel_rad_s2: l.joint_accel_rad_s2,
            speed_cap_m_s: 0.25,
            accel_cap_m_s2: 1.2,
        }
    }
}

/// The `urscript` backend.
pub struct UrScriptArm {
    host: String,
    port: u16,
    planning: ArmPlanning,
    limits: UrMotionLimits,
    speed_cap_m_s: f64,
    accel_cap_m_s2: f64,
    halt_accel_m_s2: f64,
    hooks: GripperHooks,
    preamble: String,
    connect_timeout: Duration,
    hello_timeout: Duration,
    start_timeout: Duration,
    conn: LinkSlot<Incoming>,
    status: Arc<Mutex<UrStatus>>,
    log: CommandLog,
}

impl fmt::Debug for UrScriptArm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("UrScriptArm")
            .field("address", &self.address())
            .field("model", &self.planning.model.name)
            .field("workspace", &self.planning.workspace)
            .field("limits", &self.limits)
            .field("speed_cap_m_s", &self.speed_cap_m_s)
            .field("connected", &self.is_connected())
            .finish()
    }
}

impl UrScriptArm {
    /// A UR controller at `host:port` (port 0 = [`DEFAULT_PORT`]), not connected yet; 0.05
    /// m/s and 0.5 m/s^2, capped at 0.25 m/s and 1.2 m/s^2; no gripper command.
    pub fn new(host: &str, port: u16, model: ArmModel, workspace: WorkspaceBox) -> UrScriptArm {
        UrScriptArm::from_planning(
            host,
            port,
            ArmPlanning::new(model).with_workspace(workspace),
        )
    }

    /// [`UrScriptArm::new`] planning with `planning` (model, workspace, waypoints, IK).
    pub fn from_planning(host: &str, port: u16, planning: ArmPlanning) -> UrScriptArm {
        let s = UrScriptSettings::default();
        UrScriptArm {
            host: host.to_string(),
            port: if port == 0 { DEFAULT_PORT } else { port },
            planning,
            limits: UrMotionLimits::default(),
            speed_cap_m_s: s.speed_cap_m_s,
            accel_cap_m_s2: s.accel_cap_m_s2,
            halt_accel_m_s2: 2.0,
            hooks: GripperHooks::none(),
            preamble: String::new(),
            connect_timeout: Duration::from_secs(3),
            hello_timeout: Duration::from_millis(500),
            start_timeout: Duration::from_secs(5),
            conn: LinkSlot::default(),
            status: Arc::new(Mutex::new(UrStatus::default())),
            log: CommandLog::default(),
        }
    }

    /// The UR5e with its model's workspace box at `host:30002`.
    pub fn ur5e(host: &str) -> anyhow::Result<UrScriptArm> {
        let model = ArmModel::builtin("ur5e")?;
        let ws = model.workspace;
        Ok(UrScriptArm::new(host, DEFAULT_PORT, model, ws))
    }

    /// Caps: tool speed (m/s) and acceleration (m/s^2). Refused when the current limits
    /// exceed them or they are not positive.
    pub fn with_caps(mut self, speed_cap_m_s: f64, accel_cap_m_s2: f64) -> Result<Self, ArmError> {
        if !(speed_cap_m_s > 0.0 && accel_cap_m_s2 > 0.0) {
            return Err(ArmError::Refused(format!(
                "caps must be positive (speed {speed_cap_m_s}, acceleration {accel_cap_m_s2})"
            )));
        }
        self.speed_cap_m_s = speed_cap_m_s;
        self.accel_cap_m_s2 = accel_cap_m_s2;
        self.check_limits(&self.limits)?;
        Ok(self)
    }

    /// The `movel` speed and acceleration; refused above the caps.
    pub fn with_limits(mut self, limits: UrMotionLimits) -> Result<Self, ArmError> {
        self.check_limits(&limits)?;
        self.limits = limits;
        Ok(self)
    }

    /// Deceleration of the halt's `stopl`, m/s^2.
    pub fn with_halt_accel(mut self, accel_m_s2: f64) -> Self {
        if accel_m_s2.is_finite() && accel_m_s2 > 0.0 {
            self.halt_accel_m_s2 = accel_m_s2;
        }
        self
    }

    pub fn with_gripper_hooks(mut self, hooks: GripperHooks) -> Self {
        self.hooks = hooks;
        self
    }

    /// URScript lines at the top of every program.
    pub fn with_preamble(mut self, preamble: &str) -> Self {
        self.preamble = preamble.to_string();
        self
    }

    pub fn with_waypoints(mut self, offsets: WaypointOffsets) -> Self {
        self.planning.offsets = offsets;
        self
    }

    /// A UR arm at `host:port` from `[arm.urscript]`: hooks, preamble, speed and caps
    /// (refused above the caps).
    pub fn from_settings(
        host: &str,
        port: u16,
        planning: ArmPlanning,
        s: &UrScriptSettings,
    ) -> Result<Self, ArmError> {
        let mut arm = UrScriptArm::from_planning(host, port, planning)
            .with_gripper_hooks(GripperHooks {
                open: s.gripper_open.clone(),
                close: s.gripper_close.clone(),
            })
            .with_preamble(&s.preamble);
        arm.speed_cap_m_s = s.speed_cap_m_s;
        arm.accel_cap_m_s2 = s.accel_cap_m_s2;
        arm.limits = UrMotionLimits {
            speed_m_s: s.speed_m_s,
            accel_m_s2: s.accel_m_s2,
            joint_speed_rad_s: s.joint_speed_rad_s,
            joint_accel_rad_s2: s.joint_accel_rad_s2,
        };
        arm.check_limits(&arm.limits)
            .map_err(|e| ArmError::Refused(format!("[arm.urscript]: {e}")))?;
        Ok(arm)
    }

    /// How long `execute` waits for the controller to start the program (a marker or
    /// "program running") before it reports a failure.
    pub fn with_start_timeout(mut self, t: Duration) -> Self {
        self.start_timeout = t;
        self
    }

    /// How long `connect` waits for the first version / state packets.
    pub fn with_hello_timeout(mut self, t: Duration) -> Self {
        self.hello_timeout = t;
        self
    }

    pub fn address(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }

    pub fn model(&self) -> &ArmModel {
        &self.planning.model
    }

    pub fn workspace(&self) -> &WorkspaceBox {
        &self.planning.workspace
    }

    pub fn limits(&self) -> UrMotionLimits {
        self.limits
    }

    pub fn speed_cap_m_s(&self) -> f64 {
        self.speed_cap_m_s
    }

    fn speed_with(&self, l: &UrMotionLimits) -> MotionSpeed {
        MotionSpeed::UrTool {
            speed_m_s: l.speed_m_s,
            accel_m_s2: l.accel_m_s2,
            speed_cap_m_s: self.speed_cap_m_s,
            accel_cap_m_s2: self.accel_cap_m_s2,
            joint_speed_rad_s: l.joint_speed_rad_s,
            joint_accel_rad_s2: l.joint_accel_rad_s2,
        }
    }

    fn check_limits(&self, l: &UrMotionLimits) -> Result<(), ArmError> {
        self.speed_with(l)
            .check()
            .map_err(|e| ArmError::Refused(e.to_string()))
    }

    /// This arm's grasp program for `plan` (see [`script`]).
    pub fn script(&self, plan: &MotionPlan) -> Result<String, script::NotUrScript> {
        script(plan, &self.preamble)
    }

    pub fn is_connected(&self) -> bool {
        self.conn.current().is_some()
    }

    /// Opens the TCP connection (replacing an old one) and waits up to the hello timeout
    /// for the version message and a robot state; returns what was learned. Moves nothing.
    pub async fn connect(&self) -> Result<ControllerInfo, ArmError> {
        let addr = self.address();
        let stream = tokio::time::timeout(self.connect_timeout, TcpStream::connect(&addr))
            .await
            .map_err(|_| {
                ArmError::Link(LinkError::Connect(format!("connect to {addr}: timed out")))
            })?
            .map_err(|e| ArmError::Link(LinkError::Connect(format!("connect to {addr}: {e}"))))?;
        let _ = stream.set_nodelay(true);
        let (rd, wr) = stream.into_split();
        *self.status.lock().expect("ur status") = UrStatus::default();
        let status = self.status.clone();
        let (link, mut rx) = Link::spawn(wr, |_, tx| read_loop(rd, status, tx));
        let closed = link.closed().clone();
        self.conn.set(link);
        let deadline = tokio::time::Instant::now() + self.hello_timeout;
        loop {
            {
                let st = self.status.lock().expect("ur status");
                if st.version.is_some() && st.mode.is_some() {
                    break;
                }
            }
            tokio::select! {
                _ = tokio::time::sleep_until(deadline) => break,
                _ = closed.cancelled() => break,
                r = rx.recv() => if let Err(broadcast::error::RecvError::Closed) = r { break },
            }
        }
        Ok(self.identify())
    }

    /// Closes the connection.
    pub fn disconnect(&self) {
        self.conn.take();
    }

    /// What the controller reported so far (version, robot mode, packet counts).
    pub fn identify(&self) -> ControllerInfo {
        let st = self.status.lock().expect("ur status").clone();
        let mut notes = Vec::new();
        if st.packets.is_empty() {
            notes.push("no packets received".to_string());
        } else {
            let counts: Vec<String> = st
                .packets
                .iter()
                .map(|(k, n)| format!("type {k}: {n}"))
                .collect();
            notes.push(format!("packets {}", counts.join(", ")));
        }
        if st.parse_errors > 0 {
            notes.push(format!("{} packets did not parse", st.parse_errors));
        }
        if let ConnectionState::Lost(why) = self.conn.state() {
            notes.push(format!("disconnected: {why}"));
        }
        ControllerInfo {
            backend: "urscript".into(),
            address: self.address(),
            identity: st.version.as_ref().map(|v| v.to_string()),
            state: st.mode.as_ref().map(|m| m.to_string()),
            notes,
        }
    }

    /// `qwengrasp arm check`: connects when not connected and reports the controller.
    pub async fn check_connection(&self) -> Result<ControllerInfo, ArmError> {
        link::identify_or_connect(self.is_connected(), || self.identify(), self.connect()).await
    }

    /// Every command sent so far, oldest first.
    pub fn sent(&self) -> Vec<SentCommand> {
        self.log.all()
    }

    fn record(&self, label: &str, poses: Vec<(String, Isometry3<f64>)>, text: &str) {
        self.log.record(label, poses, text);
    }

    /// Sends the halt program (`stopl`) at once.
    pub async fn stop(&self) -> Result<(), ArmError> {
        let conn = self
            .conn
            .current()
            .ok_or_else(|| ArmError::Failed("stop: not connected".into()))?;
        let text = stop_script(self.halt_accel_m_s2);
        self.record("stop", Vec::new(), &text);
        conn.send_bytes(text.as_bytes())
            .await
            .map_err(ArmError::from)
    }
}

impl ArmBackend for UrScriptArm {
    fn connection_state(&self) -> Result<(), crate::arm::link::LinkError> {
        self.conn.state().into_result()
    }
    fn planning(&self) -> &ArmPlanning {
        &self.planning
    }

    fn delivery(&self) -> Delivery {
        Delivery {
            speed: self.speed_with(&self.limits),
            gripper: self.hooks.command(),
            poses: PoseUnits::UrAxisAngle,
            tool: ToolSetting::UrSetTcp {
                t_flange_tcp: self.planning.model.gripper.t_flange_tcp,
            },
            pre_grasp: PreGraspMove::Joints,
        }
    }

    fn name(&self) -> &str {
        "urscript"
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
