//! The box filter, QwenGrasp's modification of REGNet: keep only the target's points.
//!
//! Points that project inside the box are not enough: the table and neighbours share
//! the box. So the points above the support plane are clustered by 3D proximity over a
//! region larger than the box, the cluster that best explains the box is the target,
//! and everything else above the table stays as an obstacle for the collision check.
//!
//! Touching objects are one cluster: when the best one lies mostly outside the box it
//! is a pile, clustered again with links cut where the surfaces fold into a valley
//! ([`crate::cloud::crease`]), the target's own small fragments joined back.
//!
//! One object can fall apart into several clusters where the view jumps in depth: a
//! bowl or mug seen from the side shows its front wall in front of its inside, with a
//! gap of centimetres between them. A nearby cluster that lies wholly inside the box
//! joins the target when the union explains the box clearly better.

use std::collections::VecDeque;

use nalgebra::{Point3, Vector3};

use super::declined::Declined;
use super::{SceneCloud, Target};
use crate::cloud::{LazyNormals, PointGrid, PointIndex};
use crate::scene::{PixelBox, PixelMask};

/// Selects the target's points for a pixel box.
pub trait BoxFilterStage: Send + Sync {
    fn name(&self) -> &str;
    /// `Err` holds the reason, in words, why no target was found.
    fn select(
        &self,
        cloud: &SceneCloud,
        index: &PointIndex,
        scores: &[f64],
        bbox: PixelBox,
        mask: Option<&PixelMask>,
    ) -> Result<Target, Declined>;
}

#[derive(Debug, Clone, Copy)]
pub struct ClusterBoxFilter {
    /// Two points closer than this belong to the same object, metres.
    pub link_radius_m: f64,
    /// Points lower than this above the support plane are table, metres. (The Score
    /// stage's graspability does not decide what is object: a learned score is low on
    /// most of an object's surface.)
    pub table_margin_m: f64,
    /// Fewer target points than this: no grasp.
    pub min_points: usize,
    /// Points higher than this above the support plane are solid for the collision
    /// check, metres.
    pub solid_height_m: f64,
    /// Neighbours in the normal estimate.
    pub normal_k: usize,
    /// A cluster within this distance of the target may join it, metres.
    pub merge_radius_m: f64,
    /// ... if at least this fraction of its points lies inside the box ...
    pub merge_min_inside: f64,
    /// ... and the union's box fit exceeds the target's by this fraction.
    pub merge_gain: f64,
    /// When fewer than this fraction of the best component's points lie inside the
    /// box, it is a pile of touching objects: clustered again, parted at valleys.
    pub pile_inside_max: f64,
    /// A best component whose fit to the box ([`box_fit`]) is under this explains
    /// it poorly: a pile holding more of the box's points is parted too.
    pub poor_fit: f64,
    /// ... where a point whose surface folds into a valley deeper than this links no
    /// neighbours ([`SceneCloud::valley_m`]), metres.
    pub valley_cut_m: f64,
    /// A fragment of the parted pile no larger than this share of the target (its own
    /// rim or speckle) rejoins it when it lies inside the box and touches it.
    pub rejoin_max_share: f64,
}

impl Default for ClusterBoxFilter {
    fn default() -> Self {
        ClusterBoxFilter {
            link_radius_m: 0.0045,
            table_margin_m: super::TABLE_MARGIN_M,
            min_points: 12,
            normal_k: 12,
            solid_height_m: 0.003,
            merge_radius_m: 0.05,
            merge_min_inside: 0.9,
            merge_gain: 0.05,
            pile_inside_max: 0.5,
            poor_fit: 0.25,
            valley_cut_m: 0.0035,
            rejoin_max_share: 0.02,
        }
    }
}

impl BoxFilterStage for ClusterBoxFilter {
    fn name(&self) -> &str {
        "cluster-in-box"
    }

