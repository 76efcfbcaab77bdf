//! Point clouds from depth images, in the camera frame (OpenCV: x right, y down,
//! z forward), metres: deprojection, workspace crop, voxel downsampling, kNN-PCA
//! normals and the RANSAC support plane.

pub mod crease;
pub mod grid;
pub mod par;
mod voxel;

use std::num::NonZero;
use std::sync::{Arc, OnceLock};

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::scene::{CameraIntrinsics, DepthImage, PixelBox};

pub use grid::PointGrid;
pub use voxel::{deproject_voxels, voxel_downsample};

/// Points in the camera frame with the pixel each came from.
#[derive(Debug, Clone, Default)]
pub struct CameraCloud {
    pub p_cam_m: Vec<Point3<f64>>,
    /// (u, v) pixel of each point (the first pixel of a voxel after downsampling).
    pub pixel: Vec<(u32, u32)>,
}

impl CameraCloud {
    pub fn len(&self) -> usize {
        self.p_cam_m.len()
    }
    pub fn is_empty(&self) -> bool {
        self.p_cam_m.is_empty()
    }
}

/// The depth band of the camera the planner may look at and grasp in. Points outside are dropped
/// before planning, so a far background or sensor artefacts cannot attract a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthBand {
    /// Nearest optical-axis depth kept, metres.
    pub min_depth_m: f64,
    /// Farthest optical-axis depth kept, metres.
    pub max_depth_m: f64,
}

impl Default for DepthBand {
    fn default() -> Self {
        DepthBand {
            min_depth_m: 0.1,
            max_depth_m: 3.0,
        }
    }
}

impl DepthBand {
    #[inline]
    pub fn contains_cam(&self, p_cam_m: &Point3<f64>) -> bool {
        p_cam_m.z >= self.min_depth_m && p_cam_m.z <= self.max_depth_m
    }
}

/// Deprojects the valid depth pixels of `region` (every `stride`-th pixel in u and v)
/// and keeps those inside the workspace. Depth is optical-axis z, so a pixel centre
/// (u, v) maps to ((u - cx) z / fx, (v - cy) z / fy, z).
pub fn deproject(
    depth: &DepthImage,
    cam: &CameraIntrinsics,
    region: PixelBox,
    stride: u32,
    workspace: &DepthBand,
) -> CameraCloud {
    let stride = stride.max(1);
    let mut out = CameraCloud::default();
    let x2 = region.x2.min(depth.width);
    let y2 = region.y2.min(depth.height);
    let mut v = region.y1;
    while v < y2 {
        let row = (v * depth.width) as usize;
        let mut u = region.x1;
        while u < x2 {
            let r = depth.raw[row + u as usize];
            if r != 0 {
                let z = r as f64 * depth.scale_m;
                let p = cam.deproject(u as f64, v as f64, z);
                if workspace.contains_cam(&p) {
                    out.p_cam_m.push(p);
                    out.pixel.push((u, v));
                }
            }
            u += stride;
        }
        v += stride;
    }
    out
}

/// A spatial index over a point set (metres): a uniform grid for the queries at the
/// planner's scale ([`PointIndex::grid`]), and a kd-tree, built on the first
/// [`PointIndex::nearest`] or [`PointIndex::within`], for queries at any distance.
///
/// A clone shares the same index (for [`LazyNormals`], which outlives the stage that
/// built it).
#[derive(Clone)]
pub struct PointIndex {
    points: Arc<[Point3<f64>]>,
    grid: Arc<PointGrid>,
    tree: Arc<OnceLock<ImmutableKdTree<f64, 3>>>,
}

impl std::fmt::Debug for PointIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PointIndex")
            .field("points", &self.points.len())
            .finish_non_exhaustive()
    }
}

impl PointIndex {
    /// Cell of the grid: about the radius of the box filter's links and of a 12-point
    /// neighbourhood in a 3 mm voxel cloud.
    pub const GRID_CELL_M: f64 = 0.005;

    /// `None` for an empty point set.
    pub fn new(points: &[Point3<f64>]) -> Option<PointIndex> {
        if points.is_empty() {
            return None;
        }
        Some(PointIndex {
            points: points.into(),
            grid: Arc::new(PointGrid::new(points, Self::GRID_CELL_M)),
            tree: Arc::new(OnceLock::new()),
        })
    }

    /// The indexed point `i` (as given to [`PointIndex::new`]).
    pub fn point(&self, i: usize) -> &Point3<f64> {
        &self.points[i]
    }

    /// The grid over the same points (same indices).
    pub fn grid(&self) -> &PointGrid {
        &self.grid
    }

