//! The network's geometry pass: every sampling and grouping decision of
//! Contact-GraspNet depends only on xyz, so it is computed here, in Rust, before the one
//! ONNX run that holds every learned layer.
//!
//! The rules are copied from what the network was trained with (torch_cluster's CUDA
//! kernels and torch_geometric's `PointNetConv`); getting them wrong destroys the
//! output (`../shared/notes/cgn.md`):
//! - farthest-point sampling is the iterative argmax of the running minimum squared
//!   distance (float64; ties to the lowest index), from a fixed start;
//! - a ball query keeps the FIRST `max_neighbours` source points by index with
//!   `d^2 < r^2` (not the nearest ones);
//! - `PointNetConv` drops the edge whose source index equals the centre index and adds
//!   source point number `i` to centre `i` (a "self loop" that is, in general, an
//!   unrelated point); groups are padded to `group_size` by repeating their first entry,
//!   which is exact under the max aggregation;
//! - feature propagation interpolates from the 3 nearest coarse points with weights
//!   `1 / max(d^2, 1e-16)`, normalised.
//!
//! Coordinates are the network's frame (z up, mean subtracted, metres) as `f32`, the
//! precision the network sees; distances are computed in `f64` from those values.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::Rng;
use rand::seq::SliceRandom;

/// The sampling constants of the exported network (`models/cgn/cgn.json`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct Sampling {
    /// Points fed to the network.
    pub points: usize,
    /// Centres of the three set-abstraction levels (2048, 512, 128).
    pub centres: [usize; 3],
    /// Ball radii per level, metres.
    pub radii_m: [[f64; 3]; 3],
    /// First-by-index neighbours kept per ball (64).
    pub max_neighbours: usize,
    /// Group width the graph expects: `max_neighbours + 1` (room for the self loop).
    pub group_size: usize,
    /// Neighbours of the feature-propagation interpolation (3).
    pub knn: usize,
}

impl Sampling {
    /// Contact-GraspNet as trained (`cgn-pytorch` 0.4.3, `checkpoints/config.yaml`).
    pub fn contact_graspnet() -> Sampling {
        Sampling {
            points: 20000,
            centres: [2048, 512, 128],
            radii_m: [[0.02, 0.04, 0.08], [0.04, 0.08, 0.16], [0.08, 0.16, 0.32]],
            max_neighbours: 64,
            group_size: 65,
            knn: 3,
        }
    }
}

/// Every index and weight tensor the ONNX graph takes besides `xyz`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkInput {
    /// The resampled cloud, network frame, `points` rows.
    pub xyz: Vec<[f32; 3]>,
    /// Level 0: into `xyz`; level 1: into level 0's centres; level 2: into level 1's.
    pub centres: [Vec<i64>; 3],
    /// `[level][radius]`: `centres[level].len() x group_size` source indices (sources
    /// of level 0 are `xyz`, of level l > 0 the centres of level l - 1).
    pub groups: [[Vec<i64>; 3]; 3],
    /// Feature propagation, coarse to fine: FP1 128 <- 128, FP2 512 <- 128,
    /// FP3 2048 <- 512; `fine x knn` indices into the coarse points.
    pub knn: [Vec<i64>; 3],
    /// The normalised interpolation weights beside `knn`.
    pub knn_w: [Vec<f32>; 3],
    /// Per level, the centres whose features the network computes (ascending); the
    /// others are left 0 and unread.
    pub rows: [Vec<i64>; 3],
    /// The SA1 centres whose heads are meant (ascending): those of the whole pass there;
    /// elsewhere the heads are not the network's and must not be read.
    pub heads: Vec<i64>,
}

impl NetworkInput {
    /// Positions of level `level`'s centres, network frame.
    pub fn centre_positions(&self, level: usize) -> Vec<[f32; 3]> {
        let mut pos: Vec<[f32; 3]> = self.xyz.clone();
        for l in 0..=level.min(2) {
            pos = self.centres[l].iter().map(|&i| pos[i as usize]).collect();
        }
        pos
    }
}

