//! The `urscript` backend: a Universal Robots controller driven over the secondary
//! interface (TCP 30002, `shared/arm/protocols.md`).
//!
//! * Motion: one URScript program per grasp, `def qwengrasp_grasp(): ... end`, with
//!   `movel(p[x,y,z,rx,ry,rz], a=A, v=V)` for pre-grasp, grasp and lift (TCP poses in the
//!   arm's base frame, metres, rotation as an axis-angle vector in radians), the gripper
//!   hooks (configurable script lines) and `textmsg("qwengrasp: <step>")` markers.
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

use std::collections::BTreeMap;
use std::fmt;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use super::plan::{
    ArmPlanning, Delivery, GripperCommand, MotionPlan, MotionSpeed, PoseUnits, WaypointOffsets,
    gripper_lines,
};
use super::{ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, BoxFuture, WorkspaceBox};

/// The secondary interface's port.
pub const DEFAULT_PORT: u16 = 30002;

/// The reason text of a grasp refused because its base frame is a guess.
pub use super::plan::ASSUMED_FRAME_REFUSAL;

/// Prefix of the `textmsg` markers in the generated programs.
pub const MARKER_PREFIX: &str = "qwengrasp: ";

/// One command sent to a controller, for the UI's log.
#[derive(Debug, Clone, PartialEq)]
pub struct SentCommand {
    pub at: SystemTime,
    /// "grasp program", "stop", "publish /qwengrasp/grasp_pose", ...
    pub label: String,
    /// The poses the command carries (base frame), with their step names.
    pub poses: Vec<(String, Isometry3<f64>)>,
    /// The exact text sent (script or JSON).
    pub text: String,
}

/// What a connection check learned about a controller.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ControllerInfo {
    /// "urscript", "rosbridge".
    pub backend: String,
    /// `host:port` or the WebSocket URL.
    pub address: String,
    /// The controller's identity (software version, server name), when it said.
    pub identity: Option<String>,
    /// The controller's state (robot mode, e-stop, program running), when it said.
    pub state: Option<String>,
    /// Further remarks (packet counts, what was not reported).
    pub notes: Vec<String>,
}

impl fmt::Display for ControllerInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} at {}", self.backend, self.address)?;
        match &self.identity {
            Some(i) => write!(f, ": {i}")?,
            None => write!(f, ": identity not reported")?,
        }
        if let Some(s) = &self.state {
            write!(f, "; {s}")?;
        }
        for n in &self.notes {
            write!(f, "; {n}")?;
        }
        Ok(())
    }
}

/// Tool speed and acceleration of the `movel`s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrMotionLimits {
    /// Tool speed, m/s.
    pub speed_m_s: f64,
    /// Tool acceleration, m/s^2.
    pub accel_m_s2: f64,
}

impl Default for UrMotionLimits {
    fn default() -> Self {
        UrMotionLimits {
            speed_m_s: 0.05,
            accel_m_s2: 0.5,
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
            speed_cap_m_s: 0.25,
            accel_cap_m_s2: 1.2,
        }
    }
}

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

