//! The rosbridge backend's settings (`[arm.rosbridge]`, [`RosbridgeConfig`]) and the
//! messages it publishes ([`pose_stamped`]).

use std::time::{Duration, SystemTime};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::arm::ArmModel;
use crate::setting::SettingError;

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
    /// Topic mode: the cell's word on the motion (`std_msgs/msg/String` `data`:
    /// "succeeded" / "done", or "failed: why", "aborted", "canceled"); the motion is
    /// running until it comes, and not executed without it.
    pub status: TopicSpec,
    pub status_timeout: Duration,
    /// Whose pose the messages carry: the TCP's (`tcp_frame`) or the flange's.
    pub pose_of: PoseOf,
    /// The TCP frame's name the receiving node knows (`pose_of = "tcp"`).
    pub tcp_frame: String,
}

/// Whose pose a rosbridge message carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseOf {
    /// The gripper's TCP (the grasp frame G), named by `tcp_frame`.
    Tcp,
    /// The flange (the arm file's `flange`, UR `tool0`): the TCP pose times TCP-to-flange.
    Flange,
}

impl RosbridgeConfig {
    /// `ws://host:9090/` with the defaults of [`RosbridgeSettings`] (`base_link`, ROS 2
    /// `PoseStamped`, the default topics, the stop topic); `t_frame_base` from the arm
    /// file's named frames ([`t_frame_base_of`]: UR's `base` turned into `base_link`,
    /// identity for an arm whose base is `base_link`).
    pub fn new(host: &str, model: &ArmModel) -> RosbridgeConfig {
        let s = RosbridgeSettings::default();
        let t_frame_base = t_frame_base_of(model, &s.frame_id).unwrap_or_else(Isometry3::identity);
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
            status: TopicSpec::new(&s.status_topic, &s.status_type),
            status_timeout: Duration::from_secs_f64(s.status_timeout_s),
            pose_of: s.pose_of,
            tcp_frame: s.tcp_frame,
        }
    }

    pub fn url(&self) -> String {
        self.endpoint().url()
    }

    /// Where the bridge listens, for [`super::client::open`].
    pub fn endpoint(&self) -> super::client::Endpoint {
        super::client::Endpoint {
            host: self.host.clone(),
            port: self.port,
            path: self.path.clone(),
        }
    }

    /// The defaults of [`RosbridgeConfig::new`] with `[arm.rosbridge]` applied.
    pub fn from_settings(
        host: &str,
        port: u16,
        model: &ArmModel,
        s: &RosbridgeSettings,
    ) -> Result<RosbridgeConfig, SettingError> {
        let mut c = RosbridgeConfig::new(host, model);
        c.port = port;
        let named = |k: &str, v: &str| {
            if v.trim().is_empty() {
                Err(SettingError::Empty {
                    key: format!("arm.rosbridge.{k}"),
                })
            } else {
                Ok(v.trim().to_string())
            }
        };
        c.path = named("path", &s.path)?;
        c.frame_id = named("frame_id", &s.frame_id)?;
        c.t_frame_base = match &s.t_frame_base {
            Some(m) => crate::scene::rigid_from_rows(m).map_err(|why| SettingError::NotRigid {
                key: "arm.rosbridge.t_frame_base".into(),
                why,
            })?,
            None => {
                t_frame_base_of(model, &c.frame_id).ok_or_else(|| SettingError::UntiedFrame {
                    key: "arm.rosbridge.frame_id".into(),
                    frame: c.frame_id.clone(),
                    base: model.base_frame.label.to_string(),
                    known: model.base_frame.known_names(),
                    instead: "give t_frame_base",
                })?
            }
        };
        c.pose_type = named("pose_type", &s.pose_type)?;
        c.pregrasp_topic = named("pregrasp_topic", &s.pregrasp_topic)?;
        c.grasp_topic = named("grasp_topic", &s.grasp_topic)?;
        c.lift_topic = named("lift_topic", &s.lift_topic)?;
        c.gripper = (!s.gripper_topic.trim().is_empty())
            .then(|| TopicSpec::new(s.gripper_topic.trim(), s.gripper_type.trim()));
        if !s.action.trim().is_empty() {
            if !(s.action_timeout_s.is_finite() && s.action_timeout_s > 0.0) {
                return Err(SettingError::NotPositive {
                    key: "arm.rosbridge.action_timeout_s".into(),
                    value: s.action_timeout_s,
                });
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
        c.status = TopicSpec::new(
            &named("status_topic", &s.status_topic)?,
            &named("status_type", &s.status_type)?,
        );
        if !(s.status_timeout_s.is_finite() && s.status_timeout_s > 0.0) {
            return Err(SettingError::NotPositive {
                key: "arm.rosbridge.status_timeout_s".into(),
                value: s.status_timeout_s,
            });
        }
        c.status_timeout = Duration::from_secs_f64(s.status_timeout_s);
        c.pose_of = s.pose_of;
        c.tcp_frame = named("tcp_frame", &s.tcp_frame)?;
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
    /// absent = from the arm file's named frames (UR: `base` to `base_link`, pi about
    /// z); a `frame_id` the arm file does not tie to its base then needs one.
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
    /// Topic mode: the cell says how the motion ended here (`{data: "succeeded"}`,
    /// `"done"`, `"failed: ..."`, `"aborted"`, `"canceled"`); until then it is running.
    pub status_topic: String,
    pub status_type: String,
    /// How long to wait for that word after the last pose, seconds.
    pub status_timeout_s: f64,
    /// `"tcp"` (default): the poses are the gripper TCP's, frame `tcp_frame`;
    /// `"flange"`: the flange's (the arm file's `flange`, UR `tool0`).
    pub pose_of: PoseOf,
    pub tcp_frame: String,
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
            status_topic: "/qwengrasp/status".into(),
            status_type: "std_msgs/msg/String".into(),
            status_timeout_s: 60.0,
            pose_of: PoseOf::Tcp,
            tcp_frame: "qwengrasp_tcp".into(),
        }
    }
}