    fn select(
        &self,
        cloud: &SceneCloud,
        index: &PointIndex,
        scores: &[f64],
        bbox: PixelBox,
        mask: Option<&PixelMask>,
    ) -> Result<Target, Declined> {
        let n = cloud.p_cam_m.len();
        let (table_margin_m, solid_height_m) = self.noise_aware_heights(cloud, bbox);
        let above: Vec<bool> = cloud.height_m.iter().map(|&h| h > table_margin_m).collect();
        // With the target's mask, "in the box" means in the box and in the mask: its
        // neighbours' points inside the box are not the target's.
        let in_box: Vec<bool> = cloud
            .pixel
            .iter()
            .map(|&(u, v)| {
                bbox.contains(u as f64, v as f64) && mask.is_none_or(|m| m.contains(u, v))
            })
            .collect();
        let seeds_in_box = (0..n).filter(|&i| above[i] && in_box[i]).count();
        if seeds_in_box < self.min_points {
            return Err(Declined::NoTargetPoints {
                points: seeds_in_box,
                needed: self.min_points,
            });
        }

        // Connected components of the above-table points, and the one that explains
        // the box best: most of its pixels inside the box and covering most of it.
        let fit = |members: &[usize]| box_fit(members, &cloud.pixel, &in_box, bbox);
        let inside_of = |members: &[usize]| members.iter().filter(|&&i| in_box[i]).count();
        let best_of = |clusters: &[Vec<usize>]| {
            let mut best: Option<(f64, usize)> = None;
            for (id, members) in clusters.iter().enumerate() {
                if inside_of(members) < self.min_points {
                    continue;
                }
                let f = fit(members);
                if best.is_none_or(|(b, _)| f > b) {
                    best = Some((f, id));
                }
            }
            best
        };
        let no_folds = |_: usize| false;
        let (mut label, mut clusters) = self.components(cloud, index, &above, &in_box, &no_folds);
        let mut best = best_of(&clusters);
        let mut parted = false;
        // A pile: the best component lies mostly outside the box, so it is the target
        // and the neighbours it touches. Parted where their surfaces meet in a valley.
        // So is the component holding most of the box's points when it is a pile and
        // the best explains the box poorly: a small object touching a large one is
        // one component with it, and a speck of its own surface can fit the box
        // better than that pile, poorly as it does.
        let is_pile = |c: &[usize]| (inside_of(c) as f64) < self.pile_inside_max * c.len() as f64;
        let pile_holds_more = |id: usize| {
            clusters
                .iter()
                .max_by_key(|c| inside_of(c))
                .is_some_and(|c| inside_of(c) > inside_of(&clusters[id]) && is_pile(c))
        };
        if let Some((fit_best, id)) = best
            && (is_pile(&clusters[id]) || (fit_best < self.poor_fit && pile_holds_more(id)))
        {
            let fold = |i: usize| cloud.valley_m(i).is_some_and(|m| m < -self.valley_cut_m);
            let (l, c) = self.components(cloud, index, &above, &in_box, &fold);
            if let Some(b) = best_of(&c) {
                (label, clusters, best, parted) = (l, c, Some(b), true);
            }
        }
        let Some((mut fit_now, best_id)) = best else {
            return Err(Declined::NoTargetSurface);
        };

        // Parts of the same object across a depth jump: greedily add the nearby in-box
        // cluster that improves the fit most, while one improves it enough.
        let mut in_target = vec![false; clusters.len()];
        in_target[best_id] = true;
        let mut members = clusters[best_id].clone();
        if parted {
            // Parting leaves bits of the target's own surface as fragments (its rim,
            // speckle: a valley can fold through an object too). A small one lying
            // inside the box within two link radii of the target rejoins it; a
            // neighbour reaching into the box is larger or lies mostly outside it.
            let r = self.link_radius_m * 2.0;
            let target_grid = grid_of(cloud, &members, r);
            let largest = (members.len() as f64 * self.rejoin_max_share) as usize;
            for (id, c) in clusters.iter().enumerate() {
                let inside = inside_of(c);
                if in_target[id]
                    || c.len() > largest.max(self.min_points)
                    || (inside as f64) < self.merge_min_inside * c.len() as f64
                {
                    continue;
                }
                if within_of(cloud, &target_grid, c, r) {
                    in_target[id] = true;
                    members.extend_from_slice(c);
                }
            }
            members.sort_unstable();
            fit_now = fit(&members);
        }
        loop {
            let mut gains: Vec<(f64, usize)> = clusters
                .iter()
                .enumerate()
                .filter(|(id, c)| {
                    let inside = inside_of(c);
                    !in_target[*id]
                        && inside >= self.min_points
                        && inside as f64 >= self.merge_min_inside * c.len() as f64
                })
                .filter_map(|(id, c)| {
                    let union: Vec<usize> = members.iter().chain(c).copied().collect();
                    let f = fit(&union);
                    (f > fit_now * (1.0 + self.merge_gain)).then_some((f, id))
                })
                .collect();
            if gains.is_empty() {
                break;
            }
            gains.sort_by(|a, b| b.0.total_cmp(&a.0));
            let r = self.merge_radius_m;
            let target_grid = grid_of(cloud, &members, r);
            let near = |c: &[usize]| within_of(cloud, &target_grid, c, r);
            let Some(&(f, id)) = gains.iter().find(|(_, id)| near(&clusters[*id])) else {
                break;
            };
            in_target[id] = true;
            members.extend_from_slice(&clusters[id]);
            fit_now = f;
        }
        let is_target = |i: usize| in_box[i] && label[i] != usize::MAX && in_target[label[i]];

        let mut indices: Vec<usize> = members.iter().copied().filter(|&i| in_box[i]).collect();
        indices.sort_unstable();
        // Obstacles use a lower height than the target: a thin flange or a flat
        // neighbour a few millimetres high still stops a finger.
        let obstacles: Vec<usize> = (0..n)
            .filter(|&i| cloud.height_m[i] > solid_height_m && !is_target(i))
            .collect();
        let in_target_cluster = |i: usize| label[i] != usize::MAX && in_target[label[i]];
        let neighbours: Vec<usize> = obstacles
            .iter()
            .copied()
            .filter(|&i| above[i] && !in_target_cluster(i))
            .collect();

        let pts: Vec<Point3<f64>> = indices.iter().map(|&i| cloud.p_cam_m[i]).collect();
        let centroid =
            Point3::from(pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / pts.len() as f64);
        let top = indices
            .iter()
            .map(|&i| cloud.height_m[i])
            .fold(f64::MIN, f64::max);
        // Normals from the neighbourhood in the full cloud, so edges see the real surface.
        let normals = LazyNormals::new(index.clone(), self.normal_k, indices.clone());
        Ok(Target {
            scores: indices.iter().map(|&i| scores[i]).collect(),
            indices,
            normals,
            centroid_m: centroid,
            top_height_m: top,
            obstacles,
            neighbours,
        })
    }
}

