//! Why a plan has no grasp, as a type: a consumer matches the cause (`kind`), the
//! operator reads the sentence (`Display`), and the counts behind it travel with it.

use crate::scene::BoxError;

use super::cgn::CgnError;
use super::depth_scale::DepthScaleError;
use super::refine::RefineCounts;

/// Why the pipeline declined to grasp. `Display` is the sentence for the operator;
/// [`Declined::kind`] the stable word the plan JSON carries as `"kind"`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Declined {
    /// The box handed to the planner is not a box on this image.
    #[error("bad box: {0}")]
    BadBox(#[from] BoxError),
    /// The sensor has no depth inside the box.
    #[error("no depth readings inside the box (the sensor saw nothing there)")]
    NoDepthInBox,
    /// The planning cloud could not be put into a spatial index.
    #[error("the planning cloud could not be indexed")]
    CloudNotIndexed,
    /// The learned planner's network failed (loading or running it).
    #[error("learned planner: {0}")]
    LearnedPlanner(#[from] CgnError),
    /// Too few points stand above the support plane inside the box.
    #[error(
        "only {points} points above the support plane inside the box: nothing graspable there (is the box on an object, and is there depth for it?)"
    )]
    NoTargetPoints {
        /// Points above the plane inside the box (and the mask, when there is one).
        points: usize,
        /// The box filter's minimum.
        needed: usize,
    },
    /// Points above the plane, but no object surface among them.
    #[error("no object surface found inside the box (only scattered points above the table)")]
    NoTargetSurface,
    /// Every proposal failed the Refine stage; the counts say which check took each.
    #[error("{0}")]
    NoCollisionFree(Rejections),
    /// The depth scale could not be checked against the support plane.
    #[error("depth scale: {0}")]
    DepthScale(#[from] DepthScaleError),
}

impl Declined {
    /// The cause as one stable word (`snake_case`), the plan JSON's `"kind"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Declined::BadBox(_) => "bad_box",
            Declined::NoDepthInBox => "no_depth_in_box",
            Declined::CloudNotIndexed => "cloud_not_indexed",
            Declined::LearnedPlanner(_) => "learned_planner",
            Declined::NoTargetPoints { .. } => "no_target_points",
            Declined::NoTargetSurface => "no_target_surface",
            Declined::NoCollisionFree(_) => "no_collision_free",
            Declined::DepthScale(_) => "depth_scale",
        }
    }
}

/// How the Refine stage disposed of each proposal when none survived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejections {
    pub proposals: usize,
    /// The gripper's opening the too-wide ones exceeded, metres.
    pub max_opening_m: f64,
    pub counts: RefineCounts,
}

impl std::fmt::Display for Rejections {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counts;
        write!(
            f,
            "no collision-free grasp: of {} proposals, {} had too few target points between the pads, {} were wider than the {:.3} m opening, {} collided ({} with the support plane, {} finger and {} palm/approach contacts with the scene, {} fingers under an observed surface, {} fingers in a hole of the depth image, {} closing more on a neighbour than on the target)",
            self.proposals,
            c.too_few_contacts,
            c.too_wide,
            self.max_opening_m,
            c.collisions,
            c.plane_hits,
            c.finger_hits,
            c.palm_hits,
            c.occluded_hits,
            c.unseen_hits,
            c.neighbour_hits
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_cause_has_its_own_kind_and_keeps_its_sentence() {
        let all = [
            Declined::BadBox(BoxError::Empty { bbox: [5, 5, 5, 9] }),
            Declined::NoDepthInBox,
            Declined::CloudNotIndexed,
            Declined::LearnedPlanner(CgnError::Run("session failed".into())),
            Declined::NoTargetPoints {
                points: 3,
                needed: 30,
            },
            Declined::NoTargetSurface,
            Declined::NoCollisionFree(Rejections {
                proposals: 7,
                max_opening_m: 0.085,
                counts: RefineCounts {
                    too_few_contacts: 1,
                    too_wide: 2,
                    collisions: 4,
                    plane_hits: 1,
                    finger_hits: 1,
                    palm_hits: 1,
                    occluded_hits: 1,
                    unseen_hits: 0,
                    neighbour_hits: 0,
                    collision_free: 0,
                },
            }),
            Declined::DepthScale(DepthScaleError::NoDepthAround),
        ];
        let kinds: std::collections::BTreeSet<_> = all.iter().map(Declined::kind).collect();
        assert_eq!(kinds.len(), all.len(), "{kinds:?}");
        assert_eq!(
            all[4].to_string(),
            "only 3 points above the support plane inside the box: nothing graspable there (is the box on an object, and is there depth for it?)"
        );
        assert!(
            all[6]
                .to_string()
                .starts_with("no collision-free grasp: of 7 proposals")
        );
        assert!(
            all[0]
                .to_string()
                .starts_with("bad box: box [5, 5, 5, 9] is empty")
        );
        assert!(all[7].to_string().starts_with("depth scale: "));
    }
}
