//! The unseen volume: a single view sees only the near surface of each object, so the
//! Refine stage takes the volume under an observed surface as solid.

use nalgebra::{Isometry3, Point3, Vector3};

use super::SceneCloud;
use super::columns::extent_2d;
use super::gripper::{GripperPart, GripperProfile};

/// A single view sees only the near surface of each object; the volume under an
/// observed surface (down to the support plane) may be solid. This map keeps the top
/// height of the observed points per cell of the support plane, so a finger that would
/// sit under an object's visible top (inside a box behind its front face, say) counts
/// as a collision.
pub struct HeightMap {
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    min: (f64, f64),
    cell_m: f64,
    nx: usize,
    ny: usize,
    top_m: Vec<f64>,
}

impl HeightMap {
    pub fn new(cloud: &SceneCloud, solid: &[Point3<f64>], cell_m: f64) -> HeightMap {
        let up = cloud.up();
        let (e1, e2) = super::region::orthonormal_basis(&up);
        let uv: Vec<(f64, f64, f64)> = solid
            .iter()
            .map(|p| {
                (
                    p.coords.dot(&e1),
                    p.coords.dot(&e2),
                    cloud.plane.signed_distance_m(p),
                )
            })
            .collect();
        let (x0, y0, x1, y1) =
            extent_2d(uv.iter().map(|&(x, y, _)| (x, y))).unwrap_or((0.0, 0.0, 0.0, 0.0));
        let nx = ((x1 - x0) / cell_m).floor() as usize + 1;
        let ny = ((y1 - y0) / cell_m).floor() as usize + 1;
        let mut top_m = vec![f64::NEG_INFINITY; nx * ny];
        for &(x, y, h) in &uv {
            let i = ((x - x0) / cell_m) as usize;
            let j = ((y - y0) / cell_m) as usize;
            let t = &mut top_m[j * nx + i];
            *t = t.max(h);
        }
        // Erode by one cell: a cell that holds an object's edge reaches up to a cell
        // beyond it, and a finger placed just outside the edge must not count.
        let mut eroded = vec![f64::NEG_INFINITY; nx * ny];
        for j in 1..ny.saturating_sub(1) {
            for i in 1..nx.saturating_sub(1) {
                let mut m = f64::INFINITY;
                for dj in 0..3 {
                    for di in 0..3 {
                        m = m.min(top_m[(j + dj - 1) * nx + (i + di - 1)]);
                    }
                }
                eroded[j * nx + i] = m;
            }
        }
        let top_m = eroded;
        HeightMap {
            e1,
            e2,
            min: (x0, y0),
            cell_m,
            nx,
            ny,
            top_m,
        }
    }

    /// Top of the observed surface above the plane point under `p`, metres.
    fn top_under(&self, p: &Point3<f64>) -> f64 {
        let x = (p.coords.dot(&self.e1) - self.min.0) / self.cell_m;
        let y = (p.coords.dot(&self.e2) - self.min.1) / self.cell_m;
        if x < 0.0 || y < 0.0 || x >= self.nx as f64 || y >= self.ny as f64 {
            return f64::NEG_INFINITY;
        }
        self.top_m[y as usize * self.nx + x as usize]
    }

    /// Whether a finger, at the grasp, lies more than 3 mm under an observed surface.
    pub fn gripper_under_surface(
        &self,
        cloud: &SceneCloud,
        gripper: &GripperProfile,
        t_cam_grasp: &Isometry3<f64>,
        width_m: f64,
    ) -> bool {
        for q in finger_points_g(gripper, width_m, self.cell_m) {
            let p = t_cam_grasp * q;
            if self.top_under(&p) > cloud.plane.signed_distance_m(&p) + 0.003 {
                return true;
            }
            // Outside the image nothing was seen. Assume what the border shows
            // continues past it: a part there collides if the surface at the border
            // is higher than it (the target's cut-off part, a neighbour), or if the
            // border had no reading at all.
            let Some((u, v)) = cloud.camera.project(&p) else {
                return true;
            };
            if let Some(seen) = cloud.border.beyond(u, v, 2) {
                let h_p = cloud.plane.signed_distance_m(&p);
                if seen.iter().all(Option::is_none)
                    || seen
                        .iter()
                        .flatten()
                        .any(|b| cloud.plane.signed_distance_m(b) > h_p + 0.003)
                {
                    return true;
                }
            }
        }
        false
    }
}