    fn tree(&self) -> &ImmutableKdTree<f64, 3> {
        self.tree.get_or_init(|| {
            let entries: Vec<[f64; 3]> = self.points.iter().map(|p| [p.x, p.y, p.z]).collect();
            ImmutableKdTree::new_from_slice(&entries)
                .expect("a kd-tree over a non-empty f64 slice always builds")
        })
    }

    /// Indices of the `k` nearest points to `q`, nearest first.
    pub fn nearest(&self, q: &Point3<f64>, k: usize) -> Vec<usize> {
        let Some(k) = NonZero::new(k) else {
            return Vec::new();
        };
        self.tree()
            .query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect()
    }

    /// Indices of all points within `radius_m` of `q` (any order).
    pub fn within(&self, q: &Point3<f64>, radius_m: f64) -> Vec<usize> {
        self.tree()
            .query(&[q.x, q.y, q.z])
            .within::<SquaredEuclidean<f64>>(radius_m * radius_m)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect()
    }
}

/// Surface normals and curvature of `points[i]` for each `i` in `which`, from the PCA of
/// the point's `k` nearest neighbours in `index` (which indexes `points`); normals
/// point toward the camera (origin of the camera frame), the side the sensor saw.
pub fn estimate_normals(
    points: &[Point3<f64>],
    index: &PointIndex,
    k: usize,
    which: &[usize],
) -> (Vec<Unit<Vector3<f64>>>, Vec<f64>) {
    let mut normals = Vec::with_capacity(which.len());
    let mut curvature = Vec::with_capacity(which.len());
    for p in which.iter().map(|&i| &points[i]) {
        let nb = index.nearest(p, k);
        let (n, c) = pca_normal(nb.iter().map(|&i| &points[i])).unwrap_or((Vector3::z(), 1.0));
        let n = if n.dot(&(-p.coords)) < 0.0 { -n } else { n };
        normals.push(Unit::new_normalize(n));
        curvature.push(c);
    }
    (normals, curvature)
}

/// The PCA normal (toward the camera) at `p` from its `k` nearest points in `index`'s
/// grid (the same neighbours, nearest first, as [`estimate_normals`]' kd-tree).
fn grid_normal(
    p: &Point3<f64>,
    k: usize,
    index: &PointIndex,
    nb: &mut Vec<usize>,
    search: &mut grid::KnnSearch,
) -> Unit<Vector3<f64>> {
    index.grid().nearest_into(p, k, nb, search);
    let (n, _) = pca_normal(nb.iter().map(|&j| index.point(j))).unwrap_or((Vector3::z(), 1.0));
    Unit::new_normalize(if n.dot(&(-p.coords)) < 0.0 { -n } else { n })
}

/// The normals of chosen points of an indexed cloud, each estimated when first read:
/// the same values as [`estimate_normals`], but a plan reads only the points in
/// its contact bands (and its seeds), often a small part of the target, and each
/// estimate is a kNN search and an eigen-decomposition. Safe to read from many threads.
#[derive(Debug, Clone)]
pub struct LazyNormals {
    index: PointIndex,
    k: usize,
    which: Vec<usize>,
    cache: Vec<OnceLock<Unit<Vector3<f64>>>>,
}

impl LazyNormals {
    /// The normals of the indexed points `which` (in that order) from `k` neighbours.
    pub fn new(index: PointIndex, k: usize, which: Vec<usize>) -> LazyNormals {
        LazyNormals {
            cache: (0..which.len()).map(|_| OnceLock::new()).collect(),
            index,
            k,
            which,
        }
    }

    pub fn len(&self) -> usize {
        self.which.len()
    }

    pub fn is_empty(&self) -> bool {
        self.which.is_empty()
    }

    /// The normal of the `j`-th chosen point (`which[j]`).
    pub fn get(&self, j: usize) -> Unit<Vector3<f64>> {
        *self.cache[j].get_or_init(|| {
            thread_local! {
                static SCRATCH: std::cell::RefCell<(Vec<usize>, grid::KnnSearch)> =
                    std::cell::RefCell::default();
            }
            SCRATCH.with_borrow_mut(|(nb, search)| {
                let p = self.index.point(self.which[j]);
                grid_normal(p, self.k, &self.index, nb, search)
            })
        })
    }
}

