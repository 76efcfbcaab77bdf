//! Refine stage (REGNet's RN): re-centre each proposal between its contacts, set the
//! opening, score antipodal quality with a friction cone, reject collisions of the
//! gripper (palm, both fingers, approach path) with the scene and the support plane,
//! then non-maximum suppression.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use super::gripper::{GripperProfile, in_closing_region};
use super::{Grasp, Proposal, Quality, SceneCloud, Target};

pub trait RefineStage: Send + Sync {
    fn name(&self) -> &str;
    /// Collision-free grasps, best first, after NMS; at most `keep`.
    fn refine(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        gripper: &GripperProfile,
        proposals: &[Proposal],
        keep: usize,
    ) -> RefineReport;
}

/// What the refine stage did, so a "no grasp" can say why.
#[derive(Debug, Clone, Default)]
pub struct RefineReport {
    pub grasps: Vec<Grasp>,
    pub too_few_contacts: usize,
    pub too_wide: usize,
    pub collisions: usize,
    pub collision_free: usize,
}

#[derive(Debug, Clone, Copy)]
pub struct GeometricRefine {
    /// Coulomb friction coefficient of the finger pads.
    pub friction: f64,
    /// Target points needed between the pads.
    pub min_contacts: usize,
    /// Opening beyond the object's extent, per side, metres.
    pub side_clearance_m: f64,
    /// Band at each side of the extent whose points are the contacts, metres.
    pub contact_band_m: f64,
    /// A grasp centre farther than this from the target's centroid (across the up
    /// axis) gets no centring credit, metres.
    pub centring_scale_m: f64,
    /// NMS: grasps closer than this and within `nms_angle_rad` are duplicates.
    pub nms_distance_m: f64,
    pub nms_angle_rad: f64,
    /// How many of the best-scored proposals get the (expensive) collision check.
    pub max_collision_checks: usize,
}

impl Default for GeometricRefine {
    fn default() -> Self {
        GeometricRefine {
            friction: 0.5,
            min_contacts: 10,
            side_clearance_m: 0.005,
            contact_band_m: 0.004,
            centring_scale_m: 0.03,
            nms_distance_m: 0.01,
            nms_angle_rad: 20f64.to_radians(),
            max_collision_checks: 400,
        }
    }
}

struct Scored {
    t_cam_grasp: Isometry3<f64>,
    width_m: f64,
    score: f64,
    quality: Quality,
    contacts: usize,
}

impl RefineStage for GeometricRefine {
    fn name(&self) -> &str {
        "recentre-antipodal-collision"
    }

    fn refine(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        gripper: &GripperProfile,
        proposals: &[Proposal],
        keep: usize,
    ) -> RefineReport {
        let mut report = RefineReport::default();
        let target_pts: Vec<Point3<f64>> =
            target.indices.iter().map(|&i| cloud.p_cam_m[i]).collect();
        let mut scored: Vec<Scored> = Vec::new();
        for prop in proposals {
            match self.score_one(cloud, target, &target_pts, gripper, &prop.t_cam_grasp) {
                Ok(s) => scored.push(s),
                Err(Reject::FewContacts) => report.too_few_contacts += 1,
                Err(Reject::TooWide) => report.too_wide += 1,
            }
        }
        scored.sort_by(|a, b| b.score.total_cmp(&a.score));

        // Everything above the table near the target can collide: the target itself
        // (outside the pads) and its neighbours.
        let solid: Vec<Point3<f64>> = target
            .indices
            .iter()
            .chain(&target.obstacles)
            .map(|&i| cloud.p_cam_m[i])
            .collect();
        let mut kept: Vec<Grasp> = Vec::new();
        for s in scored.iter().take(self.max_collision_checks) {
            if kept.len() >= keep {
                break;
            }
            if self.collides(cloud, gripper, &solid, &s.t_cam_grasp, s.width_m) {
                report.collisions += 1;
                continue;
            }
            report.collision_free += 1;
            if kept.iter().any(|k| self.duplicate(k, s)) {
                continue;
            }
            kept.push(Grasp {
                t_cam_grasp: s.t_cam_grasp,
                width_m: s.width_m,
                score: s.score,
                quality: s.quality,
                contacts: s.contacts,
            });
        }
        report.grasps = kept;
        report
    }
}

enum Reject {
    FewContacts,
    TooWide,
}

