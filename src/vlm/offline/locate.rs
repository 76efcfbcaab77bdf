//! Where each labelled object is: box centre, median depth, 3D position (base frame
//! when the scene knows it), physical size, and height above the support plane.

use nalgebra::Point3;

use crate::cloud::fit_support_plane;
use crate::scene::{PixelBox, Scene};

/// Where a labelled object is, from its box and the depth image.
#[derive(Debug, Clone, PartialEq)]
pub struct LocatedObject {
    /// Index into `scene.meta.objects`.
    pub index: usize,
    pub label: String,
    pub bbox: PixelBox,
    /// Box centre, pixels.
    pub centre_px: (f64, f64),
    /// Median optical-axis depth over the central half of the box, metres.
    pub depth_m: Option<f64>,
    /// Deprojected box centre in `frame`, metres.
    pub position_m: Option<Point3<f64>>,
    /// "base" when the scene knows `camera_to_base`, else "camera".
    pub frame: &'static str,
    /// Distance from the camera, metres (`f64::INFINITY` without depth).
    pub distance_m: f64,
    /// Physical box width and height (box pixels x depth / focal length), metres.
    pub size_m: Option<(f64, f64)>,
    /// Height of the object's top above the support plane, metres, when a plane fits.
    pub height_m: Option<f64>,
}

pub(super) fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

pub(super) fn locate_objects(scene: &Scene, with_height: bool) -> Vec<LocatedObject> {
    let cam = scene.camera();
    let depth = &scene.depth;
    let depths_in = |x1: u32, y1: u32, x2: u32, y2: u32| {
        let mut out = Vec::new();
        for v in y1..y2.min(depth.height) {
            for u in x1..x2.min(depth.width) {
                if let Some(z) = depth.z_m(u, v) {
                    out.push(z);
                }
            }
        }
        out
    };
    let plane = if with_height {
        let mut pts = Vec::new();
        let stride = 4;
        for v in (0..depth.height).step_by(stride) {
            for u in (0..depth.width).step_by(stride) {
                if let Some(z) = depth.z_m(u, v).filter(|z| *z > 0.05 && *z < 5.0) {
                    pts.push(cam.deproject(u as f64, v as f64, z));
                }
            }
        }
        fit_support_plane(&pts, 300, 0.008).map(|(p, _)| p)
    } else {
        None
    };
    scene
        .meta
        .objects
        .iter()
        .enumerate()
        .map(|(index, o)| {
            let b = o.bbox;
            let (w, h) = (b.width(), b.height());
            let mut zs = depths_in(b.x1 + w / 4, b.y1 + h / 4, b.x2 - w / 4, b.y2 - h / 4);
            if zs.is_empty() {
                zs = depths_in(b.x1, b.y1, b.x2, b.y2);
            }
            let z = median(&mut zs);
            let centre = (
                (b.x1 + b.x2) as f64 / 2.0 - 0.5,
                (b.y1 + b.y2) as f64 / 2.0 - 0.5,
            );
            let p_cam = z.map(|z| cam.deproject(centre.0, centre.1, z));
            let (position_m, frame) = match (&scene.t_base_cam, p_cam) {
                (Some(t), Some(p)) => (Some(t * p), "base"),
                (Some(_), None) => (None, "base"),
                (None, p) => (p, "camera"),
            };
            let height_m = plane.and_then(|pl| {
                let mut hs = Vec::new();
                for v in (b.y1..b.y2).step_by(2) {
                    for u in (b.x1..b.x2).step_by(2) {
                        if let Some(z) = depth.z_m(u, v) {
                            hs.push(pl.signed_distance_m(&cam.deproject(u as f64, v as f64, z)));
                        }
                    }
                }
                if hs.is_empty() {
                    return None;
                }
                hs.sort_by(f64::total_cmp);
                Some(hs[(hs.len() * 9 / 10).min(hs.len() - 1)].max(0.0))
            });
            LocatedObject {
                index,
                label: o.label.clone(),
                bbox: b,
                centre_px: centre,
                depth_m: z,
                position_m,
                frame,
                distance_m: p_cam.map(|p| p.coords.norm()).unwrap_or(f64::INFINITY),
                size_m: z.map(|z| (w as f64 * z / cam.fx, h as f64 * z / cam.fy)),
                height_m,
            }
        })
        .collect()
}
