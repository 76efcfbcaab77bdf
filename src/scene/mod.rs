//! Recorded RGB-D scenes in the `qwengrasp-scene/1` directory format
//! (`../shared/spec/scene-format.md`): reading with every validation rule of the
//! spec, writing (for importers and the synthetic renderer), and scene lists.

pub mod graspnet;
mod pixel_box;
mod pixel_mask;
pub mod synth;

pub use pixel_mask::PixelMask;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::{ImageReader, RgbImage};
use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

pub use pixel_box::{BoxError, PixelBox};

/// The only format tag this reader understands.
pub const SCENE_FORMAT: &str = "qwengrasp-scene/1";

/// Errors name the file and the problem, so an operator can fix the recording.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("{path}: {problem}")]
    Invalid { path: PathBuf, problem: String },
    /// The I/O error is part of the message (not a `source`), so `{:#}` chains say it
    /// once.
    #[error("{path}: cannot read: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
}

impl SceneError {
    fn invalid(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        SceneError::Invalid {
            path: path.into(),
            problem: problem.into(),
        }
    }
}

/// Pinhole intrinsics in pixels, OpenCV convention (x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    /// Camera-frame point (metres) of pixel centre (u, v) at optical-axis depth `z_m`:
    /// the pixel's ray (at z = 1) scaled by the depth, computed in that order so a pass
    /// over an image can compute each row's and column's ray once and get the same bits.
    #[inline]
    pub fn deproject(&self, u_px: f64, v_px: f64, z_m: f64) -> Point3<f64> {
        let (rx, ry) = self.ray(u_px, v_px);
        Point3::new(rx * z_m, ry * z_m, z_m)
    }

    /// The ray through pixel centre (u, v) at z = 1 (x and y; camera frame).
    #[inline]
    pub fn ray(&self, u_px: f64, v_px: f64) -> (f64, f64) {
        ((u_px - self.cx) / self.fx, (v_px - self.cy) / self.fy)
    }

    /// Pixel (u, v) of a camera-frame point; `None` behind the camera.
    #[inline]
    pub fn project(&self, p_cam: &Point3<f64>) -> Option<(f64, f64)> {
        (p_cam.z > 1e-9).then(|| {
            (
                self.fx * p_cam.x / p_cam.z + self.cx,
                self.fy * p_cam.y / p_cam.z + self.cy,
            )
        })
    }
}

/// One annotated object (ground truth or labels); the planner never reads these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    pub id: u32,
    pub label: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub attributes: Vec<String>,
    #[serde(rename = "box")]
    pub bbox: PixelBox,
}

/// `scene.json` as written on disk.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SceneMeta {
    pub format: String,
    pub name: String,
    pub camera: CameraIntrinsics,
    pub depth_scale: f64,
    /// Row-major 4x4, `p_base = T * p_cam`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_to_base: Option<[[f64; 4]; 4]>,
    /// The tf name of the frame `camera_to_base` is in, when the recording knows it
    /// (a live capture: the arm file's base frame); absent = "the robot base frame" of
    /// the scene format, taken as the arm's. An extension readers of the format ignore.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_frame: Option<String>,
    /// How `camera_to_base` was found (a capture: the tf chain walked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_frame_via: Option<String>,
    #[serde(default)]
    pub objects: Vec<SceneObject>,
    /// Where the recording came from (free text; readers ignore it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// A 16-bit depth image: metres = raw x `scale_m`, 0 = no reading.
#[derive(Debug, Clone)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub raw: Vec<u16>,
    /// Metres per raw unit.
    pub scale_m: f64,
}

impl DepthImage {
    /// Optical-axis depth in metres at pixel (u, v); `None` where there is no reading.
    #[inline]
    pub fn z_m(&self, u: u32, v: u32) -> Option<f64> {
        let r = self.raw[(v * self.width + u) as usize];
        (r != 0).then_some(r as f64 * self.scale_m)
    }
}

