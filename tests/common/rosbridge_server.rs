//! The tests' own rosbridge server side: the WebSocket handshake (tokio-tungstenite's
//! server side), frames written and read on the socket here (checking on the wire that
//! client frames are masked and unfragmented, and pongs answered), and a camera
//! that publishes a fixture scene as rosbridge would (`sensor_msgs/msg/Image`,
//! `CameraInfo`, `tf2_msgs/msg/TFMessage`, `vision_msgs/msg/Detection2DArray`, `uint8[]`
//! as base64).
//!
//! Shared by the tests (`#[path = "common/rosbridge_server.rs"] mod rosbridge_server;`)
//! and `examples/fake_rosbridge_camera.rs`.

// Each test crate that includes this module uses only some of its helpers.
#![allow(dead_code)]

use std::path::Path;
use std::sync::Arc;

use base64::Engine;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::scene::Scene;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::HeaderValue;

/// Server frames: unmasked, FIN, any length.
pub fn server_frame(opcode: u8, payload: &[u8]) -> Vec<u8> {
    let mut f = vec![0x80 | opcode];
    match payload.len() {
        n if n < 126 => f.push(n as u8),
        n if n <= u16::MAX as usize => {
            f.push(126);
            f.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            f.push(127);
            f.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    f.extend_from_slice(payload);
    f
}

/// Reads one client frame: must be masked; returns (opcode, payload).
pub async fn client_frame<R: AsyncReadExt + Unpin>(r: &mut R) -> Option<(u8, Vec<u8>)> {
    let mut h = [0u8; 2];
    r.read_exact(&mut h).await.ok()?;
    assert!(h[0] & 0x80 != 0, "fragmented client frame");
    assert!(h[1] & 0x80 != 0, "client frames must be masked");
    let len = match h[1] & 0x7F {
        126 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b).await.ok()?;
            u16::from_be_bytes(b) as usize
        }
        127 => {
            let mut b = [0u8; 8];
            r.read_exact(&mut b).await.ok()?;
            u64::from_be_bytes(b) as usize
        }
        n => n as usize,
    };
    let mut key = [0u8; 4];
    r.read_exact(&mut key).await.ok()?;
    let mut p = vec![0u8; len];
    r.read_exact(&mut p).await.ok()?;
    for (i, b) in p.iter_mut().enumerate() {
        *b ^= key[i % 4];
    }
    Some((h[0] & 0x0F, p))
}

/// Answers the client's opening handshake with tokio-tungstenite's server side, adding
/// `Server: TornadoServer/6.1` (as rosbridge_server's Tornado does); checks the request
/// (`GET /`, version 13). The frames after it are this module's own, read and written on
/// the socket directly (the client sends nothing before the 101, so tungstenite has read
/// nothing past the request).
pub async fn accept_handshake(sock: &mut TcpStream) {
    let add_server = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
        assert_eq!(req.uri().path(), "/", "{req:?}");
        assert_eq!(
            req.headers()
                .get("sec-websocket-version")
                .map(|v| v.as_bytes()),
            Some(&b"13"[..]),
            "{req:?}"
        );
        resp.headers_mut()
            .insert("server", HeaderValue::from_static("TornadoServer/6.1"));
        Ok(resp)
    };
    tokio_tungstenite::accept_hdr_async(&mut *sock, add_server)
        .await
        .expect("WebSocket handshake");
}

/// Sends one JSON message as a text frame; false when the socket is gone.
pub async fn send_json(sock: &mut TcpStream, v: &Value) -> bool {
    sock.write_all(&server_frame(0x1, v.to_string().as_bytes()))
        .await
        .is_ok()
}

// ---- the camera ----------------------------------------------------------------

pub const COLOR_TOPIC: &str = "/camera/camera/color/image_raw";
pub const DEPTH_TOPIC: &str = "/camera/camera/aligned_depth_to_color/image_raw";
pub const INFO_TOPIC: &str = "/camera/camera/color/camera_info";
pub const DETECTIONS_TOPIC: &str = "/detections";
pub const OPTICAL_FRAME: &str = "camera_color_optical_frame";
/// The colour image's stamp.
pub const STAMP_NS: i64 = 1_765_800_000_123_456_789;

/// What the fake camera publishes and how it misbehaves.
#[derive(Debug, Clone)]
pub struct CameraFeed {
    pub color_encoding: String,
    pub depth_encoding: String,
    /// Depth images, in the order sent: (offset from the colour stamp in ms, whether it
    /// carries the scene's depth; the others carry a constant 1234 mm).
    pub depths: Vec<(f64, bool)>,
    pub publish_depth: bool,
    pub publish_info: bool,
    /// /tf base_link -> camera_link and /tf_static camera_link -> optical frame.
    pub publish_tf: bool,
    /// /tf_static also carries `base_link -> base` (pi about z), the edge
    /// ur_description's `base_link-base_fixed_joint` puts in a UR cell's tree.
    pub ur_base_edge: bool,
    pub publish_detections: bool,
    /// The depth image this much smaller in each direction (a size mismatch).
    pub depth_shrink_px: u32,
    /// The camera info with this width instead.
    pub info_width: Option<u32>,
    /// Send only the colour image, once subscribed to everything, then close the socket.
    pub drop_after_color: bool,
    /// Pad each image row by this many bytes (`step` > width x bytes per pixel).
    pub row_padding: usize,
}

