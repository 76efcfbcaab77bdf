//! Synthetic scenes of primitive objects (boxes, cylinders, spheres) on a table, ray
//! cast (parry3d for boxes and balls) and written in the `qwengrasp-scene/1` format with
//! masks and labels.
//!
//! Why: the planner tests need fixtures whose geometry is known exactly (every depth
//! pixel is the analytic surface, rounded to 1 mm), so checks like "the top face is at
//! the box's height" can be made to sub-millimetre tolerances. Rendering is
//! deterministic (no noise, no randomness), so the PNGs are reproducible and small.
//!
//! Precision: parry3d is f32, so each ray is moved, in f64, into the shape's own frame
//! and up to its bounding sphere before the f32 cast; the f32 coordinates are then of
//! the object's size (centimetres) and cuboid and ball hits (closed form in parry) are
//! exact to micrometres. Cylinders are intersected in closed form here, in f64:
//! parry's `Cylinder` ray cast is GJK-based, and its tolerance put rim and silhouette
//! pixels of a 3 cm can 0.7 to 11 mm off the true surface.

mod presets;

use image::RgbImage;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use parry3d::math::Vec3 as PVec3;
use parry3d::query::{Ray, RayCast, RayIntersection};
use parry3d::shape::{Ball, Cuboid};

use crate::scene::{CameraIntrinsics, PixelBox, SCENE_FORMAT, SceneMeta, SceneObject};

pub use presets::{presets, write_presets};

/// Depth unit written to `depth.png` (metres per raw unit): millimetres, as RealSense.
pub const DEPTH_SCALE_M: f64 = 0.001;
/// Objects with fewer visible mask pixels are left out of `objects` (too occluded to
/// name or box reliably), as the graspsim harness does.
pub const MIN_VISIBLE_PX: usize = 50;
/// Side of the square table (metres), centred under the objects' mean position.
pub const TABLE_SIZE_M: f64 = 1.2;
/// Side of one checker square of the table texture (metres): gives the colour image
/// some texture without making the PNGs large.
pub const CHECKER_M: f64 = 0.05;
/// Colour of pixels whose ray misses everything (depth 0 there).
pub const BACKGROUND_RGB: [u8; 3] = [28, 30, 36];
/// Written to `scene.json`'s `source`.
pub const SOURCE: &str = "qwengrasp synth (project's own renderer)";

const AMBIENT: f64 = 0.35;
const DIFFUSE: f64 = 0.65;

/// A primitive in its object frame: centred at the origin, upright along local z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    Cuboid {
        half_extents_m: [f64; 3],
    },
    /// Axis along the object's local z.
    Cylinder {
        radius_m: f64,
        half_height_m: f64,
    },
    Sphere {
        radius_m: f64,
    },
}

impl Primitive {
    /// Distance from the centre down to the lowest point when upright (local z down).
    pub fn half_height_m(&self) -> f64 {
        match *self {
            Primitive::Cuboid { half_extents_m } => half_extents_m[2],
            Primitive::Cylinder { half_height_m, .. } => half_height_m,
            Primitive::Sphere { radius_m } => radius_m,
        }
    }

    /// Full height when upright on the table (top at this base z).
    pub fn height_m(&self) -> f64 {
        2.0 * self.half_height_m()
    }

    /// Radius of the bounding sphere about the centre (for culling rays).
    pub fn bounding_radius_m(&self) -> f64 {
        match *self {
            Primitive::Cuboid { half_extents_m: h } => {
                (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt()
            }
            Primitive::Cylinder {
                radius_m,
                half_height_m,
            } => radius_m.hypot(half_height_m),
            Primitive::Sphere { radius_m } => radius_m,
        }
    }

    /// Signed distance (metres) of a point in the object frame to the surface: negative
    /// inside. Used to check rendered depth against the exact geometry.
    pub fn signed_distance_m(&self, p_obj: &Point3<f64>) -> f64 {
        match *self {
            Primitive::Cuboid { half_extents_m: h } => {
                let q = Vector3::new(
                    p_obj.x.abs() - h[0],
                    p_obj.y.abs() - h[1],
                    p_obj.z.abs() - h[2],
                );
                let outside = q.map(|c| c.max(0.0)).norm();
                let inside = q.max().min(0.0);
                outside + inside
            }
            Primitive::Cylinder {
                radius_m,
                half_height_m,
            } => {
                let dr = p_obj.x.hypot(p_obj.y) - radius_m;
                let dz = p_obj.z.abs() - half_height_m;
                dr.max(dz).min(0.0) + dr.max(0.0).hypot(dz.max(0.0))
            }
            Primitive::Sphere { radius_m } => p_obj.coords.norm() - radius_m,
        }
    }
}

/// One object of a synthetic scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthObject {
    pub label: String,
    pub attributes: Vec<String>,
    pub shape: Primitive,
    /// Object frame (centre of the primitive) in the base frame.
    pub pose_base: Isometry3<f64>,
    pub rgb: [u8; 3],
}

