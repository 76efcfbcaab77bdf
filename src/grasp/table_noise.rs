//! How noisy the support plane looks around the target, so that sensor noise on the
//! table is not taken for objects.
//!
//! The box filter calls a point "object" above `table_margin_m` and "solid" (an
//! obstacle for the fingers) above `solid_height_m`, both a few millimetres. On exact
//! or per-pixel-noisy depth the table's voxels lie well inside that. A sensor with
//! correlated noise (GIGA's "dex" model: a smooth 5 mm field; structured-light
//! ripple) lifts patches of table centimetres wide by several millimetres: they become
//! speckle obstacles beside the target, every straight-down grasp whose fingers reach
//! the table collides with one, and the planner falls back to worse, tilted grasps.
//! Measuring the table's own spread and raising both heights to a few standard
//! deviations of it keeps the table table; where the table is flat (sigma well under
//! a millimetre) the thresholds stay as they are.

use super::SceneCloud;
use crate::scene::PixelBox;

/// Table points are those within this of the plane (objects' feet excepted by the
/// robust spread), metres.
const NEAR_PLANE_M: f64 = 0.02;
/// Fewer table points than this around the box: no estimate (0).
const MIN_POINTS: usize = 50;
/// The floor is this many robust standard deviations of the table's heights.
const SIGMAS: f64 = 3.0;
/// ... and never more than this, so a real object a centimetre and a half tall is
/// always seen, metres.
const MAX_FLOOR_M: f64 = 0.015;

/// Robust standard deviation (1.4826 x the median absolute deviation) of the heights
/// above the support plane of the cloud's points outside `bbox` within
/// [`NEAR_PLANE_M`] of it, metres; 0 with fewer than [`MIN_POINTS`] of them.
pub fn table_sigma_m(cloud: &SceneCloud, bbox: PixelBox) -> f64 {
    let mut h: Vec<f64> = cloud
        .pixel
        .iter()
        .zip(&cloud.height_m)
        .filter(|((u, v), h)| h.abs() < NEAR_PLANE_M && !bbox.contains(*u as f64, *v as f64))
        .map(|(_, h)| *h)
        .collect();
    if h.len() < MIN_POINTS {
        return 0.0;
    }
    let med = median(&mut h);
    let mut dev: Vec<f64> = h.iter().map(|x| (x - med).abs()).collect();
    1.4826 * median(&mut dev)
}

/// The height above the support plane below which a point is table noise, metres:
/// [`SIGMAS`] robust standard deviations of the table, at most [`MAX_FLOOR_M`]. The
/// box filter lifts its table margin and solid height to at least this.
pub fn noise_floor_m(cloud: &SceneCloud, bbox: PixelBox) -> f64 {
    (SIGMAS * table_sigma_m(cloud, bbox)).min(MAX_FLOOR_M)
}

fn median(v: &mut [f64]) -> f64 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{DepthBand, ImageBorder, Plane};
    use crate::scene::{CameraIntrinsics, DepthImage};
    use nalgebra::{Point3, Unit, Vector3};

    /// A cloud whose points outside the box have the heights `table`, plus a tall
    /// object inside the box.
    fn cloud(table: &[f64]) -> SceneCloud {
        let cam = CameraIntrinsics {
            width: 4,
            height: 4,
            fx: 600.0,
            fy: 600.0,
            cx: 2.0,
            cy: 2.0,
        };
        let depth = DepthImage {
            width: 4,
            height: 4,
            raw: vec![0; 16],
            scale_m: 0.001,
        };
        let mut height_m = table.to_vec();
        let mut pixel = vec![(0, 0); table.len()];
        height_m.extend([0.05; 200]);
        pixel.extend([(3, 3); 200]);
        SceneCloud {
            camera: cam,
            p_cam_m: vec![Point3::origin(); height_m.len()],
            pixel,
            height_m,
            plane: Plane {
                normal: Unit::new_normalize(-Vector3::z()),
                d_m: -0.6,
            },
            t_base_cam: None,
            border: ImageBorder::new(&depth, &cam, &DepthBand::default()),
            depth: std::sync::Arc::new(depth),
            valley_step_px: 2,
            learned: None,
        }
    }

    const BOX: PixelBox = PixelBox {
        x1: 2,
        y1: 2,
        x2: 4,
        y2: 4,
    };

    #[test]
    fn a_flat_table_keeps_the_thresholds_and_a_rippled_one_raises_them() {
        // Heights spread evenly over +-a: the MAD is a/2.
        let spread =
            |a: f64| -> Vec<f64> { (0..=400).map(|i| -a + 2.0 * a * i as f64 / 400.0).collect() };
        let flat = noise_floor_m(&cloud(&spread(0.0005)), BOX);
        assert!(flat < 0.0015, "{flat}");
        let rippled = cloud(&spread(0.006));
        assert!((table_sigma_m(&rippled, BOX) - 1.4826 * 0.003).abs() < 1e-4);
        let floor = noise_floor_m(&rippled, BOX);
        assert!((floor - 3.0 * 1.4826 * 0.003).abs() < 3e-4, "{floor}");
        // Very rough: capped, so a 2 cm object still stands out.
        assert_eq!(noise_floor_m(&cloud(&spread(0.019)), BOX), MAX_FLOOR_M);
        // The object inside the box does not count, nor do too few table points.
        assert_eq!(table_sigma_m(&cloud(&spread(0.006)[..40]), BOX), 0.0);
    }
}
