//! The target's points as columns standing on the support plane (from one view, the
//! volume under an observed surface is taken as solid), bucketed by where they stand.
//! A column runs along "up", so it can meet a gripper box only where it stands inside
//! the box's shadow on the plane: the Refine stage scores a proposal on those columns
//! instead of on the whole target.
//! [`ColumnClip`] then clips each such column against the closing region.

use nalgebra::{Isometry3, Point3, Vector3};

use super::gripper::GripperProfile;
use super::region::orthonormal_basis;

/// One target point and its column.
#[derive(Debug, Clone, Copy)]
pub struct Column {
    pub p_cam_m: Point3<f64>,
    /// Length of the column down from the point (its height above the plane, at least 0).
    pub length_m: f64,
    /// Position in the target's point list.
    pub k: u32,
    /// Where it stands on the plane (basis `e1`, `e2`), and the point's signed height.
    uv_m: (f64, f64),
    height_m: f64,
}

/// Columns in a 2D grid over the support plane.
#[derive(Debug, Clone)]
pub struct TargetColumns {
    up: Vector3<f64>,
    plane_d_m: f64,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    origin_m: (f64, f64),
    inv_cell: f64,
    nx: usize,
    ny: usize,
    /// Start of each cell's run in `items` (row-major, `nx * ny + 1` entries).
    start: Vec<u32>,
    items: Vec<Column>,
}

impl TargetColumns {
    /// Cells of the grid on the plane, metres.
    const CELL_M: f64 = 0.005;

