//! The pipeline: scene + pixel box -> planning cloud -> stages -> best grasp, with the
//! wall time of each stage.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Point3, Unit, Vector3};

use super::box_filter::{BoxFilterStage, ClusterBoxFilter};
use super::cgn::{
    self, CgnError, CgnNetwork, LearnedGrasps, NetworkRegion, NetworkScore, RegionSettings,
};
use super::combined::CombinedRegion;
use super::declined::{Declined, Rejections};
use super::depth_scale::DepthScale;
use super::gripper::GripperProfile;
use super::rank::{Ranker, RankerKind};
use super::refine::{GeometricRefine, Keep, RefineStage};
use super::region::{GeometricRegion, RegionStage};
use super::score::{GeometricScore, ScoreStage};
use super::{Grasp, SceneCloud};
use crate::cloud::DepthBand;
use crate::cloud::ImageBorder;
use crate::cloud::{self, Plane, PointIndex, par};
use crate::scene::{PixelBox, PixelMask, Scene};

#[derive(Debug, Clone)]
pub struct PlannerConfig {
    pub workspace: DepthBand,
    pub gripper: GripperProfile,
    /// Voxel edge of the planning cloud, metres.
    pub voxel_m: f64,
    /// The planning region reaches this far around the box (for neighbours and the
    /// table), metres at the target's depth.
    pub crop_margin_m: f64,
    pub plane_inlier_m: f64,
    pub plane_iterations: usize,
    /// Largest angle between the RANSAC plane and the base frame's up axis, when the
    /// scene knows `camera_to_base`, radians.
    pub plane_max_tilt_rad: f64,
    /// How many grasps to return, best first.
    pub top_k: usize,
    /// How many of them the caller shows or acts on (the rest are the viewer's
    /// candidates): below it, Refine falls back to tilted approaches ([`Keep`]).
    pub wanted_k: usize,
    /// How Refine orders the grasps.
    pub ranker: Ranker,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            workspace: DepthBand::default(),
            gripper: GripperProfile::default_parallel(),
            voxel_m: 0.003,
            crop_margin_m: 0.12,
            plane_inlier_m: 0.004,
            plane_iterations: 200,
            plane_max_tilt_rad: 25f64.to_radians(),
            top_k: 5,
            wanted_k: 1,
            ranker: Ranker::default(),
        }
    }
}

/// Which Score and Grasp Region stages run: hand-written geometry, the learned network
/// (Contact-GraspNet through ONNX Runtime), or both, whose proposals go through the one
/// Refine stage and are ranked together.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerKind {
    #[default]
    Geometric,
    Cgn,
    Both,
}

impl PlannerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            PlannerKind::Geometric => "geometric",
            PlannerKind::Cgn => "cgn",
            PlannerKind::Both => "both",
        }
    }

    /// For the card: "geometric planner", "cgn planner", "geometric + cgn planners".
    pub fn describe(self) -> &'static str {
        match self {
            PlannerKind::Geometric => "geometric planner",
            PlannerKind::Cgn => "cgn planner",
            PlannerKind::Both => "geometric + cgn planners",
        }
    }
}

impl std::fmt::Display for PlannerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for PlannerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "geometric" => Ok(PlannerKind::Geometric),
            "cgn" => Ok(PlannerKind::Cgn),
            "both" => Ok(PlannerKind::Both),
            other => Err(format!("planner {other:?}: use geometric, cgn or both")),
        }
    }
}

/// What the learned stages saw and proposed, for the viewer.
#[derive(Debug, Clone)]
pub struct LearnedView {
    pub grasps: LearnedGrasps,
    /// Indices into `grasps.contacts` that the box filter kept (on the target).
    pub on_target: Vec<usize>,
}