impl SynthObject {
    /// An upright object standing on the table (lowest point at base z = 0) with its
    /// centre at base (x, y), turned by `yaw_rad` about base z.
    pub fn resting(
        label: impl Into<String>,
        attributes: &[&str],
        shape: Primitive,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        rgb: [u8; 3],
    ) -> SynthObject {
        SynthObject {
            label: label.into(),
            attributes: attributes.iter().map(|s| s.to_string()).collect(),
            shape,
            pose_base: Isometry3::from_parts(
                Translation3::new(x_m, y_m, shape.half_height_m()),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
            ),
            rgb,
        }
    }
}

/// Everything that defines a synthetic scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSpec {
    pub name: String,
    pub camera: CameraIntrinsics,
    /// Camera pose in the base frame (OpenCV camera frame): `p_base = t_base_cam * p_cam`.
    pub t_base_cam: Isometry3<f64>,
    pub table_rgb: [u8; 3],
    pub objects: Vec<SynthObject>,
}

/// A rendered scene, ready for [`crate::scene::write_scene`].
#[derive(Debug, Clone)]
pub struct Rendered {
    pub meta: SceneMeta,
    pub color: RgbImage,
    /// Row-major optical-axis depth in units of `meta.depth_scale`; 0 = nothing hit.
    pub depth_raw: Vec<u16>,
    /// Row-major instance ids: k = `spec.objects[k - 1]`, 0 = table or nothing.
    pub mask: Vec<u16>,
}

