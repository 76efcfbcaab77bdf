//! The support plane: RANSAC over a subsample, the best few refined on every point.

use nalgebra::{Point3, Unit, Vector3};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::*;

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
pub(super) const RANSAC_SUBSAMPLE: usize = 2048;
/// Hypotheses counted on every point: the best on the subsample.
pub(super) const RANSAC_FINALISTS: usize = 4;

/// The plane through three points, `None` when they are (nearly) collinear.
pub(super) fn plane_through(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> Option<Plane> {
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
pub(super) struct PointColumns {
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
pub(super) fn first_best_plane(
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
