//! Voxel downsampling, and the planner's one pass from depth pixels to voxels.

use nalgebra::{Point3, Vector3};

use super::grid::{VoxelMap, floor_i32};
use super::{CameraCloud, DepthBand, deproject};
use crate::scene::{CameraIntrinsics, DepthImage, PixelBox};

/// Averages the points of each `voxel_m` cube, so density no longer depends on the
/// distance to the camera (near surfaces would otherwise dominate every estimate).
pub fn voxel_downsample(cloud: &CameraCloud, voxel_m: f64) -> CameraCloud {
    if voxel_m <= 0.0 {
        return cloud.clone();
    }
    let mut acc = VoxelAccumulator::new(voxel_m, cloud.len() / 2);
    acc.reserve_map();
    for (p, px) in cloud.p_cam_m.iter().zip(&cloud.pixel) {
        acc.add(p, *px);
    }
    acc.finish()
}

/// [`deproject`] then [`voxel_downsample`] in one pass, without the full-resolution
/// cloud in between: the same voxels in the same order, the same means.
pub fn deproject_voxels(
    depth: &DepthImage,
    cam: &CameraIntrinsics,
    region: PixelBox,
    stride: u32,
    workspace: &DepthBand,
    voxel_m: f64,
) -> CameraCloud {
    if voxel_m <= 0.0 {
        return deproject(depth, cam, region, stride, workspace);
    }
    let stride = stride.max(1);
    let x2 = region.x2.min(depth.width);
    let y2 = region.y2.min(depth.height);
    let rows = y2.saturating_sub(region.y1).div_ceil(stride);
    let pixels = (x2.saturating_sub(region.x1) as usize / stride as usize + 1) * rows as usize;
    // The ray of each column, so a pixel costs two products (no division).
    let ray_x: Vec<f64> = (region.x1..x2)
        .step_by(stride as usize)
        .map(|u| cam.ray(u as f64, 0.0).0)
        .collect();
    // One pass on one core: two bands of rows on both cores, merged in first-seen
    // order, cost more wall time than they saved (threads, a second map, the merge).
    // Sums for as many voxels as the densest shared frame makes (0.42 a pixel visited;
    // median 0.28), so they never grow and copy mid-pass; the column index or, where
    // it cannot be used, the smaller hash map finds them (`VoxelAccumulator::add_rows`).
    let mut acc = VoxelAccumulator::new(voxel_m, pixels / 2);
    acc.add_rows(
        depth,
        cam,
        workspace,
        (region.x1, x2),
        (region.y1, y2),
        stride,
        &ray_x,
    );
    acc.finish()
}

type VoxelKey = (i32, i32, i32);

/// No voxel: beyond every coordinate a point in the workspace floors to.
const NO_VOXEL: (VoxelKey, u32) = ((i32::MIN, i32::MIN, i32::MIN), 0);

/// `x.floor() as i32` for the voxel coordinates of points in the workspace (finite,
/// far inside i32): truncation corrected for negatives, a few instructions where the
/// general [`floor_i32`] clamps and saturates.
#[inline(always)]
fn voxel_floor(x: f64) -> i32 {
    let t = x as i32;
    t - i32::from((t as f64) > x)
}

/// The voxels of each (x, y) voxel column of a bounded range, as chains through the
/// voxels' z coordinates: a lookup is one array read and a step or two along a chain,
/// where a hash map costs a hash and a probe into a table far larger than the cache.
struct ColumnIndex {
    x0: i32,
    y0: i32,
    nx: i32,
    ny: i32,
    /// The newest voxel of each column (`x - x0 + (y - y0) nx`), or [`NO_LINK`].
    head: Vec<u32>,
    /// Per voxel: its z coordinate and the column's previous voxel.
    chain: Vec<(i32, u32)>,
}

const NO_LINK: u32 = u32::MAX;

/// Columns beyond this many (4 MB of heads) fall back to the hash map.
const MAX_COLUMNS: i64 = 1 << 20;

