//! The REGNet-style grasp pipeline: Score stage (SN) -> box filter (QwenGrasp's
//! modification) -> Grasp Region stage (GRN) -> Refine stage (RN) -> best grasp.
//!
//! Every stage is a trait, so a learned backend (an ONNX model, say) can replace the
//! geometric default without touching the others. All geometry is in the camera frame
//! (OpenCV), metres; a grasp is `T_cam_grasp`, the pose of the grasp frame G (see
//! [`gripper`]).

pub mod box_filter;
pub mod cgn;
pub mod columns;
pub mod combined;
pub mod declined;
pub mod depth_scale;
pub mod gripper;
pub mod occlusion;
pub mod output;
pub mod pipeline;
pub mod rank;
pub mod refine;
pub mod region;
pub mod regnet;
pub mod score;
pub mod settings;
pub mod table_noise;

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::cloud::{ImageBorder, LazyNormals, Plane};
use crate::scene::{CameraIntrinsics, DepthImage};

pub use declined::{Declined, Rejections};
pub use gripper::GripperProfile;
pub use pipeline::{Pipeline, PlanOutcome, PlannerConfig, PlannerKind};
pub use settings::GraspSettings;

/// Points lower than this above the support plane are table, metres (the Score stage's
/// ramp, the box filter's segmentation and the learned region's centre all use it).
pub const TABLE_MARGIN_M: f64 = 0.006;

/// The cloud around the target that every stage reads, camera frame.
#[derive(Debug, Clone)]
pub struct SceneCloud {
    pub camera: CameraIntrinsics,
    /// Voxel-downsampled points of the planning region, metres.
    pub p_cam_m: Vec<Point3<f64>>,
    /// Source pixel of each point.
    pub pixel: Vec<(u32, u32)>,
    /// Signed height of each point above the support plane, metres.
    pub height_m: Vec<f64>,
    /// The depth image the cloud came from, for what is read at a point's pixel only
    /// when needed ([`SceneCloud::valley_m`]).
    pub depth: Arc<DepthImage>,
    /// [`SceneCloud::VALLEY_BASELINE_M`] in pixels at the target's depth.
    pub valley_step_px: u32,
    /// The support plane (table), its normal pointing up (toward the camera side).
    pub plane: Plane,
    pub t_base_cam: Option<Isometry3<f64>>,
    /// What was seen along the image border (for gripper parts outside the view).
    pub border: ImageBorder,
    /// The learned network's grasps on its own (1 m) cloud, when the planner is `cgn`:
    /// what its Score and Grasp Region stages read.
    pub learned: Option<cgn::LearnedGrasps>,
}

impl SceneCloud {
    /// The valley measure's baseline: neighbours this far apart on the surface, metres
    /// (a few voxels: finer reads the sensor's noise, coarser blurs small objects).
    pub const VALLEY_BASELINE_M: f64 = 0.005;
    /// A neighbour farther than this in depth is across an occlusion, not a fold, metres.
    pub const VALLEY_JUMP_M: f64 = 0.03;

    /// Unit "up": the support plane's normal, camera frame.
    pub fn up(&self) -> Vector3<f64> {
        self.plane.normal.into_inner()
    }

    /// How deep a valley the surface folds into at point `i`'s pixel, metres
    /// ([`crate::cloud::crease::valley_depth_m`] over [`Self::valley_step_px`]:
    /// negative in a valley; `None` where unknown): where touching objects meet.
    pub fn valley_m(&self, i: usize) -> Option<f64> {
        let (u, v) = self.pixel[i];
        crate::cloud::crease::valley_depth_m(
            &self.depth,
            u,
            v,
            self.valley_step_px,
            Self::VALLEY_JUMP_M,
        )
    }
}

/// The target's points chosen by the box filter, and what the later stages need.
#[derive(Debug, Clone)]
pub struct Target {
    /// Indices into [`SceneCloud::p_cam_m`].
    pub indices: Vec<usize>,
    /// Outward surface normal of each target point (same order as `indices`),
    /// estimated when first read.
    pub normals: LazyNormals,
    /// Graspability of each target point from the Score stage.
    pub scores: Vec<f64>,
    pub centroid_m: Point3<f64>,
    /// Height of the target's top above the support plane, metres.
    pub top_height_m: f64,
    /// Indices of the other points above the table near the target (neighbours),
    /// kept for the collision check.
    pub obstacles: Vec<usize>,
    /// Of the obstacles, the points of other objects: above the table and in none of
    /// the target's clusters (the target's own points outside the box are not among
    /// them). A grasp must not close on them as well.
    pub neighbours: Vec<usize>,
}

/// A gripper pose proposed by the Grasp Region stage (or the learned network), before
/// the Refine stage; not the session's `Proposal`, a planned grasp with
/// its base frame and reach.
#[derive(Debug, Clone, Copy)]
pub struct RegionProposal {
    pub t_cam_grasp: Isometry3<f64>,
    /// The learned network's confidence in this grasp, when a network proposed it.
    pub confidence: Option<f64>,
    /// Which of the network's contacts ([`cgn::LearnedGrasps::contacts`]) it came from.
    pub contact: Option<usize>,
}

/// The parts of a grasp's score, so an operator can see why: the five geometric parts
/// and the network's confidence are each in [0, 1]; the last three are measurements the
/// fitted ranker also reads ([`rank`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Quality {
    /// Contact normals inside the friction cones of the closing line.
    pub antipodal: f64,
    /// Approach close to straight down onto the support plane.
    pub verticality: f64,
    /// Grasp axis passing near the target's centroid (less torque when lifting).
    pub centring: f64,
    /// Fraction of the pad area in contact with the target.
    pub coverage: f64,
    /// Narrow grasps (across the object's thin side) are more stable.
    pub narrowness: f64,
    /// The learned network's confidence in the proposal (its proposals only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub network: Option<f64>,
    /// Cosine of the approach's angle to straight down onto the support plane (1 is
    /// straight down, 0 along the table).
    pub descent: f64,
    /// How much further the jaw could open than this grasp's opening, metres.
    pub width_margin_m: f64,
    /// Points of other objects between the pads (the fitted ranker reads at most
    /// [`rank::NEIGHBOUR_POINTS_CAP`]); counted for the grasps Refine keeps.
    pub neighbour_points: usize,
}

/// A refined, collision-free, scored grasp.
#[derive(Debug, Clone, Copy)]
pub struct Grasp {
    pub t_cam_grasp: Isometry3<f64>,
    /// Finger opening to use before closing, metres.
    pub width_m: f64,
    /// In [0, 1], higher is better.
    pub score: f64,
    pub quality: Quality,
    /// Number of target points between the pads.
    pub contacts: usize,
}