/// The grasp program of `plan`: `preamble`, the open hook, `movel` to pre-grasp and
/// grasp, the close hook, `movel` to lift, each step announced by
/// `textmsg("qwengrasp: <step>")`; newline-terminated. Speed, acceleration and gripper
/// lines are the plan's (the card's); `Err` when the plan was not made for this backend.
pub fn script(plan: &MotionPlan, preamble: &str) -> Result<String, String> {
    let MotionSpeed::UrTool {
        speed_m_s,
        accel_m_s2,
        ..
    } = plan.delivery.speed
    else {
        return Err(format!(
            "the plan's speed ({}) is not a URScript tool speed",
            plan.delivery.speed
        ));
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
        other => return Err(format!("gripper {other:?} is not a URScript gripper")),
    };
    let a = num(accel_m_s2);
    let v = num(speed_m_s);
    let mut lines = vec!["def qwengrasp_grasp():".to_string()];
    let mut push = |l: String| lines.push(format!("  {l}"));
    for l in preamble.lines().filter(|l| !l.trim().is_empty()) {
        push(l.trim_end().to_string());
    }
    let marker = |s: &str| format!("textmsg(\"{MARKER_PREFIX}{s}\")");
    push(marker("open"));
    for l in open {
        push(l);
    }
    push(marker("pre-grasp"));
    push(format!(
        "movel({}, a={a}, v={v})",
        pose_literal(&plan.pre_grasp)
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

// ---- the secondary interface's packets ------------------------------------------

/// Packet type 16.
pub const MSG_ROBOT_STATE: u8 = 16;
/// Packet type 20.
pub const MSG_ROBOT_MESSAGE: u8 = 20;
/// Robot message types (after the timestamp and source).
pub const ROBOT_MESSAGE_TEXT: u8 = 0;
pub const ROBOT_MESSAGE_VERSION: u8 = 3;
pub const ROBOT_MESSAGE_RUNTIME_EXCEPTION: u8 = 10;
/// Robot state sub-package 0.
pub const ROBOT_MODE_DATA: u8 = 0;
/// Largest packet accepted, bytes (real ones are a few kB).
pub const MAX_PACKET: usize = 1 << 20;

/// The controller's software version (robot message type 3).
#[derive(Debug, Clone, PartialEq)]
pub struct UrVersion {
    pub project: String,
    pub major: u8,
    pub minor: u8,
    pub bugfix: i32,
    pub build: i32,
    pub build_date: String,
}

impl fmt::Display for UrVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {}.{}.{}.{}",
            self.project, self.major, self.minor, self.bugfix, self.build
        )?;
        if !self.build_date.is_empty() {
            write!(f, " ({})", self.build_date)?;
        }
        Ok(())
    }
}

/// Robot mode data (robot state sub-package 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotModeData {
    pub timestamp: u64,
    pub real_robot_connected: bool,
    pub real_robot_enabled: bool,
    pub robot_power_on: bool,
    pub emergency_stopped: bool,
    pub protective_stopped: bool,
    pub program_running: bool,
    pub program_paused: bool,
    pub robot_mode: u8,
}

impl fmt::Display for RobotModeData {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "robot mode {}, power {}, {}{}{}program {}",
            self.robot_mode,
            if self.robot_power_on { "on" } else { "off" },
            if self.real_robot_connected {
                ""
            } else {
                "simulated robot, "
            },
            if self.emergency_stopped {
                "EMERGENCY STOP, "
            } else {
                ""
            },
            if self.protective_stopped {
                "PROTECTIVE STOP, "
            } else {
                ""
            },
            if self.program_running {
                if self.program_paused {
                    "paused"
                } else {
                    "running"
                }
            } else {
                "stopped"
            }
        )
    }
}

/// A robot message (packet type 20).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotMessage {
    pub timestamp: u64,
    pub source: i8,
    pub message_type: u8,
    pub version: Option<UrVersion>,
    /// The message's payload after its header, as text (lossy UTF-8).
    pub text: String,
}

/// One packet of the secondary interface.
#[derive(Debug, Clone, PartialEq)]
pub enum UrPacket {
    RobotState {
        /// (sub-package type, length) in order.
        sub_packages: Vec<(u8, usize)>,
        mode: Option<RobotModeData>,
    },
    RobotMessage(RobotMessage),
    Other {
        message_type: u8,
        len: usize,
    },
}

struct Cursor<'a> {
    b: &'a [u8],
    i: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        if self.b.len() - self.i < n {
            return Err(format!(
                "truncated: wanted {n} bytes at {}, have {}",
                self.i,
                self.b.len() - self.i
            ));
        }
        let s = &self.b[self.i..self.i + n];
        self.i += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn i32(&mut self) -> Result<i32, String> {
        Ok(i32::from_be_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_be_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_be_bytes(self.take(8)?.try_into().expect("8")))
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.i..];
        self.i = self.b.len();
        s
    }
}