/// Where the camera saw nothing at all: islands of pixels without a depth reading,
/// wider than a silhouette's dropout. A sensor drops the readings of whole patches
/// (IR speckle lost on a dark or shiny face, a RealSense's holes); the object may go
/// on there, so a finger that would come down inside such a patch, lower than the
/// target's top, may land on it. What has no reading out to the image's edge (the
/// room past the table, cut off by the depth range) is not a hole: the scene is not
/// there.
#[derive(Debug, Clone, Copy)]
pub struct UnseenHoles {
    /// A pixel is inside a hole when it and the pixels this far from it along both
    /// image axes have no reading (dropouts along an object's edge are a pixel or
    /// two wide, and a finger beside the edge is where it should be).
    pub radius_px: u32,
    /// An island of no readings larger than this fraction of the image is not a hole
    /// in a surface but a part of the view without one.
    pub max_fraction: f64,
    /// Finger points within this of the support plane are not checked (the table is
    /// there, seen or not), metres.
    pub above_plane_m: f64,
}

impl Default for UnseenHoles {
    fn default() -> Self {
        UnseenHoles {
            radius_px: 3,
            max_fraction: 0.05,
            above_plane_m: 0.003,
        }
    }
}

/// The pixels of a depth image inside a hole ([`UnseenHoles`]), found from the pixels
/// of a window (where the fingers can come down) outward.
pub struct HoleMask {
    width: u32,
    height: u32,
    radius_px: u32,
    /// The heights above the support plane a finger is checked between, metres.
    band_m: (f64, f64),
    /// Per pixel: 0 not looked at (or a reading), [`ISLAND`], [`NOT_HOLE`].
    state: Vec<u8>,
}

const ISLAND: u8 = 1;
const NOT_HOLE: u8 = 2;

impl HoleMask {
    /// Whether pixel (u, v) is inside a hole: on an island, and so are the pixels
    /// `radius_px` from it along both axes (`false` outside the image and where the
    /// mask was not looked for).
    pub fn contains(&self, u: u32, v: u32) -> bool {
        let r = self.radius_px;
        let island = |u: u32, v: u32| self.state[(v * self.width + u) as usize] == ISLAND;
        u >= r
            && v >= r
            && u + r < self.width
            && v + r < self.height
            && island(u, v)
            && island(u - r, v)
            && island(u + r, v)
            && island(u, v - r)
            && island(u, v + r)
    }

    /// Whether a finger of the grasp, opened for `width_m`, comes down inside a hole
    /// within the mask's band of heights above the support plane.
    pub fn under_finger(
        &self,
        cloud: &SceneCloud,
        gripper: &GripperProfile,
        t_cam_grasp: &Isometry3<f64>,
        width_m: f64,
    ) -> bool {
        // A few millimetres apart: a hole is tens of pixels across, a finger's face
        // 15 x 20 mm.
        finger_points_g(gripper, width_m, 0.004).any(|q| {
            let p = t_cam_grasp * q;
            let h = cloud.plane.signed_distance_m(&p);
            if h < self.band_m.0 || h > self.band_m.1 {
                return false;
            }
            cloud
                .camera
                .project(&p)
                .is_some_and(|(u, v)| u >= 0.0 && v >= 0.0 && self.contains(u as u32, v as u32))
        })
    }
}

