//! What is drawn for each message, on the log thread.

use std::time::Duration;

use image::RgbImage;
use nalgebra::{Isometry3, Point3};
use serde_json::Value;

mod arm;
mod marks;
mod plan;

pub use plan::LearnedDrawing;

use super::to_world;
use crate::arm::{BaseFrame, FrameSource};
use crate::cloud;
use crate::cloud::DepthBand;
use crate::grasp::gripper::GripperProfile;
use crate::scene::{PixelBox, Scene};
use crate::vlm::verdict::{Verdict, VerdictBody, VerdictKind};

/// Edge of the voxels the logged cloud is thinned to, metres (a viewer does not need
/// every pixel; the planner's own cloud is 3 mm).
const POINTS_VOXEL_M: f64 = 0.004;

/// One gripper pose to draw: pose in the camera frame, jaw gap and score.
#[derive(Debug, Clone)]
pub struct GraspWire {
    pub t_cam_grasp: Isometry3<f64>,
    pub width_m: f64,
    pub score: f64,
}

/// The sim arm at the grasp's waypoints, in its base frame.
#[derive(Debug, Clone)]
pub struct ArmDrawing {
    /// Camera pose in the arm's base frame inverted: where the base sits in the camera
    /// frame (the calibration, or the frame assumed from the table).
    pub t_cam_base: Isometry3<f64>,
    /// (waypoint name, polyline base -> joints -> flange -> TCP), metres, base frame.
    pub links_base_m: Vec<(String, Vec<Point3<f64>>)>,
    /// The TCP's path through the waypoints, metres, base frame.
    pub tcp_path_base_m: Vec<Point3<f64>>,
    /// The frame is assumed (no calibration): drawn, and labelled so.
    pub assumed_frame: bool,
}

/// A plan, ready to draw: best grasp first.
#[derive(Debug, Clone)]
pub struct PlanDrawing {
    /// The scene it was planned on (a plan that arrives after a scene change is dropped).
    pub scene: String,
    pub grasps: Vec<GraspWire>,
    pub gripper: GripperProfile,
    /// Why there is no grasp.
    pub reason: Option<String>,
    pub arm: Option<ArmDrawing>,
    /// The learned planner's view (planner `cgn`).
    pub learned: Option<LearnedDrawing>,
    /// The base frame the plan was made in (the session's `Proposal::base`, the very
    /// value the confirm card shows): the log's world frame from this plan on.
    pub base: Option<BaseFrame>,
}

impl PlanDrawing {
    /// The drawing of a planner outcome (no arm) made in the base frame `base`.
    pub fn of(
        scene: &Scene,
        outcome: &crate::grasp::PlanOutcome,
        gripper: &GripperProfile,
        base: Option<BaseFrame>,
    ) -> PlanDrawing {
        PlanDrawing {
            scene: scene.name().to_string(),
            grasps: outcome
                .candidates
                .iter()
                .map(|g| GraspWire {
                    t_cam_grasp: g.t_cam_grasp,
                    width_m: g.width_m,
                    score: g.score,
                })
                .collect(),
            gripper: gripper.clone(),
            reason: outcome.reason(),
            arm: None,
            learned: outcome.learned.as_deref().map(LearnedDrawing::of),
            base,
        }
    }
}

pub(super) struct Logger {
    rec: rerun::RecordingStream,
    scene_index: i64,
    turn: i64,
    /// The current scene: its name, cloud and the world frame it is drawn in.
    scene: Option<SceneInWorld>,
    /// The arm base of the last plan drawn on this scene, in the world frame.
    t_world_base: Option<Isometry3<f64>>,
    /// The 3D view's eye in the blueprint (`None`: the viewer's own).
    eye: Option<super::eye::Eye>,
    /// The current scene's image, pixels (width, height).
    image_size: Option<(u32, u32)>,
}