    /// `points[k]` with signed height `heights_m[k]` above the plane `up . p = plane_d_m`.
    pub fn new(
        points: &[Point3<f64>],
        heights_m: &[f64],
        up: &Vector3<f64>,
        plane_d_m: f64,
    ) -> TargetColumns {
        let (e1, e2) = orthonormal_basis(up);
        let uv: Vec<(f64, f64)> = points
            .iter()
            .map(|p| (p.coords.dot(&e1), p.coords.dot(&e2)))
            .collect();
        let (x0, y0, x1, y1) = extent_2d(uv.iter().copied())
            .filter(|&(x0, y0, x1, y1)| (x1 - x0).is_finite() && (y1 - y0).is_finite())
            .unwrap_or((0.0, 0.0, 0.0, 0.0));
        // A huge target gets coarser cells rather than a huge grid.
        let mut cell = Self::CELL_M;
        while ((x1 - x0) / cell + 1.0) * ((y1 - y0) / cell + 1.0) > 1e6 {
            cell *= 2.0;
        }
        let inv_cell = 1.0 / cell;
        let nx = ((x1 - x0) * inv_cell) as usize + 1;
        let ny = ((y1 - y0) * inv_cell) as usize + 1;
        let cell_of = |(x, y): (f64, f64)| {
            let i = (((x - x0) * inv_cell) as usize).min(nx - 1);
            let j = (((y - y0) * inv_cell) as usize).min(ny - 1);
            j * nx + i
        };
        let mut start = vec![0u32; nx * ny + 1];
        for &c in &uv {
            start[cell_of(c) + 1] += 1;
        }
        for c in 0..nx * ny {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let blank = Column {
            p_cam_m: Point3::origin(),
            length_m: 0.0,
            k: 0,
            uv_m: (0.0, 0.0),
            height_m: 0.0,
        };
        let mut items = vec![blank; points.len()];
        for (k, (p, &h)) in points.iter().zip(heights_m).enumerate() {
            let c = cell_of(uv[k]);
            items[fill[c] as usize] = Column {
                p_cam_m: *p,
                length_m: h.max(0.0),
                k: k as u32,
                uv_m: uv[k],
                height_m: h,
            };
            fill[c] += 1;
        }
        TargetColumns {
            up: *up,
            plane_d_m,
            e1,
            e2,
            origin_m: (x0, y0),
            inv_cell,
            nx,
            ny,
            start,
            items,
        }
    }

    /// Calls `f` for every column that may meet the box [`lo_g`, `hi_g`] of G at
    /// `t_cam_g`: those standing inside the shadow of its corners on the plane and
    /// reaching up to its lowest corner (a superset of the columns that meet it).
    #[inline]
    pub fn for_each_near(
        &self,
        t_cam_g: &Isometry3<f64>,
        lo_g: &Point3<f64>,
        hi_g: &Point3<f64>,
        mut f: impl FnMut(&Column),
    ) {
        // Rounding: the exact test runs in G, this one in the camera frame.
        const EPS_M: f64 = 1e-9;
        let (mut ux0, mut uy0, mut ux1, mut uy1, mut h0) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
        );
        // The shadow is also bounded in a frame turned with the box's closing axis on
        // the plane, much tighter than the plane's own axes when the box lies diagonal
        // to them; (a, b) are a column's coordinates along and across that axis.
        let x_g = t_cam_g.rotation * Vector3::x();
        let (ax, ay) = (x_g.dot(&self.e1), x_g.dot(&self.e2));
        let along = (ax * ax + ay * ay).sqrt();
        let (ax, ay) = if along > 1e-6 {
            (ax / along, ay / along)
        } else {
            (1.0, 0.0)
        };
        let (mut a0, mut a1, mut b0, mut b1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for bits in 0..8u8 {
            let c = Point3::new(
                if bits & 1 == 0 { lo_g.x } else { hi_g.x },
                if bits & 2 == 0 { lo_g.y } else { hi_g.y },
                if bits & 4 == 0 { lo_g.z } else { hi_g.z },
            );
            let w = (t_cam_g * c).coords;
            let (x, y) = (w.dot(&self.e1), w.dot(&self.e2));
            ux0 = ux0.min(x);
            uy0 = uy0.min(y);
            ux1 = ux1.max(x);
            uy1 = uy1.max(y);
            let (a, b) = (ax * x + ay * y, ay * x - ax * y);
            a0 = a0.min(a);
            a1 = a1.max(a);
            b0 = b0.min(b);
            b1 = b1.max(b);
            h0 = h0.min(w.dot(&self.up) - self.plane_d_m);
        }
        let (ux0, uy0, ux1, uy1, h0) = (
            ux0 - EPS_M,
            uy0 - EPS_M,
            ux1 + EPS_M,
            uy1 + EPS_M,
            h0 - EPS_M,
        );
        let (a0, a1, b0, b1) = (a0 - EPS_M, a1 + EPS_M, b0 - EPS_M, b1 + EPS_M);
        let (x0, y0) = self.origin_m;
        let cell = |v: f64, o: f64, n: usize| {
            ((v - o) * self.inv_cell).floor().clamp(0.0, (n - 1) as f64) as usize
        };
        if ux1 < x0 || uy1 < y0 || !(ux0.is_finite() && uy0.is_finite()) {
            return;
        }
        let (j0, j1) = (cell(uy0, y0, self.ny), cell(uy1, y0, self.ny));
        let cell_m = 1.0 / self.inv_cell;
        // The x where a row of cells (y in [yl, yh]) can meet the turned bounds: each
        // bound is a band across x that slides with y, so over the row it is the span of
        // its positions at both ends (a superset: the exact test follows per column).
        let slide = |lo: f64, hi: f64, kx: f64, ky: f64, yl: f64, yh: f64| -> (f64, f64) {
            // lo <= kx x + ky y <= hi, with ky y between tmin and tmax over the row.
            if kx.abs() < 1e-3 {
                return (f64::NEG_INFINITY, f64::INFINITY);
            }
            let (t1, t2) = (ky * yl, ky * yh);
            let (tmin, tmax) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
            if kx > 0.0 {
                ((lo - tmax) / kx, (hi - tmin) / kx)
            } else {
                ((hi - tmin) / kx, (lo - tmax) / kx)
            }
        };
        for j in j0..=j1 {
            let yl = y0 + j as f64 * cell_m - EPS_M;
            let yh = yl + cell_m + 2.0 * EPS_M;
            let (pa, qa) = slide(a0, a1, ax, ay, yl, yh);
            let (pb, qb) = slide(b0, b1, ay, -ax, yl, yh);
            let (xl, xh) = (ux0.max(pa).max(pb), ux1.min(qa).min(qb));
            if xl > xh {
                continue;
            }
            let (i0, i1) = (cell(xl, x0, self.nx), cell(xh, x0, self.nx));
            let s = self.start[j * self.nx + i0] as usize;
            let e = self.start[j * self.nx + i1 + 1] as usize;
            for c in &self.items[s..e] {
                let (x, y) = c.uv_m;
                if x >= ux0 && x <= ux1 && y >= uy0 && y <= uy1 && c.height_m >= h0 {
                    let (a, b) = (ax * x + ay * y, ay * x - ax * y);
                    if a >= a0 && a <= a1 && b >= b0 && b <= b1 {
                        f(c);
                    }
                }
            }
        }
    }
}

/// The part of a point's column (from `q_g` down by `height_m` against `up_g`, all in
/// G) inside the closing region, as its two end points; `None` if it misses.
#[cfg(test)]
pub(super) fn column_in_closing_region(
    gripper: &GripperProfile,
    opening_m: f64,
    q_g: &Point3<f64>,
    up_g: &Vector3<f64>,
    height_m: f64,
) -> Option<(Point3<f64>, Point3<f64>)> {
    ColumnClip::new(gripper, opening_m, up_g).clip(q_g, height_m)
}

/// The closing region at one pose, set up to clip many columns: a column is a segment
/// along one direction, so the region is a box and the clip is Liang-Barsky's, with
/// each axis's slab bounds in entry/exit order and its reciprocal direction computed
/// once per pose instead of once per column (the Refine stage clips millions).
pub(super) struct ColumnClip {
    up_g: Vector3<f64>,
    /// Per axis: the slab bound met first and last along the column, and 1 / the
    /// column's direction; `None` where the column runs parallel to the slab.
    axes: [(f64, f64, Option<f64>); 3],
}

impl ColumnClip {
    pub(super) fn new(gripper: &GripperProfile, opening_m: f64, up_g: &Vector3<f64>) -> ColumnClip {
        let (lo, hi) = closing_region(gripper, opening_m);
        let axes = [0, 1, 2].map(|i| {
            // q(s) = q - up * s, s in [0, height].
            let d = -up_g[i];
            if d.abs() < 1e-12 {
                (lo[i], hi[i], None)
            } else if d > 0.0 {
                (lo[i], hi[i], Some(1.0 / d))
            } else {
                (hi[i], lo[i], Some(1.0 / d))
            }
        });
        ColumnClip { up_g: *up_g, axes }
    }

