//! The ROS messages a capture reads, as rosbridge sends them (JSON, `uint8[]` as base64):
//! `sensor_msgs/msg/Image` (colour and depth), `sensor_msgs/msg/CameraInfo`,
//! `tf2_msgs/msg/TFMessage` and `vision_msgs/msg/Detection2DArray`. ROS 1 spellings
//! (`secs`/`nsecs`, `K`/`D`) are read too.

use base64::Engine;
use image::RgbImage;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde_json::Value;

use crate::scene::{CameraIntrinsics, PixelBox, SceneObject};

/// Metres per raw unit of the depth the capture writes: millimetres, as `16UC1` is.
pub const DEPTH_SCALE_M: f64 = 0.001;

/// `header.stamp` in nanoseconds, `header.frame_id` without a leading `/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub stamp_ns: i64,
    pub frame_id: String,
}

fn num(v: &Value, keys: &[&str]) -> Option<f64> {
    keys.iter().find_map(|k| v.get(*k).and_then(Value::as_f64))
}

/// A tf or header frame name as a key: ROS 1 names may carry a leading `/`.
pub fn frame_name(s: &str) -> String {
    s.trim().trim_start_matches('/').to_string()
}

/// The `header` of a message (a missing stamp reads as 0).
pub fn header(msg: &Value) -> Header {
    let h = &msg["header"];
    let st = &h["stamp"];
    let sec = num(st, &["sec", "secs"]).unwrap_or(0.0) as i64;
    let nsec = num(st, &["nanosec", "nsecs"]).unwrap_or(0.0) as i64;
    Header {
        stamp_ns: sec.saturating_mul(1_000_000_000).saturating_add(nsec),
        frame_id: frame_name(h["frame_id"].as_str().unwrap_or("")),
    }
}

/// A `uint8[]` field: base64 text (rosbridge's encoding) or a JSON array of numbers.
fn bytes(v: &Value, what: &str) -> Result<Vec<u8>, MessageError> {
    let bad = |why: String| MessageError::Data {
        topic: what.to_string(),
        why,
    };
    match v {
        Value::String(s) => base64::engine::general_purpose::STANDARD
            .decode(s)
            .map_err(|e| bad(format!("data is not base64: {e}"))),
        Value::Array(a) => a
            .iter()
            .map(|x| {
                x.as_u64()
                    .filter(|b| *b <= 255)
                    .map(|b| b as u8)
                    .ok_or_else(|| bad(format!("data holds a non-byte value {x}")))
            })
            .collect(),
        _ => Err(bad("no data field".into())),
    }
}

/// Why a camera message cannot be read as an image or a calibration; each names its
/// topic.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MessageError {
    #[error("{topic}: the image has no valid {field}")]
    NoSize { topic: String, field: &'static str },
    #[error("{topic}: {why}")]
    Data { topic: String, why: String },
    #[error("{topic}: step {step} is shorter than a row of {width} x {bytes_per_px} bytes")]
    ShortStep {
        topic: String,
        step: usize,
        width: u32,
        bytes_per_px: usize,
    },
    #[error(
        "{topic}: {width}x{height} {encoding} needs {need} bytes of data, the message has {have}"
    )]
    ShortData {
        topic: String,
        width: u32,
        height: u32,
        encoding: String,
        need: usize,
        have: usize,
    },
    #[error("{topic}: colour encoding '{encoding}' is not supported (rgb8, bgr8, rgba8, bgra8)")]
    ColourEncoding { topic: String, encoding: String },
    #[error("{topic}: depth encoding '{encoding}' is not supported (16UC1 in mm, 32FC1 in m)")]
    DepthEncoding { topic: String, encoding: String },
    #[error("{topic}: colour buffer")]
    Buffer { topic: String },
    #[error("{topic}: camera info has no 3x3 matrix k ({numbers} numbers)")]
    NoMatrix { topic: String, numbers: usize },
    #[error(
        "{topic}: camera info k has no positive focal lengths (fx = {fx}, fy = {fy}): is the camera calibrated?"
    )]
    NoFocalLength { topic: String, fx: f64, fy: f64 },
}

/// A decoded `sensor_msgs/msg/Image`.
#[derive(Debug, Clone)]
pub struct ImageMsg {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    pub encoding: String,
    pub big_endian: bool,
    pub step: usize,
    pub data: Vec<u8>,
}

