//! A uniform grid over a point set, for the radius and k-nearest queries at the
//! planner's scale (millimetres around a point of a 3 mm voxel cloud): building it is
//! one pass of hashing and a counting sort, and a query visits only the few cells
//! around it, with no allocation. A kd-tree ([`super::PointIndex`]) stays the index for
//! queries far from the points.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::Point3;

/// A hasher for integer cell keys: a multiply-rotate per word and the murmur3
/// finalizer at the end (the default SipHash costs more than the rest of a voxel or
/// grid lookup; the keys are not chosen by an adversary).
#[derive(Debug, Default, Clone, Copy)]
pub struct CellKeyHasher(u64);

impl CellKeyHasher {
    #[inline]
    fn mix(&mut self, w: u64) {
        self.0 = (self.0.rotate_left(23) ^ w).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    }
}

impl Hasher for CellKeyHasher {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.mix(u64::from(b));
        }
    }

    #[inline]
    fn write_u64(&mut self, k: u64) {
        self.mix(k);
    }

    #[inline]
    fn write_u32(&mut self, k: u32) {
        self.mix(u64::from(k));
    }

    #[inline]
    fn write_i32(&mut self, k: i32) {
        self.mix(u64::from(k as u32));
    }

    #[inline]
    fn finish(&self) -> u64 {
        let mut h = self.0;
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        h ^ (h >> 33)
    }
}

/// A hash map keyed by [`cell_key`].
pub type CellMap<V> = HashMap<u64, V, BuildHasherDefault<CellKeyHasher>>;

/// A hash map keyed by exact voxel coordinates.
pub type VoxelMap<V> = HashMap<(i32, i32, i32), V, BuildHasherDefault<CellKeyHasher>>;

/// Integer cell coordinates packed into one key, 21 bits each. Coordinates beyond
/// +-2^20 cells wrap onto other cells: a query then sees extra candidates, never misses
/// one, since every candidate's distance is checked.
#[inline]
pub fn cell_key(i: i64, j: i64, k: i64) -> u64 {
    const MASK: u64 = (1 << 21) - 1;
    ((i as u64 & MASK) << 42) | ((j as u64 & MASK) << 21) | (k as u64 & MASK)
}

/// Points bucketed by cubic cells of `cell_m`; indices refer to the slice it was built on.
#[derive(Debug, Clone)]
pub struct PointGrid {
    cell_m: f64,
    inv_cell: f64,
    cells: Cells,
    /// Cells holding a point.
    occupied: usize,
    /// Point indices grouped by cell, ascending within a cell.
    order: Vec<u32>,
    /// The points in `order`'s order (for locality).
    sorted: Vec<Point3<f64>>,
}

/// Where each cell's run of `order` is: columns of cells along z over a dense array
/// of the points' (x, y) extent, when that is small, else a hash map of cells.
#[derive(Debug, Clone)]
enum Cells {
    Columns {
        min: [i64; 2],
        dims: [i64; 2],
        /// Start of each (x, y) column's run (x-major), `columns + 1` entries; within a
        /// column the points are ordered by z cell, then index.
        start: Vec<u32>,
        /// The z cell of each entry of `order`.
        z_cell: Vec<i64>,
    },
    Hashed(CellMap<(u32, u32)>),
}

