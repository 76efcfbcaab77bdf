//! The `rosbridge` backend: grasp poses for a ROS 2 bridge node through rosbridge_suite's
//! WebSocket JSON protocol (`ws://host:9090`, `op` messages; `shared/arm/protocols.md`).
//!
//! * Topic mode (default): `advertise` the pre-grasp and grasp topics (and the lift and
//!   gripper topics when configured) with their message types, then `publish` a
//!   `PoseStamped` for each waypoint (position metres, orientation quaternion x, y, z, w)
//!   and the gripper command. Done once published: what the bridge node does next is not
//!   observable here.
//! * Action mode (an action name configured): `send_action_goal` with
//!   `{pre_grasp, grasp, lift: PoseStamped, width_m}` and wait for the matching
//!   `action_result`: success when `result` is true and `status` (if given) is 4
//!   (SUCCEEDED); anything else is a failure with the values shown.
//! * Halt: action mode sends `cancel_action_goal` for the goal; topic mode publishes the
//!   stop message (default `std_msgs/msg/Bool` `{data: true}` on `/qwengrasp/stop`).
//! * Frames: the plan's poses are in the arm model's base frame. UR models use UR's `base`
//!   frame, which is ROS `base_link` turned pi about z, so for them the poses are turned
//!   into `base_link` before publishing ([`RosbridgeConfig::t_frame_base`]).
//! * The WebSocket client is a minimal RFC 6455 implementation ([`ws`]): text frames,
//!   masking, ping/pong, close; no TLS, no extensions.

use std::f64::consts::PI;
use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use tokio::net::TcpStream;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::sync::broadcast;
use tokio::sync::mpsc::UnboundedSender;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use super::plan::{ArmPlanning, Delivery, GripperCommand, MotionPlan, MotionSpeed, PoseUnits};
pub use super::urscript::{ASSUMED_FRAME_REFUSAL, ControllerInfo, SentCommand};
use super::{ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, BoxFuture, WorkspaceBox};
use serde::{Deserialize, Serialize};

/// rosbridge_server's default port.
pub const DEFAULT_PORT: u16 = 9090;

/// A topic and its message type.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicSpec {
    pub topic: String,
    pub msg_type: String,
}

impl TopicSpec {
    pub fn new(topic: &str, msg_type: &str) -> TopicSpec {
        TopicSpec {
            topic: topic.into(),
            msg_type: msg_type.into(),
        }
    }
}

/// An action server for the whole grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionSpec {
    /// e.g. `/qwengrasp/execute_grasp`.
    pub name: String,
    /// e.g. `qwengrasp_msgs/action/ExecuteGrasp`.
    pub action_type: String,
    /// How long to wait for the `action_result`.
    pub result_timeout: Duration,
}

/// The rosbridge backend's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct RosbridgeConfig {
    pub host: String,
    pub port: u16,
    /// The WebSocket path, "/" for rosbridge_server.
    pub path: String,
    /// `header.frame_id` of the poses.
    pub frame_id: String,
    /// Maps the arm model's base frame into `frame_id`'s frame.
    pub t_frame_base: Isometry3<f64>,
    /// The pose message type (`geometry_msgs/msg/PoseStamped`; ROS 1:
    /// `geometry_msgs/PoseStamped`).
    pub pose_type: String,
    pub pregrasp_topic: String,
    pub grasp_topic: String,
    /// The lift pose is published here (after the gripper command).
    pub lift_topic: String,
    /// Publish `{data: width_m}` here after the grasp pose (e.g. `std_msgs/msg/Float64`).
    pub gripper: Option<TopicSpec>,
    /// Action mode instead of topics.
    pub action: Option<ActionSpec>,
    /// Topic-mode halt: this message on this topic.
    pub stop: TopicSpec,
    pub stop_msg: Value,
    pub connect_timeout: Duration,
}

