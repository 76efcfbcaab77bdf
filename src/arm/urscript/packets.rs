//! The UR secondary interface's packets (4-byte big-endian length, header included, and
//! a 1-byte type) and the reader task that parses them off the socket.

use std::collections::BTreeMap;
use std::fmt;
use std::sync::{Arc, Mutex};

use tokio::io::AsyncReadExt;
use tokio::sync::broadcast;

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
/// Robot state sub-package 1: per joint q_actual, q_target, qd_actual (doubles),
/// I_actual, V_actual, T_motor, T_micro (floats), jointMode (u8): 41 bytes a joint (UR
/// "Client Interface" (primary/secondary) documentation, Joint Data).
pub const JOINT_DATA: u8 = 1;
/// Bytes per joint in [`JOINT_DATA`].
pub const JOINT_DATA_BYTES: usize = 41;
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
        /// The joints' actual positions (q_actual), radians, from [`JOINT_DATA`].
        joints_rad: Option<Vec<f64>>,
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
    fn take(&mut self, n: usize) -> Result<&'a [u8], PacketError> {
        if self.b.len() - self.i < n {
            return Err(PacketError::Truncated {
                wanted: n,
                at: self.i,
                have: self.b.len() - self.i,
            });
        }
        let s = &self.b[self.i..self.i + n];
        self.i += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, PacketError> {
        Ok(self.take(1)?[0])
    }
    fn i32(&mut self) -> Result<i32, PacketError> {
        Ok(i32::from_be_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn u32(&mut self) -> Result<u32, PacketError> {
        Ok(u32::from_be_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn u64(&mut self) -> Result<u64, PacketError> {
        Ok(u64::from_be_bytes(self.take(8)?.try_into().expect("8")))
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = &self.b[self.i..];
        self.i = self.b.len();
        s
    }
}

/// Why bytes from the primary interface are not a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    #[error("truncated: wanted {wanted} bytes at {at}, have {have}")]
    Truncated {
        wanted: usize,
        at: usize,
        have: usize,
    },
    #[error("packet length {len} does not match its {bytes} bytes")]
    Length { len: usize, bytes: usize },
    #[error("sub-package length {len} at byte {at} is invalid")]
    SubPackage { len: usize, at: usize },
    #[error("joint data of {bytes} bytes is not {JOINT_DATA_BYTES} a joint")]
    JointData { bytes: usize },
}

/// Parses one whole packet (`buf` starts with the 4-byte length and the type byte).
pub fn parse_packet(buf: &[u8]) -> Result<UrPacket, PacketError> {
    let mut c = Cursor { b: buf, i: 0 };
    let len = c.u32()? as usize;
    if len != buf.len() || len < 5 {
        return Err(PacketError::Length {
            len,
            bytes: buf.len(),
        });
    }
    let kind = c.u8()?;
    match kind {
        MSG_ROBOT_STATE => {
            let mut sub_packages = Vec::new();
            let mut mode = None;
            let mut joints_rad = None;
            while c.i < buf.len() {
                let start = c.i;
                let sl = c.u32()? as usize;
                if sl < 5 || start + sl > buf.len() {
                    return Err(PacketError::SubPackage { len: sl, at: start });
                }
                let st = c.u8()?;
                let body = c.take(sl - 5)?;
                sub_packages.push((st, sl));
                if st == JOINT_DATA {
                    if body.is_empty() || body.len() % JOINT_DATA_BYTES != 0 {
                        return Err(PacketError::JointData { bytes: body.len() });
                    }
                    let q: Vec<f64> = body
                        .chunks(JOINT_DATA_BYTES)
                        .map(|j| f64::from_be_bytes(j[..8].try_into().expect("8 bytes")))
                        .collect();
                    joints_rad = Some(q);
                }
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
            Ok(UrPacket::RobotState {
                sub_packages,
                mode,
                joints_rad,
            })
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
pub(super) struct UrStatus {
    pub(super) version: Option<UrVersion>,
    pub(super) mode: Option<RobotModeData>,
    /// The newest joint positions the controller reported, radians.
    pub(super) joints_rad: Option<Vec<f64>>,
    pub(super) packets: BTreeMap<u8, u64>,
    pub(super) parse_errors: u64,
}

/// What the reader task broadcasts.
#[derive(Debug, Clone)]
pub(super) enum Incoming {
    Packet(UrPacket),
}

/// Reads packets until the connection fails, recording them in `status` and
/// broadcasting the parsed ones; returns why it stopped.
pub(super) async fn read_loop(
    mut rd: tokio::net::tcp::OwnedReadHalf,
    status: Arc<Mutex<UrStatus>>,
    tx: broadcast::Sender<Incoming>,
) -> String {
    loop {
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
                Ok(UrPacket::RobotState {
                    mode, joints_rad, ..
                }) => {
                    if let Some(m) = mode {
                        st.mode = Some(*m);
                    }
                    if let Some(q) = joints_rad {
                        st.joints_rad = Some(q.clone());
                    }
                }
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
    }
}
