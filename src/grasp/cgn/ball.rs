//! Ball queries with torch_cluster's rule, the first `max_neighbours` sources *by index*
//! with `d^2 < r^2`, without collecting and sorting the whole ball: the sources are
//! bucketed in a grid of cells one radius wide, each cell's indices ascending, and the
//! cells under the ball are merged in index order until enough sources have been found.
//! A ball of the largest radius holds a thousand or more of the 20 000 points, of which
//! only the first 64 by index are kept, so the merge stops after a few hundred.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Sources bucketed by cell, indices ascending within each cell (compressed rows).
pub struct IndexGrid {
    cell_m: f64,
    lo: [f64; 3],
    dims: [usize; 3],
    /// `starts[c]..starts[c + 1]` are cell `c`'s entries in `items`.
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl IndexGrid {
    /// A grid of `cell_m` cells over `pts` (at most about a million cells: a cell grows
    /// when the points spread wider).
    pub fn new(pts: &[[f64; 3]], cell_m: f64) -> IndexGrid {
        let (lo, hi) = bounds(pts.iter());
        let mut cell_m = cell_m.max(1e-6);
        let dims = loop {
            let d: [usize; 3] =
                std::array::from_fn(|k| ((hi[k] - lo[k]) / cell_m).floor() as usize + 1);
            if d.iter().product::<usize>() <= 1 << 20 {
                break d;
            }
            cell_m *= 2.0;
        };
        let mut grid = IndexGrid {
            cell_m,
            lo,
            dims,
            starts: Vec::new(),
            items: Vec::new(),
        };
        let cell_of: Vec<usize> = pts.iter().map(|p| grid.cell_index(p)).collect();
        let mut counts = vec![0u32; dims.iter().product::<usize>() + 1];
        for &c in &cell_of {
            counts[c + 1] += 1;
        }
        for c in 1..counts.len() {
            counts[c] += counts[c - 1];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; pts.len()];
        // In index order, so each cell's entries come out ascending.
        for (i, &c) in cell_of.iter().enumerate() {
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        grid.starts = counts;
        grid.items = items;
        grid
    }

    /// Each non-empty cell's point indices, ascending.
    pub fn cells(&self) -> impl Iterator<Item = &[u32]> {
        self.starts
            .windows(2)
            .filter(|w| w[0] < w[1])
            .map(|w| &self.items[w[0] as usize..w[1] as usize])
    }

    fn coord(&self, x: f64, k: usize) -> usize {
        (((x - self.lo[k]) / self.cell_m).floor().max(0.0) as usize).min(self.dims[k] - 1)
    }

    fn cell_index(&self, p: &[f64; 3]) -> usize {
        let c: [usize; 3] = std::array::from_fn(|k| self.coord(p[k], k));
        (c[0] * self.dims[1] + c[1]) * self.dims[2] + c[2]
    }

    /// The first `most` indices (ascending) of the points with `d2(point, c) < r2`,
    /// into `out` (cleared first). `d2` is the caller's exact distance.
    pub fn first_in_ball(
        &self,
        c: &[f64; 3],
        radius_m: f64,
        most: usize,
        d2: impl Fn(usize) -> f64,
        out: &mut Vec<usize>,
        heap: &mut BinaryHeap<Reverse<(u32, u32, u32)>>,
    ) {
        out.clear();
        heap.clear();
        if most == 0 || self.items.is_empty() {
            return;
        }
        let r2 = radius_m * radius_m;
        // A hair wider than the ball, so rounding cannot drop a cell.
        let reach = radius_m * (1.0 + 1e-9) + 1e-12;
        let lo: [usize; 3] = std::array::from_fn(|k| self.coord(c[k] - reach, k));
        let hi: [usize; 3] = std::array::from_fn(|k| self.coord(c[k] + reach, k));
        // The heap holds each cell's next entry: (source index, its position in
        // `items`, the cell's end there).
        for x in lo[0]..=hi[0] {
            for y in lo[1]..=hi[1] {
                let row = (x * self.dims[1] + y) * self.dims[2];
                for z in lo[2]..=hi[2] {
                    let (s, e) = (self.starts[row + z], self.starts[row + z + 1]);
                    if s < e {
                        heap.push(Reverse((self.items[s as usize], s, e)));
                    }
                }
            }
        }
        while let Some(Reverse((j, at, end))) = heap.pop() {
            if d2(j as usize) < r2 {
                out.push(j as usize);
                if out.len() == most {
                    return;
                }
            }
            if at + 1 < end {
                heap.push(Reverse((self.items[at as usize + 1], at + 1, end)));
            }
        }
    }
}

/// The corners of the points' bounding box (the origin for none).
pub fn bounds<'a>(pts: impl Iterator<Item = &'a [f64; 3]>) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pts {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if lo[0] > hi[0] {
        return ([0.0; 3], [0.0; 3]);
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
        let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
        dx * dx + dy * dy + dz * dz
    }

    #[test]
    fn the_merge_keeps_the_first_by_index_in_the_ball() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        let pts: Vec<[f64; 3]> = (0..5000)
            .map(|_| {
                [
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(0.0..0.05),
                ]
            })
            .collect();
        let (mut out, mut heap) = (Vec::new(), BinaryHeap::new());
        for r in [0.01, 0.04, 0.16, 1.0] {
            let grid = IndexGrid::new(&pts, r);
            for c in pts.iter().step_by(97) {
                grid.first_in_ball(c, r, 64, |j| d2(&pts[j], c), &mut out, &mut heap);
                let want: Vec<usize> = (0..pts.len())
                    .filter(|&j| d2(&pts[j], c) < r * r)
                    .take(64)
                    .collect();
                assert_eq!(out, want, "radius {r}");
            }
        }
    }
}