impl RosbridgeConfig {
    /// `ws://host:9090/` with the defaults of [`RosbridgeSettings`] (`base_link`, ROS 2
    /// `PoseStamped`, the default topics, the stop topic); `t_frame_base` turns UR's
    /// `base` into `base_link` for UR models (names starting with "ur"), identity
    /// otherwise.
    pub fn new(host: &str, model: &ArmModel) -> RosbridgeConfig {
        let s = RosbridgeSettings::default();
        let t_frame_base = if model.name.to_ascii_lowercase().starts_with("ur") {
            Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI),
            )
        } else {
            Isometry3::identity()
        };
        RosbridgeConfig {
            host: host.into(),
            port: DEFAULT_PORT,
            path: s.path,
            frame_id: s.frame_id,
            t_frame_base,
            pose_type: s.pose_type,
            pregrasp_topic: s.pregrasp_topic,
            grasp_topic: s.grasp_topic,
            lift_topic: s.lift_topic,
            gripper: None,
            action: None,
            stop: TopicSpec::new(&s.stop_topic, &s.stop_type),
            stop_msg: json!({"data": true}),
            connect_timeout: Duration::from_secs(3),
        }
    }

    pub fn url(&self) -> String {
        format!("ws://{}:{}{}", self.host, self.port, self.path)
    }

    /// The defaults of [`RosbridgeConfig::new`] with `[arm.rosbridge]` applied.
    pub fn from_settings(
        host: &str,
        port: u16,
        model: &ArmModel,
        s: &RosbridgeSettings,
    ) -> Result<RosbridgeConfig, String> {
        let mut c = RosbridgeConfig::new(host, model);
        c.port = port;
        let named = |k: &str, v: &str| {
            if v.trim().is_empty() {
                Err(format!("arm.rosbridge.{k} must not be empty"))
            } else {
                Ok(v.trim().to_string())
            }
        };
        c.path = named("path", &s.path)?;
        c.frame_id = named("frame_id", &s.frame_id)?;
        if let Some(m) = &s.t_frame_base {
            c.t_frame_base = crate::scene::rigid_from_rows(m)
                .map_err(|e| format!("arm.rosbridge.t_frame_base: {e}"))?;
        }
        c.pose_type = named("pose_type", &s.pose_type)?;
        c.pregrasp_topic = named("pregrasp_topic", &s.pregrasp_topic)?;
        c.grasp_topic = named("grasp_topic", &s.grasp_topic)?;
        c.lift_topic = named("lift_topic", &s.lift_topic)?;
        c.gripper = (!s.gripper_topic.trim().is_empty())
            .then(|| TopicSpec::new(s.gripper_topic.trim(), s.gripper_type.trim()));
        if !s.action.trim().is_empty() {
            if !(s.action_timeout_s.is_finite() && s.action_timeout_s > 0.0) {
                return Err(format!(
                    "arm.rosbridge.action_timeout_s must be positive, got {}",
                    s.action_timeout_s
                ));
            }
            c.action = Some(ActionSpec {
                name: s.action.trim().to_string(),
                action_type: named("action_type", &s.action_type)?,
                result_timeout: Duration::from_secs_f64(s.action_timeout_s),
            });
        }
        c.stop = TopicSpec::new(
            &named("stop_topic", &s.stop_topic)?,
            &named("stop_type", &s.stop_type)?,
        );
        Ok(c)
    }
}

/// The `[arm.rosbridge]` section: where and how the poses are published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosbridgeSettings {
    /// The WebSocket path ("/" for rosbridge_server).
    pub path: String,
    /// `header.frame_id` of the poses.
    pub frame_id: String,
    /// Row-major 4x4 rigid transform from the arm model's base frame into `frame_id`;
    /// absent = UR models: UR `base` to ROS `base_link` (pi about z), others identity.
    pub t_frame_base: Option<[[f64; 4]; 4]>,
    /// `geometry_msgs/msg/PoseStamped` (ROS 1: `geometry_msgs/PoseStamped`).
    pub pose_type: String,
    pub pregrasp_topic: String,
    pub grasp_topic: String,
    pub lift_topic: String,
    /// `{data: width_m}` is published here after the grasp pose; empty = no gripper
    /// command (the card says "none configured").
    pub gripper_topic: String,
    pub gripper_type: String,
    /// Action mode: one goal `{pre_grasp, grasp, lift, width_m}` to this action instead
    /// of the topics; empty = topic mode.
    pub action: String,
    pub action_type: String,
    /// How long to wait for the action's result, seconds.
    pub action_timeout_s: f64,
    /// Topic-mode halt: `{data: true}` on this topic.
    pub stop_topic: String,
    pub stop_type: String,
}

