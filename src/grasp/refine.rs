//! Refine stage (REGNet's RN): re-centre each proposal between its contacts, set the
//! opening, score antipodal quality with a friction cone, reject collisions of the
//! gripper (palm, both fingers, approach path) with the scene and the support plane,
//! then non-maximum suppression.

use nalgebra::{Isometry3, Point3, Translation3, Vector3};

mod clearance;
mod contact;
mod cut_off;
mod outline;

#[cfg(test)]
use super::columns::column_in_closing_region;
use super::columns::{ColumnClip, TargetColumns, closing_region, max_f, min_f};
use super::gripper::{GripperProfile, in_closing_region};
use super::occlusion::UnseenHoles;
use super::rank::Ranker;
use super::{Grasp, Quality, RegionProposal, SceneCloud, Target};
use crate::cloud::par;
use clearance::Clearance;
pub use contact::{Hit, gripper_collides, points_between_pads};
use cut_off::CutOff;
use outline::{PadOutline, Side};

pub trait RefineStage: Send + Sync {
    fn name(&self) -> &str;
    /// Collision-free grasps, best first by `ranker`, after NMS; as many as `keep` says.
    /// The ranker is the caller's (the planner's config), so what the plan reports as
    /// its rank is the value that ranked.
    fn refine(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        gripper: &GripperProfile,
        proposals: &[RegionProposal],
        keep: Keep,
        ranker: Ranker,
    ) -> RefineReport;
}

/// How many grasps the Refine stage keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Keep {
    /// At most this many, best first (the viewer draws them as the candidates).
    pub most: usize,
    /// The tilted approaches are scored only when the tiers before them (straight down,
    /// then moderately tilted) kept fewer than this (the grasps the caller shows or acts
    /// on). Under the hand rank every grasp of a tier ranks above every grasp of the
    /// next, so a later tier cannot change those first grasps, only fill the list after
    /// them; scoring the tilted tiers is most of the stage's work in clutter. (The
    /// fitted ranker re-orders a pool of at least [`RERANK_POOL`] for both counts.)
    pub tilted_below: usize,
}

impl Keep {
    /// Up to `most` grasps, each tilted tier only when the tiers before it gave fewer
    /// than `wanted` (both at least 1, `wanted` at most `most`).
    pub fn new(most: usize, wanted: usize) -> Keep {
        let most = most.max(1);
        Keep {
            most,
            tilted_below: wanted.clamp(1, most),
        }
    }
}

/// What the refine stage did, so a "no grasp" can say why.
#[derive(Debug, Clone, Default)]
pub struct RefineReport {
    pub grasps: Vec<Grasp>,
    pub counts: RefineCounts,
}