/// Exactly `n_out` indices into `0..n_in` in random order: a sample without
/// replacement, or every index plus random duplicates when there are too few.
pub fn resample<R: Rng>(n_in: usize, n_out: usize, rng: &mut R) -> Vec<usize> {
    if n_in == 0 {
        return Vec::new();
    }
    let mut idx: Vec<usize> = if n_in >= n_out {
        rand::seq::index::sample(rng, n_in, n_out).into_vec()
    } else {
        let mut all: Vec<usize> = (0..n_in).collect();
        all.extend((0..n_out - n_in).map(|_| rng.random_range(0..n_in)));
        all
    };
    idx.shuffle(rng);
    idx
}

fn d2(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    dx * dx + dy * dy + dz * dz
}

use super::ball::IndexGrid;
pub use super::fps::farthest_point_sample;

fn tree(pts: &[[f32; 3]]) -> Option<ImmutableKdTree<f64, 3>> {
    let entries: Vec<[f64; 3]> = pts
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect();
    ImmutableKdTree::new_from_slice(&entries).ok()
}

/// The groups of one ball query with `PointNetConv`'s self loops: for centre `i`, the
/// first `max_neighbours` sources by index with `d^2 < r^2`, minus source `i`, plus
/// source `i`, padded with the first entry to `group_size`. Row-major,
/// `centres.len() x group_size`.
pub fn ball_groups(
    sources: &[[f32; 3]],
    centres: &[[f32; 3]],
    radius_m: f64,
    max_neighbours: usize,
    group_size: usize,
) -> Vec<i64> {
    let [groups] = ball_groups_multi(sources, centres, &[radius_m], max_neighbours, group_size);
    groups
}

/// [`ball_groups`] for several radii at once: one grid of cells per radius
/// ([`IndexGrid`], merged in index order); the centres are split over the cores. One
/// group list per radius: the count is in the types, so a level's three radii give
/// exactly three lists.
pub fn ball_groups_multi<const R: usize>(
    sources: &[[f32; 3]],
    centres: &[[f32; 3]],
    radii_m: &[f64; R],
    max_neighbours: usize,
    group_size: usize,
) -> [Vec<i64>; R] {
    let all: Vec<usize> = (0..centres.len()).collect();
    ball_groups_rows(sources, centres, &all, radii_m, max_neighbours, group_size)
}

/// [`ball_groups_multi`] for the centres `rows` only (ascending indices into
/// `centres`); every other row of the `centres.len() x group_size` result is 0 (a
/// valid index: the network gathers it and leaves it unread).
pub fn ball_groups_rows<const R: usize>(
    sources: &[[f32; 3]],
    centres: &[[f32; 3]],
    rows: &[usize],
    radii_m: &[f64; R],
    max_neighbours: usize,
    group_size: usize,
) -> [Vec<i64>; R] {
    let src64: Vec<[f64; 3]> = sources
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect();
    let grids: Vec<IndexGrid> = radii_m.iter().map(|&r| IndexGrid::new(&src64, r)).collect();
    // Each listed row's groups, one radius after another, on the planner's helper threads.
    let found_rows: Vec<Vec<i64>> = crate::cloud::par::map_indexed(rows.len(), 32, |k| {
        let i = rows[k];
        let c = &centres[i];
        let c64 = [c[0] as f64, c[1] as f64, c[2] as f64];
        let (mut found, mut heap) = (Vec::new(), std::collections::BinaryHeap::new());
        let mut row = Vec::with_capacity(radii_m.len() * group_size);
        for (grid, radius) in grids.iter().zip(radii_m) {
            grid.first_in_ball(
                &c64,
                *radius,
                max_neighbours,
                |j| d2(&sources[j], c),
                &mut found,
                &mut heap,
            );
            found.retain(|&j| j != i);
            if i < sources.len() {
                found.push(i);
            }
            let first_entry = found.first().copied().unwrap_or(0) as i64;
            let start = row.len();
            row.extend(found.iter().take(group_size).map(|&j| j as i64));
            row.resize(start + group_size, first_entry);
        }
        row
    });
    let mut out: [Vec<i64>; R] = std::array::from_fn(|_| vec![0; centres.len() * group_size]);
    for (&i, row) in rows.iter().zip(&found_rows) {
        for (o, g) in out.iter_mut().zip(row.chunks_exact(group_size)) {
            o[i * group_size..(i + 1) * group_size].copy_from_slice(g);
        }
    }
    out
}