impl Default for RosbridgeSettings {
    fn default() -> Self {
        RosbridgeSettings {
            path: "/".into(),
            frame_id: "base_link".into(),
            t_frame_base: None,
            pose_type: "geometry_msgs/msg/PoseStamped".into(),
            pregrasp_topic: "/qwengrasp/pregrasp_pose".into(),
            grasp_topic: "/qwengrasp/grasp_pose".into(),
            lift_topic: "/qwengrasp/lift_pose".into(),
            gripper_topic: String::new(),
            gripper_type: "std_msgs/msg/Float64".into(),
            action: String::new(),
            action_type: "qwengrasp_msgs/action/ExecuteGrasp".into(),
            action_timeout_s: 60.0,
            stop_topic: "/qwengrasp/stop".into(),
            stop_type: "std_msgs/msg/Bool".into(),
        }
    }
}

/// A `PoseStamped` message (position metres, quaternion x, y, z, w) for `t` in `frame_id`.
pub fn pose_stamped(t: &Isometry3<f64>, frame_id: &str) -> Value {
    let p = t.translation.vector;
    let q = t.rotation.quaternion();
    let now = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap_or_default();
    json!({
        "header": {
            "stamp": {"sec": now.as_secs() as i64, "nanosec": now.subsec_nanos()},
            "frame_id": frame_id,
        },
        "pose": {
            "position": {"x": p.x, "y": p.y, "z": p.z},
            "orientation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
        }
    })
}

// ---- a minimal RFC 6455 client ----------------------------------------------------

pub mod ws {
    //! Minimal WebSocket framing (RFC 6455): the client handshake, frames with masking,
    //! SHA-1 for `Sec-WebSocket-Accept`.

    use std::collections::hash_map::RandomState;
    use std::hash::{BuildHasher, Hasher};
    use std::sync::atomic::{AtomicU64, Ordering};

    use base64::Engine;
    use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

    pub const OP_CONT: u8 = 0x0;
    pub const OP_TEXT: u8 = 0x1;
    pub const OP_BINARY: u8 = 0x2;
    pub const OP_CLOSE: u8 = 0x8;
    pub const OP_PING: u8 = 0x9;
    pub const OP_PONG: u8 = 0xA;
    /// Largest message accepted, bytes.
    pub const MAX_MESSAGE: usize = 16 << 20;
    const GUID: &str = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";

    /// SHA-1 (FIPS 180-4), for the handshake only.
    pub fn sha1(data: &[u8]) -> [u8; 20] {
        let mut h: [u32; 5] = [0x67452301, 0xEFCDAB89, 0x98BADCFE, 0x10325476, 0xC3D2E1F0];
        let mut msg = data.to_vec();
        let bits = (data.len() as u64).wrapping_mul(8);
        msg.push(0x80);
        while msg.len() % 64 != 56 {
            msg.push(0);
        }
        msg.extend_from_slice(&bits.to_be_bytes());
        for chunk in msg.chunks(64) {
            let mut w = [0u32; 80];
            for (i, c) in chunk.chunks(4).enumerate() {
                w[i] = u32::from_be_bytes([c[0], c[1], c[2], c[3]]);
            }
            for i in 16..80 {
                w[i] = (w[i - 3] ^ w[i - 8] ^ w[i - 14] ^ w[i - 16]).rotate_left(1);
            }
            let [mut a, mut b, mut c, mut d, mut e] = h;
            for (i, wi) in w.iter().enumerate() {
                let (f, k) = match i {
                    0..=19 => ((b & c) | (!b & d), 0x5A827999),
                    20..=39 => (b ^ c ^ d, 0x6ED9EBA1),
                    40..=59 => ((b & c) | (b & d) | (c & d), 0x8F1BBCDC),
                    _ => (b ^ c ^ d, 0xCA62C1D6),
                };
                let t = a
                    .rotate_left(5)
                    .wrapping_add(f)
                    .wrapping_add(e)
                    .wrapping_add(k)
                    .wrapping_add(*wi);
                e = d;
                d = c;
                c = b.rotate_left(30);
                b = a;
                a = t;
            }
            for (x, y) in h.iter_mut().zip([a, b, c, d, e]) {
                *x = x.wrapping_add(y);
            }
        }
        let mut out = [0u8; 20];
        for (i, v) in h.iter().enumerate() {
            out[i * 4..i * 4 + 4].copy_from_slice(&v.to_be_bytes());
        }
        out
    }

