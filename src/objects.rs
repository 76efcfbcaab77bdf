//! Objects found in a frame from its depth and colour, without labels (issue 30).
//!
//! 1. The support plane is fitted to the whole frame; a cell stands above it from
//!    `min_height_m`, or from `low_height_m` where its colour is unlike the table's
//!    (a thin handle).
//! 2. Cells are joined into segments where depth is continuous, no colour edge parts
//!    them, and neither is a crease (a valley in the depth, where touching objects
//!    meet: [`crate::cloud::crease`], as the box filter parts piles); creases then
//!    join the segment they touch.
//! 3. Touching segments of one colour are one object; a small segment of another
//!    colour (a label, a lid) joins its neighbour when no crease parts them.
//! 4. What the frame cuts off (the arm's fingers at the image's edge, the room past
//!    the table) is dropped by what its outline borders ([`Ring`]).
//!
//! Each object gets a mark number (left to right, then top to bottom), a box, its
//! cells, its colour named from its inner pixels (CIELAB), its size and height above
//! the table, and a rough shape. `tests/objects.rs` measures how well the marks cover
//! labelled objects.
//!
//! Camera frame (x right, y down, z forward), metres; pixels of the original image.

use nalgebra::{Matrix3, Point3, Vector3};
use serde::Serialize;

use crate::cloud::crease::valley_depth_m;
use crate::cloud::{DepthBand, fit_support_plane};
use crate::scene::{PixelBox, PixelMask, Scene};

/// How objects are found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FindSettings {
    /// Every `stride_px`-th pixel in u and v is looked at.
    pub stride_px: u32,
    /// Points closer to the plane than this are the table, metres.
    pub min_height_m: f64,
    /// Points from this high up to `min_height_m` are an object's when their colour
    /// is farther than `table_colour_gap` from the table's mean colour, metres.
    pub low_height_m: f64,
    pub table_colour_gap: f64,
    /// Points farther above the plane than this are not on the table, metres.
    pub max_height_m: f64,
    /// Two neighbouring pixels belong to one object when their depths differ by less
    /// than this plus `depth_step_per_m` times the depth, metres.
    pub depth_step_m: f64,
    pub depth_step_per_m: f64,
    /// Two neighbouring pixels whose colours differ by more than this (CIE76 delta E)
    /// are an edge between objects even where the depth is continuous.
    pub colour_edge: f64,
    /// Touching segments whose mean colours differ by less than this (the same
    /// lightness-weighted distance) are one object.
    pub merge_colour: f64,
    /// Segments that touch on the image but step in depth along all their border
    /// (by less than `near_step_m`, metres: one object's top and side across its
    /// silhouette) are one object when their colours differ by less than
    /// `near_colour`.
    pub near_step_m: f64,
    pub near_colour: f64,
    /// A colour part counts as an object of its own (splitting a depth region) from
    /// this many full-resolution pixels.
    pub split_min_px: u32,
    /// A cell whose surface folds into a valley deeper than this over
    /// `crease_baseline_m` either side is a crease between touching objects, metres.
    pub crease_cut_m: f64,
    pub crease_baseline_m: f64,
    /// Regions smaller than this many full-resolution pixels are noise.
    pub min_area_px: u32,
    /// RANSAC for the plane: hypotheses and inlier distance, metres.
    pub plane_iterations: usize,
    pub plane_inlier_m: f64,
}

impl Default for FindSettings {
    fn default() -> Self {
        FindSettings {
            stride_px: 2,
            min_height_m: 0.008,
            max_height_m: 0.5,
            low_height_m: 0.003,
            table_colour_gap: 20.0,
            depth_step_m: 0.004,
            depth_step_per_m: 0.004,
            colour_edge: 25.0,
            merge_colour: 12.0,
            near_step_m: 0.03,
            near_colour: 4.0,
            split_min_px: 1500,
            crease_cut_m: 0.0035,
            crease_baseline_m: 0.008,
            min_area_px: 300,
            plane_iterations: 300,
            plane_inlier_m: 0.006,
        }
    }
}

/// A rough shape from the extents of an object's points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// Much lower than wide.
    Flat,
    /// One side much longer than the other two.
    Elongated,
    /// About as wide as long, and its top outline round.
    Round,
    /// About as wide as long, standing taller than wide.
    Cylindrical,
    /// Anything else.
    BoxLike,
}

impl Shape {
    /// The shape in words: "flat", "elongated", "round", "cylindrical", "box-like".
    pub fn word(self) -> &'static str {
        match self {
            Shape::Flat => "flat",
            Shape::Elongated => "elongated",
            Shape::Round => "round",
            Shape::Cylindrical => "cylindrical",
            Shape::BoxLike => "box-like",
        }
    }
}

