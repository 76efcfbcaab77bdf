//! Concave creases in a depth image: where one surface meets another in a valley, as
//! an object resting on or against another meets it.
//!
//! Touching objects are one 3D cluster to a proximity rule. Where two of them touch,
//! the visible surface folds away from the camera (a valley); over one object's own
//! surface it is mostly flat or bulges toward the camera. Along an image line the depth
//! of a plane is nearly linear in the pixel (its second difference per pixel squared is
//! `2 z'^2 / z`: 0.08 mm at 4 px on a table tilted 45 degrees at 0.7 m), so the depth's
//! second difference, negative where the centre lies farther than both neighbours,
//! measures the fold.

use crate::scene::DepthImage;

/// The most negative second difference of depth, metres, over four image directions
/// at `(u, v)` with neighbours `step_px` away: about minus the baseline (`step_px`
/// pixels in metres) across a right-angle valley, about zero on a plane, and zero or
/// above over a convex edge (along the edge it is flat). A direction is skipped where
/// a neighbour has no depth or lies more than `jump_m` from the centre in depth (an
/// occlusion, not a fold); `None` when every direction is skipped.
pub fn valley_depth_m(
    depth: &DepthImage,
    u: u32,
    v: u32,
    step_px: u32,
    jump_m: f64,
) -> Option<f64> {
    let (w, h) = (depth.width as i64, depth.height as i64);
    let raw = |x: i64, y: i64| -> i32 {
        if x < 0 || y < 0 || x >= w || y >= h {
            0
        } else {
            depth.raw[(y * w + x) as usize] as i32
        }
    };
    let (u, v, s) = (u as i64, v as i64, step_px as i64);
    let r0 = raw(u, v);
    if r0 == 0 {
        return None;
    }
    let jump = (jump_m / depth.scale_m) as i32;
    let near = |r: i32| r != 0 && (r - r0).abs() <= jump;
    let mut lowest: Option<i32> = None;
    for (du, dv) in [(1, 0), (0, 1), (1, 1), (1, -1)] {
        let (ra, rb) = (raw(u + du * s, v + dv * s), raw(u - du * s, v - dv * s));
        if near(ra) && near(rb) {
            let second = ra + rb - 2 * r0;
            lowest = Some(lowest.map_or(second, |l| l.min(second)));
        }
    }
    lowest.map(|r| r as f64 * depth.scale_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A depth image from a function of the pixel, metres, 1 mm units.
    fn image(w: u32, h: u32, z_m: impl Fn(u32, u32) -> f64) -> DepthImage {
        let raw = (0..h)
            .flat_map(|v| (0..w).map(move |u| (u, v)))
            .map(|(u, v)| (z_m(u, v) * 10_000.0).round() as u16)
            .collect();
        DepthImage {
            width: w,
            height: h,
            raw,
            scale_m: 1e-4,
        }
    }

    #[test]
    fn a_tilted_plane_is_flat_and_a_valley_is_negative() {
        // A plane seen at a tilt: 1/z linear in the pixel.
        let plane = image(40, 40, |u, v| {
            1.0 / (1.2 + 0.001 * u as f64 + 0.0005 * v as f64)
        });
        let flat = valley_depth_m(&plane, 20, 20, 4, 0.03).unwrap();
        assert!(flat.abs() < 2e-4, "{flat}");
        // A valley along v: the surface comes 1 mm a pixel nearer the camera on both
        // sides of column 20.
        let valley = image(40, 40, |u, _| 0.8 - 0.001 * (u as f64 - 20.0).abs());
        let fold = valley_depth_m(&valley, 20, 20, 4, 0.03).unwrap();
        assert!(fold < -0.007, "{fold}");
        // The same shape bulging toward the camera is no valley (flat along the ridge).
        let ridge = image(40, 40, |u, _| 0.8 + 0.001 * (u as f64 - 20.0).abs());
        assert!(valley_depth_m(&ridge, 20, 20, 4, 0.03).unwrap() > -2e-4);
    }

    #[test]
    fn occlusions_and_holes_are_not_folds() {
        let step = image(40, 40, |u, _| if u < 20 { 0.6 } else { 0.8 });
        // Three directions cross the 20 cm step at column 20 and are skipped; the
        // fourth runs along it, on the flat.
        let at_step = valley_depth_m(&step, 20, 20, 4, 0.03).unwrap();
        assert!(at_step.abs() < 1e-3, "{at_step}");
        let mut holes = image(40, 40, |_, _| 0.7);
        holes.raw[20 * 40 + 20] = 0;
        assert_eq!(valley_depth_m(&holes, 20, 20, 4, 0.03), None);
        assert!(valley_depth_m(&holes, 21, 20, 4, 0.03).is_some());
    }
}