impl Default for CameraFeed {
    fn default() -> Self {
        CameraFeed {
            color_encoding: "rgb8".into(),
            depth_encoding: "16UC1".into(),
            depths: vec![(-40.0, false), (-10.0, true), (30.0, false)],
            publish_depth: true,
            publish_info: true,
            publish_tf: true,
            ur_base_edge: false,
            publish_detections: false,
            depth_shrink_px: 0,
            info_width: None,
            drop_after_color: false,
            row_padding: 0,
        }
    }
}

fn stamp(ns: i64) -> Value {
    json!({"sec": ns.div_euclid(1_000_000_000), "nanosec": ns.rem_euclid(1_000_000_000)})
}

fn header(ns: i64, frame: &str) -> Value {
    json!({"stamp": stamp(ns), "frame_id": frame})
}

fn b64(data: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(data)
}

fn padded(rows: Vec<Vec<u8>>, pad: usize) -> (usize, Vec<u8>) {
    let step = rows.first().map_or(0, |r| r.len()) + pad;
    let mut out = Vec::with_capacity(step * rows.len());
    for r in rows {
        out.extend_from_slice(&r);
        out.extend(std::iter::repeat_n(0xAB, pad));
    }
    (step, out)
}

/// The transform as a `geometry_msgs/msg/TransformStamped`.
fn transform(parent: &str, child: &str, ns: i64, t: &Isometry3<f64>) -> Value {
    let p = t.translation.vector;
    let q = t.rotation.quaternion();
    json!({
        "header": header(ns, parent),
        "child_frame_id": child,
        "transform": {
            "translation": {"x": p.x, "y": p.y, "z": p.z},
            "rotation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
        }
    })
}

/// The messages of one scene, by topic, as rosbridge `publish` ops, in the order a
/// driver would send them.
pub struct Published {
    pub color: Value,
    pub depths: Vec<Value>,
    pub info: Value,
    pub tf: Value,
    pub tf_static: Value,
    pub detections: Value,
}

fn publish(topic: &str, msg: Value) -> Value {
    json!({"op": "publish", "topic": topic, "msg": msg})
}

/// The fixture scene `dir` as the feed publishes it.
pub fn messages(dir: &Path, feed: &CameraFeed) -> Published {
    let scene = Scene::load(dir).unwrap();
    let color = scene.load_color().unwrap();
    let cam = *scene.camera();
    let (w, h) = (cam.width, cam.height);
    let (n, order): (usize, [usize; 3]) = match feed.color_encoding.as_str() {
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        _ => (3, [0, 1, 2]),
    };
    let rows: Vec<Vec<u8>> = (0..h)
        .map(|y| {
            let mut r = Vec::with_capacity(w as usize * n);
            for x in 0..w {
                let p = color.get_pixel(x, y).0;
                let mut px = [p[order[0]], p[order[1]], p[order[2]], 255];
                // A colour encoding the camera does not know: bytes as for rgb8.
                if n == 3 {
                    px[3] = 0;
                }
                r.extend_from_slice(&px[..n]);
            }
            r
        })
        .collect();
    let (step, data) = padded(rows, feed.row_padding);
    let color_msg = json!({
        "header": header(STAMP_NS, OPTICAL_FRAME),
        "height": h, "width": w, "encoding": feed.color_encoding, "is_bigendian": 0,
        "step": step, "data": b64(&data),
    });
    let (dw, dh) = (w - feed.depth_shrink_px, h - feed.depth_shrink_px);
    let depths = feed
        .depths
        .iter()
        .map(|&(offset_ms, real)| {
            let raw = |x: u32, y: u32| {
                if real {
                    scene.depth.raw[(y * w + x) as usize]
                } else {
                    1234
                }
            };
            let rows: Vec<Vec<u8>> = (0..dh)
                .map(|y| {
                    (0..dw)
                        .flat_map(|x| match feed.depth_encoding.as_str() {
                            "32FC1" => ((raw(x, y) as f64 * scene.depth.scale_m) as f32)
                                .to_le_bytes()
                                .to_vec(),
                            _ => raw(x, y).to_le_bytes().to_vec(),
                        })
                        .collect()
                })
                .collect();
            let (step, data) = padded(rows, feed.row_padding);
            let ns = STAMP_NS + (offset_ms * 1e6) as i64;
            publish(
                DEPTH_TOPIC,
                json!({
                    "header": header(ns, OPTICAL_FRAME),
                    "height": dh, "width": dw, "encoding": feed.depth_encoding,
                    "is_bigendian": 0, "step": step, "data": b64(&data),
                }),
            )
        })
        .collect();
    let info = json!({
        "header": header(STAMP_NS, OPTICAL_FRAME),
        "height": h, "width": feed.info_width.unwrap_or(w),
        "distortion_model": "plumb_bob", "d": [0.0, 0.0, 0.0, 0.0, 0.0],
        "k": [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    });
    // camera_to_base split in two at an arbitrary camera_link: base_link -> camera_link
    // on /tf, camera_link -> optical frame on /tf_static, as realsense2_camera and a
    // calibration publisher would.
    let t_base_cam = scene.t_base_cam.unwrap_or_else(Isometry3::identity);
    let t_base_link = Isometry3::from_parts(
        Translation3::new(0.12, -0.34, 0.56),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -0.2),
    );
    let t_link_optical = t_base_link.inverse() * t_base_cam;
    let tf = json!({"transforms": [
        transform("base_link", "camera_link", STAMP_NS, &t_base_link),
        transform("world", "base_link", STAMP_NS, &Isometry3::translation(1.0, 2.0, 0.0)),
    ]});
    let mut statics = vec![transform("camera_link", OPTICAL_FRAME, 0, &t_link_optical)];
    if feed.ur_base_edge {
        let t_link_base = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        );
        statics.push(transform("base_link", "base", 0, &t_link_base));
    }
    let tf_static = json!({ "transforms": statics });
    let detections = json!({
        "header": header(STAMP_NS, OPTICAL_FRAME),
        "detections": scene.meta.objects.iter().map(|o| {
            let b = o.bbox;
            json!({
                "header": header(STAMP_NS, OPTICAL_FRAME),
                "results": [{"hypothesis": {"class_id": o.label, "score": 0.9}}],
                "bbox": {
                    "center": {"position": {"x": (b.x1 + b.x2) as f64 / 2.0, "y": (b.y1 + b.y2) as f64 / 2.0}, "theta": 0.0},
                    "size_x": b.width() as f64, "size_y": b.height() as f64,
                },
            })
        }).collect::<Vec<_>>(),
    });
    Published {
        color: publish(COLOR_TOPIC, color_msg),
        depths,
        info: publish(INFO_TOPIC, info),
        tf: publish("/tf", tf),
        tf_static: publish("/tf_static", tf_static),
        detections: publish(DETECTIONS_TOPIC, detections),
    }
}

