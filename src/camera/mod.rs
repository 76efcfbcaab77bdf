//! Live RGB-D frames from a ROS 2 cell's camera through rosbridge, written as scenes.
//!
//! A capture (`--camera rosbridge://HOST[:9090]`, `[camera]`) subscribes to the colour
//! image, the depth image aligned to it, the colour camera info, `/tf` and `/tf_static`
//! (the realsense2_camera topic names by default), takes the first colour image, the depth
//! image nearest to it in time (refused beyond the pairing tolerance, 50 ms by default),
//! the camera info and, when tf has the chain, the camera's pose in the base frame, and
//! writes one scene folder in the scene format ([`write`]), atomically: a failure leaves
//! no folder behind. The WebSocket client is the arm backend's
//! ([`crate::arm::rosbridge::client`]).
//!
//! * [`messages`]: the ROS messages as rosbridge sends them (Image, CameraInfo,
//!   TFMessage, Detection2DArray).
//! * [`tf`]: the transforms and the chain from the base frame to the camera.
//! * [`capture`]: subscribing, pairing, the timeout.
//! * [`write`]: the frame as a scene folder, read back before it is renamed into place.

pub mod capture;
pub mod messages;
pub mod tf;
pub mod write;

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use serde::{Deserialize, Serialize};

pub use capture::Frame;
pub use write::{captures_dir, write_frame};

use crate::arm::rosbridge::client::Endpoint;
use crate::setting::SettingError;

/// rosbridge_server's default port.
pub const DEFAULT_PORT: u16 = 9090;

/// `rosbridge://HOST[:PORT]` (or `ws://`), 9090 by default.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraUrl {
    pub host: String,
    pub port: u16,
}

impl FromStr for CameraUrl {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        let usage = || format!("camera '{s}': expected rosbridge://HOST[:PORT]");
        let (scheme, rest) = s.split_once("://").ok_or_else(usage)?;
        if scheme != "rosbridge" && scheme != "ws" {
            return Err(format!(
                "camera '{s}': unknown scheme '{scheme}' (rosbridge://HOST[:PORT])"
            ));
        }
        let rest = rest.trim_end_matches('/');
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) => (
                h,
                p.parse::<u16>()
                    .map_err(|_| format!("camera '{s}': bad port '{p}'"))?,
            ),
            None => (rest, DEFAULT_PORT),
        };
        if host.is_empty() {
            return Err(usage());
        }
        Ok(CameraUrl {
            host: host.to_string(),
            port,
        })
    }
}

impl fmt::Display for CameraUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "rosbridge://{}:{}", self.host, self.port)
    }
}

/// The `[camera]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSettings {
    /// `rosbridge://HOST[:9090]`; empty = no camera.
    pub url: String,
    /// The WebSocket path ("/" for rosbridge_server).
    pub path: String,
    /// `sensor_msgs/msg/Image`, rgb8 / bgr8 / rgba8 / bgra8.
    pub color_topic: String,
    /// `sensor_msgs/msg/Image` aligned to the colour image, 16UC1 (mm) or 32FC1 (m).
    pub depth_topic: String,
    /// `sensor_msgs/msg/CameraInfo` of the colour image.
    pub info_topic: String,
    pub tf_topic: String,
    pub tf_static_topic: String,
    /// The frame `camera_to_base` is written in; empty = the arm file's base frame
    /// (UR: `base`, UR's Base; COBOTTA: `base_link`). The arm file's own frame or the
    /// frame its `[arm.base_in_ros]` hangs from (`base_link` for UR): the camera is
    /// looked up in the arm's frame, and where the tree lacks it the arm file's fixed
    /// edge is composed. Any other frame cannot be tied to the arm's and is refused.
    pub base_frame: String,
    /// The camera's optical frame; empty = the colour image's `header.frame_id`
    /// (realsense2_camera: `camera_color_optical_frame`).
    pub camera_frame: String,
    /// `vision_msgs/msg/Detection2DArray` on the colour image, written as the scene's
    /// labelled objects (for the offline grounder); empty = none.
    pub detections_topic: String,
    /// How long a capture may take for the images and the camera info, seconds.
    pub timeout_s: f64,
    /// Colour and depth further apart in time than this are refused, milliseconds.
    pub pair_tolerance_ms: f64,
    /// How long to wait for tf (and detections) once the images are in, seconds.
    pub tf_wait_s: f64,
}

impl Default for CameraSettings {
    fn default() -> Self {
        CameraSettings {
            url: String::new(),
            path: "/".into(),
            color_topic: "/camera/camera/color/image_raw".into(),
            depth_topic: "/camera/camera/aligned_depth_to_color/image_raw".into(),
            info_topic: "/camera/camera/color/camera_info".into(),
            tf_topic: "/tf".into(),
            tf_static_topic: "/tf_static".into(),
            base_frame: String::new(),
            camera_frame: String::new(),
            detections_topic: String::new(),
            timeout_s: 5.0,
            pair_tolerance_ms: 50.0,
            tf_wait_s: 0.5,
        }
    }
}

