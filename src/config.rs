//! Settings shared by the pipeline stages. Defaults suit a tabletop cell seen from
//! 0.3-1.5 m; every value names its unit.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// The region the planner may look at and grasp in. Points outside are dropped
/// before planning, so a far background or sensor artefacts cannot attract a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    /// Nearest optical-axis depth kept, metres.
    pub min_depth_m: f64,
    /// Farthest optical-axis depth kept, metres.
    pub max_depth_m: f64,
}

impl Default for Workspace {
    fn default() -> Self {
        Workspace {
            min_depth_m: 0.1,
            max_depth_m: 3.0,
        }
    }
}

impl Workspace {
    #[inline]
    pub fn contains_cam(&self, p_cam_m: &Point3<f64>) -> bool {
        p_cam_m.z >= self.min_depth_m && p_cam_m.z <= self.max_depth_m
    }
}
