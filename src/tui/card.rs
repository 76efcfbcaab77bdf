//! What the confirm card is made of: the frame (scene load) a turn, plan and card belong
//! to, the loaded scene, the image overlay, and the planned grasp whose `motion` the card
//! shows and the confirm key sends.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::Isometry3;
use serde::Serialize;
use serde_json::{Value, json};

use crate::arm::{FrameSource, MotionPlan};
use crate::objects::{FindSettings, FoundObjects, find_objects};
use crate::scene::{PixelBox, Scene};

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
    ) -> Result<LoadedScene, String> {
        let color = scene.load_color().map_err(|e| e.to_string())?;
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

/// A planned grasp waiting for the operator's confirmation. The card on screen is drawn
/// from `plan` and the confirm key sends `plan.motion`: nothing else.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfirmCard {
    pub id: u64,
    pub scene_name: String,
    pub target: String,
    pub box_px: PixelBox,
    /// The planning task's result as it came (its frame `plan.on`: confirm refuses the
    /// card on any other).
    pub plan: PlannedGrasp,
    pub created: Instant,
    pub expires: Instant,
}

impl ConfirmCard {
    pub fn expired(&self, now: Instant) -> bool {
        now >= self.expires
    }

    pub fn reachable(&self) -> bool {
        self.plan.motion.is_ok()
    }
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
    /// Where the base frame came from.
    pub frame: FrameSource,
    /// The base frame by name and how the camera was found in it
    /// ([`crate::session::frame_name`]).
    pub frame_name: String,
    /// The depth scale the plan was made with (the plan's own value, as in its JSON).
    pub depth_scale: crate::grasp::depth_scale::DepthScale,
    /// The arm's plan (see [`ConfirmCard::reachable`]), or why there is none.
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

/// What the frame drawn last showed of the card on screen (the render pass reports it,
/// the event loop hands it to [`crate::tui::app::App::drawn`]): the confirm key sends a
/// card only when the frame the operator looked at showed every line of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct CardShown {
    /// The card's id ([`ConfirmCard::id`]).
    pub card: u64,
    /// The window, cells (columns, rows).
    pub window: (u16, u16),
    /// False when the window was too small to draw the card at all.
    pub drawn: bool,
    /// Rows the whole card needs where it was drawn, borders included.
    pub rows_needed: usize,
    /// Rows of it that were not drawn.
    pub hidden_rows: usize,
    /// The help overlay was drawn over it.
    pub covered_by_help: bool,
}

impl CardShown {
    /// A card that was not drawn at all (the window is below the smallest size).
    pub fn not_drawn(card: u64, window: (u16, u16)) -> CardShown {
        CardShown {
            card,
            window,
            drawn: false,
            rows_needed: 0,
            hidden_rows: 0,
            covered_by_help: false,
        }
    }

    /// Every line of the card was on screen and nothing covered it.
    pub fn whole(&self) -> bool {
        self.drawn && self.hidden_rows == 0 && !self.covered_by_help
    }

    /// Why the card was not shown whole, for the operator; `None` when it was.
    pub fn why_not_whole(&self) -> Option<String> {
        let (w, h) = self.window;
        if self.whole() {
            None
        } else if self.covered_by_help {
            Some("the help is drawn over the confirm card: close it (Esc) and read the card".into())
        } else if !self.drawn {
            Some(format!(
                "the {w}x{h} window is too small to draw the confirm card: enlarge it"
            ))
        } else {
            Some(format!(
                "{} of the confirm card's {} rows are off screen in this {w}x{h} window: enlarge it until the card fits",
                self.hidden_rows, self.rows_needed
            ))
        }
    }
}

/// What a drawn frame reports back to the app.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Drawn {
    /// The card on screen and how much of it was shown; `None` without a card.
    pub card: Option<CardShown>,
}