/// Normal (smallest principal axis) and surface variation lambda_min / sum(lambda).
fn pca_normal<'a>(
    pts: impl Iterator<Item = &'a Point3<f64>> + Clone,
) -> Option<(Vector3<f64>, f64)> {
    let mut n = 0usize;
    let mut mean = Vector3::zeros();
    for p in pts.clone() {
        mean += p.coords;
        n += 1;
    }
    if n < 3 {
        return None;
    }
    mean /= n as f64;
    let mut cov = Matrix3::zeros();
    for p in pts {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let sum: f64 = eig.eigenvalues.iter().map(|x| x.max(0.0)).sum();
    let curv = if sum > 0.0 {
        eig.eigenvalues[imin].max(0.0) / sum
    } else {
        0.0
    };
    Some((eig.eigenvectors.column(imin).into_owned(), curv))
}

/// A plane `n . p = d` with unit normal `n` (camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Unit<Vector3<f64>>,
    pub d_m: f64,
}

impl Plane {
    /// Signed distance in metres, positive on the side the normal points to.
    #[inline]
    pub fn signed_distance_m(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.d_m
    }
}

/// The support plane (table) found by RANSAC on `points`, refined by least squares on
/// its inliers, its normal oriented toward the camera ("up" for a camera above the
/// table). Deterministic: the seed is fixed so a plan can be reproduced.
pub fn fit_support_plane(
    points: &[Point3<f64>],
    iterations: usize,
    inlier_m: f64,
) -> Option<(Plane, usize)> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = SmallRng::seed_from_u64(0x5eed_7ab1e);
    let hypotheses: Vec<Plane> = (0..iterations)
        .filter_map(|_| {
            let a = points[rng.random_range(0..points.len())];
            let b = points[rng.random_range(0..points.len())];
            let c = points[rng.random_range(0..points.len())];
            plane_through(&a, &b, &c)
        })
        .collect();
    // Preemptive RANSAC: every hypothesis is counted on an even subsample of the
    // points, the few best of them on all the points, and the first with the most
    // inliers wins. Counting all 200 on every point cost more than the rest of the
    // plane fit; the least-squares refit below uses every inlier either way.
    let step = points.len().div_ceil(RANSAC_SUBSAMPLE).max(1);
    let sample: Vec<Point3<f64>> = points.iter().step_by(step).copied().collect();
    let sample = PointColumns::new(&sample);
    let mut ranked: Vec<(usize, usize)> = hypotheses
        .iter()
        .enumerate()
        .map(|(i, h)| (sample.count_near(h, 0..sample.x.len(), inlier_m), i))
        .collect();
    ranked.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    ranked.truncate(RANSAC_FINALISTS);
    ranked.sort_by_key(|&(_, i)| i);
    let finalists: Vec<Plane> = ranked.iter().map(|&(_, i)| hypotheses[i]).collect();
    let best = first_best_plane(&PointColumns::new(points), &finalists, inlier_m);
    let (plane, _) = best?;
    let inliers: Vec<&Point3<f64>> = points
        .iter()
        .filter(|p| plane.signed_distance_m(p).abs() < inlier_m)
        .collect();
    let (n, _) = pca_normal(inliers.iter().copied())?;
    let centroid = inliers
        .iter()
        .fold(Vector3::zeros(), |acc, p| acc + p.coords)
        / inliers.len() as f64;
    // Camera at the origin: orient the normal toward it.
    let n = if n.dot(&(-centroid)) < 0.0 { -n } else { n };
    let refined = Plane {
        normal: Unit::new_normalize(n),
        d_m: n.dot(&centroid),
    };
    let count = points
        .iter()
        .filter(|p| refined.signed_distance_m(p).abs() < inlier_m)
        .count();
    Some((refined, count))
}

/// Points each RANSAC hypothesis is counted on (an even subsample of the cloud).
const RANSAC_SUBSAMPLE: usize = 2048;
/// Hypotheses counted on every point: the best on the subsample.
const RANSAC_FINALISTS: usize = 4;

