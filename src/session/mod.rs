//! One way from a target box to a motion, shared by `plan`, `ask` and the terminal:
//! scene -> (verdict's box) -> [`propose`] (gripper, base frame, planner, reach,
//! waypoints) -> a [`Proposal`] -> (the operator's confirmation) -> arm.
//!
//! Every entry point builds one [`ArmContext`] from the config (and the terminal's
//! open arm), so the same scene, box and config give the same plan whichever command
//! asked: the gripper is the arm's unless one is named, and the base frame is the
//! scene's calibration, else `[arm.calibration]`, else one assumed from the table.

pub mod ask;
pub mod card;
pub mod grounder;
pub mod lift_check;

use std::sync::Arc;

use nalgebra::{Isometry3, Point3};
use serde_json::{Value, json};

use crate::arm::{
    ArmBackend, ArmSettings, AssumedBaseOffset, FrameSource, Reach, assumed_t_base_cam,
};
use crate::config::AppConfig;
use crate::grasp::cgn::CgnError;
use crate::grasp::depth_scale::plan_with_depth_scale;
use crate::grasp::output::plan_json;
use crate::grasp::{GraspSettings, GripperProfile, Pipeline, PlanOutcome, PlannerConfig};
use crate::scene::{PixelBox, PixelMask, Scene};

/// What planning needs to know about the arm and the cell, decided once per session.
#[derive(Clone)]
pub struct ArmContext {
    /// The backend whose model, workspace and waypoints the reach check uses (built,
    /// not necessarily connected: checking sends nothing).
    pub arm: Arc<dyn ArmBackend>,
    /// The gripper the planner plans for: the arm's, unless one was named.
    pub gripper: GripperProfile,
    /// `[arm.calibration]` as `T_base_cam`, for scenes without `camera_to_base`.
    pub t_base_cam_calibrated: Option<Isometry3<f64>>,
    /// How the base frame is assumed without any calibration.
    pub assumed_base: AssumedBaseOffset,
    pub grasp: GraspSettings,
}

impl ArmContext {
    /// The context of an arm already built (the terminal's). `gripper` overrides the
    /// arm's gripper (`plan --gripper`).
    pub fn new(
        arm: Arc<dyn ArmBackend>,
        settings: &ArmSettings,
        grasp: GraspSettings,
        gripper: Option<GripperProfile>,
    ) -> Result<ArmContext, ContextError> {
        let t_base_cam_calibrated = settings
            .calibration
            .as_ref()
            .map(|c| c.t_base_cam(&arm.model().base_frame))
            .transpose()
            .map_err(ContextError::Calibration)?;
        let grasp = grasp.with_planner_decided();
        grasp.check()?;
        let assumed_base = settings
            .assumed_base
            .unwrap_or_else(|| AssumedBaseOffset::at_distance(arm.model().assumed_base_distance_m));
        Ok(ArmContext {
            gripper: gripper.unwrap_or_else(|| arm.model().gripper.body.clone()),
            arm,
            t_base_cam_calibrated,
            assumed_base,
            grasp,
        })
    }

    /// The context the config describes: the backend `[arm] url` names, built but not
    /// connected (the headless commands never move an arm).
    pub fn from_config(
        config: &AppConfig,
        gripper: Option<GripperProfile>,
    ) -> anyhow::Result<ArmContext> {
        let arm = crate::arm::connect::open(&config.arm)?;
        Ok(ArmContext::new(
            arm,
            &config.arm,
            config.grasp.clone(),
            gripper,
        )?)
    }

    /// The planner this context plans with.
    pub fn pipeline(&self, top_k: usize) -> Result<Pipeline, CgnError> {
        Pipeline::of_kind(
            self.grasp.planner(),
            PlannerConfig {
                gripper: self.gripper.clone(),
                top_k: top_k.max(PlannerConfig::default().top_k),
                wanted_k: top_k,
                ranker: self.grasp.ranker.ranker(),
                ..PlannerConfig::default()
            },
            Some(self.grasp.cgn_dir()),
        )
    }
}

pub use crate::arm::BaseFrame;