/// The result of one plan; `grasp` is `None` with a `reason` when nothing is safe.
#[derive(Debug, Clone)]
pub struct PlanOutcome {
    /// The chosen grasp, or why there is none.
    pub result: Result<Grasp, Declined>,
    /// The best grasps after NMS (the first is `grasp`).
    pub candidates: Vec<Grasp>,
    /// Proposals from the region stage.
    pub proposals: usize,
    pub collision_free: usize,
    pub target_points: usize,
    pub plane: Option<Plane>,
    /// (stage, milliseconds), in pipeline order.
    pub timings_ms: Vec<(&'static str, f64)>,
    pub planner: PlannerKind,
    /// Which rank ordered the grasps (the plan JSON's `ranker`).
    pub ranker: RankerKind,
    /// The learned stages' view (planner `cgn`).
    pub learned: Option<Box<LearnedView>>,
    /// The depth scale planned with ([`super::depth_scale`]; uncalibrated here).
    pub depth_scale: DepthScale,
}

impl PlanOutcome {
    /// The chosen grasp.
    pub fn grasp(&self) -> Option<Grasp> {
        self.result.as_ref().ok().copied()
    }

    /// Why there is no grasp.
    pub fn declined(&self) -> Option<&Declined> {
        self.result.as_ref().err()
    }

    /// Why there is no grasp, in words for the operator.
    pub fn reason(&self) -> Option<String> {
        self.declined().map(Declined::to_string)
    }

    /// No grasp, for `reason`; the caller sets `planner` (see [`Pipeline::plan`]).
    pub(super) fn none(reason: Declined, timings_ms: Vec<(&'static str, f64)>) -> PlanOutcome {
        PlanOutcome {
            result: Err(reason),
            candidates: Vec::new(),
            proposals: 0,
            collision_free: 0,
            target_points: 0,
            plane: None,
            timings_ms,
            planner: PlannerKind::Geometric,
            ranker: RankerKind::default(),
            learned: None,
            depth_scale: DepthScale::uncalibrated(),
        }
    }
}

/// The four stages and their settings.
pub struct Pipeline {
    pub config: PlannerConfig,
    pub score: Box<dyn ScoreStage>,
    pub box_filter: Box<dyn BoxFilterStage>,
    pub region: Box<dyn RegionStage>,
    pub refine: Box<dyn RefineStage>,
    /// The network behind the learned stages, and how its cloud is cut.
    pub learned: Option<(Arc<CgnNetwork>, RegionSettings)>,
    /// Which planner these stages are (the plan JSON's and the card's `planner`).
    pub kind: PlannerKind,
}

impl Default for Pipeline {
    fn default() -> Self {
        Pipeline::geometric(PlannerConfig::default())
    }
}

struct Clock {
    last: Instant,
    laps: Vec<(&'static str, f64)>,
}

impl Clock {
    fn new() -> Clock {
        Clock {
            last: Instant::now(),
            laps: Vec::new(),
        }
    }
    fn lap(&mut self, stage: &'static str) {
        let now = Instant::now();
        self.laps
            .push((stage, (now - self.last).as_secs_f64() * 1e3));
        self.last = now;
    }
}

impl Pipeline {
    /// The geometric default of every stage.
    pub fn geometric(config: PlannerConfig) -> Pipeline {
        Pipeline {
            config,
            score: Box::new(GeometricScore::default()),
            box_filter: Box::new(ClusterBoxFilter::default()),
            region: Box::new(GeometricRegion::default()),
            refine: Box::new(GeometricRefine::default()),
            learned: None,
            kind: PlannerKind::Geometric,
        }
    }

    /// The learned Score and Grasp Region stages over the model in `model_dir`
    /// (box filter and Refine as in [`Pipeline::geometric`]). The ONNX session is the
    /// process's shared one. `Err` is one line naming the setup command.
    pub fn cgn(config: PlannerConfig, model_dir: &Path) -> Result<Pipeline, CgnError> {
        let net = CgnNetwork::shared(model_dir)?;
        Ok(Pipeline {
            config,
            score: Box::new(NetworkScore::default()),
            box_filter: Box::new(ClusterBoxFilter::default()),
            region: Box::new(NetworkRegion::default()),
            refine: Box::new(GeometricRefine::default()),
            learned: Some((net, RegionSettings::default())),
            kind: PlannerKind::Cgn,
        })
    }