/// The plane through three points, `None` when they are (nearly) collinear.
fn plane_through(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Option<Plane> {
    let n = (b - a).cross(&(c - a));
    let norm = n.norm();
    if norm < 1e-9 {
        return None;
    }
    let n = n / norm;
    Some(Plane {
        normal: Unit::new_unchecked(n),
        d_m: n.dot(&a.coords),
    })
}

/// Points as three coordinate arrays, so a plane's distance to all of them is one
/// vectorised loop.
struct PointColumns {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
}

impl PointColumns {
    fn new(points: &[Point3<f64>]) -> PointColumns {
        PointColumns {
            x: points.iter().map(|p| p.x).collect(),
            y: points.iter().map(|p| p.y).collect(),
            z: points.iter().map(|p| p.z).collect(),
        }
    }

    /// Points of `range` within `inlier_m` of `plane` (the same sums as
    /// [`Plane::signed_distance_m`]).
    #[inline]
    fn count_near(&self, plane: &Plane, range: std::ops::Range<usize>, inlier_m: f64) -> usize {
        let (nx, ny, nz) = (plane.normal.x, plane.normal.y, plane.normal.z);
        let (x, y, z) = (
            &self.x[range.clone()],
            &self.y[range.clone()],
            &self.z[range],
        );
        x.iter()
            .zip(y)
            .zip(z)
            .map(|((x, y), z)| usize::from((nx * x + ny * y + nz * z - plane.d_m).abs() < inlier_m))
            .sum()
    }
}

/// The first of `hypotheses` with the most points within `inlier_m`, and that count.
/// A hypothesis stops being counted once it can no longer beat the best so far.
fn first_best_plane(
    points: &PointColumns,
    hypotheses: &[Plane],
    inlier_m: f64,
) -> Option<(Plane, usize)> {
    const CHUNK: usize = 512;
    let n = points.x.len();
    let mut best: Option<(Plane, usize)> = None;
    'next: for plane in hypotheses {
        let mut count = 0usize;
        let mut at = 0usize;
        while at < n {
            if let Some((_, b)) = best
                && count + (n - at) <= b
            {
                continue 'next;
            }
            let end = (at + CHUNK).min(n);
            count += points.count_near(plane, at..end, inlier_m);
            at = end;
        }
        if best.as_ref().is_none_or(|(_, c)| count > *c) {
            best = Some((*plane, count));
        }
    }
    best
}

/// What the camera saw along the image border, so a gripper part that projects outside
/// the image can be judged: a single view cannot see past its border, and an object
/// cut off there most likely continues beyond it.
#[derive(Debug, Clone)]
pub struct ImageBorder {
    width: u32,
    height: u32,
    /// Camera-frame point of the outermost valid pixel in each column (top, bottom) and
    /// row (left, right) within `BAND_PX` of the edge; `None` where none has a reading
    /// inside the workspace.
    top: Vec<Option<Point3<f64>>>,
    bottom: Vec<Option<Point3<f64>>>,
    left: Vec<Option<Point3<f64>>>,
    right: Vec<Option<Point3<f64>>>,
}

impl ImageBorder {
    /// Pixels from the edge searched for a reading.
    const BAND_PX: u32 = 3;

    pub fn new(depth: &DepthImage, cam: &CameraIntrinsics, workspace: &DepthBand) -> ImageBorder {
        let (w, h) = (depth.width, depth.height);
        let at = |u: u32, v: u32| {
            depth
                .z_m(u, v)
                .map(|z| cam.deproject(u as f64, v as f64, z))
                .filter(|p| workspace.contains_cam(p))
        };
        let band = Self::BAND_PX.min(w).min(h);
        // The first reading walking inward from the edge, over `band` pixels.
        let inward = |edge: &dyn Fn(u32) -> (u32, u32)| {
            (0..band).find_map(|k| {
                let (u, v) = edge(k);
                at(u, v)
            })
        };
        ImageBorder {
            width: w,
            height: h,
            top: (0..w).map(|u| inward(&|k| (u, k))).collect(),
            bottom: (0..w).map(|u| inward(&|k| (u, h - 1 - k))).collect(),
            left: (0..h).map(|v| inward(&|k| (k, v))).collect(),
            right: (0..h).map(|v| inward(&|k| (w - 1 - k, v))).collect(),
        }
    }

    /// The surfaces seen at the border where pixel (u, v), outside the image, leaves it:
    /// the column or row it is clamped to, `window_px` either side. `None` for a pixel
    /// inside the image. Entries are `None` where the border pixel had no reading.
    pub fn beyond(&self, u_px: f64, v_px: f64, window_px: u32) -> Option<Vec<Option<Point3<f64>>>> {
        let (w, h) = (self.width as f64, self.height as f64);
        let inside_u = u_px >= -0.5 && u_px < w - 0.5;
        let inside_v = v_px >= -0.5 && v_px < h - 0.5;
        if inside_u && inside_v {
            return None;
        }
        let mut out = Vec::new();
        let mut take = |line: &[Option<Point3<f64>>], at: f64| {
            let c = at.round().clamp(0.0, (line.len() - 1) as f64) as i64;
            let lo = (c - window_px as i64).max(0) as usize;
            let hi = ((c + window_px as i64) as usize).min(line.len() - 1);
            out.extend_from_slice(&line[lo..=hi]);
        };
        if !inside_v {
            take(if v_px < 0.0 { &self.top } else { &self.bottom }, u_px);
        }
        if !inside_u {
            take(if u_px < 0.0 { &self.left } else { &self.right }, v_px);
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_fit_recovers_tilted_table() {
        let n = Vector3::new(0.0, -0.6, -0.8);
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let x = -0.2 + i as f64 * 0.01;
                let y = -0.2 + j as f64 * 0.01;
                // n . p = -0.6 (n toward the camera) => z = (-0.6 + 0.6 y) / -0.8
                let z = (-0.6 + 0.6 * y) / -0.8;
                pts.push(Point3::new(x, y, z));
            }
        }
        // An object on it.
        for i in 0..100 {
            pts.push(Point3::new(0.0, 0.0, 0.5 + i as f64 * 1e-3));
        }
        let (plane, inliers) = fit_support_plane(&pts, 100, 0.003).unwrap();
        assert!(inliers >= 1600);
        assert!(
            (plane.normal.into_inner() - n).norm() < 1e-6,
            "{:?}",
            plane.normal
        );
        assert!((plane.d_m + 0.6).abs() < 1e-6);
    }