/// Camera pose `T_base_cam` at `eye_base` looking at `target_base`, in the OpenCV
/// camera frame (x right, y down, z forward), with the image's "up" toward base +z.
/// Looking straight down, image up is base +x instead (base +z is then undefined).
///
/// Panics if `eye_base == target_base` (no viewing direction).
pub fn look_at(eye_base: Point3<f64>, target_base: Point3<f64>) -> Isometry3<f64> {
    let forward = target_base - eye_base;
    assert!(forward.norm() > 1e-9, "look_at: eye and target coincide");
    let z_cam = forward.normalize();
    let mut x_cam = z_cam.cross(&Vector3::z());
    if x_cam.norm() < 1e-6 {
        x_cam = z_cam.cross(&Vector3::x());
    }
    let x_cam = x_cam.normalize();
    let y_cam = z_cam.cross(&x_cam);
    let rot = Rotation3::from_basis_unchecked(&[x_cam, y_cam, z_cam]);
    Isometry3::from_parts(
        Translation3::from(eye_base.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Eye point `distance_m` from `target_base`, raised `elevation_deg` above the table
/// plane, seen from compass direction `azimuth_deg` (0 = from base +x, 90 = from +y).
fn eye_around(
    target_base: Point3<f64>,
    distance_m: f64,
    elevation_deg: f64,
    azimuth_deg: f64,
) -> Point3<f64> {
    let (el, az) = (elevation_deg.to_radians(), azimuth_deg.to_radians());
    target_base + distance_m * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
}

/// How one primitive is intersected: parry for cuboids and balls, closed form for
/// cylinders (see the module docs).
enum CastShape {
    Cuboid(Cuboid),
    Ball(Ball),
    /// Axis along the frame's z.
    Cylinder {
        radius_m: f64,
        half_height_m: f64,
    },
}

/// One object prepared for casting: its shape, its frame in the base frame, its bound.
struct Caster {
    shape: CastShape,
    t_base_obj: Isometry3<f64>,
    bound_r_m: f64,
}

impl Caster {
    fn new(obj: &SynthObject) -> Caster {
        let shape =
            match obj.shape {
                Primitive::Cuboid { half_extents_m: h } => CastShape::Cuboid(Cuboid::new(
                    PVec3::new(h[0] as f32, h[1] as f32, h[2] as f32),
                )),
                Primitive::Cylinder {
                    radius_m,
                    half_height_m,
                } => CastShape::Cylinder {
                    radius_m,
                    half_height_m,
                },
                Primitive::Sphere { radius_m } => CastShape::Ball(Ball::new(radius_m as f32)),
            };
        Caster {
            shape,
            t_base_obj: obj.pose_base,
            bound_r_m: obj.shape.bounding_radius_m(),
        }
    }

    /// Ray parameter `t` of the first hit of `o + t d` (base frame) and the outward
    /// surface normal in the base frame.
    fn cast(&self, o_base: &Point3<f64>, d_base: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
        let o = self.t_base_obj.inverse_transform_point(o_base);
        let d = self.t_base_obj.inverse_transform_vector(d_base);
        // Bounding-sphere test in f64; start the cast just outside the sphere.
        let dd = d.norm_squared();
        let t_closest = -o.coords.dot(&d) / dd;
        if t_closest < 0.0 {
            return None;
        }
        let miss2 = (o.coords + d * t_closest).norm_squared();
        let r_m = self.bound_r_m + 1e-3;
        if miss2 >= r_m * r_m {
            return None;
        }
        let half_chord = ((r_m * r_m - miss2) / dd).sqrt();
        let t0 = (t_closest - half_chord).max(0.0);
        let start = o + d * t0;
        let (toi, n_obj) = match &self.shape {
            CastShape::Cuboid(s) => parry_cast(s, &start, &d, 2.0 * half_chord)?,
            CastShape::Ball(s) => parry_cast(s, &start, &d, 2.0 * half_chord)?,
            CastShape::Cylinder {
                radius_m,
                half_height_m,
            } => cast_cylinder(*radius_m, *half_height_m, &start, &d)?,
        };
        let n_base = (self.t_base_obj.rotation * n_obj)
            .try_normalize(1e-12)
            .unwrap_or_else(|| -d_base.normalize());
        Some((t0 + toi, n_base))
    }
}

/// parry's ray cast in the shape's frame (f32; the start point is near the shape).
fn parry_cast(
    shape: &impl RayCast,
    start: &Point3<f64>,
    d: &Vector3<f64>,
    max_toi: f64,
) -> Option<(f64, Vector3<f64>)> {
    let ray = Ray::new(
        PVec3::new(start.x as f32, start.y as f32, start.z as f32),
        PVec3::new(d.x as f32, d.y as f32, d.z as f32),
    );
    let hit: RayIntersection =
        shape.cast_local_ray_and_get_normal(&ray, (max_toi + 1e-6) as f32, true)?;
    let n = Vector3::new(
        hit.normal.x as f64,
        hit.normal.y as f64,
        hit.normal.z as f64,
    );
    Some((hit.time_of_impact as f64, n))
}

/// First hit of `o + t d` (t >= 0) on a solid cylinder along z centred at the origin:
/// the entry into both the infinite cylinder and the slab |z| <= half height.
fn cast_cylinder(
    radius_m: f64,
    half_height_m: f64,
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    // Infinite cylinder x^2 + y^2 <= r^2: a t^2 + b t + c <= 0.
    let a = d.x * d.x + d.y * d.y;
    let b = 2.0 * (o.x * d.x + o.y * d.y);
    let c = o.x * o.x + o.y * o.y - radius_m * radius_m;
    let (t_side_in, t_side_out) = if a < 1e-18 {
        if c > 0.0 {
            return None;
        }
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        // Numerically stable roots.
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let (r1, r2) = (q / a, c / q);
        (r1.min(r2), r1.max(r2))
    };
    let (t_cap_in, t_cap_out) = if d.z.abs() < 1e-18 {
        if o.z.abs() > half_height_m {
            return None;
        }
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        let (t1, t2) = ((-half_height_m - o.z) / d.z, (half_height_m - o.z) / d.z);
        (t1.min(t2), t1.max(t2))
    };
    let t_in = t_side_in.max(t_cap_in);
    let t_out = t_side_out.min(t_cap_out);
    if t_in > t_out || t_in < 0.0 {
        return None;
    }
    let n = if t_cap_in >= t_side_in {
        Vector3::new(0.0, 0.0, -d.z.signum())
    } else {
        let p = o + d * t_in;
        Vector3::new(p.x, p.y, 0.0) / radius_m
    };
    Some((t_in, n))
}

/// Fixed light direction (toward the light) in the base frame: above, a little to the
/// robot's left and behind the objects, so side faces get distinct shades.
fn light_dir_base() -> Vector3<f64> {
    Vector3::new(-0.35, 0.45, 1.0).normalize()
}

fn shade(rgb: [u8; 3], n_base: &Vector3<f64>, texture: f64) -> [u8; 3] {
    let k = (AMBIENT + DIFFUSE * n_base.dot(&light_dir_base()).max(0.0)) * texture;
    rgb.map(|c| (c as f64 * k).round().clamp(0.0, 255.0) as u8)
}

/// Renders a scene: for each pixel centre the nearest hit among the table (plane z = 0,
/// a `TABLE_SIZE_M` square under the objects) and the objects.
pub fn render(spec: &SynthSpec) -> Rendered {
    let cam = spec.camera;
    let (w, h) = (cam.width, cam.height);
    let casters: Vec<Caster> = spec.objects.iter().map(Caster::new).collect();
    let n_obj = spec.objects.len().max(1) as f64;
    let table_c_base = spec.objects.iter().fold(Vector3::zeros(), |acc, o| {
        acc + o.pose_base.translation.vector
    }) / n_obj;
    let half_table_m = TABLE_SIZE_M / 2.0;
    let o_base = Point3::from(spec.t_base_cam.translation.vector);
    let r_base_cam = spec.t_base_cam.rotation;

    let mut color = RgbImage::from_pixel(w, h, image::Rgb(BACKGROUND_RGB));
    let mut depth_raw = vec![0u16; (w * h) as usize];
    let mut mask = vec![0u16; (w * h) as usize];

    for v in 0..h {
        for u in 0..w {
            // Camera-frame direction with z = 1, so the ray parameter is the optical depth.
            let d_cam = Vector3::new(
                (u as f64 - cam.cx) / cam.fx,
                (v as f64 - cam.cy) / cam.fy,
                1.0,
            );
            let d_base = r_base_cam * d_cam;

            let mut best: Option<(f64, u16, [u8; 3])> = None;
            if d_base.z < -1e-12 && o_base.z > 0.0 {
                let t = -o_base.z / d_base.z;
                let p = o_base + d_base * t;
                let (dx, dy) = (p.x - table_c_base.x, p.y - table_c_base.y);
                if dx.abs() <= half_table_m && dy.abs() <= half_table_m {
                    let checker = ((dx / CHECKER_M).floor() as i64
                        + (dy / CHECKER_M).floor() as i64)
                        .rem_euclid(2);
                    let texture = if checker == 0 { 1.0 } else { 0.9 };
                    best = Some((t, 0, shade(spec.table_rgb, &Vector3::z(), texture)));
                }
            }
            for (i, (caster, obj)) in casters.iter().zip(&spec.objects).enumerate() {
                if let Some((t, n_base)) = caster.cast(&o_base, &d_base)
                    && best.is_none_or(|(tb, _, _)| t < tb)
                {
                    best = Some((t, (i + 1) as u16, shade(obj.rgb, &n_base, 1.0)));
                }
            }

            if let Some((z_m, id, rgb)) = best {
                let raw = (z_m / DEPTH_SCALE_M).round();
                let idx = (v * w + u) as usize;
                if raw >= 1.0 && raw <= u16::MAX as f64 {
                    depth_raw[idx] = raw as u16;
                    mask[idx] = id;
                    color.put_pixel(u, v, image::Rgb(rgb));
                }
            }
        }
    }

    let objects = visible_objects(spec, &mask, w);
    let m = spec.t_base_cam.to_homogeneous();
    let camera_to_base: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
    let meta = SceneMeta {
        format: SCENE_FORMAT.to_string(),
        name: spec.name.clone(),
        camera: cam,
        depth_scale: DEPTH_SCALE_M,
        camera_to_base: Some(camera_to_base),
        base_frame: None,
        base_frame_via: None,
        objects,
        source: Some(SOURCE.to_string()),
    };
    Rendered {
        meta,
        color,
        depth_raw,
        mask,
    }
}

/// Objects with at least `MIN_VISIBLE_PX` mask pixels, boxed by their mask's bounds.
fn visible_objects(spec: &SynthSpec, mask: &[u16], width: u32) -> Vec<SceneObject> {
    let n = spec.objects.len();
    // Per id: pixel count, min col, min row, max col, max row.
    let mut stats = vec![(0usize, u32::MAX, u32::MAX, 0u32, 0u32); n + 1];
    for (idx, &id) in mask.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let (u, v) = (idx as u32 % width, idx as u32 / width);
        let s = &mut stats[id as usize];
        *s = (s.0 + 1, s.1.min(u), s.2.min(v), s.3.max(u), s.4.max(v));
    }
    spec.objects
        .iter()
        .enumerate()
        .filter_map(|(i, obj)| {
            let (count, x1, y1, x2, y2) = stats[i + 1];
            (count >= MIN_VISIBLE_PX).then(|| SceneObject {
                id: (i + 1) as u32,
                label: obj.label.clone(),
                attributes: obj.attributes.clone(),
                bbox: PixelBox {
                    x1,
                    y1,
                    x2: x2 + 1,
                    y2: y2 + 1,
                },
            })
        })
        .collect()
}

fn intrinsics(width: u32, height: u32, f_px: f64) -> CameraIntrinsics {
    CameraIntrinsics {
        width,
        height,
        fx: f_px,
        fy: f_px,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
    }
}
