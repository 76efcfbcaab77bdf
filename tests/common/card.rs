//! The confirm card of a fixture grasp, planned exactly as the terminal plans it
//! (`plan_for_card`, the session's proposal, on the backend `connect::open` builds from `[arm]`), for the tests
//! that compare what each backend sends with what the card showed.

// Each test crate that includes this module uses only some of its helpers.
#![allow(dead_code)]

use std::path::Path;
use std::sync::Arc;

use nalgebra::Isometry3;
use qwengrasp::arm::{ArmBackend, ArmSettings, MotionPlan, WaypointOffsets};
use qwengrasp::scene::{PixelBox, Scene};
use qwengrasp::session::ArmContext;
use qwengrasp::tui::app::{FrameId, PlannedGrasp};

/// `[arm]` for `url` with the UR5e (the fixture objects stand 0.5 m from the base) and
/// waypoint offsets other than the defaults (0.10 m back, 0.15 m up).
pub fn settings(url: &str) -> ArmSettings {
    ArmSettings {
        url: url.to_string(),
        model: "ur5e".into(),
        waypoints: WaypointOffsets {
            pregrasp_m: 0.07,
            lift_m: 0.11,
        },
        ..ArmSettings::default()
    }
}

/// The card for the red box of `synth-table-three` (it has `camera_to_base`).
pub fn card(arm: &Arc<dyn ArmBackend>, settings: &ArmSettings) -> PlannedGrasp {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    card_on(arm, settings, &Scene::load(&dir).unwrap())
}

/// The card for the red box's pixels of `synth-table-three` on `scene` (the fixture, or
/// a capture of it).
pub fn card_on(arm: &Arc<dyn ArmBackend>, settings: &ArmSettings, scene: &Scene) -> PlannedGrasp {
    let bbox = PixelBox {
        x1: 375,
        y1: 202,
        x2: 446,
        y2: 294,
    };
    let on = FrameId {
        scene_index: 1,
        generation: 1,
    };
    let ctx = ArmContext::new(
        arm.clone(),
        settings,
        qwengrasp::grasp::GraspSettings::default(),
        None,
    )
    .unwrap();
    qwengrasp::session::card::plan_for_card(scene, on, bbox, None, &ctx)
        .unwrap()
        .0
}

/// The card's motion, with the configured waypoints checked against the grasp.
pub fn motion(card: &PlannedGrasp, settings: &ArmSettings) -> MotionPlan {
    let m = card.motion.clone().expect("the card's grasp is reachable");
    let o = settings.waypoints;
    let pre = m.grasp * Isometry3::translation(0.0, 0.0, -o.pregrasp_m);
    let lift = Isometry3::translation(0.0, 0.0, o.lift_m) * m.grasp;
    assert_close(&m.pre_grasp, &pre, "pre-grasp offset");
    assert_close(&m.lift, &lift, "lift offset");
    m
}

/// Poses within 1e-6 m and 1e-6 rad.
pub fn assert_close(got: &Isometry3<f64>, want: &Isometry3<f64>, what: &str) {
    let dp = (got.translation.vector - want.translation.vector).norm();
    let dr = got.rotation.angle_to(&want.rotation);
    assert!(dp < 1e-6 && dr < 1e-6, "{what}: {dp:e} m, {dr:e} rad off");
}