/// A fake camera on 127.0.0.1 (port 0: any): every connection gets the feed, each
/// topic's messages once the client subscribes to it. Returns the port.
pub async fn camera_server(dir: &Path, feed: CameraFeed, port: u16) -> u16 {
    let listener = TcpListener::bind(("127.0.0.1", port)).await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let published = Arc::new(messages(dir, &feed));
    let feed = Arc::new(feed);
    tokio::spawn(async move {
        while let Ok((sock, _)) = listener.accept().await {
            let (p, f) = (published.clone(), feed.clone());
            tokio::spawn(serve_camera(sock, p, f));
        }
    });
    port
}

async fn serve_camera(mut sock: TcpStream, p: Arc<Published>, feed: Arc<CameraFeed>) {
    accept_handshake(&mut sock).await;
    while let Some((op, payload)) = client_frame(&mut sock).await {
        match op {
            0x1 => {
                let v: Value = serde_json::from_slice(&payload).expect("JSON text");
                if v["op"] != "subscribe" {
                    continue;
                }
                let topic = v["topic"].as_str().unwrap_or("");
                if feed.drop_after_color {
                    // Once every subscription is in (/tf is the client's last): the
                    // colour image, then the socket goes away.
                    if topic == "/tf" {
                        send_json(&mut sock, &p.color).await;
                        return;
                    }
                    continue;
                }
                let out: Vec<&Value> = match topic {
                    COLOR_TOPIC => vec![&p.color],
                    DEPTH_TOPIC if feed.publish_depth => p.depths.iter().collect(),
                    INFO_TOPIC if feed.publish_info => vec![&p.info],
                    "/tf" if feed.publish_tf => vec![&p.tf],
                    "/tf_static" if feed.publish_tf => vec![&p.tf_static],
                    DETECTIONS_TOPIC if feed.publish_detections => vec![&p.detections],
                    _ => vec![],
                };
                for m in out {
                    if !send_json(&mut sock, m).await {
                        return;
                    }
                }
            }
            0x8 => return,
            _ => {}
        }
    }
}

/// A ROS cell's bridge node for the arm backend: every JSON message it receives goes to
/// the returned channel, and once a pose on a lift topic (a topic whose name has "lift")
/// is in it says `word` on `/qwengrasp/status`, as a node does when the motion ends.
pub async fn cell_node(word: &'static str) -> (u16, tokio::sync::mpsc::UnboundedReceiver<Value>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    tokio::spawn(async move {
        let (mut sock, _) = listener.accept().await.unwrap();
        accept_handshake(&mut sock).await;
        while let Some((op, p)) = client_frame(&mut sock).await {
            if op != 0x1 {
                continue;
            }
            let v: Value = serde_json::from_slice(&p).unwrap();
            let lift =
                v["op"] == "publish" && v["topic"].as_str().is_some_and(|t| t.contains("lift"));
            let _ = tx.send(v);
            if lift {
                let st =
                    json!({"op": "publish", "topic": "/qwengrasp/status", "msg": {"data": word}});
                if !send_json(&mut sock, &st).await {
                    return;
                }
            }
        }
    });
    (port, rx)
}
