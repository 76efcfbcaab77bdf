//! The Grasp Region stage of `--planner both`: the geometric planner's proposals and
//! the network's on the same target, one list for the one Refine stage, which ranks
//! them together. The two planners fail on different objects, so a target one of them
//! cannot grasp may still get the other's grasp.

use super::cgn::NetworkRegion;
use super::gripper::GripperProfile;
use super::region::{GeometricRegion, RegionStage};
use super::{RegionProposal, SceneCloud, Target};

/// Both Grasp Region stages; the network's proposals carry its confidence, the
/// geometric ones none (see [`RegionProposal::confidence`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct CombinedRegion {
    pub geometric: GeometricRegion,
    pub network: NetworkRegion,
}

impl RegionStage for CombinedRegion {
    fn name(&self) -> &str {
        "geometric+cgn"
    }

    fn propose(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        gripper: &GripperProfile,
    ) -> Vec<RegionProposal> {
        let mut out = self.geometric.propose(cloud, target, gripper);
        out.extend(self.network.propose(cloud, target, gripper));
        out
    }
}