/// A loaded scene. The colour image is read on demand: planning needs only depth.
#[derive(Debug, Clone)]
pub struct Scene {
    pub dir: PathBuf,
    pub meta: SceneMeta,
    /// Shared: a plan's cloud keeps it for what it reads at a point's pixel later.
    pub depth: Arc<DepthImage>,
    pub color_path: PathBuf,
    pub mask_path: Option<PathBuf>,
    /// Camera pose in the robot base frame, when the recording knows it.
    pub t_base_cam: Option<Isometry3<f64>>,
}

impl Scene {
    /// Reads and validates a scene folder (every rule of the scene-format spec).
    pub fn load(dir: &Path) -> Result<Scene, SceneError> {
        let json_path = dir.join("scene.json");
        if !dir.is_dir() {
            return Err(SceneError::invalid(dir, not_a_folder(dir)));
        }
        let text = fs::read_to_string(&json_path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                SceneError::invalid(&json_path, "missing: a scene folder needs scene.json")
            }
            _ => SceneError::Io {
                path: json_path.clone(),
                error: e,
            },
        })?;
        let meta: SceneMeta = serde_json::from_str(&text)
            .map_err(|e| SceneError::invalid(&json_path, format!("not valid scene JSON: {e}")))?;
        validate_meta(&meta, &json_path)?;
        let cam = meta.camera;

        let color_path = ["color.png", "color.jpg"]
            .iter()
            .map(|n| dir.join(n))
            .find(|p| p.is_file())
            .ok_or_else(|| {
                SceneError::invalid(
                    dir.join("color.png"),
                    "missing: a scene needs color.png or color.jpg",
                )
            })?;
        let (cw, ch) = image_dims(&color_path)?;
        if (cw, ch) != (cam.width, cam.height) {
            return Err(SceneError::invalid(
                &color_path,
                format!(
                    "image is {cw}x{ch} but scene.json camera says {}x{}",
                    cam.width, cam.height
                ),
            ));
        }

        let depth_path = dir.join("depth.png");
        let depth = read_depth(&depth_path, meta.depth_scale, cam)?;

        let mask_path = dir.join("mask.png");
        let mask_path = if mask_path.is_file() {
            let (mw, mh) = image_dims(&mask_path)?;
            if (mw, mh) != (cam.width, cam.height) {
                return Err(SceneError::invalid(
                    &mask_path,
                    format!(
                        "image is {mw}x{mh} but scene.json camera says {}x{}",
                        cam.width, cam.height
                    ),
                ));
            }
            Some(mask_path)
        } else {
            None
        };

        let t_base_cam = meta
            .camera_to_base
            .map(|m| {
                rigid_from_rows(&m)
                    .map_err(|p| SceneError::invalid(&json_path, format!("camera_to_base: {p}")))
            })
            .transpose()?;

        Ok(Scene {
            dir: dir.to_path_buf(),
            meta,
            depth: Arc::new(depth),
            color_path,
            mask_path,
            t_base_cam,
        })
    }

    pub fn camera(&self) -> &CameraIntrinsics {
        &self.meta.camera
    }

    pub fn name(&self) -> &str {
        &self.meta.name
    }

    /// Decodes the colour image (for display and the vision-language model).
    pub fn load_color(&self) -> Result<RgbImage, SceneError> {
        let img = open_image(&self.color_path)?;
        Ok(img.to_rgb8())
    }

    /// Decodes `mask.png` into instance ids (ground truth; never used by the planner).
    pub fn load_mask(&self) -> Result<Option<Vec<u16>>, SceneError> {
        let Some(p) = &self.mask_path else {
            return Ok(None);
        };
        let img = open_image(p)?;
        Ok(Some(img.to_luma16().into_raw()).map(|v| {
            // 8-bit masks are widened by `image` (k -> k * 257): undo that.
            if matches!(img.color(), image::ColorType::L8 | image::ColorType::La8) {
                v.into_iter().map(|x| x / 257).collect()
            } else {
                v
            }
        }))
    }
}