/// Why an [`ArmContext`] could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContextError {
    /// `[arm.calibration]` gives no camera pose in the arm's base frame.
    #[error(transparent)]
    Calibration(#[from] crate::arm::frames::CalibrationError),
    /// The planner the settings name is not set up.
    #[error(transparent)]
    Planner(#[from] CgnError),
}

/// What [`propose`] found for one box.
#[derive(Debug, Clone)]
pub struct Proposal {
    /// Everything the planner saw and chose (the viewer draws it, `plan` prints it).
    pub outcome: PlanOutcome,
    /// The gripper planned for.
    pub gripper: GripperProfile,
    /// The base frame: the scene's, else calibrated, else assumed from the table;
    /// `None` without any of them (no plane to assume from).
    pub base: Option<BaseFrame>,
    /// The arm's check of the chosen grasp (its waypoints, or why not); `None` without
    /// a grasp or a base frame.
    pub reach: Option<Reach>,
    /// The arm model checked against.
    pub arm_model: String,
}

impl Proposal {
    /// The chosen grasp in the base frame.
    pub fn t_base_grasp(&self) -> Option<Isometry3<f64>> {
        Some(self.base?.t_base_cam * self.outcome.grasp()?.t_cam_grasp)
    }

    /// One line for a person: the arm, where its base frame came from, and the reach.
    pub fn arm_summary(&self) -> String {
        let frame = self.base.map_or("no base frame".to_string(), |b| {
            format!("base frame from {}", b.source)
        });
        let reach = match self.reach.as_ref().map(|r| &r.plan) {
            None => "not checked".to_string(),
            Some(Ok(_)) => "reachable".to_string(),
            Some(Err(e)) => format!("not reachable: {e}"),
        };
        format!("arm {}: {frame}; {reach}", self.arm_model)
    }

    /// The base frame when it is known (the scene's or the calibrated one), never a
    /// guess: what `grasp_base` and the summary's base-frame line are written in.
    pub fn known_base(&self) -> Option<BaseFrame> {
        self.base.filter(|b| b.source.real_refusal().is_none())
    }

    /// The `plan` contract's JSON (`../shared/spec/plan-output.md`). `grasp_base` is
    /// written for a known frame (the scene's or the calibrated one), never a guess;
    /// `base_frame` says which, and `arm` the reach check.
    pub fn json(&self, top_k: usize, total_ms: f64) -> Value {
        let known = self.known_base();
        let mut v = plan_json(
            &self.outcome,
            known.as_ref().map(|b| &b.t_base_cam),
            &self.gripper.name,
            top_k,
            total_ms,
        );
        if let Value::Object(m) = &mut v {
            m.insert("base_frame".into(), json!(self.base.map(|b| b.source)));
            let reach = self.reach.as_ref().map(|r| match &r.plan {
                Ok(_) => json!({"reachable": true, "notes": r.notes}),
                Err(e) => json!({"reachable": false, "kind": e.kind(), "reason": e.to_string(), "notes": r.notes}),
            });
            m.insert(
                "arm".into(),
                json!({"model": self.arm_model, "reach": reach}),
            );
        }
        v
    }
}

/// The base frame by name, for the card: the arm's frame and how the camera was found
/// in it ("UR Base, from tf base -> base_link -> ... camera_color_optical_frame").
pub fn frame_name(scene: &Scene, model: &crate::arm::ArmModel, source: FrameSource) -> String {
    let label = &model.base_frame.label;
    match source {
        FrameSource::Scene => match &scene.meta.base_frame_via {
            Some(via) => format!("{label}, from tf {via}"),
            None => format!("{label}, from the scene's camera_to_base"),
        },
        FrameSource::Calibration => format!("{label}, from the hand-eye calibration (config)"),
        FrameSource::Assumed => format!("{label} ASSUMED from the table plane"),
        FrameSource::Untied => format!(
            "the scene's '{}', which the arm file does not tie to {label}",
            scene.meta.base_frame.as_deref().unwrap_or("?")
        ),
    }
}

/// Plans a grasp on the object in `bbox` for the context's gripper with its planner,
/// decides the base frame and checks the arm's reach and waypoints. `Err` only when
/// the planner cannot be built (the learned model not set up); no grasp is an
/// `Ok` whose outcome says why.
pub fn propose(
    scene: &Scene,
    bbox: PixelBox,
    ctx: &ArmContext,
    top_k: usize,
) -> Result<Proposal, CgnError> {
    propose_masked(scene, bbox, None, ctx, top_k)
}

/// [`propose`] with the target's pixel mask, when it has one (a mark of a frame
/// without labels): the box filter keeps to its points.
pub fn propose_masked(
    scene: &Scene,
    bbox: PixelBox,
    mask: Option<&PixelMask>,
    ctx: &ArmContext,
    top_k: usize,
) -> Result<Proposal, CgnError> {
    let pipeline = ctx.pipeline(top_k)?;
    let known = match (scene.t_base_cam, ctx.t_base_cam_calibrated) {
        // A capture names the frame of its camera_to_base: the arm's, or one the arm
        // file ties to it; any other is planned in but never sent.
        (Some(t), _) => Some(match scene.meta.base_frame.as_deref() {
            None => BaseFrame {
                t_base_cam: t,
                source: FrameSource::Scene,
            },
            Some(name) => match ctx.arm.model().base_frame.t_base_from(name) {
                Some(t_base_named) => BaseFrame {
                    t_base_cam: t_base_named * t,
                    source: FrameSource::Scene,
                },
                None => BaseFrame {
                    t_base_cam: t,
                    source: FrameSource::Untied,
                },
            },
        }),
        (None, Some(t)) => Some(BaseFrame {
            t_base_cam: t,
            source: FrameSource::Calibration,
        }),
        (None, None) => None,
    };
    // The planner reads "up" (the plane's hint, the network's frame) and the depth-scale
    // check its base frame from the scene's camera_to_base: it gets the arm's base frame
    // the card is written in (a calibration's, or a capture's frame tied to the arm's),
    // so a camera frame plans the same however its base frame was learned.
    let tied;
    let scene = match known {
        Some(b) if b.source != FrameSource::Untied && scene.t_base_cam != Some(b.t_base_cam) => {
            tied = Scene {
                t_base_cam: Some(b.t_base_cam),
                ..scene.clone()
            };
            &tied
        }
        _ => scene,
    };
    // With `[grasp] support_plane_z_base` and a known base frame, the depth scale is
    // checked against the table (and corrected) before planning.
    let outcome = plan_with_depth_scale(
        &pipeline,
        scene,
        bbox,
        mask,
        ctx.grasp.support_plane_z_base_m(),
    );
    let base = known.or_else(|| match (&outcome.plane, outcome.grasp()) {
        (Some(plane), Some(g)) => Some(BaseFrame {
            t_base_cam: assumed_t_base_cam(
                plane,
                &Point3::from(g.t_cam_grasp.translation.vector),
                &ctx.assumed_base,
            ),
            source: FrameSource::Assumed,
        }),
        _ => None,
    });
    let reach = match (outcome.grasp(), base) {
        (Some(g), Some(b)) => Some(ctx.arm.check(
            &(b.t_base_cam * g.t_cam_grasp),
            g.width_m,
            b.source,
        )),
        _ => None,
    };
    Ok(Proposal {
        gripper: ctx.gripper.clone(),
        arm_model: ctx.arm.model().name.clone(),
        outcome,
        base,
        reach,
    })
}
