//! Objects found in a frame from its depth and colour, without labels (issue 30, part
//! 1): the support plane is fitted to the whole frame, the pixels standing above it are
//! joined into regions where their depth is continuous, and each region large enough
//! to be an object gets a mark number (left to right, then top to bottom), a box, a
//! pixel mask, its colour named from its pixels (CIELAB), its size and height above the
//! table, and a rough shape from its points.
//!
//! Not yet used by the grounder, the terminal or the model prompt (issue 30, parts
//! 2-5); `tests/objects.rs` measures how well the marks cover labelled objects.
//!
//! Camera frame (x right, y down, z forward), metres; pixels of the original image.

use nalgebra::{Matrix3, Point3, Vector3};
use serde::Serialize;

use crate::cloud::{DepthBand, fit_support_plane};
use crate::scene::{PixelBox, Scene};

/// How objects are found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FindSettings {
    /// Every `stride_px`-th pixel in u and v is looked at.
    pub stride_px: u32,
    /// Points closer to the plane than this are the table, metres.
    pub min_height_m: f64,
    /// Points farther above the plane than this are not on the table, metres.
    pub max_height_m: f64,
    /// Two neighbouring pixels belong to one object when their depths differ by less
    /// than this plus `depth_step_per_m` times the depth, metres.
    pub depth_step_m: f64,
    pub depth_step_per_m: f64,
    /// Two neighbouring pixels whose colours differ by more than this (CIE76 delta E)
    /// are an edge between objects even where the depth is continuous.
    pub colour_edge: f64,
    /// A colour part counts as an object of its own (splitting a depth region) from
    /// this many full-resolution pixels.
    pub split_min_px: u32,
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
            depth_step_m: 0.004,
            depth_step_per_m: 0.004,
            colour_edge: 25.0,
            split_min_px: 1500,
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
}

/// What [`find_objects`] found, and the plane it found them on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundObjects {
    pub objects: Vec<FoundObject>,
    /// The support plane's inliers, of the points looked at.
    pub plane_inliers: usize,
    pub points: usize,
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
    let de = |i: usize, j: usize| {
        let (a, b) = (lab[i], lab[j]);
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let (plane, inliers) = fit_support_plane(&all, s.plane_iterations, s.plane_inlier_m)
        .ok_or_else(|| "too few depth pixels to find the table".to_string())?;
    let above: Vec<Option<f64>> = grid
        .iter()
        .map(|p| {
            p.and_then(|p| {
                let h = plane.signed_distance_m(&p);
                (h > s.min_height_m && h < s.max_height_m).then_some(h)
            })
        })
        .collect();
    // Regions: 4-neighbours above the plane with continuous depth; and the same with
    // colour edges cut too. A depth region is split along colour edges only when that
    // leaves two or more large parts (two objects touching); otherwise it stays whole
    // (one object of several colours).
    let depth_joined = |i: usize, j: usize| {
        let zi = grid[i].map(|p| p.z).unwrap_or(0.0);
        let step = s.depth_step_m + s.depth_step_per_m * zi;
        grid[j].is_some_and(|p| (p.z - zi).abs() < step)
    };
    let by_depth = flood(gw, gh, &above, depth_joined);
    let by_colour = flood(gw, gh, &above, |i, j| {
        depth_joined(i, j) && de(i, j) < s.colour_edge
    });
    let cell_area = stride * stride;
    let mut colour_label = vec![usize::MAX; grid.len()];
    for (k, m) in by_colour.iter().enumerate() {
        for &i in m {
            colour_label[i] = k;
        }
    }
    let mut regions: Vec<Vec<usize>> = Vec::new();
    for m in &by_depth {
        let large: Vec<usize> = {
            let mut ks: Vec<usize> = m.iter().map(|&i| colour_label[i]).collect();
            ks.sort_unstable();
            ks.dedup();
            ks.into_iter()
                .filter(|&k| by_colour[k].len() as u32 * cell_area >= s.split_min_px)
                .collect()
        };
        if large.len() >= 2 {
            regions.extend(large.iter().map(|&k| by_colour[k].clone()));
        } else {
            regions.push(m.clone());
        }
    }
    let mut objects: Vec<FoundObject> = regions
        .iter()
        .filter(|m| m.len() as u32 * cell_area >= s.min_area_px)
        .filter_map(|m| {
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
        })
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
        plane_inliers: inliers,
        points: all.len(),
    })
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
            for j in near {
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
    let shape = shape_of(size_m, height_m, pixels.len(), box_px);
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
    let lab = mean_lab(color, &pixels)?;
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
    })
}

/// The shape words from the extents: flat when much lower than its width, elongated
/// when one side is over twice the other, round when about square with a filled
/// fraction of its box near a disc's (pi/4), cylindrical when round-ish and taller than
/// wide, box-like otherwise.
fn shape_of(size_m: [f64; 2], height_m: f64, cells: usize, b: PixelBox) -> Shape {
    let [long, across] = size_m;
    if long <= 0.0 {
        return Shape::BoxLike;
    }
    let fill = cells as f64 / ((b.width() as f64 * b.height() as f64) / 4.0).max(1.0);
    if height_m < 0.25 * across {
        Shape::Flat
    } else if long > 2.0 * across.max(1e-3) {
        Shape::Elongated
    } else if height_m > 1.3 * long {
        Shape::Cylindrical
    } else if long < 1.3 * across && (0.6..0.9).contains(&fill) {
        Shape::Round
    } else {
        Shape::BoxLike
    }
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
    // green 136, cyan 196, blue 306, magenta 328 degrees.
    let hue = b.atan2(a).to_degrees().rem_euclid(360.0);
    match hue {
        h if !(52.0..345.0).contains(&h) => {
            if l > 70.0 && chroma < 45.0 {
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
        h if h < 200.0 => "green",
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
