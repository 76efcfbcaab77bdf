//! A proposal made into what the confirm card shows and the confirm key sends: the
//! frame (scene load) a turn, plan and card belong to, the loaded scene, the image
//! overlay, and the [`PlannedGrasp`] from [`plan_for_card`], whose `motion` the card
//! shows and the confirm key sends. The terminal draws it; nothing here draws.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Isometry3, Point3};
use serde::Serialize;
use serde_json::{Value, json};

use crate::arm::{FrameSource, MotionPlan};
use crate::grasp::gripper::GripperProfile;
use crate::objects::{FindSettings, FoundObjects, find_objects};
use crate::scene::{PixelBox, PixelMask, Scene};
use crate::session::{ArmContext, propose_masked};
use crate::viz::{ArmDrawing, PlanDrawing};

/// Which load of which scene something was computed on. Every scene change asks for a
/// new `generation`, so two loads of the same scene, or loads that finish out of order,
/// are told apart: a model turn, a plan, a card and a motion each carry the frame they
/// belong to, and the confirm key sends only a card of the frame on screen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub struct FrameId {
    /// Index in the scene list (0-based).
    pub scene_index: usize,
    /// The app's load counter when this load was asked for.
    pub generation: u64,
}

impl std::fmt::Display for FrameId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "scene {} (load {})",
            self.scene_index + 1,
            self.generation
        )
    }
}

/// A loaded scene with what the panel draws, and the frame it is.
#[derive(Debug, Clone)]
pub struct LoadedScene {
    pub frame: FrameId,
    pub scene: Arc<Scene>,
    pub color: Arc<image::RgbImage>,
    /// A frame without labels: the objects found in it, numbered. The panel draws
    /// these numbers and the grounder resolves "3" among these same marks.
    pub marks: Option<Arc<FoundObjects>>,
}

impl LoadedScene {
    /// The load of `scene` as the offline grounder wants it: its objects found when it
    /// has no labels (off the event loop: the loader runs this in a blocking task).
    pub fn new(frame: FrameId, scene: Arc<Scene>, color: Arc<image::RgbImage>) -> LoadedScene {
        let labelled = !scene.meta.objects.is_empty();
        Self::with_marks(frame, scene, color, !labelled)
    }

    /// Reads `scene`'s colour image and finds its objects when whoever grounds with
    /// `settings` wants marks ([`crate::vlm::VlmSettings::marks_wanted`]); blocking.
    pub fn read(
        frame: FrameId,
        scene: Scene,
        settings: &crate::vlm::VlmSettings,
    ) -> Result<LoadedScene, crate::scene::SceneError> {
        let color = scene.load_color()?;
        let wanted = settings.marks_wanted(!scene.meta.objects.is_empty());
        Ok(Self::with_marks(
            frame,
            Arc::new(scene),
            Arc::new(color),
            wanted,
        ))
    }

    /// The load of `scene`, its objects found when `wanted`.
    fn with_marks(
        frame: FrameId,
        scene: Arc<Scene>,
        color: Arc<image::RgbImage>,
        wanted: bool,
    ) -> LoadedScene {
        let marks = wanted
            .then(|| find_objects(&scene, &color, &FindSettings::default()).ok())
            .flatten()
            .map(Arc::new);
        LoadedScene {
            frame,
            scene,
            color,
            marks,
        }
    }
}

impl PartialEq for LoadedScene {
    /// The same load: the frame and the very same scene data.
    fn eq(&self, other: &LoadedScene) -> bool {
        self.frame == other.frame && Arc::ptr_eq(&self.scene, &other.scene)
    }
}

/// What the grasp looks like on the image: the target box and the gripper's outline
/// projected into original-image pixels.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Overlay {
    pub target_box: Option<PixelBox>,
    /// The objects a clarify verdict asks the operator to choose from.
    pub candidate_boxes: Vec<PixelBox>,
    pub gripper_segments_px: Vec<[(f64, f64); 2]>,
}

/// What a planning task returns for a grasp verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedGrasp {
    /// The frame (scene load) the plan was computed on.
    pub on: FrameId,
    pub t_base_grasp: Isometry3<f64>,
    pub width_m: f64,
    pub score: f64,
    /// Which planner made it (shown on the card).
    pub planner: crate::grasp::PlannerKind,
    /// Which rank chose it (shown on the card beside the score it gave).
    pub ranker: crate::grasp::rank::RankerKind,
    /// Where the base frame came from.
    pub frame: FrameSource,
    /// The base frame by name and how the camera was found in it
    /// ([`crate::session::frame_name`]).
    pub frame_name: String,
    /// The depth scale the plan was made with (the plan's own value, as in its JSON).
    pub depth_scale: crate::grasp::depth_scale::DepthScale,
    /// The arm's plan (a card without one is not reachable), or why there is none.
    pub motion: Result<MotionPlan, String>,
    pub notes: Vec<String>,
    pub overlay: Overlay,
    /// The `plan` contract JSON, for the transcript.
    pub plan_json: Value,
}