impl ColumnIndex {
    /// An index for voxel x in `x` and y in `y` (inclusive), or `None` when the range
    /// holds more than [`MAX_COLUMNS`] columns.
    fn new((xa, xb): (i32, i32), (ya, yb): (i32, i32), capacity: usize) -> Option<ColumnIndex> {
        let nx = i64::from(xb) - i64::from(xa) + 1;
        let ny = i64::from(yb) - i64::from(ya) + 1;
        if nx <= 0 || ny <= 0 || nx * ny > MAX_COLUMNS {
            return None;
        }
        Some(ColumnIndex {
            x0: xa,
            y0: ya,
            nx: nx as i32,
            ny: ny as i32,
            head: vec![NO_LINK; (nx * ny) as usize],
            chain: Vec::with_capacity(capacity),
        })
    }

    /// The column of `key`, or `None` outside the range.
    #[inline(always)]
    fn column(&self, key: VoxelKey) -> Option<usize> {
        let dx = key.0.wrapping_sub(self.x0);
        let dy = key.1.wrapping_sub(self.y0);
        ((dx as u32) < self.nx as u32 && (dy as u32) < self.ny as u32)
            .then(|| dx as usize + dy as usize * self.nx as usize)
    }

    /// The voxel `key` in `column`, or `None`.
    #[inline(always)]
    fn find(&self, column: usize, z: i32) -> Option<u32> {
        let mut i = self.head[column];
        while i != NO_LINK {
            let (zi, next) = self.chain[i as usize];
            if zi == z {
                return Some(i);
            }
            i = next;
        }
        None
    }

    /// Records voxel `id` (the next one, `chain.len()`) in `column`.
    #[inline(always)]
    fn push(&mut self, column: usize, z: i32, id: u32) {
        debug_assert_eq!(id as usize, self.chain.len());
        self.chain.push((z, self.head[column]));
        self.head[column] = id;
    }
}

/// Running sums per voxel, in order of each voxel's first point.
struct VoxelAccumulator {
    inv: f64,
    /// Voxels inside the bounds of the columns, when the pass knows them.
    columns: Option<ColumnIndex>,
    /// Every other voxel.
    index: VoxelMap<u32>,
    sums: Vec<(Vector3<f64>, u32, (u32, u32))>,
    /// The previous point's voxel: neighbouring pixels mostly share one.
    last: (VoxelKey, u32),
}

impl VoxelAccumulator {
    /// Room for `capacity` voxels in the sums; no index yet (see
    /// [`VoxelAccumulator::reserve_map`] and [`VoxelAccumulator::columns_for`]).
    fn new(voxel_m: f64, capacity: usize) -> VoxelAccumulator {
        VoxelAccumulator {
            inv: 1.0 / voxel_m,
            columns: None,
            index: VoxelMap::default(),
            sums: Vec::with_capacity(capacity),
            last: NO_VOXEL,
        }
    }

    /// Sizes the hash map for the usual count of voxels (0.3 a visited pixel, 0.6 of
    /// the sums' room), so it grows only on the densest frames: a larger table only
    /// spreads the lookups over more cache lines and fresh pages (a map sized for every
    /// frame cost 0.6 ms a plan).
    fn reserve_map(&mut self) {
        self.index.reserve(self.sums.capacity() * 3 / 5);
    }

    #[inline]
    fn add(&mut self, p: &Point3<f64>, px: (u32, u32)) {
        let mut none = NO_VOXEL;
        self.add_near(p, px, &mut none);
    }

    /// Adds `p`; `near` is a voxel seen close by (the pixel above), checked before the
    /// hash map and updated.
    #[inline]
    fn add_near(&mut self, p: &Point3<f64>, px: (u32, u32), near: &mut (VoxelKey, u32)) {
        let key = if p.x.abs().max(p.y.abs()).max(p.z.abs()) * self.inv < 1e9 {
            self.near_key(p)
        } else {
            (
                floor_i32(p.x * self.inv),
                floor_i32(p.y * self.inv),
                floor_i32(p.z * self.inv),
            )
        };
        self.add_keyed(key, p, px, near);
    }

    /// The voxel of `p`, for coordinates under 1e9 voxels (where [`voxel_floor`] holds).
    #[inline(always)]
    fn near_key(&self, p: &Point3<f64>) -> VoxelKey {
        (
            voxel_floor(p.x * self.inv),
            voxel_floor(p.y * self.inv),
            voxel_floor(p.z * self.inv),
        )
    }

