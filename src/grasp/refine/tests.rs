//! The Refine stage's geometry: columns near the gripper, grazing neighbours, the closing region, column clipping.

use super::*;
use crate::cloud::PointGrid;
use crate::grasp::gripper::GripperPart;

/// The bucketed walk (the plane's axes and the turned bounds) never drops a column
/// that meets the closing region: checked against every column, for closing axes
/// all around and tilted approaches.
#[test]
fn columns_near_a_gripper_are_all_those_that_meet_it() {
    use super::super::region::grasp_pose;
    use rand::rngs::SmallRng;
    use rand::{Rng, SeedableRng};
    let g = GripperProfile::default_parallel();
    let mut rng = SmallRng::seed_from_u64(7);
    // A camera looking down at a table 0.6 m away, objects up to 8 cm tall.
    let up = Vector3::new(0.0, -0.3, -1.0).normalize();
    let d_m = up.dot(&Vector3::new(0.0, 0.0, 0.6));
    let pts: Vec<Point3<f64>> = (0..3000)
        .map(|_| {
            let base = Point3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                0.6,
            );
            let base = base - up * (up.dot(&base.coords) - d_m);
            base + up * rng.random_range(0.0..0.08)
        })
        .collect();
    let heights: Vec<f64> = pts.iter().map(|p| up.dot(&p.coords) - d_m).collect();
    let columns = TargetColumns::new(&pts, &heights, &up, d_m);
    let (mut met, mut walked) = (0usize, 0usize);
    for trial in 0..300 {
        let tilt: f64 = [0.0, 0.35, 0.7][trial % 3];
        let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let (e1, e2) = super::super::region::orthonormal_basis(&(-up));
        let a = (-up * tilt.cos() + (e1 * phi.cos() + e2 * phi.sin()) * tilt.sin()).normalize();
        let (b1, b2) = super::super::region::orthonormal_basis(&a);
        let th: f64 = rng.random_range(0.0..std::f64::consts::PI);
        let x = b1 * th.cos() + b2 * th.sin();
        let centre = pts[trial * 7 % pts.len()];
        let pose = grasp_pose(&(centre - a * 0.01), &x, &a);
        let inv = pose.inverse();
        let up_g = inv.rotation * up;
        let opening = 0.08;
        let (lo, hi) = closing_region(&g, opening);
        let mut seen = std::collections::HashSet::new();
        columns.for_each_near(&pose, &lo, &hi, |c| {
            seen.insert(c.k);
        });
        walked += seen.len();
        for (k, p) in pts.iter().enumerate() {
            let q = inv * p;
            if column_in_closing_region(&g, opening, &q, &up_g, heights[k].max(0.0)).is_some() {
                met += 1;
                assert!(
                    seen.contains(&(k as u32)),
                    "trial {trial}: column {k} missed"
                );
            }
        }
    }
    assert!(met > 1000, "too few columns met to test anything: {met}");
    assert!(
        walked < 4 * met,
        "the walk looks at {walked} columns for {met} that meet"
    );
}

#[test]
fn a_neighbour_grazing_a_finger_collides_within_the_margin() {
    let g = GripperProfile::default_parallel();
    let margin = GeometricRefine::default().collision_margin_m;
    assert!(margin > 0.0);
    // Straight down onto a table at z = 0.5 (camera-like frame: up is -z).
    let plane = crate::cloud::Plane {
        normal: nalgebra::Unit::new_normalize(-Vector3::z()),
        d_m: -0.5,
    };
    let pose = Isometry3::translation(0.0, 0.0, 0.45);
    let width = 0.05;
    let half_open = (width + g.preopen_margin_m) / 2.0;
    let outer = half_open + g.finger_thickness_m;
    let at = |x: f64, z: f64| PointGrid::new(&[Point3::new(x, 0.0, z)], SOLID_CELL_M);
    // A neighbour's point half the margin beyond the +x finger's outer face, level
    // with its pad: clear of the bare box, a collision with the margin.
    let grazing = at(outer + margin / 2.0, 0.45);
    assert_eq!(
        gripper_collides(&g, &grazing, &plane, &pose, width, 0.0),
        None
    );
    assert_eq!(
        gripper_collides(&g, &grazing, &plane, &pose, width, margin),
        Some(Hit::Part(GripperPart::FingerPositiveX))
    );
    // 3 mm off is clear.
    let clear = at(outer + 0.003, 0.45);
    assert_eq!(
        gripper_collides(&g, &clear, &plane, &pose, width, margin),
        None
    );
    // The margin is across the approach only: a point just under the fingertips is
    // not a collision (the support plane test decides there).
    let under = at(half_open + 0.005, 0.45 + g.tip_z_m() + margin / 2.0);
    assert_eq!(
        gripper_collides(&g, &under, &plane, &pose, width, margin),
        None
    );
}