impl ImageMsg {
    /// Reads an Image message of `topic`; the data must hold `step` x `height` bytes.
    pub fn parse(msg: &Value, topic: &str) -> Result<ImageMsg, MessageError> {
        let dim = |k: &'static str| {
            msg[k]
                .as_u64()
                .filter(|x| *x > 0 && *x <= u32::MAX as u64)
                .ok_or_else(|| MessageError::NoSize {
                    topic: topic.to_string(),
                    field: k,
                })
        };
        let (width, height) = (dim("width")? as u32, dim("height")? as u32);
        let step = msg["step"].as_u64().unwrap_or(0) as usize;
        let data = bytes(&msg["data"], topic)?;
        let encoding = msg["encoding"].as_str().unwrap_or("").trim().to_string();
        let big_endian = msg["is_bigendian"]
            .as_u64()
            .map(|b| b != 0)
            .or_else(|| msg["is_bigendian"].as_bool())
            .unwrap_or(false);
        let img = ImageMsg {
            header: header(msg),
            width,
            height,
            encoding,
            big_endian,
            step,
            data,
        };
        Ok(img)
    }

    /// Row `y` as `row_bytes` bytes (rows may be padded to `step`).
    fn rows(&self, topic: &str, bytes_per_px: usize) -> Result<Vec<&[u8]>, MessageError> {
        let row = self.width as usize * bytes_per_px;
        let step = if self.step == 0 { row } else { self.step };
        if step < row {
            return Err(MessageError::ShortStep {
                topic: topic.to_string(),
                step,
                width: self.width,
                bytes_per_px,
            });
        }
        let need = step * (self.height as usize - 1) + row;
        if self.data.len() < need {
            return Err(MessageError::ShortData {
                topic: topic.to_string(),
                width: self.width,
                height: self.height,
                encoding: self.encoding.clone(),
                need,
                have: self.data.len(),
            });
        }
        Ok((0..self.height as usize)
            .map(|y| &self.data[y * step..y * step + row])
            .collect())
    }

    /// The colour image as RGB (`rgb8`, `bgr8`, `rgba8`, `bgra8`; alpha dropped).
    pub fn to_rgb(&self, topic: &str) -> Result<RgbImage, MessageError> {
        let (n, order) = match self.encoding.as_str() {
            "rgb8" => (3, [0, 1, 2]),
            "bgr8" => (3, [2, 1, 0]),
            "rgba8" => (4, [0, 1, 2]),
            "bgra8" => (4, [2, 1, 0]),
            other => {
                return Err(MessageError::ColourEncoding {
                    topic: topic.to_string(),
                    encoding: other.to_string(),
                });
            }
        };
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize * 3);
        for row in self.rows(topic, n)? {
            for px in row.chunks_exact(n) {
                out.extend_from_slice(&[px[order[0]], px[order[1]], px[order[2]]]);
            }
        }
        RgbImage::from_raw(self.width, self.height, out).ok_or_else(|| MessageError::Buffer {
            topic: topic.to_string(),
        })
    }

    /// The depth image in millimetres (`16UC1` as it is, `32FC1` metres rounded to mm;
    /// NaN, infinite, non-positive and out-of-range values are 0, no reading) and how
    /// many 32FC1 readings were out of the 16-bit range.
    pub fn to_depth_mm(&self, topic: &str) -> Result<(Vec<u16>, usize), MessageError> {
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize);
        let mut out_of_range = 0;
        match self.encoding.as_str() {
            "16UC1" => {
                for row in self.rows(topic, 2)? {
                    out.extend(row.chunks_exact(2).map(|b| {
                        if self.big_endian {
                            u16::from_be_bytes([b[0], b[1]])
                        } else {
                            u16::from_le_bytes([b[0], b[1]])
                        }
                    }));
                }
            }
            "32FC1" => {
                for row in self.rows(topic, 4)? {
                    for b in row.chunks_exact(4) {
                        let b = [b[0], b[1], b[2], b[3]];
                        let m = if self.big_endian {
                            f32::from_be_bytes(b)
                        } else {
                            f32::from_le_bytes(b)
                        } as f64;
                        let mm = (m / DEPTH_SCALE_M).round();
                        out.push(if !(mm.is_finite() && mm > 0.0) {
                            0
                        } else if mm > u16::MAX as f64 {
                            out_of_range += 1;
                            0
                        } else {
                            mm as u16
                        });
                    }
                }
            }
            other => {
                return Err(MessageError::DepthEncoding {
                    topic: topic.to_string(),
                    encoding: other.to_string(),
                });
            }
        }
        Ok((out, out_of_range))
    }
}

/// `sensor_msgs/msg/CameraInfo`: the pinhole of `k` (row-major 3x3), the size, and
/// whether a distortion is given.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfoMsg {
    pub header: Header,
    pub intrinsics: CameraIntrinsics,
    /// Non-zero distortion coefficients (the scene format assumes rectified images).
    pub distortion: Vec<f64>,
}