/// The motion a card sends, for the transcript: the poses in the backend's units, the
/// speed and the gripper commands.
pub fn motion_json(m: &MotionPlan) -> Value {
    let d = &m.delivery;
    json!({
        "waypoints": m.waypoints().iter().map(|(w, t, _)| {
            let p = t.translation.vector;
            json!({ "name": w.to_string(), "base_m": [p.x, p.y, p.z], "sent": d.show(t) })
        }).collect::<Vec<_>>(),
        "tool": d.tool.describe(),
        "pre_grasp_joints_deg": m.q_pre_grasp_rad.iter().map(|q| q.to_degrees()).collect::<Vec<_>>(),
        "speed": d.speed,
        "speed_text": d.speed.to_string(),
        "gripper": d.gripper.describe(m.open_width_m, m.width_m),
        "width_m": m.width_m,
        "flipped": m.flipped,
    })
}

/// Why there is no card for a box.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CardError {
    /// The planner is not set up.
    #[error(transparent)]
    Planner(#[from] crate::grasp::cgn::CgnError),
    /// The planner declined: no grasp, and why.
    #[error(transparent)]
    Declined(crate::grasp::Declined),
    /// A grasp, but no base frame to send it in (no support plane to assume one from).
    #[error("no support plane to assume a base frame from")]
    NoBaseFrame,
}

/// The card for a box on the scene of frame `on`, from the session's [`propose`] (the
/// same plan `plan` and `ask` make): the pose in the base frame, the arm's
/// [`MotionPlan`] (what the card shows and the confirm key sends), the overlay on the
/// image and the viewer's drawing (candidates, chosen grasp, the arm at its waypoints).
pub fn plan_for_card(
    scene: &Scene,
    on: FrameId,
    bbox: PixelBox,
    mask: Option<&PixelMask>,
    ctx: &ArmContext,
) -> Result<(PlannedGrasp, PlanDrawing), CardError> {
    let t0 = Instant::now();
    let proposal = propose_masked(scene, bbox, mask, ctx, 1)?;
    let gripper = &proposal.gripper;
    let mut drawing = PlanDrawing::of(scene, &proposal.outcome, gripper, proposal.base);
    let plan_json = proposal.json(1, t0.elapsed().as_secs_f64() * 1e3);
    let (Some(g), Some(base), Some(reach)) = (
        proposal.outcome.grasp(),
        proposal.base,
        proposal.reach.clone(),
    ) else {
        return Err(match proposal.outcome.declined() {
            Some(d) => CardError::Declined(d.clone()),
            None => CardError::NoBaseFrame,
        });
    };
    let (t_base_cam, frame) = (base.t_base_cam, base.source);
    let t_base_grasp = t_base_cam * g.t_cam_grasp;
    if let Ok(plan) = &reach.plan {
        let model = ctx.arm.model();
        drawing.arm = Some(ArmDrawing {
            t_cam_base: t_base_cam.inverse(),
            links_base_m: [
                ("pre-grasp", &plan.q_pre_grasp_rad),
                ("grasp", &plan.q_grasp_rad),
                ("lift", &plan.q_lift_rad),
            ]
            .iter()
            .map(|(n, q)| (n.to_string(), model.link_points_base_m(q)))
            .collect(),
            tcp_path_base_m: [plan.pre_grasp, plan.grasp, plan.lift]
                .iter()
                .map(|t| Point3::from(t.translation.vector))
                .collect(),
            assumed_frame: frame.is_assumed(),
        });
    }
    let overlay = Overlay {
        target_box: Some(bbox),
        candidate_boxes: Vec::new(),
        gripper_segments_px: gripper_outline_px(scene, gripper, &g.t_cam_grasp, g.width_m),
    };
    Ok((
        PlannedGrasp {
            on,
            t_base_grasp,
            width_m: g.width_m,
            score: g.score,
            planner: proposal.outcome.planner,
            ranker: proposal.outcome.ranker,
            frame,
            frame_name: crate::session::frame_name(scene, ctx.arm.model(), frame),
            depth_scale: proposal.outcome.depth_scale.clone(),
            motion: reach.plan.map_err(|e| e.to_string()),
            notes: reach.notes,
            overlay,
            plan_json,
        },
        drawing,
    ))
}

/// The gripper's boxes (palm and fingers, at the planned opening) as image segments.
fn gripper_outline_px(
    scene: &Scene,
    gripper: &GripperProfile,
    t_cam_grasp: &Isometry3<f64>,
    width_m: f64,
) -> Vec<[(f64, f64); 2]> {
    let cam = scene.camera();
    gripper
        .wireframe_g(gripper.drawn_opening_m(width_m))
        .iter()
        .filter_map(|[a, b]| {
            Some([
                cam.project(&(t_cam_grasp * a))?,
                cam.project(&(t_cam_grasp * b))?,
            ])
        })
        .collect()
}