/// For each fine point, its `k` nearest coarse points (ties to the lower index) and the
/// normalised weights `1 / max(d^2, 1e-16)`. Row-major, `fine.len() x k`.
pub fn knn_weights(coarse: &[[f32; 3]], fine: &[[f32; 3]], k: usize) -> (Vec<i64>, Vec<f32>) {
    let mut idx = Vec::with_capacity(fine.len() * k);
    let mut w = Vec::with_capacity(fine.len() * k);
    let index = tree(coarse);
    let ask = (k + 2).min(coarse.len());
    for f in fine {
        let mut near: Vec<(f64, usize)> = match (&index, std::num::NonZero::new(ask)) {
            (Some(t), Some(n)) => t
                .query(&[f[0] as f64, f[1] as f64, f[2] as f64])
                .nearest_n::<SquaredEuclidean<f64>>(n)
                .execute()
                .into_iter()
                .map(|r| (d2(&coarse[r.item as usize], f), r.item as usize))
                .collect(),
            _ => Vec::new(),
        };
        near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        near.truncate(k);
        while near.len() < k {
            // Fewer coarse points than k: repeat the nearest (its weight is shared).
            near.push(near.first().copied().unwrap_or((1.0, 0)));
        }
        let raw: Vec<f64> = near.iter().map(|(d, _)| 1.0 / d.max(1e-16)).collect();
        let sum: f64 = raw.iter().sum();
        for ((_, j), r) in near.iter().zip(&raw) {
            idx.push(*j as i64);
            w.push((r / sum) as f32);
        }
    }
    (idx, w)
}

/// The whole geometry pass over an already resampled cloud (`sampling.points` rows,
/// network frame). FPS starts at index 0 on every level: the cloud's order is random
/// already, so this is one fixed draw of torch's random start, and reproducible.
pub fn geometry_pass(xyz: Vec<[f32; 3]>, sampling: &Sampling) -> NetworkInput {
    geometry_pass_for(xyz, sampling, |_| true)
}