    /// Both planners' proposals through the one box filter and Refine stage: the
    /// geometric Score stage (the box filter's target is the geometric planner's) and
    /// the Grasp Region stages of both ([`CombinedRegion`]), ranked together by Refine
    /// (a learned proposal's rank includes the network's confidence).
    pub fn both(config: PlannerConfig, model_dir: &Path) -> Result<Pipeline, CgnError> {
        let net = CgnNetwork::shared(model_dir)?;
        Ok(Pipeline {
            config,
            score: Box::new(GeometricScore::default()),
            box_filter: Box::new(ClusterBoxFilter::default()),
            region: Box::new(CombinedRegion::default()),
            refine: Box::new(GeometricRefine::default()),
            learned: Some((net, RegionSettings::default())),
            kind: PlannerKind::Both,
        })
    }

    /// The pipeline of `kind`; `model_dir` defaults to `models/cgn`.
    pub fn of_kind(
        kind: PlannerKind,
        config: PlannerConfig,
        model_dir: Option<PathBuf>,
    ) -> Result<Pipeline, CgnError> {
        match kind {
            PlannerKind::Geometric => Ok(Pipeline::geometric(config)),
            PlannerKind::Cgn => {
                Pipeline::cgn(config, &model_dir.unwrap_or_else(cgn::network::default_dir))
            }
            PlannerKind::Both => {
                Pipeline::both(config, &model_dir.unwrap_or_else(cgn::network::default_dir))
            }
        }
    }

    pub fn kind(&self) -> PlannerKind {
        self.kind
    }

    /// Plans a grasp on the object in `bbox`. Reads only depth, the camera,
    /// `camera_to_base` and the box.
    pub fn plan(&self, scene: &Scene, bbox: PixelBox) -> PlanOutcome {
        self.plan_masked(scene, bbox, None)
    }

    /// [`Self::plan`] with the target's pixel mask when it has one: the box filter
    /// keeps to the mask's points inside the box.
    pub fn plan_masked(
        &self,
        scene: &Scene,
        bbox: PixelBox,
        mask: Option<&PixelMask>,
    ) -> PlanOutcome {
        let mut out = self.run_stages(scene, bbox, mask);
        out.planner = self.kind();
        out.ranker = self.config.ranker.kind();
        out
    }

    fn run_stages(&self, scene: &Scene, bbox: PixelBox, mask: Option<&PixelMask>) -> PlanOutcome {
        let mut clock = Clock::new();
        let cam = *scene.camera();
        if let Err(e) = bbox.validate(cam.width, cam.height) {
            return PlanOutcome::none(e.into(), clock.laps);
        }
        let Some((mut cloud, index)) = self.planning_cloud(scene, bbox, &mut clock, true) else {
            return PlanOutcome::none(Declined::NoDepthInBox, clock.laps);
        };
        let Some(index) = index else {
            return PlanOutcome::none(Declined::CloudNotIndexed, clock.laps);
        };
        if self.learned.is_some() {
            match self.learn(scene, &cloud, bbox) {
                Ok(l) => {
                    clock.laps.extend(l.timings_ms.iter().copied());
                    clock.last = Instant::now();
                    cloud.learned = Some(l);
                }
                Err(e) => {
                    let mut out = PlanOutcome::none(Declined::LearnedPlanner(e), clock.laps);
                    out.plane = Some(cloud.plane);
                    return out;
                }
            }
        }

        let scores = self.score.score(&cloud);
        clock.lap("score");
        let target = match self.box_filter.select(&cloud, &index, &scores, bbox, mask) {
            Ok(t) => t,
            Err(reason) => {
                let mut out = PlanOutcome::none(reason, clock.laps);
                out.plane = Some(cloud.plane);
                return out;
            }
        };
        clock.lap("box_filter");
        let proposals = self.region.propose(&cloud, &target, &self.config.gripper);
        clock.lap("region");
        // The proposals after the box filter are exactly what the Region stage made.
        let learned = cloud.learned.take().map(|grasps| {
            let mut on_target: Vec<usize> = proposals.iter().filter_map(|p| p.contact).collect();
            on_target.sort_unstable();
            on_target.dedup();
            Box::new(LearnedView { grasps, on_target })
        });
        let report = self.refine.refine(
            &cloud,
            &target,
            &self.config.gripper,
            &proposals,
            Keep::new(self.config.top_k, self.config.wanted_k),
            self.config.ranker,
        );
        clock.lap("refine");

        let result = report
            .grasps
            .first()
            .copied()
            .ok_or(Declined::NoCollisionFree(Rejections {
                proposals: proposals.len(),
                max_opening_m: self.config.gripper.max_opening_m,
                counts: report.counts,
            }));
        PlanOutcome {
            result,
            candidates: report.grasps,
            proposals: proposals.len(),
            collision_free: report.counts.collision_free,
            target_points: target.indices.len(),
            plane: Some(cloud.plane),
            timings_ms: clock.laps,
            planner: PlannerKind::Geometric,
            ranker: RankerKind::default(),
            learned,
            depth_scale: DepthScale::uncalibrated(),
        }
    }