    /// `Sec-WebSocket-Accept` for a `Sec-WebSocket-Key`.
    pub fn accept_key(key: &str) -> String {
        let mut s = key.trim().as_bytes().to_vec();
        s.extend_from_slice(GUID.as_bytes());
        base64::engine::general_purpose::STANDARD.encode(sha1(&s))
    }

    /// Unpredictable bytes for keys and masks (std's randomly seeded SipHash).
    pub fn random_u64() -> u64 {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let mut h = RandomState::new().build_hasher();
        h.write_u64(COUNTER.fetch_add(1, Ordering::Relaxed));
        h.finish()
    }

    /// One frame: FIN, opcode, payload (`mask` for client frames).
    pub fn encode_frame(opcode: u8, payload: &[u8], mask: Option<[u8; 4]>) -> Vec<u8> {
        let mut out = Vec::with_capacity(payload.len() + 14);
        out.push(0x80 | (opcode & 0x0F));
        let m = if mask.is_some() { 0x80 } else { 0 };
        match payload.len() {
            n if n < 126 => out.push(m | n as u8),
            n if n <= u16::MAX as usize => {
                out.push(m | 126);
                out.extend_from_slice(&(n as u16).to_be_bytes());
            }
            n => {
                out.push(m | 127);
                out.extend_from_slice(&(n as u64).to_be_bytes());
            }
        }
        match mask {
            Some(k) => {
                out.extend_from_slice(&k);
                out.extend(payload.iter().enumerate().map(|(i, b)| b ^ k[i % 4]));
            }
            None => out.extend_from_slice(payload),
        }
        out
    }

    /// A client frame with a fresh mask.
    pub fn client_frame(opcode: u8, payload: &[u8]) -> Vec<u8> {
        encode_frame(opcode, payload, Some((random_u64() as u32).to_be_bytes()))
    }

    /// A received frame (payload unmasked).
    #[derive(Debug, Clone, PartialEq)]
    pub struct Frame {
        pub fin: bool,
        pub opcode: u8,
        pub masked: bool,
        pub payload: Vec<u8>,
    }