impl CameraInfoMsg {
    pub fn parse(msg: &Value, topic: &str) -> Result<CameraInfoMsg, MessageError> {
        let k: Vec<f64> = msg
            .get("k")
            .or_else(|| msg.get("K"))
            .and_then(Value::as_array)
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_default();
        if k.len() != 9 {
            return Err(MessageError::NoMatrix {
                topic: topic.to_string(),
                numbers: k.len(),
            });
        }
        let dim = |key: &str| msg[key].as_u64().unwrap_or(0) as u32;
        let intrinsics = CameraIntrinsics {
            width: dim("width"),
            height: dim("height"),
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
        };
        if !(intrinsics.fx.is_finite()
            && intrinsics.fx > 0.0
            && intrinsics.fy.is_finite()
            && intrinsics.fy > 0.0
            && intrinsics.cx.is_finite()
            && intrinsics.cy.is_finite())
        {
            return Err(MessageError::NoFocalLength {
                topic: topic.to_string(),
                fx: k[0],
                fy: k[4],
            });
        }
        let distortion: Vec<f64> = msg
            .get("d")
            .or_else(|| msg.get("D"))
            .and_then(Value::as_array)
            .map(|a| a.iter().filter_map(Value::as_f64).collect())
            .unwrap_or_default();
        Ok(CameraInfoMsg {
            header: header(msg),
            intrinsics,
            distortion: if distortion.iter().any(|d| *d != 0.0) {
                distortion
            } else {
                Vec::new()
            },
        })
    }
}

/// One `geometry_msgs/msg/TransformStamped` of a TFMessage: `t_parent_child` maps
/// child-frame points into the parent frame.
#[derive(Debug, Clone, PartialEq)]
pub struct TfEdge {
    pub parent: String,
    pub child: String,
    pub stamp_ns: i64,
    pub t_parent_child: Isometry3<f64>,
}

/// The transforms of a TFMessage; malformed entries are skipped.
pub fn tf_edges(msg: &Value) -> Vec<TfEdge> {
    let Some(list) = msg["transforms"].as_array() else {
        return Vec::new();
    };
    list.iter()
        .filter_map(|t| {
            let h = header(t);
            let child = frame_name(t["child_frame_id"].as_str()?);
            let tr = &t["transform"]["translation"];
            let ro = &t["transform"]["rotation"];
            let f = |v: &Value, k: &str| v.get(k).and_then(Value::as_f64);
            let (x, y, z) = (f(tr, "x")?, f(tr, "y")?, f(tr, "z")?);
            let q = Quaternion::new(f(ro, "w")?, f(ro, "x")?, f(ro, "y")?, f(ro, "z")?);
            let ok = [x, y, z].iter().all(|v| v.is_finite())
                && q.coords.iter().all(|v| v.is_finite())
                && q.norm() > 1e-6;
            (ok && !h.frame_id.is_empty() && !child.is_empty()).then(|| TfEdge {
                parent: h.frame_id,
                child,
                stamp_ns: h.stamp_ns,
                t_parent_child: Isometry3::from_parts(
                    Translation3::new(x, y, z),
                    UnitQuaternion::from_quaternion(q),
                ),
            })
        })
        .collect()
}

/// The boxes of a `vision_msgs/msg/Detection2DArray` as scene objects (label: the best
/// hypothesis' `class_id`, ROS 2 Humble and later, or `id`, Foxy), clamped to the
/// image; a detection without a label or with an empty box is skipped.
pub fn detections(msg: &Value, width: u32, height: u32) -> Vec<SceneObject> {
    let Some(list) = msg["detections"].as_array() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for d in list {
        let bb = &d["bbox"];
        let c = if bb["center"].get("position").is_some() {
            &bb["center"]["position"]
        } else {
            &bb["center"]
        };
        let (Some(cx), Some(cy), Some(sx), Some(sy)) = (
            c["x"].as_f64(),
            c["y"].as_f64(),
            bb["size_x"].as_f64(),
            bb["size_y"].as_f64(),
        ) else {
            continue;
        };
        let best = d["results"].as_array().and_then(|r| {
            r.iter().max_by(|a, b| {
                let s = |h: &Value| {
                    h["hypothesis"]["score"]
                        .as_f64()
                        .or_else(|| h["score"].as_f64())
                        .unwrap_or(0.0)
                };
                s(a).total_cmp(&s(b))
            })
        });
        let label = best
            .and_then(|h| {
                h["hypothesis"]["class_id"]
                    .as_str()
                    .or_else(|| h["id"].as_str())
            })
            .map(str::trim)
            .filter(|l| !l.is_empty());
        let Some(label) = label else { continue };
        let clamp = |v: f64, hi: u32| v.round().clamp(0.0, hi as f64) as u32;
        let b = PixelBox {
            x1: clamp(cx - sx / 2.0, width),
            y1: clamp(cy - sy / 2.0, height),
            x2: clamp(cx + sx / 2.0, width),
            y2: clamp(cy + sy / 2.0, height),
        };
        if b.validate(width, height).is_err() {
            continue;
        }
        out.push(SceneObject {
            id: out.len() as u32 + 1,
            label: label.to_string(),
            attributes: Vec::new(),
            bbox: b,
        });
    }
    out
}