    /// The learned pass for the target in `bbox` on its planning cloud (what `plan`
    /// puts into [`SceneCloud::learned`]); `Err` for the geometric planner.
    pub fn learn(
        &self,
        scene: &Scene,
        cloud: &SceneCloud,
        bbox: PixelBox,
    ) -> Result<LearnedGrasps, CgnError> {
        let Some((net, region)) = &self.learned else {
            return Err(CgnError::NoNetwork);
        };
        LearnedGrasps::infer(
            net,
            scene,
            &cloud.plane,
            &target_centre(cloud, bbox),
            Some(bbox),
            &self.config.workspace,
            region,
        )
    }

    /// The planning cloud alone (the first stage of [`Pipeline::plan`]), for benchmarks
    /// and viewers.
    pub fn cloud_for(&self, scene: &Scene, bbox: PixelBox) -> Option<SceneCloud> {
        self.planning_cloud(scene, bbox, &mut Clock::new(), false)
            .map(|(cloud, _)| cloud)
    }

    /// Deprojects the box and a margin around it, downsamples, and finds the support
    /// plane on the points outside the box (the box is mostly target).
    fn planning_cloud(
        &self,
        scene: &Scene,
        bbox: PixelBox,
        clock: &mut Clock,
        with_index: bool,
    ) -> Option<(SceneCloud, Option<PointIndex>)> {
        let cam = *scene.camera();
        let depth = &scene.depth;
        // The target's typical depth sets how many pixels the metric margin spans.
        let mut zs: Vec<f64> = Vec::new();
        for v in (bbox.y1..bbox.y2).step_by(2) {
            for u in (bbox.x1..bbox.x2).step_by(2) {
                if let Some(z) = depth.z_m(u, v)
                    && self
                        .config
                        .workspace
                        .contains_cam(&Point3::new(0.0, 0.0, z))
                {
                    zs.push(z);
                }
            }
        }
        if zs.is_empty() {
            return None;
        }
        let mid = zs.len() / 2;
        let z_med = *zs.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
        let margin_px = (cam.fx.max(cam.fy) * self.config.crop_margin_m / z_med).ceil() as u32;
        let region = PixelBox {
            x1: bbox.x1.saturating_sub(margin_px),
            y1: bbox.y1.saturating_sub(margin_px),
            x2: (bbox.x2 + margin_px).min(cam.width),
            y2: (bbox.y2 + margin_px).min(cam.height),
        };
        // One pixel per voxel is enough: skip pixels finer than half a voxel.
        let px_m = z_med / cam.fx;
        let stride = ((self.config.voxel_m / 2.0) / px_m).floor().max(1.0) as u32;
        let down = cloud::deproject_voxels(
            depth,
            &cam,
            region,
            stride,
            &self.config.workspace,
            self.config.voxel_m,
        );
        clock.lap("cloud");
        if down.is_empty() {
            return None;
        }

        // The index does not need the plane: it is built on the other core meanwhile.
        let ((plane, height_m, border), index) = par::both(
            || {
                let outside: Vec<Point3<f64>> = down
                    .p_cam_m
                    .iter()
                    .zip(&down.pixel)
                    .filter(|(_, (u, v))| !bbox.contains(*u as f64, *v as f64))
                    .map(|(p, _)| *p)
                    .collect();
                let up_hint = scene
                    .t_base_cam
                    .map(|t| t.rotation.inverse() * Vector3::z());
                let plane = self
                    .fit_plane(&outside, up_hint)
                    .or_else(|| self.fit_plane(&down.p_cam_m, up_hint))
                    .unwrap_or_else(|| fallback_plane(&down.p_cam_m, up_hint));
                let height_m: Vec<f64> = down
                    .p_cam_m
                    .iter()
                    .map(|p| plane.signed_distance_m(p))
                    .collect();
                let border = ImageBorder::new(depth, &cam, &self.config.workspace);
                (plane, height_m, border)
            },
            || with_index.then(|| PointIndex::new(&down.p_cam_m)).flatten(),
        );
        clock.lap("plane");
        let cloud = SceneCloud {
            camera: cam,
            p_cam_m: down.p_cam_m,
            pixel: down.pixel,
            height_m,
            depth: scene.depth.clone(),
            valley_step_px: (SceneCloud::VALLEY_BASELINE_M / px_m).round().max(2.0) as u32,
            plane,
            t_base_cam: scene.t_base_cam,
            border,
            learned: None,
        };
        Some((cloud, index))
    }