/// The scene on screen and the world frame of the log.
struct SceneInWorld {
    name: String,
    /// The camera pose in the world frame.
    t_world_cam: Isometry3<f64>,
    /// Where the world frame came from: a base frame, or `None` for the camera frame
    /// (a scene without `camera_to_base`, before its first plan).
    world: Option<FrameSource>,
    /// The logged cloud in the camera frame and its colours, to log again when the
    /// world frame changes.
    cloud_cam_m: Vec<Point3<f64>>,
    colours: Vec<rerun::Color>,
}

fn rgb(c: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(c[0], c[1], c[2])
}

/// Red (0) through yellow to green (1).
fn score_colour(score: f64) -> rerun::Color {
    let s = score.clamp(0.0, 1.0);
    let r = (255.0 * (1.0 - s).min(0.5) * 2.0) as u8;
    let g = (255.0 * s.min(0.5) * 2.0) as u8;
    rgb([r, g, 40])
}

fn verdict_colour(kind: VerdictKind) -> rerun::Color {
    match kind {
        VerdictKind::Grasp => rgb([40, 220, 90]),
        VerdictKind::Clarify => rgb([240, 200, 40]),
        VerdictKind::Erroneous => rgb([230, 70, 60]),
        VerdictKind::Irrelevant => rgb([140, 140, 140]),
    }
}

impl Logger {
    pub(super) fn new(rec: rerun::RecordingStream, eye: Option<super::eye::Eye>) -> Logger {
        Logger {
            rec,
            scene_index: 0,
            turn: 0,
            scene: None,
            t_world_base: None,
            eye,
            image_size: None,
        }
    }

    /// Points the 3D view's eye at the grasp at `o` (world frame): from the camera's
    /// side, a third of the way from the grasp to the camera and 0.15 m above, so the
    /// target, the gripper and the table around them fill the view.
    fn look_at_grasp(&mut self, t_world_cam: &Isometry3<f64>, o: &nalgebra::Vector3<f64>) {
        let Some(eye) = self.eye.as_mut() else {
            return;
        };
        let z_up = self.scene.as_ref().is_some_and(|s| s.world.is_some());
        let up = if z_up {
            nalgebra::Vector3::z()
        } else {
            // The camera frame: y down.
            -nalgebra::Vector3::y()
        };
        let cam = t_world_cam.translation.vector;
        let p = o + (cam - o) / 3.0 + up * 0.15;
        let f = |v: nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        eye.look_at(&self.rec, f(p), f(*o), f(up));
    }

    fn set_time(&self) {
        self.rec.set_time_sequence("scene", self.scene_index);
        self.rec.set_time_sequence("turn", self.turn);
    }

    /// Logging errors are the SDK's (a closed sink): never the session's problem.
    fn log<AS: ?Sized + rerun::AsComponents>(&self, path: &str, what: &AS) {
        let _ = self.rec.log(path, what);
    }

    fn clear_turn(&self) {
        self.log("world/camera/image/detections", &rerun::Clear::flat());
        self.log("world/grasp", &rerun::Clear::recursive());
        self.log("world/arm", &rerun::Clear::recursive());
    }