impl PointGrid {
    pub fn new(points: &[Point3<f64>], cell_m: f64) -> PointGrid {
        let cell_m = if cell_m.is_finite() && cell_m > 0.0 {
            cell_m
        } else {
            0.005
        };
        let inv_cell = 1.0 / cell_m;
        let coords: Vec<[i64; 3]> = points
            .iter()
            .map(|p| {
                [
                    Self::coord(inv_cell, p.x),
                    Self::coord(inv_cell, p.y),
                    Self::coord(inv_cell, p.z),
                ]
            })
            .collect();
        let (mut lo, mut hi) = ([i64::MAX; 3], [i64::MIN; 3]);
        for c in &coords {
            for d in 0..3 {
                lo[d] = lo[d].min(c[d]);
                hi[d] = hi[d].max(c[d]);
            }
        }
        let dims = [0, 1].map(|d| hi[d].saturating_sub(lo[d]).saturating_add(1).max(1));
        let area = dims.iter().map(|&d| d as f64).product::<f64>();
        let dense_limit = (4 * points.len() + 16_384).min(1 << 24) as f64;
        let (cells, order, occupied) = if !points.is_empty() && area <= dense_limit {
            let column_of = |c: &[i64; 3]| ((c[0] - lo[0]) * dims[1] + (c[1] - lo[1])) as usize;
            let n_columns = area as usize;
            // Counts, then inclusive prefix sums (each entry the end of its column), then
            // a fill from the last point back, which leaves each entry at its start.
            let mut start = vec![0u32; n_columns + 1];
            for c in &coords {
                start[column_of(c)] += 1;
            }
            for i in 1..n_columns {
                start[i] += start[i - 1];
            }
            start[n_columns] = points.len() as u32;
            let mut order = vec![0u32; points.len()];
            for (i, c) in coords.iter().enumerate().rev() {
                let s = &mut start[column_of(c)];
                *s -= 1;
                order[*s as usize] = i as u32;
            }
            // Within a column, by z cell (stable: indices stay ascending within a cell).
            let mut occupied = 0usize;
            for col in 0..n_columns {
                let run = &mut order[start[col] as usize..start[col + 1] as usize];
                run.sort_by_key(|&i| coords[i as usize][2]);
                occupied += run
                    .windows(2)
                    .filter(|w| coords[w[0] as usize][2] != coords[w[1] as usize][2])
                    .count()
                    + usize::from(!run.is_empty());
            }
            let z_cell = order.iter().map(|&i| coords[i as usize][2]).collect();
            (
                Cells::Columns {
                    min: [lo[0], lo[1]],
                    dims,
                    start,
                    z_cell,
                },
                order,
                occupied,
            )
        } else {
            let mut cells: CellMap<(u32, u32)> = CellMap::default();
            cells.reserve(points.len() / 2);
            // Count per cell (in .1 for now), then starts in any order, then fill.
            let keys: Vec<u64> = coords
                .iter()
                .map(|c| {
                    let key = cell_key(c[0], c[1], c[2]);
                    cells.entry(key).or_insert((0, 0)).1 += 1;
                    key
                })
                .collect();
            let mut next = 0u32;
            for v in cells.values_mut() {
                let n = v.1;
                *v = (next, next);
                next += n;
            }
            let mut order = vec![0u32; points.len()];
            for (i, key) in keys.iter().enumerate() {
                let r = cells.get_mut(key).expect("every key was counted");
                order[r.1 as usize] = i as u32;
                r.1 += 1;
            }
            let occupied = cells.len();
            (Cells::Hashed(cells), order, occupied)
        };
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        PointGrid {
            cell_m,
            inv_cell,
            cells,
            occupied,
            order,
            sorted,
        }
    }