    fn fit_plane(&self, pts: &[Point3<f64>], up_hint: Option<Vector3<f64>>) -> Option<Plane> {
        let (plane, inliers) = cloud::fit_support_plane(
            pts,
            self.config.plane_iterations,
            self.config.plane_inlier_m,
        )?;
        if inliers < 50.max(pts.len() / 10) {
            return None;
        }
        if let Some(up) = up_hint
            && plane.normal.dot(&up) < self.config.plane_max_tilt_rad.cos()
        {
            return None;
        }
        Some(plane)
    }
}

/// Where the network's region is centred: the median of the points above the table
/// inside the box (all points inside the box if none stands above it).
pub fn target_centre(cloud: &SceneCloud, bbox: PixelBox) -> Point3<f64> {
    let inside = |above: bool| -> Vec<Point3<f64>> {
        cloud
            .p_cam_m
            .iter()
            .zip(&cloud.pixel)
            .zip(&cloud.height_m)
            .filter(|((_, (u, v)), h)| {
                bbox.contains(*u as f64, *v as f64) && (!above || **h > super::TABLE_MARGIN_M)
            })
            .map(|((p, _), _)| *p)
            .collect()
    };
    let mut pts = inside(true);
    if pts.is_empty() {
        pts = inside(false);
    }
    if pts.is_empty() {
        return Point3::from(
            cloud
                .p_cam_m
                .iter()
                .fold(Vector3::zeros(), |a, p| a + p.coords)
                / cloud.p_cam_m.len().max(1) as f64,
        );
    }
    let med = |k: usize| {
        let mut v: Vec<f64> = pts.iter().map(|p| p[k]).collect();
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
    };
    Point3::new(med(0), med(1), med(2))
}

/// No table in view: take "up" from the base frame (or toward the camera) and put the
/// plane under the farthest points, so heights stay meaningful.
fn fallback_plane(pts: &[Point3<f64>], up_hint: Option<Vector3<f64>>) -> Plane {
    let up = Unit::new_normalize(up_hint.unwrap_or(-Vector3::z()));
    let mut h: Vec<f64> = pts.iter().map(|p| up.dot(&p.coords)).collect();
    h.sort_by(|a, b| a.total_cmp(b));
    let d = h.get(h.len() / 50).copied().unwrap_or(0.0);
    Plane { normal: up, d_m: d }
}