/// Parses one whole packet (`buf` starts with the 4-byte length and the type byte).
pub fn parse_packet(buf: &[u8]) -> Result<UrPacket, String> {
    let mut c = Cursor { b: buf, i: 0 };
    let len = c.u32()? as usize;
    if len != buf.len() || len < 5 {
        return Err(format!(
            "packet length {len} does not match its {} bytes",
            buf.len()
        ));
    }
    let kind = c.u8()?;
    match kind {
        MSG_ROBOT_STATE => {
            let mut sub_packages = Vec::new();
            let mut mode = None;
            while c.i < buf.len() {
                let start = c.i;
                let sl = c.u32()? as usize;
                if sl < 5 || start + sl > buf.len() {
                    return Err(format!(
                        "sub-package length {sl} at byte {start} is invalid"
                    ));
                }
                let st = c.u8()?;
                let body = c.take(sl - 5)?;
                sub_packages.push((st, sl));
                if st == ROBOT_MODE_DATA {
                    let mut d = Cursor { b: body, i: 0 };
                    let timestamp = d.u64()?;
                    let mut flags = [false; 7];
                    for f in &mut flags {
                        *f = d.u8()? != 0;
                    }
                    mode = Some(RobotModeData {
                        timestamp,
                        real_robot_connected: flags[0],
                        real_robot_enabled: flags[1],
                        robot_power_on: flags[2],
                        emergency_stopped: flags[3],
                        protective_stopped: flags[4],
                        program_running: flags[5],
                        program_paused: flags[6],
                        robot_mode: d.u8()?,
                    });
                }
            }
            Ok(UrPacket::RobotState { sub_packages, mode })
        }
        MSG_ROBOT_MESSAGE => {
            let timestamp = c.u64()?;
            let source = c.u8()? as i8;
            let message_type = c.u8()?;
            let mut version = None;
            let text;
            if message_type == ROBOT_MESSAGE_VERSION {
                let n = c.u8()? as usize;
                let project = String::from_utf8_lossy(c.take(n)?).into_owned();
                let major = c.u8()?;
                let minor = c.u8()?;
                let bugfix = c.i32()?;
                let build = c.i32()?;
                let build_date = String::from_utf8_lossy(c.rest()).trim().to_string();
                version = Some(UrVersion {
                    project,
                    major,
                    minor,
                    bugfix,
                    build,
                    build_date,
                });
                text = String::new();
            } else {
                text = String::from_utf8_lossy(c.rest()).into_owned();
            }
            Ok(UrPacket::RobotMessage(RobotMessage {
                timestamp,
                source,
                message_type,
                version,
                text,
            }))
        }
        _ => Ok(UrPacket::Other {
            message_type: kind,
            len,
        }),
    }
}

/// What the reader task has seen so far.
#[derive(Debug, Clone, Default)]
struct UrStatus {
    version: Option<UrVersion>,
    mode: Option<RobotModeData>,
    packets: BTreeMap<u8, u64>,
    parse_errors: u64,
}

#[derive(Debug, Clone)]
enum Incoming {
    Packet(UrPacket),
}

struct Conn {
    writer: tokio::sync::Mutex<OwnedWriteHalf>,
    incoming: broadcast::Sender<Incoming>,
    /// Cancelled when the connection is lost; the reason is in `lost`.
    closed: CancellationToken,
    lost: Arc<Mutex<Option<String>>>,
    reader: JoinHandle<()>,
}

impl Drop for Conn {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

impl Conn {
    fn lost_reason(&self) -> String {
        self.lost
            .lock()
            .expect("lost")
            .clone()
            .unwrap_or_else(|| "connection closed".into())
    }