/// One object found in the frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundObject {
    /// 1-based, left to right then top to bottom.
    pub mark: usize,
    pub box_px: PixelBox,
    /// The region's pixels (on the stride grid), original-image coordinates.
    #[serde(skip)]
    pub pixels: Vec<(u32, u32)>,
    /// The mark's place on the image: the region's pixel nearest its centroid.
    pub mark_px: (u32, u32),
    /// The colour's name and its mean CIELAB.
    pub colour: &'static str,
    pub lab: [f64; 3],
    /// Extent on the table (longest, across), metres, and the top above the table.
    pub size_m: [f64; 2],
    pub height_m: f64,
    pub shape: Shape,
    /// What surrounds it on the image, as fractions of its outline's cells.
    pub ring: Ring,
}

/// What an object's outline borders, as fractions of its outline's cells: the table,
/// other objects, cells without a usable point (no depth, below the table, too high),
/// and the image's edge.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Ring {
    pub table: f64,
    pub objects: f64,
    pub unknown: f64,
    pub edge: f64,
}

impl Ring {
    /// Whether the outline reads as an object on the table rather than something the
    /// frame cuts off (the arm's fingers at the bottom edge, the room beyond the
    /// table's far edge): at most a quarter of it on the image's edge, and with any of
    /// it there, at least half on the table; and not mostly bordered by cells without
    /// a usable point with little table (a machine's parts beside the table).
    pub fn stands_on_the_table(&self) -> bool {
        self.edge <= 0.25
            && (self.edge < 0.1 || self.table >= 0.5)
            && !(self.unknown > 0.8 && self.table < 0.05)
    }
}

/// The [`Ring`] of region `members`.
fn ring_of(
    gw: u32,
    gh: u32,
    members: &[usize],
    grid: &[Option<Point3<f64>>],
    above: &[Option<f64>],
    on_table: impl Fn(usize) -> bool,
) -> Ring {
    let inside: std::collections::HashSet<usize> = members.iter().copied().collect();
    let mut seen = std::collections::HashSet::new();
    let (mut table, mut objects, mut unknown, mut edge) = (0.0, 0.0, 0.0, 0.0);
    for &i in members {
        for j in neighbours(gw, gh, i) {
            if j == usize::MAX {
                edge += 1.0;
            } else if !inside.contains(&j) && seen.insert(j) {
                if above[j].is_some() {
                    objects += 1.0;
                } else if grid[j].is_some() && on_table(j) {
                    table += 1.0;
                } else {
                    unknown += 1.0;
                }
            }
        }
    }
    let n = f64::max(table + objects + unknown + edge, 1.0);
    Ring {
        table: table / n,
        objects: objects / n,
        unknown: unknown / n,
        edge: edge / n,
    }
}

/// What [`find_objects`] found, and the plane it found them on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundObjects {
    pub objects: Vec<FoundObject>,
    /// The grid the objects' `pixels` lie on: each stands for a square this many
    /// pixels wide.
    pub stride_px: u32,
    /// The image's size, pixels (width, height).
    pub image_px: (u32, u32),
    /// The support plane's inliers, of the points looked at.
    pub plane_inliers: usize,
    pub points: usize,
}

impl FoundObjects {
    /// The mark whose box is `box_px` (a verdict's box made from a mark is the mark's
    /// box exactly).
    pub fn with_box(&self, box_px: &PixelBox) -> Option<&FoundObject> {
        self.objects.iter().find(|o| o.box_px == *box_px)
    }

    /// `o`'s pixels as a mask of the image, grown by one grid step (the pixels between
    /// the grid's cells, and depth and colour a pixel or two apart).
    pub fn mask_of(&self, o: &FoundObject) -> PixelMask {
        let (w, h) = self.image_px;
        PixelMask::from_cells(w, h, &o.pixels, self.stride_px, self.stride_px)
    }
}

