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
        let opening = (width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
        let boxes = gripper.collision_boxes(opening, 0.0);
        let step = self.cell_m;
        for b in boxes.iter().filter(|b| b.part != GripperPart::Palm) {
            let n = |lo: f64, hi: f64| (((hi - lo) / step).ceil() as usize).max(1);
            let (nx, ny, nz) = (
                n(b.min.x, b.max.x),
                n(b.min.y, b.max.y),
                n(b.min.z, b.max.z),
            );
            for iz in 0..=nz {
                for iy in 0..=ny {
                    for ix in 0..=nx {
                        let q = Point3::new(
                            b.min.x + (b.max.x - b.min.x) * ix as f64 / nx as f64,
                            b.min.y + (b.max.y - b.min.y) * iy as f64 / ny as f64,
                            b.min.z + (b.max.z - b.min.z) * iz as f64 / nz as f64,
                        );
                        let p = t_cam_grasp * q;
                        if self.top_under(&p) > cloud.plane.signed_distance_m(&p) + 0.003 {
                            return true;
                        }
                        // Outside the image nothing was seen. Assume what the border
                        // shows continues past it: a part there collides if the surface
                        // at the border is higher than it (the target's cut-off part, a
                        // neighbour), or if the border had no reading at all.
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

/// The pixels of a depth image inside a hole ([`UnseenHoles`]).
pub struct HoleMask {
    width: u32,
    height: u32,
    hole: Vec<bool>,
}

impl HoleMask {
    /// Whether pixel (u, v) is inside a hole (`false` outside the image).
    pub fn contains(&self, u: u32, v: u32) -> bool {
        u < self.width && v < self.height && self.hole[(v * self.width + u) as usize]
    }
}

impl UnseenHoles {
    /// The holes of `depth`: islands without readings (4-connected, off the image's
    /// edge, at most `max_fraction` of it), less their rims `radius_px` wide.
    pub fn mask(&self, depth: &crate::scene::DepthImage) -> HoleMask {
        let (w, h) = (depth.width as usize, depth.height as usize);
        let empty: Vec<bool> = depth.raw.iter().map(|&r| r == 0).collect();
        let mut island = vec![false; w * h];
        let mut seen = vec![false; w * h];
        let max_px = (self.max_fraction * (w * h) as f64) as usize;
        let mut stack = Vec::new();
        let mut members = Vec::new();
        for start in 0..w * h {
            if !empty[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            stack.push(start);
            members.clear();
            let mut on_edge = false;
            while let Some(i) = stack.pop() {
                members.push(i);
                let (u, v) = (i % w, i / w);
                on_edge |= u == 0 || v == 0 || u + 1 == w || v + 1 == h;
                let mut push = |j: usize| {
                    if empty[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                };
                if u > 0 {
                    push(i - 1);
                }
                if u + 1 < w {
                    push(i + 1);
                }
                if v > 0 {
                    push(i - w);
                }
                if v + 1 < h {
                    push(i + w);
                }
            }
            if !on_edge && members.len() <= max_px {
                for &i in &members {
                    island[i] = true;
                }
            }
        }
        let r = self.radius_px as usize;
        let at = |u: usize, v: usize| island[v * w + u];
        let hole = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                // Islands are off the edge, so the pixels r away are in the image or
                // the pixel is on an island's rim.
                island[i]
                    && u >= r
                    && v >= r
                    && u + r < w
                    && v + r < h
                    && at(u - r, v)
                    && at(u + r, v)
                    && at(u, v - r)
                    && at(u, v + r)
            })
            .collect();
        HoleMask {
            width: depth.width,
            height: depth.height,
            hole,
        }
    }

    /// Whether a finger of the grasp, opened for `width_m`, comes down inside a hole
    /// of `holes` between the support plane and the target's top (`top_height_m`
    /// above the plane).
    pub fn finger_in_hole(
        &self,
        holes: &HoleMask,
        cloud: &SceneCloud,
        gripper: &GripperProfile,
        t_cam_grasp: &Isometry3<f64>,
        width_m: f64,
        top_height_m: f64,
    ) -> bool {
        let opening = (width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
        let boxes = gripper.collision_boxes(opening, 0.0);
        // A few millimetres apart: a hole is tens of pixels across, a finger's face
        // 15 x 20 mm.
        let step = 0.004;
        for b in boxes.iter().filter(|b| b.part != GripperPart::Palm) {
            let n = |lo: f64, hi: f64| (((hi - lo) / step).ceil() as usize).max(1);
            let (nx, ny, nz) = (
                n(b.min.x, b.max.x),
                n(b.min.y, b.max.y),
                n(b.min.z, b.max.z),
            );
            for iz in 0..=nz {
                for iy in 0..=ny {
                    for ix in 0..=nx {
                        let q = Point3::new(
                            b.min.x + (b.max.x - b.min.x) * ix as f64 / nx as f64,
                            b.min.y + (b.max.y - b.min.y) * iy as f64 / ny as f64,
                            b.min.z + (b.max.z - b.min.z) * iz as f64 / nz as f64,
                        );
                        let p = t_cam_grasp * q;
                        let h = cloud.plane.signed_distance_m(&p);
                        if h < self.above_plane_m || h > top_height_m {
                            continue;
                        }
                        let Some((u, v)) = cloud.camera.project(&p) else {
                            continue;
                        };
                        if u >= 0.0 && v >= 0.0 && holes.contains(u as u32, v as u32) {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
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
        let mut raw = vec![500u16; (w * h) as usize];
        // A 10 x 10 hole at (5..15, 5..15) and a dropout line at u = 30.
        for v in 5..15 {
            for u in 5..15 {
                raw[(v * w + u) as usize] = 0;
            }
        }
        for v in 0..h {
            raw[(v * w + 30) as usize] = 0;
        }
        let depth = DepthImage {
            width: w,
            height: h,
            raw,
            scale_m: 0.001,
        };
        let holes = UnseenHoles {
            max_fraction: 0.2,
            ..UnseenHoles::default()
        }
        .mask(&depth);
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
        let open = UnseenHoles::default().mask(&DepthImage { raw, ..depth });
        assert!(!open.contains(10, 10));
        // Nor is a patch larger than `max_fraction` of the image.
        assert!(
            !UnseenHoles::default()
                .mask(&depth_with_hole(w, h))
                .contains(10, 10)
        );
    }
}