fn validate_meta(meta: &SceneMeta, json_path: &Path) -> Result<(), SceneError> {
    if meta.format != SCENE_FORMAT {
        return Err(SceneError::invalid(
            json_path,
            format!(
                "unknown format '{}' (this reader knows '{SCENE_FORMAT}')",
                meta.format
            ),
        ));
    }
    let c = &meta.camera;
    if !(c.fx.is_finite() && c.fx > 0.0 && c.fy.is_finite() && c.fy > 0.0) {
        return Err(SceneError::invalid(
            json_path,
            format!(
                "camera focal lengths must be positive (fx = {}, fy = {})",
                c.fx, c.fy
            ),
        ));
    }
    if c.width == 0 || c.height == 0 || !c.cx.is_finite() || !c.cy.is_finite() {
        return Err(SceneError::invalid(
            json_path,
            "camera width/height/cx/cy are invalid",
        ));
    }
    if !(meta.depth_scale.is_finite() && meta.depth_scale > 0.0) {
        return Err(SceneError::invalid(
            json_path,
            format!("depth_scale must be positive, got {}", meta.depth_scale),
        ));
    }
    for o in &meta.objects {
        o.bbox.validate(c.width, c.height).map_err(|p| {
            SceneError::invalid(json_path, format!("object {} ('{}'): {p}", o.id, o.label))
        })?;
    }
    Ok(())
}

/// Why a 4x4 is not a rigid transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigidError {
    #[error("the matrix has non-finite entries")]
    NotFinite,
    #[error(
        "the matrix is not a rigid transform (|R^T R - I| = {ortho_err:.2e}, det R = {det:.4}, last row {last:?})"
    )]
    NotRigid {
        ortho_err: f64,
        det: f64,
        last: [f64; 4],
    },
}

/// A row-major 4x4 that must be a rigid transform (orthonormal rotation, det +1, last
/// row 0 0 0 1); anything else would silently distort every grasp sent to the arm.
pub fn rigid_from_rows(m: &[[f64; 4]; 4]) -> Result<Isometry3<f64>, RigidError> {
    let mat = Matrix4::from_fn(|r, c| m[r][c]);
    if mat.iter().any(|x| !x.is_finite()) {
        return Err(RigidError::NotFinite);
    }
    let r: Matrix3<f64> = mat.fixed_view::<3, 3>(0, 0).into_owned();
    let ortho_err = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    let last = [m[3][0], m[3][1], m[3][2], m[3][3]];
    if ortho_err > 1e-3 || (det - 1.0).abs() > 1e-3 || last != [0.0, 0.0, 0.0, 1.0] {
        return Err(RigidError::NotRigid {
            ortho_err,
            det,
            last,
        });
    }
    let rot = Rotation3::from_matrix(&r);
    Ok(Isometry3::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// An image reader with its format guessed from the content; a missing file is
/// reported as missing, not as an I/O failure.
fn image_reader(p: &Path) -> Result<ImageReader<std::io::BufReader<std::fs::File>>, SceneError> {
    let io = |e: std::io::Error| SceneError::Io {
        path: p.to_path_buf(),
        error: e,
    };
    ImageReader::open(p)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => {
                SceneError::invalid(p, "missing: required by the scene format")
            }
            _ => io(e),
        })?
        .with_guessed_format()
        .map_err(io)
}

fn open_image(p: &Path) -> Result<image::DynamicImage, SceneError> {
    image_reader(p)?
        .decode()
        .map_err(|e| SceneError::invalid(p, format!("cannot decode: {e}")))
}

fn image_dims(p: &Path) -> Result<(u32, u32), SceneError> {
    image_reader(p)?
        .into_dimensions()
        .map_err(|e| SceneError::invalid(p, format!("not a readable image: {e}")))
}