/// Finds the objects standing on the support plane of `scene`'s frame (`color`: its
/// image). `Err` says why none could be looked for (no depth, no plane).
pub fn find_objects(
    scene: &Scene,
    color: &image::RgbImage,
    s: &FindSettings,
) -> Result<FoundObjects, String> {
    let depth = &scene.depth;
    let cam = scene.camera();
    let stride = s.stride_px.max(1);
    let (gw, gh) = (depth.width.div_ceil(stride), depth.height.div_ceil(stride));
    let band = DepthBand::default();
    // The grid's points (None: no depth).
    let mut grid: Vec<Option<Point3<f64>>> = vec![None; (gw * gh) as usize];
    let mut all = Vec::new();
    for gv in 0..gh {
        for gu in 0..gw {
            let (u, v) = (gu * stride, gv * stride);
            if let Some(z) = depth.z_m(u, v) {
                let p = cam.deproject(u as f64, v as f64, z);
                if band.contains_cam(&p) {
                    grid[(gv * gw + gu) as usize] = Some(p);
                    all.push(p);
                }
            }
        }
    }
    // Each grid cell's CIELAB, for the colour edges.
    let lab: Vec<[f64; 3]> = (0..gw * gh)
        .map(|i| {
            let (u, v) = ((i % gw) * stride, (i / gw) * stride);
            if u < color.width() && v < color.height() {
                srgb_to_lab(color.get_pixel(u, v).0)
            } else {
                [0.0; 3]
            }
        })
        .collect();
    // Colour distance with lightness weighted down: the shaded and lit sides of one
    // object differ mostly in lightness, two objects mostly in hue and chroma.
    let de = |i: usize, j: usize| lab_gap(lab[i], lab[j]);
    let (plane, inliers) = fit_support_plane(&all, s.plane_iterations, s.plane_inlier_m)
        .ok_or_else(|| "too few depth pixels to find the table".to_string())?;
    // The table's colour: the mean CIELAB of the plane's cells.
    let on_table =
        |i: usize| grid[i].is_some_and(|p| plane.signed_distance_m(&p).abs() < s.plane_inlier_m);
    let table_lab = {
        let (mut sum, mut n) = ([0.0; 3], 0.0);
        for i in (0..grid.len()).filter(|&i| on_table(i)) {
            for k in 0..3 {
                sum[k] += lab[i][k];
            }
            n += 1.0;
        }
        sum.map(|x| x / f64::max(n, 1.0))
    };
    // Above the table: higher than `min_height_m`, or lower but unlike the table in
    // colour (a thin handle, a flat part) from `low_height_m` up.
    let above: Vec<Option<f64>> = (0..grid.len())
        .map(|i| {
            grid[i].and_then(|p| {
                let h = plane.signed_distance_m(&p);
                let unlike_table = || lab_gap(lab[i], table_lab) > s.table_colour_gap;
                ((h > s.min_height_m || (h > s.low_height_m && unlike_table()))
                    && h < s.max_height_m)
                    .then_some(h)
            })
        })
        .collect();
    // Creases: cells where the surface folds into a valley (where touching objects
    // meet, `cloud::crease`) link no neighbours; they join a region afterwards.
    let crease: Vec<bool> = (0..grid.len())
        .map(|i| {
            let Some(p) = grid[i].filter(|_| above[i].is_some()) else {
                return false;
            };
            let (u, v) = ((i as u32 % gw) * stride, (i as u32 / gw) * stride);
            let step_px = (s.crease_baseline_m * cam.fx / p.z).round().max(2.0) as u32;
            valley_depth_m(depth, u, v, step_px, 0.03).is_some_and(|m| m < -s.crease_cut_m)
        })
        .collect();
    // Segments: 4-neighbours above the plane with continuous depth and no colour edge
    // between them, creases cut; the creases then join the segment they touch.
    let depth_joined = |i: usize, j: usize| {
        let zi = grid[i].map(|p| p.z).unwrap_or(0.0);
        let step = s.depth_step_m + s.depth_step_per_m * zi;
        grid[j].is_some_and(|p| (p.z - zi).abs() < step)
    };
    let segments: Vec<Vec<usize>> = flood(gw, gh, &above, |i, j| {
        !crease[i] && !crease[j] && depth_joined(i, j) && de(i, j) < s.colour_edge
    })
    .into_iter()
    .filter(|m| !(m.len() == 1 && crease[m[0]]))
    .collect();
    let segments = regrow(gw, gh, &above, segments, depth_joined);
    let near = |i: usize, j: usize| match (grid[i], grid[j]) {
        (Some(a), Some(b)) => (a.z - b.z).abs() < s.near_step_m,
        _ => false,
    };
    let regions = merge_segments((gw, gh), segments, &lab, &crease, depth_joined, near, s);
    let cell_area = stride * stride;
    let mut objects: Vec<FoundObject> = regions
        .iter()
        .filter(|m| m.len() as u32 * cell_area >= s.min_area_px)
        .filter_map(|m| {
            let ring = ring_of(gw, gh, m, &grid, &above, on_table);
            describe(
                m,
                gw,
                stride,
                &grid,
                &above,
                &plane,
                color,
                depth.width,
                depth.height,
            )
            .map(|o| FoundObject { ring, ..o })
        })
        .filter(|o| o.ring.stands_on_the_table())
        .collect();
    // Left to right, then top to bottom (by the box's centre, in 20-pixel columns so
    // objects stacked in one column read top to bottom).
    objects.sort_by_key(|o| {
        let cx = (o.box_px.x1 + o.box_px.x2) / 2;
        let cy = (o.box_px.y1 + o.box_px.y2) / 2;
        (cx / 20, cy, cx)
    });
    for (k, o) in objects.iter_mut().enumerate() {
        o.mark = k + 1;
    }
    Ok(FoundObjects {
        objects,
        stride_px: stride,
        image_px: (depth.width, depth.height),
        plane_inliers: inliers,
        points: all.len(),
    })
}