    /// Reads one frame.
    pub async fn read_frame<R: AsyncRead + Unpin>(r: &mut R) -> std::io::Result<Frame> {
        let mut h = [0u8; 2];
        r.read_exact(&mut h).await?;
        let fin = h[0] & 0x80 != 0;
        let opcode = h[0] & 0x0F;
        let masked = h[1] & 0x80 != 0;
        let len = match h[1] & 0x7F {
            126 => {
                let mut b = [0u8; 2];
                r.read_exact(&mut b).await?;
                u16::from_be_bytes(b) as usize
            }
            127 => {
                let mut b = [0u8; 8];
                r.read_exact(&mut b).await?;
                u64::from_be_bytes(b) as usize
            }
            n => n as usize,
        };
        if len > MAX_MESSAGE {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("frame of {len} bytes"),
            ));
        }
        let mut key = [0u8; 4];
        if masked {
            r.read_exact(&mut key).await?;
        }
        let mut payload = vec![0u8; len];
        r.read_exact(&mut payload).await?;
        if masked {
            for (i, b) in payload.iter_mut().enumerate() {
                *b ^= key[i % 4];
            }
        }
        Ok(Frame {
            fin,
            opcode,
            masked,
            payload,
        })
    }

    /// Reads an HTTP head up to the blank line (byte by byte: nothing past it is taken).
    pub async fn read_http_head<R: AsyncRead + Unpin>(r: &mut R) -> std::io::Result<String> {
        let mut buf = Vec::new();
        let mut b = [0u8; 1];
        while !buf.ends_with(b"\r\n\r\n") {
            if buf.len() > 16 * 1024 {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    "HTTP head too long",
                ));
            }
            r.read_exact(&mut b).await?;
            buf.push(b[0]);
        }
        Ok(String::from_utf8_lossy(&buf).into_owned())
    }

    /// The value of header `name` (case-insensitive) in an HTTP head.
    pub fn header<'a>(head: &'a str, name: &str) -> Option<&'a str> {
        head.lines().skip(1).find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim().eq_ignore_ascii_case(name).then(|| v.trim())
        })
    }

    /// The client side of the opening handshake; checks the 101 and the accept key.
    pub async fn client_handshake<S: AsyncRead + AsyncWrite + Unpin>(
        s: &mut S,
        host: &str,
        port: u16,
        path: &str,
    ) -> Result<String, String> {
        let mut k = [0u8; 16];
        k[..8].copy_from_slice(&random_u64().to_le_bytes());
        k[8..].copy_from_slice(&random_u64().to_le_bytes());
        let key = base64::engine::general_purpose::STANDARD.encode(k);
        let req = format!(
            "GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n\
             Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        );
        s.write_all(req.as_bytes())
            .await
            .map_err(|e| format!("handshake: {e}"))?;
        let head = read_http_head(s)
            .await
            .map_err(|e| format!("handshake: {e}"))?;
        let status = head.lines().next().unwrap_or("");
        if status.split_whitespace().nth(1) != Some("101") {
            return Err(format!("handshake refused: {status:?}"));
        }
        let want = accept_key(&key);
        match header(&head, "sec-websocket-accept") {
            Some(a) if a == want => Ok(head),
            other => Err(format!(
                "handshake: Sec-WebSocket-Accept {other:?}, expected {want:?}"
            )),
        }
    }
}

// ---- the connection ---------------------------------------------------------------

struct Conn {
    writer: Arc<tokio::sync::Mutex<OwnedWriteHalf>>,
    incoming: broadcast::Sender<Value>,
    closed: CancellationToken,
    lost: Arc<Mutex<Option<String>>>,
    reader: JoinHandle<()>,
}

impl Drop for Conn {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

async fn send_frame(w: &tokio::sync::Mutex<OwnedWriteHalf>, frame: &[u8]) -> Result<(), String> {
    use tokio::io::AsyncWriteExt;
    let mut w = w.lock().await;
    w.write_all(frame)
        .await
        .map_err(|e| format!("send failed: {e}"))?;
    w.flush().await.map_err(|e| format!("send failed: {e}"))
}

impl Conn {
    fn lost_reason(&self) -> String {
        self.lost
            .lock()
            .expect("lost")
            .clone()
            .unwrap_or_else(|| "connection closed".into())
    }