/// The points counted between the pads are those of the closing region at the
/// grasp's width (not the pre-opened jaw), over the pad length, across the finger
/// width, in any pose; the count stops at `most`.
#[test]
fn points_between_pads_are_the_closing_region_s() {
    let g = GripperProfile::default_parallel();
    let pose = Isometry3::from_parts(
        Translation3::new(0.1, -0.05, 0.6),
        nalgebra::UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
    );
    let width = 0.04;
    let mid_z = g.tip_z_m() - g.pad_length_m / 2.0;
    let half_y = g.finger_width_m / 2.0;
    let inside = [
        Point3::new(0.0, 0.0, mid_z),
        Point3::new(0.019, 0.0, mid_z),
        Point3::new(-0.019, half_y - 1e-3, mid_z),
        Point3::new(0.0, 0.0, g.tip_z_m() - 1e-4),
    ];
    let outside = [
        Point3::new(0.021, 0.0, mid_z),
        Point3::new(0.0, half_y + 1e-3, mid_z),
        Point3::new(0.0, 0.0, g.tip_z_m() + 1e-3),
        Point3::new(0.0, 0.0, g.tip_z_m() - g.pad_length_m - 1e-3),
    ];
    let in_frame =
        |pts: &[Point3<f64>]| -> Vec<Point3<f64>> { pts.iter().map(|p| pose * p).collect() };
    let all: Vec<Point3<f64>> = in_frame(&inside)
        .into_iter()
        .chain(in_frame(&outside))
        .collect();
    let grid = PointGrid::new(&all, SOLID_CELL_M);
    assert_eq!(points_between_pads(&g, &grid, &pose, width, 100), 4);
    assert_eq!(points_between_pads(&g, &grid, &pose, width, 2), 2);
    let none = PointGrid::new(&in_frame(&outside), SOLID_CELL_M);
    assert_eq!(points_between_pads(&g, &none, &pose, width, 100), 0);
    // Wider, the first point beyond the pad is between them.
    assert_eq!(points_between_pads(&g, &grid, &pose, 0.044, 100), 5);
}

#[test]
fn column_clip_counts_what_stands_under_a_top() {
    let g = GripperProfile::default_parallel();
    // Straight down: "up" is -z in G. The pads span z in [tip - pad, tip].
    let up_g = -Vector3::z();
    let tip = g.tip_z_m();
    let above = Point3::new(0.01, 0.0, tip - g.pad_length_m - 0.02);
    // A top 2 cm above the pads, standing 6 cm tall: its column crosses them.
    let (a, b) = column_in_closing_region(&g, 0.08, &above, &up_g, 0.06).unwrap();
    assert!((a.z - (tip - g.pad_length_m)).abs() < 1e-12);
    assert!((b.z - tip).abs() < 1e-12);
    assert!((a.x - 0.01).abs() < 1e-12 && (b.x - 0.01).abs() < 1e-12);
    // The same top, only 1 cm tall: it ends above the pads.
    assert!(column_in_closing_region(&g, 0.08, &above, &up_g, 0.01).is_none());
    // Outside the opening, or beside the finger width: never.
    let wide = Point3::new(0.05, 0.0, above.z);
    assert!(column_in_closing_region(&g, 0.08, &wide, &up_g, 0.06).is_none());
    let beside = Point3::new(0.0, g.finger_width_m, above.z);
    assert!(column_in_closing_region(&g, 0.08, &beside, &up_g, 0.06).is_none());
    // Tilted: the column runs across x too, and is clipped at the opening.
    let up_t = Vector3::new(-0.5, 0.0, -0.5f64.sqrt() * 1.5f64.sqrt()).normalize();
    let start = Point3::new(0.0, 0.0, tip - g.pad_length_m);
    let (a, b) = column_in_closing_region(&g, 0.04, &start, &up_t, 1.0).unwrap();
    assert!((a - start).norm() < 1e-12);
    assert!((b.x - 0.02).abs() < 1e-9 || (b.z - tip).abs() < 1e-9);
}

/// Within a tier the grasps opened to the full stroke come after those that keep their
/// side clearance, whatever their scores; among each, the best score first.
#[test]
fn a_grasp_at_full_stroke_ranks_after_those_with_clearance() {
    let scored = |score: f64, width_margin_m: f64| Scored {
        t_cam_grasp: Isometry3::identity(),
        width_m: 0.08 - width_margin_m,
        score,
        quality: Quality {
            antipodal: 0.5,
            verticality: 1.0,
            centring: 0.5,
            coverage: 1.0,
            narrowness: 0.5,
            network: None,
            descent: 1.0,
            width_margin_m,
            neighbour_points: 0,
        },
        contacts: 100,
    };
    let mut tier = [
        scored(0.70, 0.0),
        scored(0.60, 0.01),
        scored(0.65, 0.0),
        scored(0.62, 0.002),
    ];
    tier.sort_by(tier_order);
    let order: Vec<(f64, f64)> = tier
        .iter()
        .map(|s| (s.score, s.quality.width_margin_m))
        .collect();
    assert_eq!(
        order,
        [(0.62, 0.002), (0.60, 0.01), (0.70, 0.0), (0.65, 0.0)]
    );
}