/// Matches marks to known boxes one to one, greedily by IoU (the highest first):
/// for each box, the index of its mark and the IoU, or `None` when every overlapping
/// mark went to another box. What the coverage figures of `tests/objects.rs` count.
pub fn match_boxes(objects: &[FoundObject], boxes: &[PixelBox]) -> Vec<Option<(usize, f64)>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, b) in boxes.iter().enumerate() {
        for (j, o) in objects.iter().enumerate() {
            let iou = b.iou(&o.box_px);
            if iou > 0.0 {
                pairs.push((iou, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out = vec![None; boxes.len()];
    let mut used = vec![false; objects.len()];
    for (iou, i, j) in pairs {
        if out[i].is_none() && !used[j] {
            out[i] = Some((j, iou));
            used[j] = true;
        }
    }
    out
}

/// The distance between two CIELAB colours with lightness weighted by a half (0.3
/// between greys): the shaded and lit sides of one object differ mostly in lightness,
/// two objects mostly in hue and chroma.
fn lab_gap(a: [f64; 3], b: [f64; 3]) -> f64 {
    // Between two greys (white, grey, black) shading is all there is to tell them by:
    // lightness weighs less still.
    let grey = |c: [f64; 3]| c[1].hypot(c[2]) < 12.0;
    let w = if grey(a) && grey(b) { 0.3 } else { 0.5 };
    ((w * (a[0] - b[0])).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The border two segments share, in cells.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord)]
struct Border {
    /// Neighbours of continuous depth.
    joined: u32,
    /// Of those, at a crease.
    creased: u32,
    /// Neighbours within `near_step_m` in depth (the joined ones too).
    near: u32,
}

/// Joins segments into objects. Segments touch where neighbouring cells are depth
/// continuous. Touching segments of one colour are one object (a fold of one object
/// is a crease too: a teddy's arm, a brick's studs); touching segments of different
/// colours are one object only when no crease parts them and one of them is small
/// (a label, a lid). A segment still smaller than `split_min_px` then joins the
/// neighbour it shares the longest border with.
fn merge_segments(
    (gw, gh): (u32, u32),
    segments: Vec<Vec<usize>>,
    lab: &[[f64; 3]],
    crease: &[bool],
    depth_joined: impl Fn(usize, usize) -> bool,
    near: impl Fn(usize, usize) -> bool,
    s: &FindSettings,
) -> Vec<Vec<usize>> {
    let n = segments.len();
    let mut label = vec![usize::MAX; lab.len()];
    for (k, m) in segments.iter().enumerate() {
        for &i in m {
            label[i] = k;
        }
    }
    // Shared borders per pair of segments: (depth-continuous cells, of them at a
    // crease, cells within `near` in depth: one object's top and side seen across
    // its silhouette).
    let mut border: std::collections::HashMap<(usize, usize), Border> = Default::default();
    for i in 0..lab.len() {
        let a = label[i];
        if a == usize::MAX {
            continue;
        }
        for j in neighbours(gw, gh, i) {
            if j == usize::MAX || j < i {
                continue;
            }
            let b = label[j];
            if b == usize::MAX || b == a {
                continue;
            }
            let joined = depth_joined(i, j);
            if !joined && !near(i, j) {
                continue;
            }
            let e = border.entry((a.min(b), a.max(b))).or_default();
            if joined {
                e.joined += 1;
                e.creased += u32::from(crease[i] || crease[j]);
            }
            e.near += 1;
        }
    }
    // Running colour sums and sizes of the merged sets.
    let mut parent: Vec<usize> = (0..n).collect();
    let mut sum: Vec<[f64; 3]> = segments
        .iter()
        .map(|m| {
            m.iter().fold([0.0; 3], |acc, &i| {
                [acc[0] + lab[i][0], acc[1] + lab[i][1], acc[2] + lab[i][2]]
            })
        })
        .collect();
    let mut size: Vec<usize> = segments.iter().map(Vec::len).collect();
    fn find(parent: &mut [usize], mut k: usize) -> usize {
        while parent[k] != k {
            parent[k] = parent[parent[k]];
            k = parent[k];
        }
        k
    }
    let colour_gap = |sum: &[[f64; 3]], size: &[usize], a: usize, b: usize| {
        lab_gap(
            sum[a].map(|x| x / size[a] as f64),
            sum[b].map(|x| x / size[b] as f64),
        )
    };
    let cell_area = s.stride_px.max(1).pow(2) as usize;
    let small = |cells: usize| cells * cell_area < s.split_min_px as usize;
    let mut pairs: Vec<((usize, usize), Border)> = border.into_iter().collect();
    pairs.sort_unstable();
    // Passes until nothing joins: one colour first, then small parts without a crease.
    loop {
        let mut joined = false;
        let mut order: Vec<(f64, usize, usize, u32, u32, u32)> = pairs
            .iter()
            .filter_map(
                |&(
                    (a, b),
                    Border {
                        joined: cells,
                        creased,
                        near: near_cells,
                    },
                )| {
                    let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                    (ra != rb).then(|| {
                        (
                            colour_gap(&sum, &size, ra, rb),
                            a,
                            b,
                            cells,
                            creased,
                            near_cells,
                        )
                    })
                },
            )
            .collect();
        order.sort_by(|x, y| x.0.total_cmp(&y.0));
        for (_, a, b, cells, creased, near_cells) in order {
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra == rb {
                continue;
            }
            let gap = colour_gap(&sum, &size, ra, rb);
            let same_colour =
                gap < s.merge_colour && (cells >= 2 || (near_cells >= 2 && gap < s.near_colour));
            let part = creased * 2 < cells && (small(size[ra]) || small(size[rb]));
            if same_colour || part {
                parent[rb] = ra;
                let add = sum[rb];
                for (x, y) in sum[ra].iter_mut().zip(add) {
                    *x += y;
                }
                size[ra] += size[rb];
                joined = true;
            }
        }
        if !joined {
            break;
        }
    }
    // Small leftovers join the neighbour they share the longest border with.
    let mut shared: std::collections::HashMap<(usize, usize), u32> = Default::default();
    for &((a, b), Border { joined: cells, .. }) in &pairs {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            *shared.entry((ra, rb)).or_default() += cells;
            *shared.entry((rb, ra)).or_default() += cells;
        }
    }
    let mut best: std::collections::HashMap<usize, (u32, usize)> = Default::default();
    for (&(a, b), &cells) in &shared {
        if small(size[a]) && !small(size[b]) {
            let e = best.entry(a).or_insert((0, b));
            if cells > e.0 || (cells == e.0 && b < e.1) {
                *e = (cells, b);
            }
        }
    }
    for (a, (_, b)) in best {
        parent[a] = b;
    }
    let mut by_root: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for (k, m) in segments.into_iter().enumerate() {
        let r = find(&mut parent, k);
        by_root.entry(r).or_default().extend(m);
    }
    by_root.into_values().collect()
}

/// Grows `regions` into the cells above the plane that none holds (creases, small
/// colour parts left out of a split), each cell to the region it is reached from
/// first in breadth-first order over depth-continuous neighbours.
fn regrow(
    gw: u32,
    gh: u32,
    above: &[Option<f64>],
    regions: Vec<Vec<usize>>,
    joined: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    let mut label = vec![usize::MAX; above.len()];
    let mut queue = std::collections::VecDeque::new();
    for (k, m) in regions.iter().enumerate() {
        for &i in m {
            label[i] = k;
            queue.push_back(i);
        }
    }
    let mut out = regions;
    while let Some(i) = queue.pop_front() {
        for j in neighbours(gw, gh, i) {
            if j != usize::MAX && label[j] == usize::MAX && above[j].is_some() && joined(i, j) {
                label[j] = label[i];
                out[label[i]].push(j);
                queue.push_back(j);
            }
        }
    }
    out
}

/// The 4-neighbours of grid cell `i` (`usize::MAX` off the grid).
fn neighbours(gw: u32, gh: u32, i: usize) -> [usize; 4] {
    let (gu, gv) = ((i as u32) % gw, (i as u32) / gw);
    let mut near = [usize::MAX; 4];
    if gu > 0 {
        near[0] = i - 1;
    }
    if gu + 1 < gw {
        near[1] = i + 1;
    }
    if gv > 0 {
        near[2] = i - gw as usize;
    }
    if gv + 1 < gh {
        near[3] = i + gw as usize;
    }
    near
}

/// The 4-connected regions of the cells `above` the plane, neighbours joined where
/// `joined(i, j)`.
fn flood(
    gw: u32,
    gh: u32,
    above: &[Option<f64>],
    joined: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    let mut label = vec![usize::MAX; above.len()];
    let mut regions: Vec<Vec<usize>> = Vec::new();
    for start in 0..above.len() {
        if above[start].is_none() || label[start] != usize::MAX {
            continue;
        }
        let id = regions.len();
        let mut stack = vec![start];
        let mut members = Vec::new();
        label[start] = id;
        while let Some(i) = stack.pop() {
            members.push(i);
            for j in neighbours(gw, gh, i) {
                if j != usize::MAX && label[j] == usize::MAX && above[j].is_some() && joined(i, j) {
                    label[j] = id;
                    stack.push(j);
                }
            }
        }
        regions.push(members);
    }
    regions
}

/// A region as an object: box, mark place, colour, size, height and shape.
#[allow(clippy::too_many_arguments)]
fn describe(
    members: &[usize],
    gw: u32,
    stride: u32,
    grid: &[Option<Point3<f64>>],
    above: &[Option<f64>],
    plane: &crate::cloud::Plane,
    color: &image::RgbImage,
    width: u32,
    height: u32,
) -> Option<FoundObject> {
    let pixels: Vec<(u32, u32)> = members
        .iter()
        .map(|&i| (((i as u32) % gw) * stride, ((i as u32) / gw) * stride))
        .collect();
    let (x1, y1) = pixels
        .iter()
        .fold((u32::MAX, u32::MAX), |(a, b), p| (a.min(p.0), b.min(p.1)));
    let (x2, y2) = pixels
        .iter()
        .fold((0, 0), |(a, b), p| (a.max(p.0), b.max(p.1)));
    let box_px = PixelBox {
        x1,
        y1,
        x2: (x2 + stride).min(width),
        y2: (y2 + stride).min(height),
    };
    let pts: Vec<Point3<f64>> = members.iter().filter_map(|&i| grid[i]).collect();
    let height_m = members.iter().filter_map(|&i| above[i]).fold(0.0, f64::max);
    // Extents on the table: the points projected on the plane, along their principal
    // axes.
    let n = plane.normal.into_inner();
    let centroid = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / pts.len() as f64;
    let flat: Vec<Vector3<f64>> = pts
        .iter()
        .map(|p| {
            let d = p.coords - centroid;
            d - n * n.dot(&d)
        })
        .collect();
    let cov = flat
        .iter()
        .fold(Matrix3::zeros(), |a, d| a + d * d.transpose())
        / flat.len() as f64;
    let eig = cov.symmetric_eigen();
    let mut axes: Vec<(f64, Vector3<f64>)> = (0..3)
        .map(|k| (eig.eigenvalues[k], eig.eigenvectors.column(k).into_owned()))
        .collect();
    axes.sort_by(|a, b| b.0.total_cmp(&a.0));
    let extent = |axis: &Vector3<f64>| {
        let (lo, hi) = flat.iter().fold((f64::MAX, f64::MIN), |(lo, hi), d| {
            let t = d.dot(axis);
            (lo.min(t), hi.max(t))
        });
        (hi - lo).max(0.0)
    };
    let size_m = [extent(&axes[0].1), extent(&axes[1].1)];
    // The outline of the top (the cells within 15 % of the height of the highest):
    // a ball's or a standing can's is a disc, a box's a rectangle, whatever its sides.
    let top: Vec<(u32, u32)> = members
        .iter()
        .zip(&pixels)
        .filter(|(i, _)| above[**i].is_some_and(|h| h >= 0.85 * height_m))
        .map(|(_, p)| *p)
        .collect();
    let fill = rectangle_fill(if top.len() >= 15 { &top } else { &pixels }, stride);
    let sphere = sphere_fit_error(&pts);
    let shape = shape_of(size_m, height_m, fill, sphere);
    // The mark goes on the region's pixel nearest the pixel centroid.
    let (su, sv) = pixels
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.0 as f64, b + p.1 as f64));
    let (mu, mv) = (su / pixels.len() as f64, sv / pixels.len() as f64);
    let mark_px = *pixels.iter().min_by(|a, b| {
        let da = (a.0 as f64 - mu).powi(2) + (a.1 as f64 - mv).powi(2);
        let db = (b.0 as f64 - mu).powi(2) + (b.1 as f64 - mv).powi(2);
        da.total_cmp(&db)
    })?;
    // The colour from the cells two cells in from the outline, where there are enough
    // of them: depth and colour are registered to a few pixels, and the outline's
    // cells often show the table.
    let inside: std::collections::HashSet<usize> = members.iter().copied().collect();
    let gh = height.div_ceil(stride);
    let interior: Vec<(u32, u32)> = members
        .iter()
        .filter(|&&i| {
            neighbours(gw, gh, i).iter().all(|&j| {
                j != usize::MAX
                    && inside.contains(&j)
                    && neighbours(gw, gh, j).iter().all(|k| inside.contains(k))
            })
        })
        .map(|&i| (((i as u32) % gw) * stride, ((i as u32) / gw) * stride))
        .collect();
    let lab = if interior.len() >= 20 {
        mean_lab(color, &interior)?
    } else {
        mean_lab(color, &pixels)?
    };
    Some(FoundObject {
        mark: 0,
        box_px,
        pixels,
        mark_px,
        colour: colour_name(lab),
        lab,
        size_m,
        height_m,
        shape,
        ring: Ring::default(),
    })
}

/// The fraction of the smallest enclosing rectangle (over 5-degree turns) that the
/// region's cells fill on the image: 1 for a rectangle at any angle, pi/4 for a disc.
fn rectangle_fill(pixels: &[(u32, u32)], stride: u32) -> f64 {
    let area = pixels.len() as f64 * (stride * stride) as f64;
    let mut best = f64::MAX;
    for k in 0..18 {
        let (sn, cs) = (k as f64 * 5.0).to_radians().sin_cos();
        let (mut a0, mut a1, mut b0, mut b1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(u, v) in pixels {
            let (x, y) = (u as f64, v as f64);
            let (a, b) = (x * cs + y * sn, -x * sn + y * cs);
            (a0, a1, b0, b1) = (a0.min(a), a1.max(a), b0.min(b), b1.max(b));
        }
        let s = stride as f64;
        best = best.min((a1 - a0 + s) * (b1 - b0 + s));
    }
    (area / best.max(1.0)).min(1.0)
}

/// The shape words from the extents: flat when much lower than its width, elongated
/// when one side is over twice the other, cylindrical when taller than long, round
/// when about as long as wide and as high, and filling its smallest enclosing rectangle about as
/// a disc does (pi/4 = 0.79; a rectangle fills it all), box-like otherwise.
fn shape_of(size_m: [f64; 2], height_m: f64, fill: f64, sphere: Option<(f64, f64)>) -> Shape {
    let [long, across] = size_m;
    if long <= 0.0 {
        return Shape::BoxLike;
    }
    if height_m < 0.25 * across {
        Shape::Flat
    } else if long > 2.0 * across.max(1e-3) {
        Shape::Elongated
    } else if height_m > 1.3 * long {
        Shape::Cylindrical
    } else if long < 1.3 * across
        && height_m > 0.7 * long
        && (0.7..0.87).contains(&fill)
        && sphere.is_some_and(|(r, rms)| rms < 0.1 * r && r < long)
    {
        Shape::Round
    } else {
        Shape::BoxLike
    }
}

/// A sphere fitted to `pts` by linear least squares (|p|^2 = 2 c.p + d): its radius
/// and the RMS distance of the points from it, metres; `None` for too few points or a
/// degenerate fit.
fn sphere_fit_error(pts: &[Point3<f64>]) -> Option<(f64, f64)> {
    if pts.len() < 20 {
        return None;
    }
    let mean = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / pts.len() as f64;
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Vector4::<f64>::zeros();
    for p in pts {
        let q = p.coords - mean;
        let row = nalgebra::Vector4::new(2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0);
        ata += row * row.transpose();
        atb += row * q.norm_squared();
    }
    let x = ata.lu().solve(&atb)?;
    let c = Vector3::new(x[0], x[1], x[2]);
    let r2 = x[3] + c.norm_squared();
    if r2 <= 0.0 {
        return None;
    }
    let r = r2.sqrt();
    let ss: f64 = pts
        .iter()
        .map(|p| ((p.coords - mean - c).norm() - r).powi(2))
        .sum();
    Some((r, (ss / pts.len() as f64).sqrt()))
}

/// The mean CIELAB (D65) of the lit half of `pixels` in `color` (those at or above
/// the median lightness: the shaded side of a round object reads darker than its
/// colour); `None` when none are in the image.
fn mean_lab(color: &image::RgbImage, pixels: &[(u32, u32)]) -> Option<[f64; 3]> {
    let mut labs: Vec<[f64; 3]> = pixels
        .iter()
        .filter(|&&(u, v)| u < color.width() && v < color.height())
        .map(|&(u, v)| srgb_to_lab(color.get_pixel(u, v).0))
        .collect();
    if labs.is_empty() {
        return None;
    }
    labs.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let lit = &labs[labs.len() / 2..];
    let mut sum = [0.0; 3];
    for l in lit {
        for k in 0..3 {
            sum[k] += l[k];
        }
    }
    Some(sum.map(|s| s / lit.len() as f64))
}

/// The background of a mark's number where no theme says otherwise (the model is told
/// "a black number on a yellow label").
pub const MARK_LABEL_BG: [u8; 3] = [255, 215, 0];

/// Draws each mark's number at its place on `img`: black digits of a 3x5 font on a
/// `bg` label, scaled with the image (so a model reading a resized image still can).
pub fn draw_mark_labels(img: &mut image::RgbImage, marks: &[(usize, (u32, u32))], bg: [u8; 3]) {
    let (w, h) = img.dimensions();
    let cell = (w.max(h) / 160).max(2);
    for (n, (u, v)) in marks {
        let digits: Vec<u32> = n
            .to_string()
            .chars()
            .filter_map(|c| c.to_digit(10))
            .collect();
        let (bw, bh) = ((4 * digits.len() as u32 + 1) * cell, 7 * cell);
        let (x0, y0) = (u.saturating_sub(bw / 2), v.saturating_sub(bh / 2));
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                let (gx, gy) = ((x - x0) / cell, (y - y0) / cell);
                let k = gx.saturating_sub(1) / 4;
                let ink = gx >= 1
                    && (1..=5).contains(&gy)
                    && (gx - 1) % 4 < 3
                    && digits.get(k as usize).is_some_and(|d| {
                        DIGITS[*d as usize][(gy - 1) as usize] >> (2 - (gx - 1) % 4) & 1 == 1
                    });
                img.put_pixel(x, y, image::Rgb(if ink { [0, 0, 0] } else { bg }));
            }
        }
    }
}

