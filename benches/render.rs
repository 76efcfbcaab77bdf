//! The terminal's frame time: one frame of a 200x60 screen with a confirm card, the
//! scene image in half-blocks and 200 transcript lines, drawn into ratatui's test
//! backend (the render pass alone, no terminal I/O). `cargo bench --bench render`;
//! docs/figures.md lists the figure. The goal is one frame well inside 16 ms.

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use ratatui::Terminal;
use ratatui::backend::TestBackend;

use qwengrasp::arm::{ArmBackend, ArmModel, FrameSource, SimArm};
use qwengrasp::keys::Keymap;
use qwengrasp::scene::{PixelBox, Scene};
use qwengrasp::tui::app::{
    App, ConfirmCard, FrameId, LoadedScene, Overlay, PlannedGrasp, StatusInfo, Who,
};
use qwengrasp::tui::theme::Themes;
use qwengrasp::tui::ui;

/// The app with `synth-table-three` on screen, a card for a sim UR5e grasp of the red
/// box, and 200 transcript lines.
fn app_with_card() -> App {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    let scene = Scene::load(&dir).expect("fixture scene");
    let color = scene.load_color().expect("fixture image");
    let status = StatusInfo {
        vlm: "offline".into(),
        arm: "SIM ur5e".into(),
        arm_connected: true,
        viewer: "off".into(),
        image: "half-blocks".into(),
    };
    let theme = Themes::built_in().load("dark").expect("dark theme");
    let now = Instant::now();
    let mut app = App::new(vec![dir], Keymap::default(), theme, status, now);
    let frame = app.wanted;
    app.scene = Some(LoadedScene::new(frame, Arc::new(scene), Arc::new(color)));
    let t = Isometry3::from_parts(
        Translation3::new(0.45, -0.08, 0.03),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    );
    let motion = SimArm::new(ArmModel::builtin("ur5e").expect("ur5e"))
        .check(&t, 0.045, FrameSource::Scene)
        .plan
        .expect("the sim UR5e reaches it");
    let box_px = PixelBox {
        x1: 375,
        y1: 202,
        x2: 446,
        y2: 294,
    };
    app.card = Some(ConfirmCard {
        id: 1,
        scene_name: "synth-table-three".into(),
        target: "red box".into(),
        box_px,
        plan: PlannedGrasp {
            on: FrameId { ..frame },
            t_base_grasp: motion.grasp,
            width_m: 0.045,
            score: 0.81,
            planner: qwengrasp::grasp::PlannerKind::Geometric,
            ranker: qwengrasp::grasp::rank::RankerKind::Hand,
            frame: FrameSource::Scene,
            frame_name: "UR Base, from the scene's camera_to_base".into(),
            depth_scale: qwengrasp::grasp::depth_scale::DepthScale::uncalibrated(),
            motion: Ok(motion),
            notes: Vec::new(),
            overlay: Overlay {
                target_box: Some(box_px),
                ..Overlay::default()
            },
            plan_json: serde_json::json!({}),
        },
        created: now,
        expires: now + Duration::from_secs(30),
    });
    for i in 0..200 {
        app.say(
            Who::System,
            format!("line {i}: a fairly long transcript line that wraps around the panel once or twice for good measure"),
        );
    }
    app
}

fn render(c: &mut Criterion) {
    let app = app_with_card();
    let mut t = Terminal::new(TestBackend::new(200, 60)).expect("test backend");
    c.bench_function("frame_200x60_card_200_lines", |b| {
        b.iter(|| {
            t.draw(|f| {
                black_box(ui::render(&app, f));
            })
            .expect("draw");
        })
    });
}

criterion_group!(benches, render);
criterion_main!(benches);
