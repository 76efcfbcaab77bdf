//! The checks a scored grasp must pass to be kept: the gripper clear of the scene and
//! the support plane, no finger in the unseen volume or a hole of the depth image, and
//! not more of a neighbour than of the target between the pads.

use nalgebra::{Isometry3, Point3};

use super::contact::{Hit, gripper_collides, points_between_pads};
use super::{GeometricRefine, RefineCounts, SOLID_CELL_M};
use crate::cloud::PointGrid;
use crate::grasp::gripper::{GripperPart, GripperProfile};
use crate::grasp::occlusion::{HeightMap, HoleMask};
use crate::grasp::{SceneCloud, Target};

/// Why a grasp was declined, for [`RefineCounts`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Blocked {
    SupportPlane,
    Palm,
    Finger,
    Occluded,
    Unseen,
    Neighbour,
}

impl Blocked {
    pub fn count(self, counts: &mut RefineCounts) {
        counts.collisions += 1;
        match self {
            Blocked::SupportPlane => counts.plane_hits += 1,
            Blocked::Palm => counts.palm_hits += 1,
            Blocked::Finger => counts.finger_hits += 1,
            Blocked::Occluded => counts.occluded_hits += 1,
            Blocked::Unseen => counts.unseen_hits += 1,
            Blocked::Neighbour => counts.neighbour_hits += 1,
        }
    }
}

/// What a grasp near one target can run into, gathered once per target.
pub struct Clearance<'a> {
    refine: &'a GeometricRefine,
    cloud: &'a SceneCloud,
    gripper: &'a GripperProfile,
    solid: PointGrid,
    neighbours: PointGrid,
    heights: HeightMap,
    holes: HoleMask,
}

impl<'a> Clearance<'a> {
    pub fn new(
        refine: &'a GeometricRefine,
        cloud: &'a SceneCloud,
        target: &Target,
        gripper: &'a GripperProfile,
    ) -> Clearance<'a> {
        // Everything above the table near the target can collide: the target itself
        // (outside the pads) and its neighbours.
        let solid: Vec<Point3<f64>> = target
            .indices
            .iter()
            .chain(&target.obstacles)
            .map(|&i| cloud.p_cam_m[i])
            .collect();
        let heights = HeightMap::new(cloud, &solid, refine.heightmap_cell_m);
        let holes = refine.unseen.around(cloud, target, gripper);
        let neighbour_pts: Vec<Point3<f64>> = target
            .neighbours
            .iter()
            .map(|&i| cloud.p_cam_m[i])
            .collect();
        Clearance {
            refine,
            cloud,
            gripper,
            solid: PointGrid::new(&solid, SOLID_CELL_M),
            neighbours: PointGrid::new(&neighbour_pts, SOLID_CELL_M),
            heights,
            holes,
        }
    }

    /// The neighbour points between the pads (under the decline threshold) of a grasp
    /// that holds `contacts` target columns there, or why it is declined.
    pub fn check(
        &self,
        t_cam_grasp: &Isometry3<f64>,
        width_m: f64,
        contacts: usize,
    ) -> Result<usize, Blocked> {
        let (cloud, gripper) = (self.cloud, self.gripper);
        match gripper_collides(
            gripper,
            &self.solid,
            &cloud.plane,
            t_cam_grasp,
            width_m,
            self.refine.collision_margin_m,
        ) {
            Some(Hit::SupportPlane) => return Err(Blocked::SupportPlane),
            Some(Hit::Part(GripperPart::Palm)) => return Err(Blocked::Palm),
            Some(Hit::Part(_)) => return Err(Blocked::Finger),
            None => {}
        }
        if self
            .heights
            .gripper_under_surface(cloud, gripper, t_cam_grasp, width_m)
        {
            return Err(Blocked::Occluded);
        }
        if self
            .holes
            .under_finger(cloud, gripper, t_cam_grasp, width_m)
        {
            return Err(Blocked::Unseen);
        }
        // More of a neighbour than of the target between the pads: a grasp of the
        // neighbour (or of both) rather than of the target.
        let most = self.refine.neighbour_points.max(contacts);
        let n = points_between_pads(gripper, &self.neighbours, t_cam_grasp, width_m, most);
        if n >= most {
            return Err(Blocked::Neighbour);
        }
        Ok(n)
    }
}
