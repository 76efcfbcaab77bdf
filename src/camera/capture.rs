//! One capture over rosbridge: subscribe, collect, pair, decode.
//!
//! The first colour image is the frame. Depth images are kept as they come (the last
//! few); once one is stamped at or after the colour image (or the timeout passes) the
//! nearest in time is taken, and refused when further than the tolerance: a later one
//! cannot be nearer. The camera info is the latest. Then tf (and the detections, when a
//! topic is set) get `tf_wait` to complete the chain from the base frame to the camera;
//! without it the frame has no `camera_to_base` and says so in its notes.

use image::RgbImage;
use nalgebra::Isometry3;
use serde_json::{Value, json};
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use tokio::sync::broadcast::error::RecvError;
use tokio::time::Instant;

use super::RosbridgeCamera;
use super::messages::{self, CameraInfoMsg, DEPTH_SCALE_M, ImageMsg};
use super::tf::{Lookup, TfBuffer};
use crate::arm::rosbridge::client;
use crate::scene::{CameraIntrinsics, SceneObject};

/// A capture that failed: which camera (its URL), and why. Nothing was written.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("camera {camera}: {fault}")]
pub struct CaptureError {
    pub camera: String,
    pub fault: CaptureFault,
}

/// Why a capture failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CaptureFault {
    /// The rosbridge server could not be reached.
    #[error("cannot connect to {url}: {why}")]
    Connect { url: String, why: String },
    #[error("subscribe {topic}: {why}")]
    Subscribe { topic: String, why: String },
    /// The connection closed during the capture (and what was still awaited).
    #[error("{0}")]
    Lost(String),
    /// A topic sent nothing within the capture's time.
    #[error("{0}")]
    Timeout(String),
    /// What was collected lacks this.
    #[error("no {0}")]
    Missing(&'static str),
    /// The images, their timing or the camera info do not go together.
    #[error("{0}")]
    Mismatch(String),
    /// A message is not a readable image or camera info.
    #[error(transparent)]
    Message(#[from] messages::MessageError),
}

const IMAGE_TYPE: &str = "sensor_msgs/msg/Image";
const INFO_TYPE: &str = "sensor_msgs/msg/CameraInfo";
const TF_TYPE: &str = "tf2_msgs/msg/TFMessage";
const DETECTIONS_TYPE: &str = "vision_msgs/msg/Detection2DArray";
/// Depth images kept while waiting for the pair.
const DEPTH_KEPT: usize = 6;

/// A captured RGB-D frame, ready to be written as a scene.
#[derive(Debug, Clone)]
pub struct Frame {
    pub color: RgbImage,
    /// Row-major depth, millimetres ([`DEPTH_SCALE_M`]), 0 = no reading.
    pub depth_mm: Vec<u16>,
    pub intrinsics: CameraIntrinsics,
    /// The camera's pose in the arm's base frame, from tf; `None` when tf had no chain.
    pub t_base_cam: Option<Isometry3<f64>>,
    /// The frame `t_base_cam` is in (the arm's, by its tf name) and the chain walked.
    pub base_frame: String,
    pub base_chain: Option<String>,
    /// Boxes of the detections topic, when one is set and it answered.
    pub objects: Vec<SceneObject>,
    pub color_encoding: String,
    pub depth_encoding: String,
    pub color_stamp_ns: i64,
    /// Depth stamp minus colour stamp.
    pub depth_offset_ns: i64,
    /// The colour image's `header.frame_id`.
    pub camera_frame: String,
    /// Where it came from, one line (the scene's `source`).
    pub source: String,
    /// What the operator should know (no tf, distortion, readings out of range).
    pub notes: Vec<String>,
}

impl Frame {
    pub fn depth_scale_m(&self) -> f64 {
        DEPTH_SCALE_M
    }
}

/// What has arrived so far.
#[derive(Default)]
struct Collected {
    color: Option<(i64, Value)>,
    depths: VecDeque<(i64, Value)>,
    info: Option<Value>,
    tf: TfBuffer,
    detections: VecDeque<(i64, Value)>,
    /// rosbridge's own error reports (`op: status`, level error).
    errors: Vec<String>,
}

impl Collected {
    /// The depth nearest the colour image once it is decided: one stamped at or after
    /// the colour exists, or `final_call` (the timeout).
    fn depth_pick(&self, final_call: bool) -> Option<&(i64, Value)> {
        let (c, _) = self.color.as_ref()?;
        let after = self.depths.iter().any(|(s, _)| s >= c);
        (after || final_call)
            .then(|| {
                self.depths
                    .iter()
                    .min_by_key(|(s, _)| (s - c).saturating_abs())
            })
            .flatten()
    }
}

impl RosbridgeCamera {
    /// The camera `camera_frame` in the arm's base frame at `at_ns`: through tf when the
    /// tree has the arm's frame, else through the tree's frame the arm file ties it to,
    /// composed with that fixed edge (the chain then ends "(arm file)").
    pub fn lookup_base(&self, tf: &TfBuffer, camera_frame: &str, at_ns: i64) -> Option<Lookup> {
        let base = &self.base_frame;
        if let Some(l) = tf.lookup(&base.ros_name, camera_frame, at_ns) {
            return Some(l);
        }
        let tie = base.tie.as_ref()?;
        let l = tf.lookup(&tie.parent, camera_frame, at_ns)?;
        let mut chain = vec![format!("{} (arm file: {})", base.ros_name, tie.parent)];
        chain.extend(l.chain.into_iter().skip(1));
        Some(Lookup {
            t_target_source: tie.t_parent_base.inverse() * l.t_target_source,
            chain,
            max_skew_ns: l.max_skew_ns,
        })
    }

    fn err(&self, fault: CaptureFault) -> CaptureError {
        CaptureError {
            camera: self.url.to_string(),
            fault,
        }
    }

    /// Takes one frame; errors are one line naming the camera and the problem.
    pub async fn capture(&self) -> Result<Frame, CaptureError> {
        let opened = client::open(&self.endpoint, self.timeout, Arc::new(AtomicU64::new(0)))
            .await
            .map_err(|e| {
                self.err(CaptureFault::Connect {
                    url: self.ws_url().to_string(),
                    why: e.to_string(),
                })
            })?;
        let link = opened.link;
        let mut rx = link.subscribe();
        let mut topics: Vec<(&str, &str)> = vec![
            (self.color_topic.as_str(), IMAGE_TYPE),
            (self.depth_topic.as_str(), IMAGE_TYPE),
            (self.info_topic.as_str(), INFO_TYPE),
            (self.tf_static_topic.as_str(), TF_TYPE),
            (self.tf_topic.as_str(), TF_TYPE),
        ];
        if let Some(d) = &self.detections_topic {
            topics.push((d.as_str(), DETECTIONS_TYPE));
        }
        for (i, (topic, ty)) in topics.iter().enumerate() {
            let sub = json!({"op": "subscribe", "id": format!("qwengrasp_camera_{i}"),
                             "topic": topic, "type": ty});
            client::send(&link, &sub).await.map_err(|e| {
                self.err(CaptureFault::Subscribe {
                    topic: topic.to_string(),
                    why: e.to_string(),
                })
            })?;
        }
        let r = self.collect(&link, &mut rx).await;
        for (i, (topic, _)) in topics.iter().enumerate() {
            let unsub =
                json!({"op": "unsubscribe", "id": format!("qwengrasp_camera_{i}"), "topic": topic});
            let _ = client::send(&link, &unsub).await;
        }
        client::close(&link).await;
        self.frame(r?)
    }

    async fn collect(
        &self,
        link: &client::RosLink,
        rx: &mut tokio::sync::broadcast::Receiver<Value>,
    ) -> Result<Collected, CaptureError> {
        let mut got = Collected::default();
        let deadline = Instant::now() + self.timeout;
        // Set once the images are paired: the end of the wait for tf.
        let mut extras_until: Option<Instant> = None;
        loop {
            if extras_until.is_none() && got.info.is_some() && got.depth_pick(false).is_some() {
                extras_until = Some(Instant::now() + self.tf_wait);
            }
            if extras_until.is_some() && self.extras_done(&got) {
                return Ok(got);
            }
            let wake = extras_until.unwrap_or(deadline);
            tokio::select! {
                biased;
                r = rx.recv() => match r {
                    Ok(v) => self.take(&mut got, v),
                    Err(RecvError::Lagged(_)) => {}
                    Err(RecvError::Closed) => return Err(self.lost(link, &got)),
                },
                _ = link.closed().cancelled() => return Err(self.lost(link, &got)),
                _ = tokio::time::sleep_until(wake) => {
                    if extras_until.is_some() {
                        return Ok(got);
                    }
                    return self.at_timeout(got);
                }
            }
        }
    }

    /// tf has the chain (or there is no frame to look up) and the detections, when
    /// wanted, have one message near the colour image.
    fn extras_done(&self, got: &Collected) -> bool {
        let Some((stamp, color)) = &got.color else {
            return false;
        };
        let frame = self
            .camera_frame
            .clone()
            .unwrap_or_else(|| messages::header(color).frame_id);
        let tf_done = frame.is_empty() || self.lookup_base(&got.tf, &frame, *stamp).is_some();
        let det_done = self.detections_topic.is_none()
            || got.detections.iter().any(|(s, _)| {
                (s - stamp).saturating_abs() as u128 <= self.pair_tolerance.as_nanos()
            });
        tf_done && det_done
    }

    fn take(&self, got: &mut Collected, v: Value) {
        match v["op"].as_str() {
            Some("publish") => {}
            Some("status") if v["level"] == "error" => {
                got.errors
                    .push(v["msg"].as_str().unwrap_or("error").to_string());
                return;
            }
            _ => return,
        }
        let topic = v["topic"].as_str().unwrap_or("");
        let Some(msg) = v.get("msg") else { return };
        let stamp = messages::header(msg).stamp_ns;
        if topic == self.color_topic {
            if got.color.is_none() {
                got.color = Some((stamp, msg.clone()));
            }
        } else if topic == self.depth_topic {
            got.depths.push_back((stamp, msg.clone()));
            if got.depths.len() > DEPTH_KEPT {
                got.depths.pop_front();
            }
        } else if topic == self.info_topic {
            got.info = Some(msg.clone());
        } else if topic == self.tf_topic || topic == self.tf_static_topic {
            let is_static = topic == self.tf_static_topic;
            for e in messages::tf_edges(msg) {
                got.tf.add(e, is_static);
            }
        } else if Some(topic) == self.detections_topic.as_deref() {
            got.detections.push_back((stamp, msg.clone()));
            if got.detections.len() > DEPTH_KEPT {
                got.detections.pop_front();
            }
        }
    }

    /// What was still missing, for the errors.
    fn missing(&self, got: &Collected) -> Vec<String> {
        let mut m = Vec::new();
        if got.color.is_none() {
            m.push(format!("colour image on {}", self.color_topic));
        }
        if got.depths.is_empty() {
            m.push(format!("depth image on {}", self.depth_topic));
        }
        if got.info.is_none() {
            m.push(format!("camera info on {}", self.info_topic));
        }
        m
    }

    fn lost(&self, link: &client::RosLink, got: &Collected) -> CaptureError {
        let missing = self.missing(got);
        let waiting = if missing.is_empty() {
            String::new()
        } else {
            format!(", still waiting for the {}", missing.join(", the "))
        };
        self.err(CaptureFault::Lost(format!(
            "{} during the capture{waiting}; nothing was written",
            link.lost_reason()
        )))
    }

    fn at_timeout(&self, got: Collected) -> Result<Collected, CaptureError> {
        let missing = self.missing(&got);
        if !missing.is_empty() {
            let said = got
                .errors
                .last()
                .map(|e| format!(" (rosbridge said: {e})"))
                .unwrap_or_default();
            return Err(self.err(CaptureFault::Timeout(format!(
                "no {} within {:.1} s: is it published (ros2 topic list)?{said}",
                missing.join(", no "),
                self.timeout.as_secs_f64()
            ))));
        }
        // Depth only from before the colour image: the nearest of those.
        Ok(got)
    }

    /// Pairs, decodes and checks what was collected.
    fn frame(&self, got: Collected) -> Result<Frame, CaptureError> {
        let (c_stamp, c_msg) = got
            .color
            .clone()
            .ok_or_else(|| self.err(CaptureFault::Missing("colour image")))?;
        let (d_stamp, d_msg) = got
            .depth_pick(true)
            .cloned()
            .ok_or_else(|| self.err(CaptureFault::Missing("depth image")))?;
        let offset_ns = d_stamp - c_stamp;
        if offset_ns.unsigned_abs() as u128 > self.pair_tolerance.as_nanos() {
            return Err(self.err(CaptureFault::Mismatch(format!(
                "colour and depth images are {:.1} ms apart, more than the {:.0} ms tolerance \
                 (camera.pair_tolerance_ms): is the depth aligned to colour and in sync?",
                offset_ns as f64 / 1e6,
                self.pair_tolerance.as_secs_f64() * 1e3
            ))));
        }
        let color = ImageMsg::parse(&c_msg, &self.color_topic).map_err(|e| self.err(e.into()))?;
        let depth = ImageMsg::parse(&d_msg, &self.depth_topic).map_err(|e| self.err(e.into()))?;
        let info_msg = got
            .info
            .as_ref()
            .ok_or_else(|| self.err(CaptureFault::Missing("camera info")))?;
        let info =
            CameraInfoMsg::parse(info_msg, &self.info_topic).map_err(|e| self.err(e.into()))?;
        let (w, h) = (color.width, color.height);
        if (depth.width, depth.height) != (w, h) {
            return Err(self.err(CaptureFault::Mismatch(format!(
                "the colour image is {w}x{h} but the depth image is {}x{}: subscribe to the depth aligned to colour",
                depth.width, depth.height
            ))));
        }
        let mut intrinsics = info.intrinsics;
        if (intrinsics.width, intrinsics.height) == (0, 0) {
            (intrinsics.width, intrinsics.height) = (w, h);
        }
        if (intrinsics.width, intrinsics.height) != (w, h) {
            return Err(self.err(CaptureFault::Mismatch(format!(
                "the images are {w}x{h} but the camera info says {}x{}: is {} the colour camera's?",
                intrinsics.width, intrinsics.height, self.info_topic
            ))));
        }
        let rgb = color
            .to_rgb(&self.color_topic)
            .map_err(|e| self.err(e.into()))?;
        let (depth_mm, out_of_range) = depth
            .to_depth_mm(&self.depth_topic)
            .map_err(|e| self.err(e.into()))?;
        let mut notes = Vec::new();
        if out_of_range > 0 {
            notes.push(format!(
                "{out_of_range} depth readings beyond 65.535 m were written as no reading"
            ));
        }
        if !info.distortion.is_empty() {
            notes.push(format!(
                "the camera info has distortion {:?}; scenes assume rectified images (use a rectified topic)",
                info.distortion
            ));
        }
        let camera_frame = self
            .camera_frame
            .clone()
            .unwrap_or_else(|| color.header.frame_id.clone());
        let lookup = (!camera_frame.is_empty())
            .then(|| self.lookup_base(&got.tf, &camera_frame, c_stamp))
            .flatten();
        let t_base_cam = match &lookup {
            Some(l) => {
                if l.max_skew_ns as u128 > self.pair_tolerance.as_nanos() {
                    notes.push(format!(
                        "tf {} is {:.0} ms from the colour image",
                        l.chain.join(" -> "),
                        l.max_skew_ns as f64 / 1e6
                    ));
                }
                Some(l.t_target_source)
            }
            None => {
                notes.push(format!(
                    "no tf from {} to '{}' within {:.1} s: the scene has no camera_to_base",
                    self.base_frame.ros_name,
                    camera_frame,
                    self.tf_wait.as_secs_f64()
                ));
                None
            }
        };
        let objects = match &self.detections_topic {
            None => Vec::new(),
            Some(t) => {
                let near = got
                    .detections
                    .iter()
                    .min_by_key(|(s, _)| (s - c_stamp).saturating_abs())
                    .filter(|(s, _)| {
                        (s - c_stamp).unsigned_abs() as u128 <= self.pair_tolerance.as_nanos()
                    });
                match near {
                    Some((_, m)) => messages::detections(m, w, h),
                    None => {
                        notes.push(format!(
                            "no detections on {t} for this image: the scene has no labelled objects"
                        ));
                        Vec::new()
                    }
                }
            }
        };
        let source = format!(
            "qwengrasp capture from {} ({}): colour {} {}, depth {} {} ({:+.1} ms), info {}, camera_to_base {}",
            self.ws_url(),
            camera_frame,
            self.color_topic,
            color.encoding,
            self.depth_topic,
            depth.encoding,
            offset_ns as f64 / 1e6,
            self.info_topic,
            match &lookup {
                Some(l) => format!("tf {}", l.chain.join(" -> ")),
                None => "none".into(),
            }
        );
        Ok(Frame {
            color: rgb,
            depth_mm,
            intrinsics,
            t_base_cam,
            base_frame: self.base_frame.ros_name.clone(),
            base_chain: lookup.as_ref().map(|l| l.chain.join(" -> ")),
            objects,
            color_encoding: color.encoding,
            depth_encoding: depth.encoding,
            color_stamp_ns: c_stamp,
            depth_offset_ns: offset_ns,
            camera_frame,
            source,
            notes,
        })
    }
}