impl GeometricRefine {
    fn score_one(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        target_pts: &[Point3<f64>],
        gripper: &GripperProfile,
        t_cam_grasp: &Isometry3<f64>,
    ) -> Result<Scored, Reject> {
        // 1. The target between the fully open pads.
        let inv = t_cam_grasp.inverse();
        let mut xmin = f64::INFINITY;
        let mut xmax = f64::NEG_INFINITY;
        let mut n = 0usize;
        for p in target_pts {
            let q = inv * p;
            if in_closing_region(gripper, gripper.max_opening_m, &q) {
                xmin = xmin.min(q.x);
                xmax = xmax.max(q.x);
                n += 1;
            }
        }
        if n < self.min_contacts {
            return Err(Reject::FewContacts);
        }
        let extent = xmax - xmin;
        let width = extent + 2.0 * self.side_clearance_m;
        if width + gripper.preopen_margin_m > gripper.max_opening_m + 1e-9 {
            return Err(Reject::TooWide);
        }
        // 2. Re-centre between the extreme contacts along the closing axis.
        let x_axis = t_cam_grasp.rotation * Vector3::x();
        let shift = x_axis * ((xmin + xmax) / 2.0);
        let pose = Isometry3::from_parts(
            Translation3::from(t_cam_grasp.translation.vector + shift),
            t_cam_grasp.rotation,
        );
        let inv = pose.inverse();
        let half = extent / 2.0;

        // 3. Contacts and their normals in G.
        let cone_cos = (1.0 / (1.0 + self.friction * self.friction)).sqrt(); // cos(atan(mu))
        let (mut left_n, mut left_ok, mut right_n, mut right_ok) = (0usize, 0usize, 0usize, 0usize);
        let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut contacts = 0usize;
        for (k, p) in target_pts.iter().enumerate() {
            let q = inv * p;
            if !in_closing_region(gripper, width, &q) {
                continue;
            }
            contacts += 1;
            zmin = zmin.min(q.z);
            zmax = zmax.max(q.z);
            let ng = inv.rotation * target.normals[k].into_inner();
            if q.x < -half + self.contact_band_m {
                left_n += 1;
                left_ok += usize::from(-ng.x >= cone_cos);
            } else if q.x > half - self.contact_band_m {
                right_n += 1;
                right_ok += usize::from(ng.x >= cone_cos);
            }
        }
        // A side the camera did not see is neither evidence for nor against.
        let side = |n: usize, ok: usize| if n == 0 { 0.5 } else { ok as f64 / n as f64 };
        let antipodal = 0.5 * (side(left_n, left_ok) + side(right_n, right_ok));

        let up = cloud.up();
        let approach = pose.rotation * Vector3::z();
        let cos60 = 0.5;
        let verticality = ((-approach.dot(&up) - cos60) / (1.0 - cos60)).clamp(0.0, 1.0);
        let origin = Point3::from(pose.translation.vector);
        let d = origin - target.centroid_m;
        let d_h = (d - up * d.dot(&up)).norm();
        let centring = 1.0 - (d_h / self.centring_scale_m).clamp(0.0, 1.0);
        let coverage = if contacts > 0 {
            ((zmax - zmin) / (0.8 * gripper.pad_length_m)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let narrowness = 1.0 - (extent / gripper.max_opening_m).clamp(0.0, 1.0);
        let quality = Quality {
            antipodal,
            verticality,
            centring,
            coverage,
            narrowness,
        };
        let score = 0.30 * antipodal
            + 0.20 * verticality
            + 0.20 * centring
            + 0.15 * coverage
            + 0.15 * narrowness;
        Ok(Scored {
            t_cam_grasp: pose,
            width_m: width.min(gripper.max_opening_m),
            score,
            quality,
            contacts,
        })
    }

    /// Palm, fingers (opened as the executor will open them) and the straight approach
    /// path against the scene's solid points and the support plane.
    pub fn collides(
        &self,
        cloud: &SceneCloud,
        gripper: &GripperProfile,
        solid: &[Point3<f64>],
        t_cam_grasp: &Isometry3<f64>,
        width_m: f64,
    ) -> bool {
        gripper_collides(gripper, solid, &cloud.plane, t_cam_grasp, width_m)
    }

    fn duplicate(&self, kept: &Grasp, s: &Scored) -> bool {
        let dp = (kept.t_cam_grasp.translation.vector - s.t_cam_grasp.translation.vector).norm();
        if dp > self.nms_distance_m {
            return false;
        }
        let za = kept.t_cam_grasp.rotation * Vector3::z();
        let zb = s.t_cam_grasp.rotation * Vector3::z();
        let xa = kept.t_cam_grasp.rotation * Vector3::x();
        let xb = s.t_cam_grasp.rotation * Vector3::x();
        let c = self.nms_angle_rad.cos();
        za.dot(&zb) > c && xa.dot(&xb).abs() > c
    }
}

/// The collision test shared by the planner and the REGNet agreement check: any solid
/// point inside a finger or the palm (swept back along the approach by the profile's
/// clearance), or any gripper box below the support plane.
pub fn gripper_collides(
    gripper: &GripperProfile,
    solid: &[Point3<f64>],
    plane: &crate::cloud::Plane,
    t_frame_grasp: &Isometry3<f64>,
    width_m: f64,
) -> bool {
    let opening = (width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
    let boxes = gripper.collision_boxes(opening, gripper.approach_clearance_m);
    if boxes
        .iter()
        .any(|b| b.penetrates_plane(t_frame_grasp, plane, 0.0))
    {
        return true;
    }
    let inv = t_frame_grasp.inverse();
    solid.iter().any(|p| {
        let q = inv * p;
        boxes.iter().any(|b| {
            q.x >= b.min.x
                && q.x <= b.max.x
                && q.y >= b.min.y
                && q.y <= b.max.y
                && q.z >= b.min.z
                && q.z <= b.max.z
        })
    })
}