    async fn send(&self, v: &Value) -> Result<(), String> {
        if self.closed.is_cancelled() {
            return Err(self.lost_reason());
        }
        send_frame(
            &self.writer,
            &ws::client_frame(ws::OP_TEXT, v.to_string().as_bytes()),
        )
        .await
    }
}

async fn read_loop(
    mut rd: tokio::net::tcp::OwnedReadHalf,
    writer: Arc<tokio::sync::Mutex<OwnedWriteHalf>>,
    tx: broadcast::Sender<Value>,
    closed: CancellationToken,
    lost: Arc<Mutex<Option<String>>>,
    received: Arc<AtomicU64>,
) {
    let mut partial: Vec<u8> = Vec::new();
    let mut partial_op = 0u8;
    let reason = loop {
        let f = match ws::read_frame(&mut rd).await {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                break "rosbridge closed the connection".to_string();
            }
            Err(e) => break format!("connection lost: {e}"),
        };
        match f.opcode {
            ws::OP_PING => {
                let _ = send_frame(&writer, &ws::client_frame(ws::OP_PONG, &f.payload)).await;
            }
            ws::OP_PONG => {}
            ws::OP_CLOSE => {
                let _ = send_frame(&writer, &ws::client_frame(ws::OP_CLOSE, &f.payload)).await;
                let code = (f.payload.len() >= 2)
                    .then(|| u16::from_be_bytes([f.payload[0], f.payload[1]]));
                let why = String::from_utf8_lossy(f.payload.get(2..).unwrap_or(&[])).into_owned();
                break format!("rosbridge closed the WebSocket (code {code:?} {why})");
            }
            ws::OP_TEXT | ws::OP_BINARY | ws::OP_CONT => {
                if f.opcode != ws::OP_CONT {
                    partial.clear();
                    partial_op = f.opcode;
                }
                partial.extend_from_slice(&f.payload);
                if partial.len() > ws::MAX_MESSAGE {
                    break "message too long".to_string();
                }
                if f.fin {
                    let data = std::mem::take(&mut partial);
                    if partial_op == ws::OP_TEXT
                        && let Ok(v) = serde_json::from_slice::<Value>(&data)
                    {
                        received.fetch_add(1, Ordering::Relaxed);
                        let _ = tx.send(v);
                    }
                }
            }
            op => break format!("unknown WebSocket opcode {op}"),
        }
    };
    *lost.lock().expect("lost") = Some(reason);
    closed.cancel();
}