/// How the refine stage disposed of the proposals it looked at.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefineCounts {
    /// Too few target points between the pads.
    pub too_few_contacts: usize,
    /// Wider than the gripper opens.
    pub too_wide: usize,
    pub collisions: usize,
    /// Of the collisions: gripper below the support plane, a finger in a solid point,
    /// the palm (or its approach path) in a solid point.
    pub plane_hits: usize,
    pub finger_hits: usize,
    pub palm_hits: usize,
    /// ... or a finger in the unseen volume under an observed surface.
    pub occluded_hits: usize,
    /// ... or a finger coming down inside a hole of the depth image (no reading at
    /// all), lower than the target's top.
    pub unseen_hits: usize,
    /// Collision-free, but with more of a neighbour than of the target between the pads.
    pub neighbour_hits: usize,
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
    /// Approaches within this angle of straight down are preferred, radians.
    pub max_down_tilt_rad: f64,
    /// Tilted approaches up to this tilt from straight down are tried before steeper
    /// ones (the Region stage's 20 degree ring before its 40 degree one), radians.
    pub max_moderate_tilt_rad: f64,
    /// Cell of the height map that models the unseen volume under observed surfaces, metres.
    pub heightmap_cell_m: f64,
    /// Lowest gripper corner above the support plane, metres.
    pub table_clearance_m: f64,
    /// Smallest clearance a side at full opening, metres.
    pub min_clearance_m: f64,
    /// Band at each side of the extent whose points are the contacts, metres.
    pub contact_band_m: f64,
    /// A grasp centre farther than this from the target's centroid (across the up
    /// axis) gets no centring credit, metres.
    pub centring_scale_m: f64,
    /// NMS: grasps closer than this and within `nms_angle_rad` are duplicates.
    pub nms_distance_m: f64,
    pub nms_angle_rad: f64,
    /// The gripper's boxes grow by this across the approach for the collision check
    /// against the observed points (not against the support plane), metres: a finger or
    /// palm passing a neighbour's sampled surface by a fraction of a millimetre touches
    /// it (in the harness such grazes stopped the approach at 20-30 N). More than about
    /// a millimetre rejects grasps that fit between close neighbours under sensor noise.
    pub collision_margin_m: f64,
    /// A grasp with this many points of neighbours between the pads, and at least as
    /// many as it holds target columns there, closes on them more than on its target:
    /// declined. (Declining any 10 points of a neighbour cost the harness grasps: an
    /// object's own parts across a depth jump can be clusters of their own.)
    pub neighbour_points: usize,
    /// How many of the best-scored proposals get the (expensive) collision check.
    pub max_collision_checks: usize,
    /// Holes in the depth image a finger must not come down in.
    pub unseen: UnseenHoles,
    /// A pad facing no observed point scores nothing when the outline it meets runs
    /// more than this off square to the closing axis (dx/dy: 1 is 45 degrees). The
    /// outline is traced on the cloud's 3 mm voxels across a 20 mm pad, so a slope
    /// reads to about 0.3; 1 is well outside the friction cone (0.5, 27 degrees) and
    /// clear of that error.
    pub outline_slip_slope: f64,
}