impl ClusterBoxFilter {
    /// Connected components of the `above` points (BFS over neighbours within
    /// `link_radius_m`), grown from the points inside the box only: a component with no
    /// point in the box can be neither the target nor joined to it, so it is never
    /// labelled. A point where `fold` holds joins the component that reaches it but
    /// links no further (and seeds none). Returns each point's component (`usize::MAX`
    /// for none) and the components, each in index order (so the target's point order,
    /// and its sums, do not depend on the order neighbours were found in).
    fn components(
        &self,
        cloud: &SceneCloud,
        index: &PointIndex,
        above: &[bool],
        in_box: &[bool],
        fold: &dyn Fn(usize) -> bool,
    ) -> (Vec<usize>, Vec<Vec<usize>>) {
        let n = cloud.p_cam_m.len();
        let mut label = vec![usize::MAX; n];
        let mut clusters: Vec<Vec<usize>> = Vec::new();
        let mut queue = VecDeque::new();
        let mut near = Vec::new();
        for start in 0..n {
            if !above[start] || !in_box[start] || label[start] != usize::MAX || fold(start) {
                continue;
            }
            let id = clusters.len();
            let mut members = Vec::new();
            label[start] = id;
            queue.push_back(start);
            while let Some(i) = queue.pop_front() {
                members.push(i);
                if fold(i) {
                    continue;
                }
                index
                    .grid()
                    .within_into(&cloud.p_cam_m[i], self.link_radius_m, &mut near);
                for &j in &near {
                    if above[j] && label[j] == usize::MAX {
                        label[j] = id;
                        queue.push_back(j);
                    }
                }
            }
            members.sort_unstable();
            clusters.push(members);
        }
        (label, clusters)
    }

    /// The table margin and solid height, each raised to the table's noise floor
    /// around the box ([`super::table_noise`]): unchanged on a flat table.
    fn noise_aware_heights(&self, cloud: &SceneCloud, bbox: PixelBox) -> (f64, f64) {
        let floor_m = super::table_noise::noise_floor_m(cloud, bbox);
        (
            self.table_margin_m.max(floor_m),
            self.solid_height_m.max(floor_m),
        )
    }
}

/// A grid over the cloud's points `members`, cells `cell_m`.
fn grid_of(cloud: &SceneCloud, members: &[usize], cell_m: f64) -> PointGrid {
    let pts: Vec<Point3<f64>> = members.iter().map(|&i| cloud.p_cam_m[i]).collect();
    PointGrid::new(&pts, cell_m)
}

/// Whether any of the cloud's points `c` lies within `r_m` of a point of `grid`.
fn within_of(cloud: &SceneCloud, grid: &PointGrid, c: &[usize], r_m: f64) -> bool {
    c.iter().any(|&i| {
        let p = cloud.p_cam_m[i];
        let (lo, hi) = (p - Vector3::repeat(r_m), p + Vector3::repeat(r_m));
        grid.find_in_box(&lo, &hi, |_, q| (q - p).norm() < r_m)
    })
}

/// How well a cluster explains the box: the IoU of its pixel extent with the box,
/// weighted by the square root of the fraction of its points inside the box.
fn box_fit(members: &[usize], pixel: &[(u32, u32)], in_box: &[bool], bbox: PixelBox) -> f64 {
    if members.is_empty() {
        return 0.0;
    }
    let inside = members.iter().filter(|&&i| in_box[i]).count();
    let (mut x1, mut y1, mut x2, mut y2) = (u32::MAX, u32::MAX, 0, 0);
    for &i in members {
        let (u, v) = pixel[i];
        x1 = x1.min(u);
        y1 = y1.min(v);
        x2 = x2.max(u + 1);
        y2 = y2.max(v + 1);
    }
    let box_area = (bbox.width() * bbox.height()) as f64;
    let ix = (x2.min(bbox.x2) as f64 - x1.max(bbox.x1) as f64).max(0.0);
    let iy = (y2.min(bbox.y2) as f64 - y1.max(bbox.y1) as f64).max(0.0);
    let inter = ix * iy;
    let union = box_area + ((x2 - x1) * (y2 - y1)) as f64 - inter;
    let iou = if union > 0.0 { inter / union } else { 0.0 };
    iou * (inside as f64 / members.len() as f64).sqrt()
}