/// The arm's base frame into the named frame `frame_id` (`t_frame_base`), from the arm
/// file ([`crate::arm::ArmBaseFrame::t_base_from`]); `None` when it does not tie them.
pub fn t_frame_base_of(model: &ArmModel, frame_id: &str) -> Option<Isometry3<f64>> {
    model.base_frame.t_base_from(frame_id).map(|t| t.inverse())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `t_frame_base` follows `frame_id` through the arm file's named frames: UR's
    /// Base into `base_link` is pi about z, into `base` the identity; a frame the arm
    /// file does not tie to its base needs `t_frame_base`, and is refused without it.
    #[test]
    fn the_pose_frame_follows_the_arm_files_frames() {
        let ur = ArmModel::builtin("ur5e").unwrap();
        let with = |frame: &str| RosbridgeSettings {
            frame_id: frame.into(),
            ..RosbridgeSettings::default()
        };
        let c = RosbridgeConfig::from_settings("h", 9090, &ur, &with("base_link")).unwrap();
        let r = c.t_frame_base.rotation;
        assert!((r.angle() - std::f64::consts::PI).abs() < 1e-12 && r.axis().unwrap().z > 0.99);
        let c = RosbridgeConfig::from_settings("h", 9090, &ur, &with("base")).unwrap();
        assert_eq!(c.t_frame_base, Isometry3::identity());
        let e = RosbridgeConfig::from_settings("h", 9090, &ur, &with("world")).unwrap_err();
        assert!(
            matches!(&e, SettingError::UntiedFrame { frame, .. } if frame == "world"),
            "{e:?}"
        );
        let e = e.to_string();
        assert!(
            e.contains("frame_id 'world'") && e.contains("t_frame_base"),
            "{e}"
        );
        let given = RosbridgeSettings {
            t_frame_base: Some([
                [1.0, 0.0, 0.0, 0.5],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]),
            ..with("world")
        };
        let c = RosbridgeConfig::from_settings("h", 9090, &ur, &given).unwrap();
        assert_eq!(c.t_frame_base.translation.x, 0.5);
        let cobotta = ArmModel::builtin("cobotta").unwrap();
        let c = RosbridgeConfig::new("h", &cobotta);
        assert_eq!(c.t_frame_base, Isometry3::identity());
    }
}