    #[inline]
    fn coord(inv_cell: f64, x: f64) -> i64 {
        floor_i64(x * inv_cell)
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    pub fn len(&self) -> usize {
        self.order.len()
    }

    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Calls `f(index, point)` for every point in the cells that overlap the box
    /// [`lo`, `hi`] (a superset of the points inside it), each point once.
    #[inline]
    pub fn for_each_in_box(
        &self,
        lo: &Point3<f64>,
        hi: &Point3<f64>,
        mut f: impl FnMut(usize, &Point3<f64>),
    ) {
        self.find_in_box(lo, hi, |i, p| {
            f(i, p);
            false
        });
    }

    /// Whether `pred(index, point)` holds for a point in the cells that overlap the box
    /// [`lo`, `hi`]; stops at the first that does.
    pub fn find_in_box(
        &self,
        lo: &Point3<f64>,
        hi: &Point3<f64>,
        mut pred: impl FnMut(usize, &Point3<f64>) -> bool,
    ) -> bool {
        let c = |x: f64| Self::coord(self.inv_cell, x);
        let (mut a, mut b) = ([c(lo.x), c(lo.y), c(lo.z)], [c(hi.x), c(hi.y), c(hi.z)]);
        let mut run = |s: usize, e: usize| {
            self.order[s..e]
                .iter()
                .zip(&self.sorted[s..e])
                .any(|(&idx, p)| pred(idx as usize, p))
        };
        match &self.cells {
            Cells::Columns {
                min,
                dims,
                start,
                z_cell,
            } => {
                for d in 0..2 {
                    a[d] = a[d].max(min[d]);
                    b[d] = b[d].min(min[d] + dims[d] - 1);
                    if a[d] > b[d] {
                        return false;
                    }
                }
                for i in a[0]..=b[0] {
                    for j in a[1]..=b[1] {
                        let col = ((i - min[0]) * dims[1] + (j - min[1])) as usize;
                        let (s, e) = (start[col] as usize, start[col + 1] as usize);
                        if s == e {
                            continue;
                        }
                        let zs = &z_cell[s..e];
                        let from = s + zs.partition_point(|&z| z < a[2]);
                        let to = s + zs.partition_point(|&z| z <= b[2]);
                        if from < to && run(from, to) {
                            return true;
                        }
                    }
                }
                false
            }
            Cells::Hashed(cells) => {
                // A box wider than the whole cloud (or not finite): walking its cells
                // would cost more than the points.
                let across = |a: i64, b: i64| (b as f64 - a as f64 + 1.0).max(0.0);
                let span = across(a[0], b[0]) * across(a[1], b[1]) * across(a[2], b[2]);
                let walkable = span <= 4.0 * self.occupied as f64 + 27.0;
                if !walkable {
                    return run(0, self.order.len());
                }
                for i in a[0]..=b[0] {
                    for j in a[1]..=b[1] {
                        for k in a[2]..=b[2] {
                            if let Some(&(s, e)) = cells.get(&cell_key(i, j, k))
                                && run(s as usize, e as usize)
                            {
                                return true;
                            }
                        }
                    }
                }
                false
            }
        }
    }

    /// Indices of the points within `radius_m` of `q` (inclusive), into `out` (cleared
    /// first), in grid order.
    pub fn within_into(&self, q: &Point3<f64>, radius_m: f64, out: &mut Vec<usize>) {
        out.clear();
        let r2 = radius_m * radius_m;
        let lo = Point3::new(q.x - radius_m, q.y - radius_m, q.z - radius_m);
        let hi = Point3::new(q.x + radius_m, q.y + radius_m, q.z + radius_m);
        self.for_each_in_box(&lo, &hi, |i, p| {
            if squared_distance(q, p) <= r2 {
                out.push(i);
            }
        });
    }

    /// Indices of the `k` points nearest to `q`, nearest first (ties by index), into
    /// `out` (cleared first); fewer than `k` only when the grid holds fewer points.
    /// `search` carries the scratch space and a radius guess from the previous query
    /// (neighbouring queries see the same density).
    pub fn nearest_into(
        &self,
        q: &Point3<f64>,
        k: usize,
        out: &mut Vec<usize>,
        search: &mut KnnSearch,
    ) {
        out.clear();
        if k == 0 || self.is_empty() {
            return;
        }
        let k = k.min(self.len());
        let by = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        let scratch = &mut search.scratch;
        let mut r = if search.radius_m > 0.0 {
            search.radius_m * 1.05
        } else {
            self.cell_m
        };
        loop {
            scratch.clear();
            let r2 = r * r;
            let cells_across = 2.0 * r * self.inv_cell + 1.0;
            let walkable =
                cells_across * cells_across * cells_across <= 4.0 * self.occupied as f64 + 27.0;
            if !walkable {
                // Far from every point: take them all.
                for (&idx, p) in self.order.iter().zip(&self.sorted) {
                    scratch.push((squared_distance(q, p), idx as usize));
                }
            } else {
                let lo = Point3::new(q.x - r, q.y - r, q.z - r);
                let hi = Point3::new(q.x + r, q.y + r, q.z + r);
                self.for_each_in_box(&lo, &hi, |i, p| {
                    let d2 = squared_distance(q, p);
                    if d2 <= r2 {
                        scratch.push((d2, i));
                    }
                });
                if scratch.len() < k {
                    r *= 1.6;
                    continue;
                }
            }
            // Every point within r is in `scratch`, and at least k of them.
            scratch.select_nth_unstable_by(k - 1, by);
            scratch.truncate(k);
            scratch.sort_unstable_by(by);
            out.extend(scratch.iter().map(|&(_, i)| i));
            search.radius_m = scratch[k - 1].0.sqrt();
            return;
        }
    }
}

/// Scratch space and the last radius of [`PointGrid::nearest_into`].
#[derive(Debug, Default, Clone)]
pub struct KnnSearch {
    scratch: Vec<(f64, usize)>,
    radius_m: f64,
}

/// `x.floor() as i64` without the libm call (the baseline x86-64 target has no
/// rounding instruction, and the planner floors every pixel's coordinates): the same
/// value for every `x`, NaN included (0).
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// `x.floor() as i32`, likewise.
#[inline]
pub fn floor_i32(x: f64) -> i32 {
    floor_i64(x).clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

/// Squared distance summed in x, y, z order (as the kd-tree does, so both agree).
#[inline]
pub fn squared_distance(a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
    dx * dx + dy * dy + dz * dz
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::PointIndex;
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};

    fn cloud(n: usize) -> Vec<Point3<f64>> {
        let mut rng = SmallRng::seed_from_u64(7);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    0.6 + rng.random_range(0.0..0.05),
                )
            })
            .collect()
    }

    #[test]
    fn floor_matches_the_libm_floor() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999,
            -2.999,
            1e15 + 0.5,
            -1e15 - 0.5,
            3e9,
            -3e9,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
            assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
        }
    }

    #[test]
    fn radius_and_knn_agree_with_the_kd_tree() {
        let pts = cloud(3000);
        let grid = PointGrid::new(&pts, 0.0045);
        let tree = PointIndex::new(&pts).unwrap();
        let (mut out, mut search) = (Vec::new(), KnnSearch::default());
        for q in pts.iter().step_by(7).chain([&Point3::new(0.5, 0.5, 0.0)]) {
            grid.within_into(q, 0.01, &mut out);
            let mut a = out.clone();
            let mut b = tree.within(q, 0.01);
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b);
            grid.nearest_into(q, 12, &mut out, &mut search);
            assert_eq!(out, tree.nearest(q, 12), "at {q:?}");
        }
    }

    #[test]
    fn box_query_sees_every_point_inside() {
        let mut pts = cloud(2000);
        let grid = PointGrid::new(&pts, 0.01);
        assert!(matches!(grid.cells, Cells::Columns { .. }));
        box_query_check(&pts, &grid);
        // Two points far apart: too sparse for the dense array.
        pts.push(Point3::new(5.0, 5.0, 5.0));
        let grid = PointGrid::new(&pts, 0.001);
        assert!(matches!(grid.cells, Cells::Hashed(_)));
        box_query_check(&pts, &grid);
    }

    fn box_query_check(pts: &[Point3<f64>], grid: &PointGrid) {
        let (lo, hi) = (
            Point3::new(-0.03, -0.02, 0.61),
            Point3::new(0.04, 0.05, 0.63),
        );
        let mut seen = vec![0u32; pts.len()];
        grid.for_each_in_box(&lo, &hi, |i, p| {
            assert_eq!(*p, pts[i]);
            seen[i] += 1;
        });
        for (i, p) in pts.iter().enumerate() {
            let inside = (0..3).all(|d| p[d] >= lo[d] && p[d] <= hi[d]);
            assert!(seen[i] <= 1);
            if inside {
                assert_eq!(seen[i], 1, "{p:?}");
            }
        }
    }
}