    #[inline(always)]
    fn add_keyed(
        &mut self,
        key: VoxelKey,
        p: &Point3<f64>,
        px: (u32, u32),
        near: &mut (VoxelKey, u32),
    ) {
        let i = if self.last.0 == key {
            self.last.1
        } else if near.0 == key {
            near.1
        } else if let Some(columns) = &mut self.columns
            && let Some(column) = columns.column(key)
        {
            match columns.find(column, key.2) {
                Some(i) => i,
                None => {
                    let i = self.sums.len() as u32;
                    self.sums.push((Vector3::zeros(), 0, px));
                    columns.push(column, key.2, i);
                    i
                }
            }
        } else {
            let sums = &mut self.sums;
            let columns = &mut self.columns;
            *self.index.entry(key).or_insert_with(|| {
                sums.push((Vector3::zeros(), 0, px));
                // Keeps the chains indexed by voxel id.
                if let Some(c) = columns {
                    c.chain.push((0, NO_LINK));
                }
                (sums.len() - 1) as u32
            })
        };
        self.last = (key, i);
        *near = (key, i);
        let s = &mut self.sums[i as usize];
        s.0 += p.coords;
        s.1 += 1;
    }

    /// Adds every `stride`-th pixel of rows `v0..v1` and columns `u0..u1` that has a
    /// depth inside the workspace; `ray_x` holds each visited column's ray.
    #[allow(clippy::too_many_arguments)]
    fn add_rows(
        &mut self,
        depth: &DepthImage,
        cam: &CameraIntrinsics,
        workspace: &DepthBand,
        (u0, u1): (u32, u32),
        (v0, v1): (u32, u32),
        stride: u32,
        ray_x: &[f64],
    ) {
        // The voxel of the pixel above each column: most pixels share one with it or
        // with their left neighbour, which saves the hash lookup.
        let mut above: Vec<(VoxelKey, u32)> = vec![NO_VOXEL; ray_x.len()];
        // Every point here is a ray times a depth inside the workspace: when the largest
        // such coordinate is far under 1e9 voxels, no point needs the general floor.
        let ray_max = ray_x
            .iter()
            .fold(cam.ray(0.0, v0 as f64).1.abs(), |m, r| m.max(r.abs()))
            .max(cam.ray(0.0, v1 as f64).1.abs())
            .max(1.0);
        let near_only = ray_max * workspace.max_depth_m * self.inv < 1e8;
        if near_only && !ray_x.is_empty() && v0 < v1 {
            self.columns =
                self.columns_for(depth, cam, workspace, (u0, u1), (v0, v1), stride, ray_x);
        }
        if self.columns.is_none() {
            self.reserve_map();
        }
        let mut v = v0;
        while v < v1 {
            let row = (v * depth.width) as usize;
            let ray_y = cam.ray(0.0, v as f64).1;
            let mut u = u0;
            let mut col = 0usize;
            while u < u1 {
                let r = depth.raw[row + u as usize];
                if r != 0 {
                    let z = r as f64 * depth.scale_m;
                    let p = Point3::new(ray_x[col] * z, ray_y * z, z);
                    if workspace.contains_cam(&p) {
                        if near_only {
                            let key = self.near_key(&p);
                            self.add_keyed(key, &p, (u, v), &mut above[col]);
                        } else {
                            self.add_near(&p, (u, v), &mut above[col]);
                        }
                    }
                }
                u += stride;
                col += 1;
            }
            v += stride;
        }
    }