    pub(super) fn scene(&mut self, index: usize, scene: &Scene, color: &RgbImage) {
        self.scene_index = index as i64;
        self.set_time();
        self.clear_turn();
        let (t_world_cam, world) = match scene.t_base_cam {
            Some(t) => (t, Some(FrameSource::Scene)),
            None => (Isometry3::identity(), None),
        };
        self.t_world_base = None;
        let cam = scene.camera();
        self.image_size = Some((cam.width, cam.height));
        // The last frame's marks go with it (a frame without labels logs its own next).
        self.log("world/camera/image/marks", &rerun::Clear::recursive());
        self.log(
            "world/camera/image",
            &rerun::Pinhole::from_focal_length_and_resolution(
                [cam.fx as f32, cam.fy as f32],
                [cam.width as f32, cam.height as f32],
            )
            .with_principal_point([cam.cx as f32, cam.cy as f32])
            .with_image_plane_distance(0.1),
        );
        self.log(
            "world/camera/image/rgb",
            &rerun::Image::from_rgb24(color.as_raw().clone(), [color.width(), color.height()]),
        );
        let d = &scene.depth;
        let bytes: Vec<u8> = d.raw.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.log(
            "world/camera/image/depth",
            &rerun::DepthImage::from_gray16(bytes, [d.width, d.height])
                .with_meter((1.0 / d.scale_m) as f32),
        );
        // The whole image, every second pixel, thinned to voxels and coloured.
        let full = PixelBox {
            x1: 0,
            y1: 0,
            x2: d.width,
            y2: d.height,
        };
        let cloud = cloud::voxel_downsample(
            &cloud::deproject(d, cam, full, 2, &DepthBand::default()),
            POINTS_VOXEL_M,
        );
        let colours: Vec<rerun::Color> = cloud
            .pixel
            .iter()
            .map(|&(u, v)| {
                if u < color.width() && v < color.height() {
                    rgb(color.get_pixel(u, v).0)
                } else {
                    rgb([128, 128, 128])
                }
            })
            .collect();
        self.scene = Some(SceneInWorld {
            name: scene.name().to_string(),
            t_world_cam,
            world,
            cloud_cam_m: cloud.p_cam_m,
            colours,
        });
        self.log_world();
        self.log(
            "chat",
            &rerun::TextLog::new(format!(
                "scene {}: {} ({}x{}, {})",
                index + 1,
                scene.name(),
                cam.width,
                cam.height,
                world_words(world)
            ))
            .with_level(rerun::TextLogLevel::INFO),
        );
    }

    /// The world frame of the current scene: its view coordinates, the camera's pose in
    /// it, the scene's cloud and the frame's axes, labelled with where it came from.
    fn log_world(&self) {
        let Some(s) = &self.scene else {
            return;
        };
        self.log(
            "world",
            &if s.world.is_some() {
                rerun::ViewCoordinates::RIGHT_HAND_Z_UP()
            } else {
                rerun::ViewCoordinates::RDF()
            },
        );
        let t = s.t_world_cam.translation.vector;
        let q = s.t_world_cam.rotation.coords; // (i, j, k, w)
        self.log(
            "world/camera",
            &rerun::Transform3D::from_translation([t.x as f32, t.y as f32, t.z as f32])
                .with_quaternion(rerun::Quaternion::from_xyzw([
                    q.x as f32, q.y as f32, q.z as f32, q.w as f32,
                ])),
        );
        let positions: Vec<[f32; 3]> = s
            .cloud_cam_m
            .iter()
            .map(|p| to_world(&s.t_world_cam, p))
            .collect();
        self.log_points(positions, s.colours.clone());
        let axis_m = 0.1;
        self.log(
            "world/frame",
            &rerun::Arrows3D::from_vectors([
                [axis_m, 0.0, 0.0],
                [0.0, axis_m, 0.0],
                [0.0, 0.0, axis_m],
            ])
            .with_colors([rgb([230, 70, 60]), rgb([40, 220, 90]), rgb([60, 120, 255])])
            .with_labels(["x".to_string(), "y".to_string(), world_words(s.world)]),
        );
    }

    /// The cloud on `world/points`: the scene's (RGB) or the network's (confidence).
    fn log_points(&self, positions: Vec<[f32; 3]>, colours: Vec<rerun::Color>) {
        self.log(
            "world/points",
            &rerun::Points3D::new(positions)
                .with_colors(colours)
                .with_radii([rerun::Radius::new_scene_units(0.0015)]),
        );
    }

    pub(super) fn turn(&mut self, turn: u64, instruction: &str) {
        self.turn = turn as i64;
        self.set_time();
        self.clear_turn();
        self.log(
            "chat",
            &rerun::TextLog::new(format!("turn {turn}: operator: {instruction}"))
                .with_level(rerun::TextLogLevel::INFO),
        );
    }