    #[inline]
    pub(super) fn clip(
        &self,
        q_g: &Point3<f64>,
        height_m: f64,
    ) -> Option<(Point3<f64>, Point3<f64>)> {
        let (mut s0, mut s1) = (0.0f64, height_m);
        for (i, &(first, last, inv_d)) in self.axes.iter().enumerate() {
            let o = q_g[i];
            match inv_d {
                None => {
                    if o < first || o > last {
                        return None;
                    }
                }
                Some(inv) => {
                    s0 = max_f(s0, (first - o) * inv);
                    s1 = min_f(s1, (last - o) * inv);
                    if s0 > s1 {
                        return None;
                    }
                }
            }
        }
        Some((q_g - self.up_g * s0, q_g - self.up_g * s1))
    }
}

/// The extent `(x0, y0, x1, y1)` of plane coordinates, `None` for none.
pub(super) fn extent_2d(uv: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    uv.fold(None, |e, (x, y)| {
        let (x0, y0, x1, y1) = e.unwrap_or((x, y, x, y));
        Some((x0.min(x), y0.min(y), x1.max(x), y1.max(y)))
    })
}

/// The closing region in G, opened to `opening_m`: between the pads, over their length.
pub(super) fn closing_region(
    gripper: &GripperProfile,
    opening_m: f64,
) -> (Point3<f64>, Point3<f64>) {
    (
        Point3::new(
            -opening_m / 2.0,
            -gripper.finger_width_m / 2.0,
            gripper.tip_z_m() - gripper.pad_length_m,
        ),
        Point3::new(
            opening_m / 2.0,
            gripper.finger_width_m / 2.0,
            gripper.tip_z_m(),
        ),
    )
}

/// `a.min(b)` for values that are never NaN: one instruction, where `f64::min`'s NaN
/// handling costs several (the Refine stage takes millions of these).
#[inline(always)]
pub(super) fn min_f(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// `a.max(b)` for values that are never NaN (see [`min_f`]).
#[inline(always)]
pub(super) fn max_f(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}