    /// The column index for the pass over `add_rows`' pixels: the voxel x and y that
    /// the columns' rays reach between the nearest and the farthest depth kept.
    #[allow(clippy::too_many_arguments)]
    fn columns_for(
        &self,
        depth: &DepthImage,
        cam: &CameraIntrinsics,
        workspace: &DepthBand,
        (u0, u1): (u32, u32),
        (v0, v1): (u32, u32),
        stride: u32,
        ray_x: &[f64],
    ) -> Option<ColumnIndex> {
        let (mut lo, mut hi) = (u16::MAX, 0u16);
        for v in (v0..v1).step_by(stride as usize) {
            let row = (v * depth.width) as usize;
            for u in (u0..u1).step_by(stride as usize) {
                let r = depth.raw[row + u as usize];
                let z = r as f64 * depth.scale_m;
                if r != 0 && z >= workspace.min_depth_m && z <= workspace.max_depth_m {
                    lo = lo.min(r);
                    hi = hi.max(r);
                }
            }
        }
        if lo > hi {
            return None;
        }
        let (z_lo, z_hi) = (lo as f64 * depth.scale_m, hi as f64 * depth.scale_m);
        let last_v = v0 + (v1 - 1 - v0) / stride * stride;
        let rays_y = (cam.ray(0.0, v0 as f64).1, cam.ray(0.0, last_v as f64).1);
        let rays_x = (ray_x[0], ray_x[ray_x.len() - 1]);
        // A point's coordinate is a ray times a depth, and rounding keeps products in
        // order: the extremes are products of the extremes. One voxel of slack each way.
        let span = |(ra, rb): (f64, f64)| {
            let ends =
                [ra * z_lo, ra * z_hi, rb * z_lo, rb * z_hi].map(|c| voxel_floor(c * self.inv));
            (
                ends.iter().min().copied().unwrap_or(0).saturating_sub(1),
                ends.iter().max().copied().unwrap_or(0).saturating_add(1),
            )
        };
        ColumnIndex::new(span(rays_x), span(rays_y), self.sums.capacity())
    }

    fn finish(self) -> CameraCloud {
        CameraCloud {
            p_cam_m: self
                .sums
                .iter()
                .map(|(s, n, _)| Point3::from(*s / *n as f64))
                .collect(),
            pixel: self.sums.iter().map(|(_, _, px)| *px).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-pass voxel cloud against the reference: every pixel deprojected, then voxelised in pixel order.
    #[test]
    fn voxel_pass_matches_deproject_then_downsample() {
        let (w, h) = (640u32, 480u32);
        // A slanted, rippled surface with holes: voxels shared across the two bands.
        let raw: Vec<u16> = (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                if (u * 7 + v * 13) % 29 == 0 {
                    0
                } else {
                    (600.0 + 0.4 * v as f64 + 8.0 * ((u as f64) * 0.05).sin()) as u16
                }
            })
            .collect();
        let depth = DepthImage {
            width: w,
            height: h,
            raw,
            scale_m: 0.001,
        };
        let cam = CameraIntrinsics {
            width: w,
            height: h,
            fx: 600.0,
            fy: 600.0,
            cx: 319.5,
            cy: 239.5,
        };
        let band = DepthBand::default();
        for (region, stride) in [
            (
                PixelBox {
                    x1: 0,
                    y1: 0,
                    x2: w,
                    y2: h,
                },
                1,
            ),
            (
                PixelBox {
                    x1: 100,
                    y1: 37,
                    x2: 500,
                    y2: 451,
                },
                2,
            ),
            (
                PixelBox {
                    x1: 10,
                    y1: 10,
                    x2: 60,
                    y2: 70,
                },
                1,
            ),
        ] {
            let fast = deproject_voxels(&depth, &cam, region, stride, &band, 0.003);
            let reference =
                voxel_downsample(&deproject(&depth, &cam, region, stride, &band), 0.003);
            assert_eq!(fast.len(), reference.len(), "{region:?}");
            let first_other = fast
                .pixel
                .iter()
                .zip(&reference.pixel)
                .position(|(a, b)| a != b);
            assert_eq!(first_other, None, "{region:?}: voxel order differs");
            let worst = fast
                .p_cam_m
                .iter()
                .zip(&reference.p_cam_m)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max);
            assert!(worst < 1e-12, "{region:?}: {worst}");
        }
    }

    #[test]
    fn voxel_merges_dense_points() {
        let cloud = CameraCloud {
            p_cam_m: vec![
                Point3::new(0.001, 0.001, 0.5),
                Point3::new(0.002, 0.002, 0.5),
                Point3::new(0.02, 0.0, 0.5),
            ],
            pixel: vec![(0, 0), (1, 1), (9, 9)],
        };
        let d = voxel_downsample(&cloud, 0.005);
        assert_eq!(d.len(), 2);
    }
}