impl UnseenHoles {
    /// The holes of `depth` that reach into `window` (pixels, [u0, u1) x [v0, v1)):
    /// islands without readings (4-connected, off the image's edge, at most
    /// `max_fraction` of it), less their rims `radius_px` wide.
    pub fn mask(&self, depth: &crate::scene::DepthImage, window: (u32, u32, u32, u32)) -> HoleMask {
        let (w, h) = (depth.width as usize, depth.height as usize);
        let empty = |i: usize| depth.raw[i] == 0;
        let mut state = vec![0u8; w * h];
        // Pushed but not yet labelled.
        const OPEN: u8 = 3;
        let max_px = (self.max_fraction * (w * h) as f64) as usize;
        let (u0, v0) = (window.0 as usize, window.1 as usize);
        let (u1, v1) = ((window.2 as usize).min(w), (window.3 as usize).min(h));
        let mut stack = Vec::new();
        let mut members = Vec::new();
        for sv in v0..v1 {
            for su in u0..u1 {
                let start = sv * w + su;
                if !empty(start) || state[start] != 0 {
                    continue;
                }
                state[start] = OPEN;
                stack.push(start);
                members.clear();
                let mut not_hole = false;
                while let Some(i) = stack.pop() {
                    members.push(i);
                    let (u, v) = (i % w, i / w);
                    not_hole |= u == 0 || v == 0 || u + 1 == w || v + 1 == h;
                    if members.len() > max_px {
                        // Too large to be a hole: label what was reached, stop.
                        not_hole = true;
                        members.append(&mut stack);
                        break;
                    }
                    let near = [
                        (u > 0).then(|| i - 1),
                        (u + 1 < w).then(|| i + 1),
                        (v > 0).then(|| i - w),
                        (v + 1 < h).then(|| i + w),
                    ];
                    for j in near.into_iter().flatten() {
                        if !empty(j) {
                            continue;
                        }
                        match state[j] {
                            0 => {
                                state[j] = OPEN;
                                stack.push(j);
                            }
                            // Joined to a part already found not to be a hole (cut
                            // short when it grew too large).
                            NOT_HOLE => not_hole = true,
                            _ => {}
                        }
                    }
                }
                let label = if not_hole { NOT_HOLE } else { ISLAND };
                for &i in &members {
                    state[i] = label;
                }
            }
        }
        HoleMask {
            width: depth.width,
            height: depth.height,
            radius_px: self.radius_px,
            band_m: (self.above_plane_m, f64::INFINITY),
            state,
        }
    }

    /// The holes a finger can come down in near `target`, checked from the support
    /// plane (plus `above_plane_m`) to the target's top.
    pub fn around(
        &self,
        cloud: &SceneCloud,
        target: &super::Target,
        gripper: &GripperProfile,
    ) -> HoleMask {
        let window = UnseenHoles::window_around(cloud, &target.indices, gripper);
        HoleMask {
            band_m: (self.above_plane_m, target.top_height_m),
            ..self.mask(&cloud.depth, window)
        }
    }

