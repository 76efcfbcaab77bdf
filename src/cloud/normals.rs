//! Surface normals: kNN-PCA, from the image grid where it can, computed lazily for the
//! points a stage asks about.

use std::sync::OnceLock;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};

use super::*;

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
pub(super) fn grid_normal(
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
pub(super) fn pca_normal<'a>(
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