/// A camera ready to capture from: where, which topics, which frames, how long.
#[derive(Debug, Clone, PartialEq)]
pub struct RosbridgeCamera {
    pub url: CameraUrl,
    pub endpoint: Endpoint,
    pub color_topic: String,
    pub depth_topic: String,
    pub info_topic: String,
    pub tf_topic: String,
    pub tf_static_topic: String,
    /// The arm's base frame: `camera_to_base` is the camera's pose in it, looked up in
    /// tf as it is or through its fixed edge to the tree (`ArmBaseFrame::tie`).
    pub base_frame: crate::arm::ArmBaseFrame,
    /// `None`: the colour image's `header.frame_id`.
    pub camera_frame: Option<String>,
    pub detections_topic: Option<String>,
    pub timeout: Duration,
    pub pair_tolerance: Duration,
    pub tf_wait: Duration,
}

impl RosbridgeCamera {
    /// `ws://host:port/path`.
    pub fn ws_url(&self) -> String {
        self.endpoint.url()
    }
}

impl CameraSettings {
    /// The camera of `[camera]` for an arm whose base frame is `arm_base`: `None` when
    /// no URL is set; a bad URL, an empty topic, a non-positive time or a base frame
    /// that cannot be tied to the arm's is refused with the key named.
    pub fn camera(
        &self,
        arm_base: &crate::arm::ArmBaseFrame,
    ) -> Result<Option<RosbridgeCamera>, SettingError> {
        if self.url.trim().is_empty() {
            return Ok(None);
        }
        let url: CameraUrl = self.url.parse().map_err(|why| SettingError::Invalid {
            key: "camera.url".into(),
            why,
        })?;
        let named = |k: &str, v: &str| {
            if v.trim().is_empty() {
                Err(SettingError::Empty {
                    key: format!("camera.{k}"),
                })
            } else {
                Ok(v.trim().to_string())
            }
        };
        let secs = |k: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(Duration::from_secs_f64(v))
            } else {
                Err(SettingError::NotPositive {
                    key: format!("camera.{k}"),
                    value: v,
                })
            }
        };
        let optional = |v: &str| Some(v.trim().to_string()).filter(|v| !v.is_empty());
        if let Some(named) = optional(&self.base_frame) {
            let f = messages::frame_name(&named);
            if arm_base.t_base_from(&f).is_none() {
                return Err(SettingError::UntiedFrame {
                    key: "camera.base_frame".into(),
                    frame: f,
                    base: format!("{}, {}", arm_base.label, arm_base.ros_name),
                    known: arm_base.known_names(),
                    instead: "leave it empty",
                });
            }
        }
        Ok(Some(RosbridgeCamera {
            endpoint: Endpoint {
                host: url.host.clone(),
                port: url.port,
                path: named("path", &self.path)?,
            },
            url,
            color_topic: named("color_topic", &self.color_topic)?,
            depth_topic: named("depth_topic", &self.depth_topic)?,
            info_topic: named("info_topic", &self.info_topic)?,
            tf_topic: named("tf_topic", &self.tf_topic)?,
            tf_static_topic: named("tf_static_topic", &self.tf_static_topic)?,
            base_frame: arm_base.clone(),
            camera_frame: optional(&self.camera_frame).map(|f| messages::frame_name(&f)),
            detections_topic: optional(&self.detections_topic),
            timeout: secs("timeout_s", self.timeout_s)?,
            pair_tolerance: secs("pair_tolerance_ms", self.pair_tolerance_ms / 1e3).map_err(
                |_| SettingError::NotPositive {
                    key: "camera.pair_tolerance_ms".into(),
                    value: self.pair_tolerance_ms,
                },
            )?,
            tf_wait: secs("tf_wait_s", self.tf_wait_s)?,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_and_settings() {
        let u: CameraUrl = "rosbridge://10.0.0.5".parse().unwrap();
        assert_eq!((u.host.as_str(), u.port), ("10.0.0.5", 9090));
        assert_eq!(u.to_string(), "rosbridge://10.0.0.5:9090");
        let u: CameraUrl = "ws://cell:9191/".parse().unwrap();
        assert_eq!((u.host.as_str(), u.port), ("cell", 9191));
        for bad in ["cell", "http://cell", "rosbridge://", "rosbridge://cell:x"] {
            assert!(bad.parse::<CameraUrl>().is_err(), "{bad}");
        }
        let ur = crate::arm::ArmModel::builtin("ur5e").unwrap().base_frame;
        assert_eq!(CameraSettings::default().camera(&ur), Ok(None));
        let s = CameraSettings {
            url: "rosbridge://cell".into(),
            ..CameraSettings::default()
        };
        let c = s.camera(&ur).unwrap().unwrap();
        assert_eq!(c.base_frame.ros_name, "base");
        for (frame, ok) in [("base", true), ("/base_link", true), ("world", false)] {
            let named = CameraSettings {
                base_frame: frame.into(),
                ..s.clone()
            };
            assert_eq!(named.camera(&ur).is_ok(), ok, "{frame}");
        }
        assert_eq!(c.ws_url(), "ws://cell:9090/");
        assert_eq!(c.pair_tolerance, Duration::from_millis(50));
        assert_eq!(c.camera_frame, None);
        let bad = CameraSettings {
            timeout_s: 0.0,
            ..s.clone()
        };
        assert!(matches!(
            bad.camera(&ur).unwrap_err(),
            SettingError::NotPositive { key, .. } if key == "camera.timeout_s"
        ));
        let bad = CameraSettings {
            depth_topic: " ".into(),
            ..s
        };
        assert_eq!(
            bad.camera(&ur).unwrap_err(),
            SettingError::Empty {
                key: "camera.depth_topic".into()
            }
        );
    }
}