/// A 3x5 pixel font for the digits, a row's three bits left to right.
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

/// sRGB (8 bit) to CIELAB, D65 white (the sRGB and CIE 15 formulas).
pub fn srgb_to_lab(rgb: [u8; 3]) -> [f64; 3] {
    let lin = |c: u8| {
        let c = c as f64 / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let (r, g, b) = (lin(rgb[0]), lin(rgb[1]), lin(rgb[2]));
    let x = 0.4124 * r + 0.3576 * g + 0.1805 * b;
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let z = 0.0193 * r + 0.1192 * g + 0.9505 * b;
    let f = |t: f64| {
        if t > 216.0 / 24389.0 {
            t.cbrt()
        } else {
            (24389.0 / 27.0 * t + 16.0) / 116.0
        }
    };
    let (fx, fy, fz) = (f(x / 0.95047), f(y), f(z / 1.08883));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// A colour's name from its CIELAB: black, grey or white by lightness when the chroma
/// is low, else the hue's name (with brown for dark oranges and yellows).
pub fn colour_name(lab: [f64; 3]) -> &'static str {
    let [l, a, b] = lab;
    let chroma = (a * a + b * b).sqrt();
    if chroma < 12.0 {
        return if l < 30.0 {
            "black"
        } else if l > 75.0 {
            "white"
        } else {
            "grey"
        };
    }
    // Hue bands from the sRGB primaries' CIELAB hues: red 40, orange 74, yellow 102,
    // green 136, cyan 196, blue 306, magenta 328 degrees (the grey light of a
    // rendered or lit scene moves them by a few degrees).
    let hue = b.atan2(a).to_degrees().rem_euclid(360.0);
    match hue {
        // Pink: a light red, or a red turned toward magenta (sRGB (255, 115, 180)
        // is L 66, hue 353).
        h if !(52.0..345.0).contains(&h) => {
            if (l > 70.0 && chroma < 45.0) || (l > 55.0 && !(15.0..345.0).contains(&h)) {
                "pink"
            } else {
                "red"
            }
        }
        h if h < 84.0 => {
            if l < 50.0 {
                "brown"
            } else {
                "orange"
            }
        }
        h if h < 110.0 => {
            if l < 45.0 {
                "brown"
            } else {
                "yellow"
            }
        }
        h if h < 185.0 => "green",
        // Cyan: sRGB (0, 204, 217) is hue 206.
        h if h < 250.0 => "cyan",
        h if h < 312.0 => "blue",
        _ => "purple",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The named colours of plain sRGB primaries and greys.
    #[test]
    fn colours_are_named_from_cielab() {
        for (rgb, name) in [
            ([220, 30, 30], "red"),
            ([30, 160, 40], "green"),
            ([30, 60, 200], "blue"),
            ([240, 220, 40], "yellow"),
            ([240, 140, 20], "orange"),
            ([130, 40, 170], "purple"),
            ([0, 204, 217], "cyan"),
            ([255, 115, 180], "pink"),
            ([110, 70, 30], "brown"),
            ([250, 250, 250], "white"),
            ([128, 128, 128], "grey"),
            ([15, 15, 15], "black"),
        ] {
            assert_eq!(colour_name(srgb_to_lab(rgb)), name, "{rgb:?}");
        }
        // D65 white is L 100, a = b = 0.
        let w = srgb_to_lab([255, 255, 255]);
        assert!(
            (w[0] - 100.0).abs() < 0.1 && w[1].abs() < 0.5 && w[2].abs() < 0.5,
            "{w:?}"
        );
    }
}