    pub(super) fn verdict(&mut self, turn: u64, v: &Verdict) {
        self.turn = turn as i64;
        self.set_time();
        let kind = v.kind().as_str();
        let target = v.target().unwrap_or("?");
        let boxes: Vec<(PixelBox, String)> = match &v.body {
            VerdictBody::Grasp { box_px, .. } => vec![(*box_px, format!("{target} · {kind}"))],
            VerdictBody::Clarify { candidates, .. } => candidates
                .iter()
                .enumerate()
                .map(|(i, b)| (*b, format!("{} · {kind} {}", target, i + 1)))
                .collect(),
            _ => Vec::new(),
        };
        if boxes.is_empty() {
            self.log("world/camera/image/detections", &rerun::Clear::flat());
        } else {
            self.log(
                "world/camera/image/detections",
                &rerun::Boxes2D::from_mins_and_sizes(
                    boxes.iter().map(|(b, _)| [b.x1 as f32, b.y1 as f32]),
                    boxes
                        .iter()
                        .map(|(b, _)| [b.width() as f32, b.height() as f32]),
                )
                .with_labels(boxes.iter().map(|(_, l)| l.clone()))
                .with_colors(std::iter::repeat_n(verdict_colour(v.kind()), boxes.len())),
            );
        }
        let mut line = format!("turn {turn}: {}: {}", kind.to_uppercase(), v.reply);
        if let Some(b) = v.box_px() {
            line += &format!(" [box {}, {}, {}, {}]", b.x1, b.y1, b.x2, b.y2);
        }
        if let Some(n) = &v.note {
            line += &format!(" (note: {n})");
        }
        let level = match v.kind() {
            VerdictKind::Erroneous => rerun::TextLogLevel::WARN,
            _ => rerun::TextLogLevel::INFO,
        };
        self.log("chat", &rerun::TextLog::new(line).with_level(level));
    }

    /// A transcript record as one `chat` line: its kind, then its fields.
    pub(super) fn chat(&mut self, v: &Value) {
        let kind = v.get("kind").and_then(Value::as_str).unwrap_or("event");
        // Turns, verdicts and plans have their own richer lines.
        if matches!(kind, "turn" | "verdict" | "scene") {
            return;
        }
        self.set_time();
        let mut fields = Vec::new();
        if let Some(o) = v.as_object() {
            for (k, x) in o {
                if matches!(k.as_str(), "kind" | "time" | "scene" | "plan" | "raw") {
                    continue;
                }
                fields.push(format!("{k}={}", truncate(&compact(x), 240)));
            }
        }
        let level = match kind {
            "halt" | "confirm_refused" | "card_voided" | "card_expired" => {
                rerun::TextLogLevel::WARN
            }
            "error" => rerun::TextLogLevel::ERROR,
            _ => rerun::TextLogLevel::INFO,
        };
        self.log(
            "chat",
            &rerun::TextLog::new(format!("{kind}: {}", fields.join(" "))).with_level(level),
        );
    }

    /// Waits at most `timeout` for the sink to take what was logged. (Dropping the
    /// logger closes the stream: a file sink writes its footer then; a gRPC sink with
    /// nothing to talk to may take seconds.)
    pub(super) fn flush(&self, timeout: Duration) {
        let _ = self.rec.flush_with_timeout(timeout);
    }
}

/// What the log's world frame is, for labels and the chat.
fn world_words(world: Option<FrameSource>) -> String {
    match world {
        Some(FrameSource::Assumed) => {
            "base frame ASSUMED from the table plane (z up from the fitted table)".into()
        }
        Some(source) => format!("base frame: {source} (z up)"),
        None => "camera frame (no base frame before the first plan)".into(),
    }
}

/// Base-frame points (metres) in the log's world frame.
fn in_world(t_world_base: &Isometry3<f64>, pts: &[Point3<f64>]) -> Vec<[f32; 3]> {
    pts.iter().map(|q| to_world(t_world_base, q)).collect()
}

/// A JSON value for a text line: strings bare, numbers to 0.1 mm / 0.0001 rad.
fn compact(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            let s = format!("{x:.4}");
            let s = s.trim_end_matches('0').trim_end_matches('.');
            if s == "-0" { "0".into() } else { s.to_string() }
        }
        Value::Array(a) => format!("[{}]", a.iter().map(compact).collect::<Vec<_>>().join(", ")),
        other => other.to_string(),
    }
}

fn truncate(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(max).collect();
        t.push('…');
        t
    }
}

#[cfg(test)]
mod tests;
