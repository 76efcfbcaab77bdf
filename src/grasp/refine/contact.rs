//! The gripper against the scene: what lies between its pads, what it hits.

use nalgebra::{Isometry3, Vector3};

use crate::cloud::PointGrid;
use crate::grasp::columns::closing_region;
use crate::grasp::gripper::{GripperPart, GripperProfile, bounds_in_frame, in_closing_region};

/// How many of the grid's points lie in the closing region of the grasp (between the
/// pads at `width_m`, over the pad length), counted up to `most`.
pub fn points_between_pads(
    gripper: &GripperProfile,
    points: &PointGrid,
    t_frame_grasp: &Isometry3<f64>,
    width_m: f64,
    most: usize,
) -> usize {
    let (lo_g, hi_g) = closing_region(gripper, width_m);
    let (lo, hi) = bounds_in_frame(t_frame_grasp, &lo_g, &hi_g);
    let inv = t_frame_grasp.inverse();
    let eps = Vector3::repeat(1e-9);
    let mut n = 0;
    points.find_in_box(&(lo - eps), &(hi + eps), |_, p| {
        n += usize::from(in_closing_region(gripper, width_m, &(inv * p)));
        n >= most
    });
    n
}

/// What a gripper pose hits first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hit {
    SupportPlane,
    Part(GripperPart),
}

/// The collision test shared by the planner and the REGNet agreement check: any solid
/// point inside a finger or the palm (swept back along the approach by the profile's
/// clearance, grown by `margin_m` across it), or any gripper box below the support
/// plane. `solid` is a grid over the solid points (cell [`super::SOLID_CELL_M`]), so only the
/// points under each box's bounds are tested. A pose that hits several parts reports the
/// first of finger +x, finger -x, palm.
pub fn gripper_collides(
    gripper: &GripperProfile,
    solid: &PointGrid,
    plane: &crate::cloud::Plane,
    t_frame_grasp: &Isometry3<f64>,
    width_m: f64,
    margin_m: f64,
) -> Option<Hit> {
    let opening = (width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
    let boxes = gripper.collision_boxes(opening, gripper.approach_clearance_m);
    if boxes
        .iter()
        .any(|b| b.penetrates_plane(t_frame_grasp, plane, 0.0))
    {
        return Some(Hit::SupportPlane);
    }
    let inv = t_frame_grasp.inverse();
    boxes.iter().find_map(|b| {
        let b = b.grown_across(margin_m);
        let (lo, hi) = bounds_in_frame(t_frame_grasp, &b.min, &b.max);
        // Rounding: the exact test runs in G.
        let eps = Vector3::repeat(1e-9);
        solid
            .find_in_box(&(lo - eps), &(hi + eps), |_, p| b.contains_g(&(inv * p)))
            .then_some(Hit::Part(b.part))
    })
}
