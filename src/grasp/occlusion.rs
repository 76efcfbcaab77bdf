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