fn read_depth(p: &Path, scale_m: f64, cam: CameraIntrinsics) -> Result<DepthImage, SceneError> {
    let img = open_image(p)?;
    let (w, h) = (img.width(), img.height());
    if (w, h) != (cam.width, cam.height) {
        return Err(SceneError::invalid(
            p,
            format!(
                "image is {w}x{h} but scene.json camera says {}x{}",
                cam.width, cam.height
            ),
        ));
    }
    let raw = match img {
        image::DynamicImage::ImageLuma16(g) => g.into_raw(),
        other => {
            return Err(SceneError::invalid(
                p,
                format!(
                    "depth must be a 16-bit single-channel PNG, found {:?}",
                    other.color()
                ),
            ));
        }
    };
    Ok(DepthImage {
        width: w,
        height: h,
        raw,
        scale_m,
    })
}

/// Writes a scene folder (for importers and the synthetic renderer). `depth_raw` and
/// `mask` are row-major `camera.width` x `camera.height`.
pub fn write_scene(
    dir: &Path,
    meta: &SceneMeta,
    color: &RgbImage,
    depth_raw: &[u16],
    mask: Option<&[u16]>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let (w, h) = (meta.camera.width, meta.camera.height);
    anyhow::ensure!(
        color.dimensions() == (w, h),
        "colour image size differs from camera"
    );
    anyhow::ensure!(
        depth_raw.len() == (w * h) as usize,
        "depth size differs from camera"
    );
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    color
        .save(dir.join("color.png"))
        .with_context(|| format!("writing {}", dir.join("color.png").display()))?;
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, depth_raw.to_vec())
        .context("depth buffer")?
        .save(dir.join("depth.png"))
        .with_context(|| format!("writing {}", dir.join("depth.png").display()))?;
    if let Some(m) = mask {
        anyhow::ensure!(m.len() == (w * h) as usize, "mask size differs from camera");
        let max = m.iter().copied().max().unwrap_or(0);
        if max <= 255 {
            let m8: Vec<u8> = m.iter().map(|&x| x as u8).collect();
            image::GrayImage::from_raw(w, h, m8)
                .context("mask buffer")?
                .save(dir.join("mask.png"))?;
        } else {
            image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, m.to_vec())
                .context("mask buffer")?
                .save(dir.join("mask.png"))?;
        }
    }
    fs::write(
        dir.join("scene.json"),
        serde_json::to_string_pretty(meta)? + "\n",
    )
    .with_context(|| format!("writing {}", dir.join("scene.json").display()))?;
    Ok(())
}

/// Why `p` is no scene folder, and what to give instead.
fn not_a_folder(p: &Path) -> &'static str {
    if p.exists() {
        "is a file, not a folder: name a scene folder (the one that holds scene.json)"
    } else {
        "no such folder: name a scene folder (one that holds scene.json)"
    }
}

/// The scenes under `root`: `root` itself if it is a scene, else its sub-folders that
/// hold a `scene.json`, in name order (the order the arrow keys step through).
pub fn scene_list(root: &Path) -> Result<Vec<PathBuf>, SceneError> {
    if root.join("scene.json").is_file() {
        return Ok(vec![root.to_path_buf()]);
    }
    if !root.is_dir() {
        return Err(SceneError::invalid(
            root,
            format!(
                "{}, or a folder of scene folders; without one, `qwengrasp` opens its built-in scenes",
                not_a_folder(root)
            ),
        ));
    }
    let rd = fs::read_dir(root).map_err(|e| SceneError::Io {
        path: root.to_path_buf(),
        error: e,
    })?;
    let mut dirs: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("scene.json").is_file())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(SceneError::invalid(
            root,
            "holds no scene (no scene.json in it or its sub-folders)",
        ));
    }
    Ok(dirs)
}

#[cfg(test)]
mod tests;