    async fn send(&self, text: &str) -> Result<(), String> {
        if self.closed.is_cancelled() {
            return Err(self.lost_reason());
        }
        let mut w = self.writer.lock().await;
        w.write_all(text.as_bytes())
            .await
            .map_err(|e| format!("send failed: {e}"))?;
        w.flush().await.map_err(|e| format!("send failed: {e}"))
    }
}

async fn read_loop(
    mut rd: tokio::net::tcp::OwnedReadHalf,
    status: Arc<Mutex<UrStatus>>,
    tx: broadcast::Sender<Incoming>,
    closed: CancellationToken,
    lost: Arc<Mutex<Option<String>>>,
) {
    let reason = loop {
        let mut head = [0u8; 4];
        if let Err(e) = rd.read_exact(&mut head).await {
            break if e.kind() == std::io::ErrorKind::UnexpectedEof {
                "the controller closed the connection".to_string()
            } else {
                format!("connection lost: {e}")
            };
        }
        let len = u32::from_be_bytes(head) as usize;
        if !(5..=MAX_PACKET).contains(&len) {
            break format!("bad packet length {len}: not the secondary interface?");
        }
        let mut buf = vec![0u8; len];
        buf[..4].copy_from_slice(&head);
        if let Err(e) = rd.read_exact(&mut buf[4..]).await {
            break format!("connection lost mid-packet: {e}");
        }
        let parsed = parse_packet(&buf);
        {
            let mut st = status.lock().expect("ur status");
            *st.packets.entry(buf[4]).or_default() += 1;
            match &parsed {
                Ok(UrPacket::RobotState { mode: Some(m), .. }) => st.mode = Some(*m),
                Ok(UrPacket::RobotMessage(RobotMessage {
                    version: Some(v), ..
                })) => st.version = Some(v.clone()),
                Ok(_) => {}
                Err(_) => st.parse_errors += 1,
            }
        }
        if let Ok(p) = parsed {
            let _ = tx.send(Incoming::Packet(p));
        }
    };
    *lost.lock().expect("lost") = Some(reason);
    closed.cancel();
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
    conn: Mutex<Option<Arc<Conn>>>,
    status: Arc<Mutex<UrStatus>>,
    log: Mutex<Vec<SentCommand>>,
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
            conn: Mutex::new(None),
            status: Arc::new(Mutex::new(UrStatus::default())),
            log: Mutex::new(Vec::new()),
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
        }
    }

    fn check_limits(&self, l: &UrMotionLimits) -> Result<(), ArmError> {
        self.speed_with(l).check().map_err(ArmError::Refused)
    }

    /// This arm's grasp program for `plan` (see [`script`]).
    pub fn script(&self, plan: &MotionPlan) -> Result<String, String> {
        script(plan, &self.preamble)
    }

    pub fn is_connected(&self) -> bool {
        self.conn
            .lock()
            .expect("conn")
            .as_ref()
            .is_some_and(|c| !c.closed.is_cancelled())
    }

    fn current(&self) -> Option<Arc<Conn>> {
        self.conn
            .lock()
            .expect("conn")
            .as_ref()
            .filter(|c| !c.closed.is_cancelled())
            .cloned()
    }

    /// Opens the TCP connection (replacing an old one) and waits up to the hello timeout
    /// for the version message and a robot state; returns what was learned. Moves nothing.
    pub async fn connect(&self) -> Result<ControllerInfo, ArmError> {
        let addr = self.address();
        let stream = tokio::time::timeout(self.connect_timeout, TcpStream::connect(&addr))
            .await
            .map_err(|_| ArmError::Failed(format!("connect to {addr}: timed out")))?
            .map_err(|e| ArmError::Failed(format!("connect to {addr}: {e}")))?;
        let _ = stream.set_nodelay(true);
        let (rd, wr) = stream.into_split();
        *self.status.lock().expect("ur status") = UrStatus::default();
        let (tx, mut rx) = broadcast::channel(256);
        let closed = CancellationToken::new();
        let lost = Arc::new(Mutex::new(None));
        let reader = tokio::spawn(read_loop(
            rd,
            self.status.clone(),
            tx.clone(),
            closed.clone(),
            lost.clone(),
        ));
        let conn = Arc::new(Conn {
            writer: tokio::sync::Mutex::new(wr),
            incoming: tx,
            closed: closed.clone(),
            lost,
            reader,
        });
        *self.conn.lock().expect("conn") = Some(conn);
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
        *self.conn.lock().expect("conn") = None;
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
        if let Some(c) = self.conn.lock().expect("conn").as_ref()
            && c.closed.is_cancelled()
        {
            notes.push(format!("disconnected: {}", c.lost_reason()));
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
        if self.is_connected() {
            Ok(self.identify())
        } else {
            self.connect().await
        }
    }

    /// Every command sent so far, oldest first.
    pub fn sent(&self) -> Vec<SentCommand> {
        self.log.lock().expect("log").clone()
    }

    fn record(&self, label: &str, poses: Vec<(String, Isometry3<f64>)>, text: &str) {
        self.log.lock().expect("log").push(SentCommand {
            at: SystemTime::now(),
            label: label.into(),
            poses,
            text: text.into(),
        });
    }

    /// Sends the halt program (`stopl`) at once.
    pub async fn stop(&self) -> Result<(), ArmError> {
        let conn = self
            .current()
            .ok_or_else(|| ArmError::Failed("stop: not connected".into()))?;
        let text = stop_script(self.halt_accel_m_s2);
        self.record("stop", Vec::new(), &text);
        conn.send(&text).await.map_err(ArmError::Failed)
    }

    async fn run(
        &self,
        plan: MotionPlan,
        events: UnboundedSender<ArmEvent>,
        halt: CancellationToken,
    ) -> Result<(), ArmError> {
        let fail = |e: ArmError| {
            let _ = events.send(ArmEvent::Failed(e.to_string()));
            Err(e)
        };
        let Some(conn) = self.current() else {
            return fail(ArmError::Refused(format!(
                "not connected to {}",
                self.address()
            )));
        };
        if let Err(e) = ArmBackend::validate(self, &plan) {
            return fail(e);
        }
        if halt.is_cancelled() {
            let _ = events.send(ArmEvent::Halted);
            return Err(ArmError::Halted);
        }
        let text = match self.script(&plan) {
            Ok(t) => t,
            Err(e) => return fail(ArmError::Refused(e)),
        };
        let speed = plan.delivery.speed;
        let mut rx = conn.incoming.subscribe();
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
        if let Err(e) = conn.send(&text).await {
            return fail(ArmError::Failed(e));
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
                    let sent = conn.send(&stop).await;
                    let _ = events.send(ArmEvent::Halted);
                    if let Err(e) = sent {
                        let _ = events.send(ArmEvent::Failed(format!("stop not sent: {e}")));
                    }
                    return Err(ArmError::Halted);
                }
                _ = conn.closed.cancelled() => {
                    return fail(ArmError::Failed(conn.lost_reason()));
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
                            return fail(ArmError::Failed(conn.lost_reason()));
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

impl ArmBackend for UrScriptArm {
    fn connection_state(&self) -> Result<(), String> {
        match self.conn.lock().expect("conn").as_ref() {
            None => Err("not connected".into()),
            Some(c) if c.closed.is_cancelled() => Err(c.lost_reason()),
            Some(_) => Ok(()),
        }
    }
    fn planning(&self) -> &ArmPlanning {
        &self.planning
    }

    fn delivery(&self) -> Delivery {
        Delivery {
            speed: self.speed_with(&self.limits),
            gripper: self.hooks.command(),
            poses: PoseUnits::UrAxisAngle,
        }
    }

    fn name(&self) -> &str {
        "urscript"
    }

    fn mode(&self) -> ArmMode {
        ArmMode::Real
    }

    fn connect_and_identify<'a>(&'a self) -> BoxFuture<'a, Result<String, ArmError>> {
        Box::pin(async move {
            let info = if self.is_connected() {
                self.identify()
            } else {
                UrScriptArm::connect(self).await?
            };
            Ok(info.to_string())
        })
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
