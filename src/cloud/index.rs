//! The k-d tree over a cloud's points: nearest neighbours and radius queries.

use std::num::NonZero;
use std::sync::{Arc, OnceLock};

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Point3;

use super::*;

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