impl Default for GeometricRefine {
    fn default() -> Self {
        GeometricRefine {
            friction: 0.5,
            min_contacts: 10,
            side_clearance_m: 0.005,
            min_clearance_m: 0.003,
            table_clearance_m: 0.002,
            heightmap_cell_m: 0.004,
            max_down_tilt_rad: 12f64.to_radians(),
            max_moderate_tilt_rad: 30f64.to_radians(),
            contact_band_m: 0.004,
            centring_scale_m: 0.03,
            nms_distance_m: 0.01,
            nms_angle_rad: 20f64.to_radians(),
            collision_margin_m: 0.001,
            neighbour_points: 10,
            max_collision_checks: 2000,
            unseen: UnseenHoles::default(),
            outline_slip_slope: 1.0,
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

/// The order within a tier: a grasp that keeps `side_clearance_m` a side before one
/// whose opening the stroke cuts short (full open, less clearance left for the depth's
/// error: of the first grasps of 525 graspsim targets, seeds 101 and 102, 5 of 7 at
/// full stroke lifted the target, the others 508 of 518), then the best score first.
fn tier_order(a: &Scored, b: &Scored) -> std::cmp::Ordering {
    let full_stroke = |s: &Scored| s.quality.width_margin_m < 1e-9;
    full_stroke(a)
        .cmp(&full_stroke(b))
        .then(b.score.total_cmp(&a.score))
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
        proposals: &[RegionProposal],
        keep: Keep,
        ranker: Ranker,
    ) -> RefineReport {
        let mut report = RefineReport::default();
        // The fitted ranker re-orders the hand rank's first grasps, the pool it was
        // fitted on (`tools/fit_ranker.py` executes them): look for as many.
        let wanted = keep.most;
        let keep = match ranker {
            Ranker::Hand => keep,
            Ranker::Fitted(_) => Keep {
                most: keep.most.max(RERANK_POOL),
                tilted_below: keep.tilted_below.max(RERANK_POOL),
            },
        };
        let target_pts: Vec<Point3<f64>> =
            target.indices.iter().map(|&i| cloud.p_cam_m[i]).collect();
        let cut = CutOff::of(cloud, target);
        // Each point stands for its column down to the table; bucketed by where it
        // stands, so a proposal looks only at the columns under it.
        let target_signed_h: Vec<f64> = target.indices.iter().map(|&i| cloud.height_m[i]).collect();
        let columns =
            TargetColumns::new(&target_pts, &target_signed_h, &cloud.up(), cloud.plane.d_m);
        // Straight-down grasps first, best score first; tilted ones only when down gives
        // too few, and the steep ones only when the moderately tilted give too few. From
        // one view a tilted grasp holds less of the object between the pads and has to
        // stop higher above the table, so it is the fallback when down is blocked (and
        // scoring the tiers in turn skips most of the work).
        let up = cloud.up();
        let descent = |p: &&RegionProposal| -(p.t_cam_grasp.rotation * Vector3::z()).dot(&up);
        let cos_down = self.max_down_tilt_rad.cos();
        let (down, tilted): (Vec<&RegionProposal>, Vec<&RegionProposal>) =
            proposals.iter().partition(|p| descent(p) >= cos_down);
        let cos_moderate = self.max_moderate_tilt_rad.cos();
        let (moderate, steep): (Vec<&RegionProposal>, Vec<&RegionProposal>) =
            tilted.into_iter().partition(|p| descent(p) >= cos_moderate);

        let clearance = Clearance::new(self, cloud, target, gripper);
        let mut kept: Vec<Grasp> = Vec::new();
        let mut checks = 0usize;
        for (tier, enough) in [
            (down, keep.most),
            (moderate, keep.tilted_below),
            (steep, keep.tilted_below),
        ] {
            if kept.len() >= enough {
                break;
            }
            let mut scored: Vec<Scored> = Vec::new();
            let results = par::map_indexed(tier.len(), 8, |i| {
                self.score_one(cloud, target, &columns, gripper, tier[i], &cut)
            });
            for result in results {
                match result {
                    Ok(s) => scored.push(s),
                    Err(Reject::FewContacts) => report.counts.too_few_contacts += 1,
                    Err(Reject::TooWide) => report.counts.too_wide += 1,
                }
            }
            scored.sort_by(tier_order);
            for s in &scored {
                if kept.len() >= keep.most || checks >= self.max_collision_checks {
                    break;
                }
                checks += 1;
                let neighbour_points = match clearance.check(&s.t_cam_grasp, s.width_m, s.contacts)
                {
                    Ok(n) => n,
                    Err(blocked) => {
                        blocked.count(&mut report.counts);
                        continue;
                    }
                };
                report.counts.collision_free += 1;
                if kept.iter().any(|k| self.duplicate(k, s)) {
                    continue;
                }
                kept.push(Grasp {
                    t_cam_grasp: s.t_cam_grasp,
                    width_m: s.width_m,
                    score: s.score,
                    // Under `most`, so exact (the fitted ranker caps it).
                    quality: Quality {
                        neighbour_points,
                        ..s.quality
                    },
                    contacts: s.contacts,
                });
            }
        }
        report.grasps = ranker.rerank(kept);
        report.grasps.truncate(wanted);
        report
    }
}

/// How many of the hand rank's grasps the fitted ranker re-orders: the `--top 8` that
/// `tools/fit_ranker.py collect` lists and executes, so that it ranks the candidates it
/// was fitted on and no others.
pub const RERANK_POOL: usize = 8;

enum Reject {
    FewContacts,
    TooWide,
}

/// Cell of the grid over the solid points for the collision check, metres.
pub const SOLID_CELL_M: f64 = 0.01;

impl GeometricRefine {
    fn score_one(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        columns: &TargetColumns,
        gripper: &GripperProfile,
        proposal: &RegionProposal,
        cut: &CutOff,
    ) -> Result<Scored, Reject> {
        let t_cam_grasp = &proposal.t_cam_grasp;
        // 1. The target between the fully open pads. One view sees only tops and near
        //    faces; the volume under an observed surface is taken as solid (as the
        //    height map does), so each point stands for its column down to the table.
        //    The extent is measured over the full opening; if the target reaches past
        //    it, re-centre on what was found and measure again.
        let half_open = gripper.max_opening_m / 2.0;
        let mut pose = *t_cam_grasp;
        let mut found = None;
        for _ in 0..3 {
            let inv = pose.inverse();
            let up_g = inv.rotation * cloud.up();
            // As a matrix: a quaternion rotation costs about twice as much per point.
            let (r_g, t_g) = (inv.rotation.to_rotation_matrix(), inv.translation.vector);
            let (mut xmin, mut xmax, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0usize);
            let (lo, hi) = closing_region(gripper, gripper.max_opening_m);
            let clip = ColumnClip::new(gripper, gripper.max_opening_m, &up_g);
            columns.for_each_near(&pose, &lo, &hi, |c| {
                let q = r_g * c.p_cam_m + t_g;
                if let Some((a, b)) = clip.clip(&q, c.length_m) {
                    xmin = min_f(xmin, min_f(a.x, b.x));
                    xmax = max_f(xmax, max_f(a.x, b.x));
                    n += 1;
                }
            });
            if n < self.min_contacts {
                return Err(Reject::FewContacts);
            }
            // 2. Re-centre between the extreme contacts along the closing axis.
            let shift = pose.rotation * Vector3::x() * ((xmin + xmax) / 2.0);
            pose = Isometry3::from_parts(
                Translation3::from(pose.translation.vector + shift),
                pose.rotation,
            );
            // Already too wide for the jaw to clear (the test below): the re-centred
            // window keeps both extreme contacts (each lies within an opening of the
            // centre between them), so the extent only grows from pass to pass.
            if xmax - xmin + 2.0 * self.min_clearance_m > gripper.max_opening_m {
                return Err(Reject::TooWide);
            }
            let clipped = xmin < -half_open + 1e-3 || xmax > half_open - 1e-3;
            if !clipped {
                found = Some(xmax - xmin);
                break;
            }
        }
        // Still reaching past the open jaw: wider than the gripper here.
        let Some(extent) = found else {
            return Err(Reject::TooWide);
        };
        // The executor pre-opens a little wider when it can; the jaw must at least
        // clear the object by `min_clearance_m` a side at full opening.
        if extent + 2.0 * self.min_clearance_m > gripper.max_opening_m {
            return Err(Reject::TooWide);
        }
        let width = (extent + 2.0 * self.side_clearance_m).min(gripper.max_opening_m);
        // 3. Lift off the support plane: a tilted finger's corners reach lower than its
        //    tip centre.
        let pose = self.lift_above_plane(cloud, gripper, pose, width);
        let inv = pose.inverse();
        let up_g = inv.rotation * cloud.up();
        let (r_g, t_g) = (inv.rotation.to_rotation_matrix(), inv.translation.vector);
        let half = extent / 2.0;

        // 4. Contacts and their normals in G: the observed points in the bands at both
        //    pads give the friction-cone test; the columns give the pad coverage.
        let cone_cos = (1.0 / (1.0 + self.friction * self.friction)).sqrt(); // cos(atan(mu))
        let (mut left_n, mut left_ok, mut right_n, mut right_ok) = (0usize, 0usize, 0usize, 0usize);
        let (mut zmin, mut zmax) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut contacts = 0usize;
        let (lo, hi) = closing_region(gripper, width);
        let clip = ColumnClip::new(gripper, width, &up_g);
        let mut outline = PadOutline::new(gripper.finger_width_m);
        columns.for_each_near(&pose, &lo, &hi, |c| {
            let q = r_g * c.p_cam_m + t_g;
            let Some((a, b)) = clip.clip(&q, c.length_m) else {
                return;
            };
            contacts += 1;
            outline.add(&a, &b);
            zmin = min_f(zmin, min_f(a.z, b.z));
            zmax = max_f(zmax, max_f(a.z, b.z));
            if !in_closing_region(gripper, width, &q) {
                return;
            }
            let ng = r_g * target.normals.get(c.k as usize).into_inner();
            if q.x < -half + self.contact_band_m {
                left_n += 1;
                left_ok += usize::from(-ng.x >= cone_cos);
            } else if q.x > half - self.contact_band_m {
                right_n += 1;
                right_ok += usize::from(ng.x >= cone_cos);
            }
        });
        // The lift off the plane moves a tilted grasp back along its approach, and can
        // move the pads off what they were measured on: a grasp that then closes on
        // (almost) nothing of the target is no grasp of it.
        if contacts < self.min_contacts {
            return Err(Reject::FewContacts);
        }
        // A side the camera did not see is neither evidence for nor against.
        // Unless the outline of the columns there (the top surface's edge, over the
        // pad's width) runs far off square to the closing axis: a box's corner, whose
        // unseen face slips out of the jaw.
        let side = |n: usize, ok: usize, pad: Side| {
            if n > 0 {
                ok as f64 / n as f64
            } else if outline
                .slope(pad)
                .is_some_and(|k| k.abs() > self.outline_slip_slope)
            {
                0.0
            } else {
                0.5
            }
        };
        let antipodal =
            0.5 * (side(left_n, left_ok, Side::Left) + side(right_n, right_ok, Side::Right));

        let up = cloud.up();
        let approach = pose.rotation * Vector3::z();
        // Full credit straight down, none beyond 35 degrees: a tilted grasp from a single
        // view holds less of the object between the pads.
        let cos_max = 35f64.to_radians().cos();
        let verticality = ((-approach.dot(&up) - cos_max) / (1.0 - cos_max)).clamp(0.0, 1.0);
        let origin = Point3::from(pose.translation.vector);
        let d = origin - target.centroid_m;
        // A target the image border cuts off is centred beyond what was seen of it.
        let d_h = cut.forgive(d - up * d.dot(&up)).norm();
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
            // A learned proposal keeps the network's judgement as a part of its rank.
            network: proposal.confidence,
            descent: -approach.dot(&up),
            width_margin_m: gripper.max_opening_m - width,
            // Counted for the grasps that pass the collision checks (below).
            neighbour_points: 0,
        };
        let score = Ranker::hand_score(&quality);
        Ok(Scored {
            t_cam_grasp: pose,
            width_m: width,
            score,
            quality,
            contacts,
        })
    }

    /// Moves the grasp back along its approach until every finger and palm corner is
    /// `table_clearance_m` above the support plane (no change if it already is, or if
    /// the approach runs along the plane).
    fn lift_above_plane(
        &self,
        cloud: &SceneCloud,
        gripper: &GripperProfile,
        pose: Isometry3<f64>,
        width_m: f64,
    ) -> Isometry3<f64> {
        let opening = (width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
        let mut lowest = f64::INFINITY;
        for b in gripper.collision_boxes(opening, 0.0) {
            for corner in b.corners() {
                lowest = lowest.min(cloud.plane.signed_distance_m(&(pose * corner)));
            }
        }
        let approach = pose.rotation * Vector3::z();
        let descent = -approach.dot(&cloud.up());
        if lowest >= self.table_clearance_m || descent < 0.1 {
            return pose;
        }
        let back = (self.table_clearance_m - lowest) / descent;
        Isometry3::from_parts(
            Translation3::from(pose.translation.vector - approach * back),
            pose.rotation,
        )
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

#[cfg(test)]
mod tests;
