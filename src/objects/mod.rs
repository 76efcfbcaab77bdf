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

mod colour;
mod describe;
mod label;
mod segment;

use nalgebra::Point3;
use serde::Serialize;

use colour::{chromaticity_gap, lab_gap};
pub use colour::{colour_name, colour_name_on, srgb_to_lab};
use describe::describe;
pub use label::{MARK_LABEL_BG, draw_mark_labels};
use segment::{Cells, flood, merge_segments, regrow, ring_of};

use crate::cloud::crease::valley_depth_m;
use crate::cloud::{DepthBand, fit_support_plane};
use crate::scene::{PixelBox, PixelMask, Scene};

/// Why objects could not be looked for in a frame.
#[derive(Debug, thiserror::Error)]
pub enum FindError {
    /// Too few depth readings, or none on a plane, to find the table by.
    #[error("too few depth pixels to find the table ({depth_points} with depth)")]
    NoTable { depth_points: usize },
    /// The colour image could not be read.
    #[error("cannot read the colour image: {0}")]
    Colour(#[from] crate::scene::SceneError),
}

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
    /// A flat part: cells from `flat_floor_m` to `min_height_m` above the plane (the
    /// depth camera cannot tell them from the table), light (lightness over
    /// `flat_lightness`: chromaticity is unreliable in shade) and of a chromaticity
    /// farther than `flat_colour_gap` from the table's, over `flat_min_m2` in all (a
    /// can opener's metal body between its handles). It joins the objects it touches.
    pub flat_floor_m: f64,
    pub flat_lightness: f64,
    pub flat_colour_gap: f64,
    pub flat_min_m2: f64,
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
    /// this area, square metres: the area its cells' points cover facing the camera,
    /// so a label is small and an object large whether the camera is 0.45 m or
    /// 0.75 m above the table.
    pub split_min_m2: f64,
    /// A cell whose surface folds into a valley deeper than this over
    /// `crease_baseline_m` either side is a crease between touching objects, metres.
    pub crease_cut_m: f64,
    pub crease_baseline_m: f64,
    /// Two touching parts of one colour, each of `valley_min_m2` or more, are two
    /// objects where their border is a valley (`segment/valley.rs`): at least
    /// `valley_min_cells` long, `valley_creased` of it at a crease, and on average
    /// `valley_depth` of the lower one's height or more below its top.
    pub valley_min_m2: f64,
    pub valley_min_cells: u32,
    pub valley_creased: f64,
    pub valley_depth: f64,
    /// A segment's part seen the other side of something lying across it: the
    /// occluder stands nearer by more than `occluder_step_m`, spans at most
    /// `bridge_max_m`, and the far part is within `bridge_depth_m` of the near one's
    /// depth, metres.
    pub occluder_step_m: f64,
    pub bridge_max_m: f64,
    pub bridge_depth_m: f64,
    /// Parts seen either side of an occluder are one object from this many bridges
    /// when their colours differ by less than `bridge_colour`.
    pub bridge_min_cells: u32,
    pub bridge_colour: f64,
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
            flat_floor_m: -0.002,
            flat_lightness: 68.0,
            flat_colour_gap: 50.0,
            flat_min_m2: 0.0008,
            depth_step_m: 0.004,
            depth_step_per_m: 0.004,
            colour_edge: 25.0,
            merge_colour: 12.0,
            near_step_m: 0.03,
            near_colour: 4.0,
            split_min_m2: 0.001,
            crease_cut_m: 0.0035,
            crease_baseline_m: 0.008,
            valley_min_m2: 0.002,
            valley_min_cells: 8,
            valley_creased: 0.25,
            valley_depth: 0.3,
            occluder_step_m: 0.008,
            bridge_max_m: 0.08,
            bridge_depth_m: 0.012,
            bridge_min_cells: 7,
            bridge_colour: 20.0,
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
) -> Result<FoundObjects, FindError> {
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
    let (plane, inliers) = fit_support_plane(&all, s.plane_iterations, s.plane_inlier_m).ok_or(
        FindError::NoTable {
            depth_points: all.len(),
        },
    )?;
    let on_table =
        |i: usize| grid[i].is_some_and(|p| plane.signed_distance_m(&p).abs() < s.plane_inlier_m);
    // The table's colour over the plane's cells: the mean CIELAB, and the median of
    // each coordinate (its usual colour: a frame's edges can show another surface,
    // which pulls the mean off). The low band and the colour names use the mean, the
    // flat parts the median: the median for all of them covers 57 of the 65 shared
    // objects instead of 58 (`tests/objects.rs`), and against the mean the can
    // opener's body is no flat part.
    let (table_lab, table_median) = {
        let mut c: [Vec<f64>; 3] = Default::default();
        for i in (0..grid.len()).filter(|&i| on_table(i)) {
            for k in 0..3 {
                c[k].push(lab[i][k]);
            }
        }
        let mean = c
            .each_ref()
            .map(|v| v.iter().sum::<f64>() / f64::max(v.len() as f64, 1.0));
        let median = c.map(|mut v| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        });
        (mean, median)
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
    // Cells at the table's height that are not of its colour.
    let flat: Vec<bool> = (0..grid.len())
        .map(|i| {
            grid[i].is_some_and(|p| {
                let h = plane.signed_distance_m(&p);
                h > s.flat_floor_m
                    && h < s.min_height_m
                    && lab[i][0] > s.flat_lightness
                    && chromaticity_gap(lab[i], table_median) > s.flat_colour_gap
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
    // The area each cell's point stands for, facing the camera (square metres).
    let area_m2: Vec<f64> = grid
        .iter()
        .map(|p| p.map_or(0.0, |p| (stride as f64 * p.z).powi(2) / (cam.fx * cam.fy)))
        .collect();
    let z_m: Vec<Option<f64>> = grid.iter().map(|p| p.map(|p| p.z)).collect();
    let cells = Cells {
        lab: &lab,
        area_m2: &area_m2,
        crease: &crease,
        flat: &flat,
        z_m: &z_m,
        bridge_cells_m: s.bridge_max_m * cam.fx / stride as f64,
        height_m: &above,
    };
    let regions = merge_segments((gw, gh), segments, &cells, depth_joined, near, s);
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
                table_lab,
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
