//! A region as an object: box, mark place, colour, size, height and shape.

use nalgebra::{Matrix3, Point3, Vector3};

use super::colour::{colour_name_on, mean_lab};
use super::segment::neighbours;
use super::{FoundObject, Ring, Shape};
use crate::scene::PixelBox;

/// A region as an object: box, mark place, colour (named under the light of a table of
/// colour `table_lab`), size, height and shape.
#[allow(clippy::too_many_arguments)]
pub(super) fn describe(
    members: &[usize],
    gw: u32,
    stride: u32,
    grid: &[Option<Point3<f64>>],
    above: &[Option<f64>],
    plane: &crate::cloud::Plane,
    color: &image::RgbImage,
    table_lab: [f64; 3],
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
        colour: colour_name_on(lab, table_lab),
        lab,
        size_m,
        height_m,
        shape,
        ring: Ring::default(),
    })
}

/// The fraction of the smallest enclosing rectangle (over 5-degree turns) that the
/// region's cells fill on the image: 1 for a rectangle at any angle, pi/4 for a disc.
pub(super) fn rectangle_fill(pixels: &[(u32, u32)], stride: u32) -> f64 {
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
pub(super) fn shape_of(
    size_m: [f64; 2],
    height_m: f64,
    fill: f64,
    sphere: Option<(f64, f64)>,
) -> Shape {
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
pub(super) fn sphere_fit_error(pts: &[Point3<f64>]) -> Option<(f64, f64)> {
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
