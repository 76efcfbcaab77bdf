//! Farthest-point sampling, exactly as the plain scan (the iterative argmax of the
//! running minimum squared distance, float64, ties to the lowest index) but over spatial
//! blocks: a block whose bounding box is farther from the new centre than its points'
//! largest running minimum cannot change, so it is skipped. After the first few dozen
//! centres almost every block is, which makes the 20 000 -> 2048 level several times
//! faster than the scan (the ball queries, not this, are the larger part of the
//! geometry pass). The blocks are the cells of an [`IndexGrid`].

use super::ball::{IndexGrid, bounds};

/// Points per block, about: small enough that a centre touches few points, large
/// enough that the per-block bookkeeping stays small.
const POINTS_PER_BLOCK: usize = 96;

struct Block {
    /// Point indices, ascending (so the first maximum found is the lowest index).
    members: Vec<usize>,
    lo: [f64; 3],
    hi: [f64; 3],
    /// The largest running minimum among the members, and the lowest member index
    /// holding it.
    max_d2: f64,
    arg: usize,
}

impl Block {
    /// Squared distance from `c` to the box, rounded down a little, so that a block
    /// is skipped only when no member can come nearer (the members' own distances are
    /// rounded differently).
    fn lower_bound_d2(&self, c: &[f64; 3]) -> f64 {
        let d2: f64 = (0..3)
            .map(|k| {
                let d = (self.lo[k] - c[k]).max(c[k] - self.hi[k]).max(0.0);
                d * d
            })
            .sum();
        d2 * (1.0 - 1e-9)
    }
}

/// `k` indices of `pts` by farthest-point sampling from `start`, in selection order.
/// Once every point coincides with a chosen one, the lowest index of the remaining
/// maximum (0) repeats, as the plain scan does.
pub fn farthest_point_sample(pts: &[[f32; 3]], k: usize, start: usize) -> Vec<usize> {
    if pts.is_empty() || k == 0 {
        return Vec::new();
    }
    let p: Vec<[f64; 3]> = pts
        .iter()
        .map(|q| [q[0] as f64, q[1] as f64, q[2] as f64])
        .collect();
    let mut blocks = make_blocks(&p);
    let mut min_d2 = vec![f64::INFINITY; p.len()];
    let mut out = Vec::with_capacity(k);
    let mut last = start.min(p.len() - 1);
    out.push(last);
    while out.len() < k {
        let c = p[last];
        for b in blocks.iter_mut() {
            if b.lower_bound_d2(&c) >= b.max_d2 {
                continue;
            }
            let (mut best, mut best_d) = (usize::MAX, f64::NEG_INFINITY);
            for &i in &b.members {
                let q = &p[i];
                let (dx, dy, dz) = (q[0] - c[0], q[1] - c[1], q[2] - c[2]);
                let m = min_d2[i].min(dx * dx + dy * dy + dz * dz);
                min_d2[i] = m;
                if m > best_d {
                    best_d = m;
                    best = i;
                }
            }
            b.max_d2 = best_d;
            b.arg = best;
        }
        let mut best = &blocks[0];
        for b in &blocks[1..] {
            if b.max_d2 > best.max_d2 || (b.max_d2 == best.max_d2 && b.arg < best.arg) {
                best = b;
            }
        }
        last = best.arg;
        out.push(last);
    }
    out
}

/// Blocks of a regular grid over the points' bounding box, empty cells dropped.
fn make_blocks(p: &[[f64; 3]]) -> Vec<Block> {
    let (lo, hi) = bounds(p.iter());
    let cells = (p.len() / POINTS_PER_BLOCK).max(1) as f64;
    // A cubic cell whose count over the box is about `cells` (flat clouds: the
    // thin axis gets one layer).
    let ext: Vec<f64> = (0..3).map(|k| (hi[k] - lo[k]).max(1e-9)).collect();
    let volume: f64 = ext.iter().product();
    let mut edge = (volume / cells).cbrt();
    for _ in 0..3 {
        let total: f64 = ext.iter().map(|e| (e / edge).ceil().max(1.0)).product();
        if total <= 2.0 * cells {
            break;
        }
        edge *= (total / cells).sqrt();
    }
    IndexGrid::new(p, edge)
        .cells()
        .map(|cell| {
            let members: Vec<usize> = cell.iter().map(|&i| i as usize).collect();
            let (lo, hi) = bounds(members.iter().map(|&i| &p[i]));
            Block {
                arg: members[0],
                members,
                lo,
                hi,
                max_d2: f64::INFINITY,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The plain scan the blocks must reproduce.
    fn scan(pts: &[[f32; 3]], k: usize, start: usize) -> Vec<usize> {
        let p: Vec<[f64; 3]> = pts
            .iter()
            .map(|q| [q[0] as f64, q[1] as f64, q[2] as f64])
            .collect();
        let mut min_d2 = vec![f64::INFINITY; p.len()];
        let mut out = vec![start];
        let mut last = start;
        while out.len() < k {
            let c = p[last];
            let (mut best, mut best_d) = (0, f64::NEG_INFINITY);
            for (i, q) in p.iter().enumerate() {
                let (dx, dy, dz) = (q[0] - c[0], q[1] - c[1], q[2] - c[2]);
                min_d2[i] = min_d2[i].min(dx * dx + dy * dy + dz * dz);
                if min_d2[i] > best_d {
                    best_d = min_d2[i];
                    best = i;
                }
            }
            last = best;
            out.push(last);
        }
        out
    }

    #[test]
    fn blocks_choose_what_the_scan_chooses() {
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        for (n, k) in [(20_000, 2048), (2048, 512), (512, 128), (300, 300), (5, 9)] {
            // A table with objects on it: flat, clustered and with exact duplicates.
            let mut pts: Vec<[f32; 3]> = (0..n)
                .map(|i| {
                    if i % 3 == 0 {
                        [
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                            0.0,
                        ]
                    } else {
                        [
                            rng.random_range(-0.05..0.05),
                            rng.random_range(-0.05..0.05),
                            rng.random_range(0.0..0.08),
                        ]
                    }
                })
                .collect();
            for i in (0..n).step_by(17).skip(1) {
                pts[i] = pts[i - 1];
            }
            assert_eq!(
                farthest_point_sample(&pts, k, 0),
                scan(&pts, k, 0),
                "{n} points, {k} centres"
            );
        }
    }

    #[test]
    fn a_grid_of_ties_goes_to_the_lowest_index() {
        // Equal distances everywhere: the scan's first-index rule decides each step.
        let pts: Vec<[f32; 3]> = (0..400)
            .map(|i| [(i % 20) as f32 * 0.01, (i / 20) as f32 * 0.01, 0.0])
            .collect();
        assert_eq!(farthest_point_sample(&pts, 120, 0), scan(&pts, 120, 0));
        let one = [[0.5f32, 0.5, 0.5]; 4];
        assert_eq!(farthest_point_sample(&one, 3, 2), vec![2, 0, 0]);
    }
}