    /// The pixels a finger can come down in near the target whose points are
    /// `indices` of `cloud`: their pixels' bounds, grown by the jaw's half opening, a
    /// finger's thickness and 2 cm, in pixels at the nearest point's depth.
    pub fn window_around(
        cloud: &SceneCloud,
        indices: &[usize],
        gripper: &GripperProfile,
    ) -> (u32, u32, u32, u32) {
        let (mut u0, mut v0, mut u1, mut v1) = (u32::MAX, u32::MAX, 0, 0);
        let mut z_min = f64::INFINITY;
        for &i in indices {
            let (u, v) = cloud.pixel[i];
            (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
            z_min = z_min.min(cloud.p_cam_m[i].z);
        }
        if indices.is_empty() || z_min <= 0.0 {
            return (0, 0, 0, 0);
        }
        let reach_m = gripper.max_opening_m / 2.0 + gripper.finger_thickness_m + 0.02;
        let grow = (reach_m * cloud.camera.fx.max(cloud.camera.fy) / z_min).ceil() as u32;
        (
            u0.saturating_sub(grow),
            v0.saturating_sub(grow),
            u1.saturating_add(grow + 1),
            v1.saturating_add(grow + 1),
        )
    }
}

/// Points over the fingers' boxes (not the palm) of a jaw opened for a grasp of
/// `width_m` (the pre-open margin added), in G, about `step_m` apart and including
/// the boxes' faces.
fn finger_points_g(
    gripper: &GripperProfile,
    width_m: f64,
    step_m: f64,
) -> impl Iterator<Item = Point3<f64>> {
    let opening = (width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
    let n = move |lo: f64, hi: f64| (((hi - lo) / step_m).ceil() as usize).max(1);
    gripper
        .collision_boxes(opening, 0.0)
        .into_iter()
        .filter(|b| b.part != GripperPart::Palm)
        .flat_map(move |b| {
            let (nx, ny, nz) = (
                n(b.min.x, b.max.x),
                n(b.min.y, b.max.y),
                n(b.min.z, b.max.z),
            );
            let at =
                move |lo: f64, hi: f64, i: usize, n: usize| lo + (hi - lo) * i as f64 / n as f64;
            (0..=nz).flat_map(move |iz| {
                (0..=ny).flat_map(move |iy| {
                    (0..=nx).map(move |ix| {
                        Point3::new(
                            at(b.min.x, b.max.x, ix, nx),
                            at(b.min.y, b.max.y, iy, ny),
                            at(b.min.z, b.max.z, iz, nz),
                        )
                    })
                })
            })
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::DepthImage;

    fn depth_with_hole(w: u32, h: u32) -> DepthImage {
        let mut raw = vec![500u16; (w * h) as usize];
        for v in 5..15 {
            for u in 5..15 {
                raw[(v * w + u) as usize] = 0;
            }
        }
        DepthImage {
            width: w,
            height: h,
            raw,
            scale_m: 0.001,
        }
    }

    /// A hole is a patch without readings; the dropouts along an edge (a line a pixel
    /// wide) are not, nor is a pixel with a reading.
    #[test]
    fn a_hole_is_a_patch_not_an_edge_dropout() {
        let (w, h) = (40u32, 30u32);
        // A 10 x 10 hole at (5..15, 5..15) and a dropout line at u = 30.
        let mut depth = depth_with_hole(w, h);
        for v in 0..h {
            depth.raw[(v * w + 30) as usize] = 0;
        }
        let holes = UnseenHoles {
            max_fraction: 0.2,
            ..UnseenHoles::default()
        }
        .mask(&depth, (0, 0, w, h));
        assert!(holes.contains(10, 10));
        assert!(!holes.contains(30, 10), "an edge's dropout");
        assert!(!holes.contains(20, 10), "a reading");
        // The hole's rim: a reading 3 px away.
        assert!(!holes.contains(5, 10));
        assert!(!holes.contains(100, 10), "outside the image");
        // The same patch reaching the image's edge is not a hole but a part of the
        // view without a surface (the room past the table).
        let mut raw = depth.raw.clone();
        for v in 0..15 {
            for u in 0..15 {
                raw[(v * w + u) as usize] = 0;
            }
        }
        let loose = UnseenHoles {
            max_fraction: 0.2,
            ..UnseenHoles::default()
        };
        let open = loose.mask(&DepthImage { raw, ..depth }, (0, 0, w, h));
        assert!(!open.contains(10, 10));
        // Nor is a patch larger than `max_fraction` of the image.
        assert!(
            !UnseenHoles::default()
                .mask(&depth_with_hole(w, h), (0, 0, w, h))
                .contains(10, 10)
        );
        // Looked for from a window the hole does not reach into: not found.
        let away = loose.mask(&depth_with_hole(w, h), (25, 0, w, h));
        assert!(!away.contains(10, 10));
        assert!(
            loose
                .mask(&depth_with_hole(w, h), (12, 12, 13, 13))
                .contains(10, 10)
        );
    }
}