/// The geometry pass for the heads at the SA1 centres where `wanted` (their position,
/// network frame) holds: the ball queries, and the rows the network computes
/// ([`NetworkInput::rows`]), are those that these heads depend on, and the heads
/// there are those of the whole pass. A planner reads the heads on its target only,
/// and most of a 1 m region is not the target.
///
/// The heads at SA1 centre `i` read, through the decoder: SA1 row `i` and the SA2 rows
/// of its 3 nearest (FP3); the SA3 rows nearest those (FP2); SA3 at those rows groups
/// SA2 rows, and SA2 at all of these groups SA1 rows. FP1 interpolates SA3 onto itself,
/// where a row's own weight, `1 / 1e-16`, leaves every other below float32 precision.
pub fn geometry_pass_for(
    xyz: Vec<[f32; 3]>,
    sampling: &Sampling,
    wanted: impl Fn(&[f32; 3]) -> bool,
) -> NetworkInput {
    // Positions first: FPS on every level (level l samples level l - 1, level 0 `xyz`).
    let mut centres: [Vec<usize>; 3] = Default::default();
    let mut level_pos: [Vec<[f32; 3]>; 3] = Default::default();
    for level in 0..3 {
        let sources = if level == 0 {
            &xyz
        } else {
            &level_pos[level - 1]
        };
        let chosen = farthest_point_sample(sources, sampling.centres[level], 0);
        level_pos[level] = chosen.iter().map(|&i| sources[i]).collect();
        centres[level] = chosen;
    }
    let sources_of = |level: usize| {
        if level == 0 {
            &xyz
        } else {
            &level_pos[level - 1]
        }
    };
    // FP1: level 2 onto itself; FP2: level 2 onto level 1; FP3: level 1 onto level 0.
    let (k1, w1) = knn_weights(&level_pos[2], &level_pos[2], sampling.knn);
    let (k2, w2) = knn_weights(&level_pos[2], &level_pos[1], sampling.knn);
    let (k3, w3) = knn_weights(&level_pos[1], &level_pos[0], sampling.knn);
    let k = sampling.knn;
    let g = sampling.group_size;
    let heads: Vec<usize> = (0..level_pos[0].len())
        .filter(|&i| wanted(&level_pos[0][i]))
        .collect();
    let all = heads.len() == level_pos[0].len();
    let mut need: [Vec<bool>; 3] = std::array::from_fn(|l| vec![all; level_pos[l].len()]);
    let mark = |need: &mut Vec<bool>, list: &[i64], rows: &[usize], width: usize| {
        for &i in rows {
            for &j in &list[i * width..(i + 1) * width] {
                need[j as usize] = true;
            }
        }
    };
    let listed =
        |need: &Vec<bool>| -> Vec<usize> { (0..need.len()).filter(|&i| need[i]).collect() };
    mark(&mut need[1], &k3, &heads, k);
    let n2a = listed(&need[1]);
    mark(&mut need[2], &k2, &n2a, k);
    let n3 = listed(&need[2]);
    let balls = |level: usize, rows: &[usize]| -> [Vec<i64>; 3] {
        ball_groups_rows(
            sources_of(level),
            &level_pos[level],
            rows,
            &sampling.radii_m[level],
            sampling.max_neighbours,
            g,
        )
    };
    let g3 = balls(2, &n3);
    for list in &g3 {
        mark(&mut need[1], list, &n3, g);
    }
    let n2 = listed(&need[1]);
    let g2 = balls(1, &n2);
    for &i in &heads {
        need[0][i] = true;
    }
    for list in &g2 {
        mark(&mut need[0], list, &n2, g);
    }
    let n1 = listed(&need[0]);
    let g1 = balls(0, &n1);
    let rows = [n1, n2, n3].map(|r| r.into_iter().map(|i| i as i64).collect());
    NetworkInput {
        xyz,
        centres: centres.map(|c| c.into_iter().map(|i| i as i64).collect()),
        groups: [g1, g2, g3],
        rows,
        heads: heads.into_iter().map(|i| i as i64).collect(),
        knn: [k1, k2, k3],
        knn_w: [w1, w2, w3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::SmallRng;

    #[test]
    fn ball_keeps_the_first_by_index_not_the_nearest() {
        // Centre at the origin; sources 0..70 at growing distance except that the
        // nearest ones come last by index.
        let mut src: Vec<[f32; 3]> = (0..70)
            .map(|i| [0.05 - i as f32 * 0.0005, 0.0, 0.0])
            .collect();
        src.push([10.0, 0.0, 0.0]); // outside
        let g = ball_groups(&src, &[[0.0, 0.0, 0.0]], 0.08, 64, 65);
        assert_eq!(g.len(), 65);
        // Indices 0..64 are in the ball, minus 0 (== centre index 0), plus the self loop 0.
        let mut got: Vec<i64> = g.clone();
        got.sort_unstable();
        got.dedup();
        assert_eq!(got, (0..64).collect::<Vec<i64>>());
        // The nearest points (indices 64..70) are not taken.
        assert!(g.iter().all(|&j| j < 64));
    }

    #[test]
    fn self_loop_adds_the_source_with_the_centre_number() {
        // Centre 1 is far from source 1: source 1 still joins centre 1's group.
        let src = [[0.0f32, 0.0, 0.0], [5.0, 0.0, 0.0], [0.01, 0.0, 0.0]];
        let centres = [[0.0f32, 0.0, 0.0], [0.0, 0.0, 0.001]];
        let g = ball_groups(&src, &centres, 0.02, 64, 5);
        // Centre 0: sources 0 and 2 in the ball; 0 dropped then re-added -> {2, 0}.
        assert_eq!(&g[0..5], &[2, 0, 2, 2, 2]);
        // Centre 1: sources 0 and 2 in the ball, source 1 (far) added by the self loop.
        assert_eq!(&g[5..10], &[0, 2, 1, 0, 0]);
    }

    #[test]
    fn a_dropped_self_edge_is_not_refilled_from_the_65th() {
        // 70 sources all in the ball, centre index 3: the first 64 by index are 0..64;
        // 3 is removed and re-added, so 64 (the 65th) never appears.
        let src: Vec<[f32; 3]> = (0..70).map(|i| [i as f32 * 1e-4, 0.0, 0.0]).collect();
        let centres = vec![[0.0f32; 3]; 4];
        let g = ball_groups(&src, &centres, 0.1, 64, 65);
        let row3 = &g[3 * 65..4 * 65];
        assert!(row3.iter().all(|&j| j < 64), "{row3:?}");
        assert!(row3.contains(&3));
        // 64 distinct entries and one pad.
        let mut d = row3.to_vec();
        d.sort_unstable();
        d.dedup();
        assert_eq!(d.len(), 64);
    }

    #[test]
    fn strict_radius() {
        let src = [[0.0f32, 0.0, 0.0], [0.5, 0.0, 0.0], [0.25, 0.0, 0.0]];
        // d = 0.5 exactly (representable) is outside d^2 < r^2.
        let g = ball_groups(&src, &[[0.0, 0.0, 0.0]], 0.5, 64, 3);
        assert_eq!(g, vec![2, 0, 2]);
    }

    #[test]
    fn fps_is_argmax_of_running_minimum() {
        let pts = [
            [0.0f32, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.1, 0.0, 0.0],
            [0.6, 0.0, 0.0],
            [0.0, 0.5, 0.0],
        ];
        // After 0 and 1: point 4 (0.25) beats point 3 (min(0.36, 0.16)).
        assert_eq!(farthest_point_sample(&pts, 4, 0), vec![0, 1, 4, 3]);
        // Ties go to the lowest index.
        let sym = [[0.0f32, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        assert_eq!(farthest_point_sample(&sym, 2, 0), vec![0, 1]);
    }

    #[test]
    fn knn_weights_are_inverse_square_normalised() {
        let coarse = [
            [0.0f32, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [9.0, 9.0, 9.0],
        ];
        let (i, w) = knn_weights(&coarse, &[[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], 3);
        // A fine point on a coarse one takes (almost) all of its weight.
        assert_eq!(i[0], 0);
        assert!(w[0] > 0.999_999);
        // At x = 0.5: d^2 = 0.25 (0), 0.25 (1), 4.25 (2): ties to the lower index first.
        assert_eq!(&i[3..6], &[0, 1, 2]);
        let raw = [4.0, 4.0, 1.0 / 4.25];
        let s: f64 = raw.iter().sum();
        for k in 0..3 {
            assert!((w[3 + k] as f64 - raw[k] / s).abs() < 1e-6);
        }
    }

    #[test]
    fn resample_has_the_size_and_random_order() {
        let mut rng = SmallRng::seed_from_u64(1);
        let a = resample(50_000, 20_000, &mut rng);
        assert_eq!(a.len(), 20_000);
        let mut s = a.clone();
        s.sort_unstable();
        s.dedup();
        assert_eq!(s.len(), 20_000, "without replacement");
        assert!(
            a.windows(2).filter(|w| w[0] < w[1]).count() < 15_000,
            "not sorted"
        );
        let b = resample(300, 1000, &mut rng);
        assert_eq!(b.len(), 1000);
        let mut s = b.clone();
        s.sort_unstable();
        s.dedup();
        assert_eq!(s.len(), 300, "every point kept once at least");
        assert!(resample(0, 10, &mut rng).is_empty());
    }

    #[test]
    fn geometry_pass_shapes() {
        let mut rng = SmallRng::seed_from_u64(3);
        let xyz: Vec<[f32; 3]> = (0..3000)
            .map(|_| [rng.random::<f32>() * 0.5, rng.random::<f32>() * 0.5, 0.0])
            .collect();
        let s = Sampling {
            points: 3000,
            centres: [256, 64, 16],
            ..Sampling::contact_graspnet()
        };
        let inp = geometry_pass(xyz, &s);
        assert_eq!(inp.centres.map(|c| c.len()), [256, 64, 16]);
        for l in 0..3 {
            for r in 0..3 {
                assert_eq!(inp.groups[l][r].len(), s.centres[l] * 65);
            }
        }
        assert_eq!(inp.knn[2].len(), 256 * 3);
        assert!(inp.groups[1][0].iter().all(|&j| (j as usize) < 256));
        assert!(inp.knn[1].iter().all(|&j| (j as usize) < 16));
    }

    #[test]
    fn the_rows_of_some_heads_are_what_those_heads_read() {
        let mut rng = SmallRng::seed_from_u64(5);
        let xyz: Vec<[f32; 3]> = (0..3000)
            .map(|_| [rng.random::<f32>(), rng.random::<f32>(), 0.0])
            .collect();
        let s = Sampling {
            points: 3000,
            centres: [256, 64, 16],
            ..Sampling::contact_graspnet()
        };
        let whole = geometry_pass(xyz.clone(), &s);
        assert_eq!(whole.heads.len(), 256);
        assert_eq!(whole.rows.each_ref().map(|r| r.len()), [256, 64, 16]);
        let part = geometry_pass_for(xyz, &s, |p| p[0] < 0.2 && p[1] < 0.2);
        assert!(!part.heads.is_empty() && part.heads.len() < 64);
        let listed = |l: usize, i: i64| part.rows[l].binary_search(&i).is_ok();
        let g = s.group_size;
        // What the heads read: FP3's nearest SA2 rows, FP2's nearest SA3 rows of those,
        // the SA3 rows' groups, the SA2 rows' groups, and the heads' own SA1 rows.
        for &h in &part.heads {
            assert!(listed(0, h));
            for &j in &part.knn[2][h as usize * 3..h as usize * 3 + 3] {
                assert!(listed(1, j), "head {h}: SA2 row {j}");
                for &k in &part.knn[1][j as usize * 3..j as usize * 3 + 3] {
                    assert!(listed(2, k), "SA2 row {j}: SA3 row {k}");
                }
            }
        }
        for l in [2, 1] {
            for &i in &part.rows[l] {
                for r in 0..3 {
                    for &j in &part.groups[l][r][i as usize * g..(i as usize + 1) * g] {
                        assert!(listed(l - 1, j), "level {l} row {i} groups {j}");
                    }
                }
            }
        }
        // A listed row's groups are those of the whole pass; the rest are left 0, and
        // the far corner of the cloud is left out.
        for l in 0..3 {
            for r in 0..3 {
                for i in 0..s.centres[l] {
                    let (a, b) = (i * g, (i + 1) * g);
                    if listed(l, i as i64) {
                        assert_eq!(part.groups[l][r][a..b], whole.groups[l][r][a..b]);
                    } else {
                        assert!(part.groups[l][r][a..b].iter().all(|&j| j == 0));
                    }
                }
            }
        }
        assert!(part.rows[0].len() < 256, "{} SA1 rows", part.rows[0].len());
    }
}