/// The `rosbridge` backend.
pub struct RosbridgeArm {
    config: RosbridgeConfig,
    planning: ArmPlanning,
    conn: Mutex<Option<Arc<Conn>>>,
    handshake: Mutex<Option<String>>,
    received: Arc<AtomicU64>,
    next_id: AtomicU64,
    log: Mutex<Vec<SentCommand>>,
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
            conn: Mutex::new(None),
            handshake: Mutex::new(None),
            received: Arc::new(AtomicU64::new(0)),
            next_id: AtomicU64::new(1),
            log: Mutex::new(Vec::new()),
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
        self.current().is_some()
    }

    fn current(&self) -> Option<Arc<Conn>> {
        self.conn
            .lock()
            .expect("conn")
            .as_ref()
            .filter(|c| !c.closed.is_cancelled())
            .cloned()
    }

    /// Opens the WebSocket (replacing an old one). Moves nothing.
    pub async fn connect(&self) -> Result<ControllerInfo, ArmError> {
        let c = &self.config;
        let url = c.url();
        let fut = async {
            let mut s = TcpStream::connect((c.host.as_str(), c.port))
                .await
                .map_err(|e| format!("{e}"))?;
            let _ = s.set_nodelay(true);
            let head = ws::client_handshake(&mut s, &c.host, c.port, &c.path).await?;
            Ok::<_, String>((s, head))
        };
        let (stream, head) = tokio::time::timeout(c.connect_timeout, fut)
            .await
            .map_err(|_| ArmError::Failed(format!("connect to {url}: timed out")))?
            .map_err(|e| ArmError::Failed(format!("connect to {url}: {e}")))?;
        let (rd, wr) = stream.into_split();
        let writer = Arc::new(tokio::sync::Mutex::new(wr));
        let (tx, _) = broadcast::channel(256);
        let closed = CancellationToken::new();
        let lost = Arc::new(Mutex::new(None));
        self.received.store(0, Ordering::Relaxed);
        let reader = tokio::spawn(read_loop(
            rd,
            writer.clone(),
            tx.clone(),
            closed.clone(),
            lost.clone(),
            self.received.clone(),
        ));
        *self.handshake.lock().expect("handshake") = Some(head);
        *self.conn.lock().expect("conn") = Some(Arc::new(Conn {
            writer,
            incoming: tx,
            closed,
            lost,
            reader,
        }));
        Ok(self.identify())
    }

    /// Closes the connection (a close frame, then the socket).
    pub async fn disconnect(&self) {
        let c = self.conn.lock().expect("conn").take();
        if let Some(c) = c {
            let _ = send_frame(
                &c.writer,
                &ws::client_frame(ws::OP_CLOSE, &1000u16.to_be_bytes()),
            )
            .await;
        }
    }

    /// What was learned: the handshake's `Server` header, the mode and topics.
    pub fn identify(&self) -> ControllerInfo {
        let head = self.handshake.lock().expect("handshake").clone();
        let identity = head
            .as_deref()
            .and_then(|h| ws::header(h, "server"))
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
        let state = match self.conn.lock().expect("conn").as_ref() {
            None => Some("not connected".to_string()),
            Some(c) if c.closed.is_cancelled() => {
                Some(format!("disconnected: {}", c.lost_reason()))
            }
            Some(_) => Some("connected (WebSocket open)".to_string()),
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
        if self.is_connected() {
            Ok(self.identify())
        } else {
            self.connect().await
        }
    }

    /// Every message sent so far, oldest first.
    pub fn sent(&self) -> Vec<SentCommand> {
        self.log.lock().expect("log").clone()
    }

    fn id(&self, what: &str) -> String {
        format!(
            "qwengrasp_{what}_{}",
            self.next_id.fetch_add(1, Ordering::Relaxed)
        )
    }

    async fn send_logged(
        &self,
        conn: &Conn,
        label: String,
        poses: Vec<(String, Isometry3<f64>)>,
        v: Value,
    ) -> Result<(), String> {
        let text = v.to_string();
        self.log.lock().expect("log").push(SentCommand {
            at: SystemTime::now(),
            label,
            poses,
            text,
        });
        conn.send(&v).await
    }

    /// Topic mode's stop: advertises and publishes the stop message at once.
    pub async fn stop(&self) -> Result<(), ArmError> {
        let conn = self
            .current()
            .ok_or_else(|| ArmError::Failed("stop: not connected".into()))?;
        self.send_stop(&conn).await.map_err(ArmError::Failed)
    }

    async fn send_stop(&self, conn: &Conn) -> Result<(), String> {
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
        conn: &Conn,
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
        let _ = events.send(ArmEvent::Halted);
        if let Err(e) = r {
            let _ = events.send(ArmEvent::Failed(format!("stop not sent: {e}")));
        }
        Err(ArmError::Halted)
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
                self.config.url()
            )));
        };
        if let Err(e) = ArmBackend::validate(self, &plan) {
            return fail(e);
        }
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
        let units = &plan.delivery.poses;
        let pre = units.sent_pose(&plan.pre_grasp);
        let grasp = units.sent_pose(&plan.grasp);
        let lift = units.sent_pose(&plan.lift);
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
                },
            });
            let mut rx = conn.incoming.subscribe();
            let poses = vec![
                ("pre-grasp".to_string(), pre),
                ("grasp".to_string(), grasp),
                ("lift".to_string(), lift),
            ];
            if let Err(e) = self
                .send_logged(&conn, format!("send_action_goal {}", a.name), poses, goal)
                .await
            {
                return fail(ArmError::Failed(e));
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
                    _ = conn.closed.cancelled() => return fail(ArmError::Failed(conn.lost_reason())),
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
                return fail(ArmError::Failed(e));
            }
        }
        let mut steps: Vec<(String, String, Value, Option<Isometry3<f64>>)> = vec![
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
        ];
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
            if conn.closed.is_cancelled() {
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
                return fail(ArmError::Failed(e));
            }
        }
        let _ = events.send(ArmEvent::Done);
        Ok(())
    }
}

impl ArmBackend for RosbridgeArm {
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
        }
    }

    fn name(&self) -> &str {
        "rosbridge"
    }

    fn mode(&self) -> ArmMode {
        ArmMode::Real
    }

    fn connect_and_identify<'a>(&'a self) -> BoxFuture<'a, Result<String, ArmError>> {
        Box::pin(async move {
            let info = if self.is_connected() {
                self.identify()
            } else {
                RosbridgeArm::connect(self).await?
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