    #[test]
    fn normals_point_to_camera() {
        let pts: Vec<Point3<f64>> = (0..100)
            .map(|i| Point3::new((i % 10) as f64 * 0.002, (i / 10) as f64 * 0.002, 0.5))
            .collect();
        let idx = PointIndex::new(&pts).unwrap();
        let all: Vec<usize> = (0..pts.len()).collect();
        let (n, c) = estimate_normals(&pts, &idx, 8, &all);
        assert!(n.iter().all(|n| (n.z + 1.0).abs() < 1e-9));
        assert!(c.iter().all(|c| *c < 1e-9));
    }

    /// Read in any order from two threads, the lazy normals (grid neighbours) are bit
    /// for bit the kd-tree's eager ones (a curved, noisy surface, so the neighbourhoods
    /// and their ties matter).
    #[test]
    fn lazy_normals_equal_the_eager_ones() {
        let pts: Vec<Point3<f64>> = (0..3000)
            .map(|i| {
                let (x, y) = ((i % 60) as f64 * 0.003, (i / 60) as f64 * 0.003);
                let noise = ((i * 7919) % 101) as f64 * 1e-5;
                Point3::new(x, y, 0.5 + 0.4 * (x * x + y * y) + noise)
            })
            .collect();
        let idx = PointIndex::new(&pts).unwrap();
        let which: Vec<usize> = (0..pts.len()).filter(|i| i % 3 != 1).collect();
        let (eager, _) = estimate_normals(&pts, &idx, 12, &which);
        let lazy = LazyNormals::new(idx.clone(), 12, which.clone());
        assert_eq!(lazy.len(), which.len());
        std::thread::scope(|s| {
            s.spawn(|| {
                (0..which.len()).rev().for_each(|j| {
                    lazy.get(j);
                })
            });
            for j in (0..which.len()).step_by(7) {
                assert_eq!(lazy.get(j), eager[j], "point {j}");
            }
        });
        for (j, n) in eager.iter().enumerate() {
            assert_eq!(lazy.get(j), *n, "point {j}");
        }
    }

    #[test]
    fn border_reports_what_leaves_the_image() {
        // 8x6 image: the bottom row sees a surface 0.1 m nearer in columns 2..4.
        let (w, h) = (8u32, 6u32);
        let mut raw = vec![1000u16; (w * h) as usize];
        for u in 2..5 {
            raw[((h - 1) * w + u) as usize] = 900;
        }
        raw[0] = 0; // no reading at (0, 0), but (0, 1) has one
        let depth = DepthImage {
            width: w,
            height: h,
            raw,
            scale_m: 0.001,
        };
        let cam = CameraIntrinsics {
            width: w,
            height: h,
            fx: 10.0,
            fy: 10.0,
            cx: 3.5,
            cy: 2.5,
        };
        let b = ImageBorder::new(&depth, &cam, &DepthBand::default());
        assert!(b.beyond(3.0, 3.0, 1).is_none(), "inside the image");
        let below = b.beyond(3.0, 9.0, 1).unwrap();
        assert_eq!(below.len(), 3);
        assert!(below.iter().all(|p| (p.unwrap().z - 0.9).abs() < 1e-9));
        let below_left = b.beyond(0.0, 9.0, 0).unwrap();
        assert!((below_left[0].unwrap().z - 1.0).abs() < 1e-9);
        // Past the top-left corner: the top row and the left column are both read.
        let corner = b.beyond(-4.0, -4.0, 0).unwrap();
        assert_eq!(corner.len(), 2);
        assert!(corner.iter().all(|p| (p.unwrap().z - 1.0).abs() < 1e-9));
    }
}
