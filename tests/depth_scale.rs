//! `[grasp] support_plane_z_base`: a scene whose depth is off by one factor (GIGA's
//! "dex" sensor model) gets the factor back from its table, and the grasp lands where
//! it lands on the exact depth; without the setting nothing changes and the plan says
//! the depth is uncalibrated; nonsense is refused in words.
//!
//! The scenes are `synth-table-three` (table at base z = 0, camera 0.6 m away) with
//! every raw depth value multiplied by the factor and rounded back to the 1 mm unit.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::Vector3;
use qwengrasp::arm::ArmSettings;
use qwengrasp::arm::frames::Calibration;
use qwengrasp::config::AppConfig;
use qwengrasp::grasp::Declined;
use qwengrasp::grasp::depth_scale::{DepthScaleError, DepthScaleSource};
use qwengrasp::scene::{PixelBox, Scene, write_scene};
use qwengrasp::session::{ArmContext, propose};
use qwengrasp::tui::app::FrameId;
use serde_json::Value;

#[path = "common/plan_cli.rs"]
mod plan_cli;

const RED_BOX: PixelBox = PixelBox {
    x1: 375,
    y1: 202,
    x2: 446,
    y2: 294,
};

/// The factor's tolerance. The re-rounded 1 mm depth unit and the 3 mm voxels average
/// out over the thousands of table points of the planning cloud; 0.002 at the 0.6 m
/// of these views is 1.2 mm along the ray, under half a voxel, so what it leaves in
/// the grasp is below the planner's own resolution.
const FACTOR_TOL: f64 = 0.002;

fn fixture() -> Scene {
    Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three"))
        .unwrap()
}

/// `scene` as a sensor whose depth reads `factor` times the truth (1 mm units).
fn scaled(scene: &Scene, factor: f64) -> Scene {
    let mut s = scene.clone();
    for r in std::sync::Arc::make_mut(&mut s.depth).raw.iter_mut() {
        *r = (*r as f64 * factor).round().min(u16::MAX as f64) as u16;
    }
    s
}

fn ctx(z_base_m: Option<f64>, arm: ArmSettings) -> ArmContext {
    let mut text = String::new();
    if let Some(z) = z_base_m {
        text = format!("[grasp]\nsupport_plane_z_base = {z}\n");
    }
    // Read as the config file is, `[grasp]` and all.
    let cfg = AppConfig {
        arm,
        ..toml::from_str(&text).unwrap()
    };
    ArmContext::from_config(&cfg, None).unwrap()
}

/// The chosen grasp's position in the scene's base frame.
fn grasp_base_m(scene: &Scene, ctx: &ArmContext) -> (Vector3<f64>, qwengrasp::session::Proposal) {
    let p = propose(scene, RED_BOX, ctx, 1).unwrap();
    let g = p.outcome.grasp().unwrap_or_else(|| {
        panic!("no grasp: {}", p.outcome.reason().unwrap_or_default());
    });
    let t = scene.t_base_cam.unwrap() * g.t_cam_grasp;
    (t.translation.vector, p)
}

#[test]
fn a_scaled_depth_is_recovered_and_the_grasp_lands_at_the_right_height() {
    let exact = fixture();
    let calibrated = ctx(Some(0.0), ArmSettings::default());
    let (want, p) = grasp_base_m(&exact, &calibrated);
    // The exact depth: the factor is 1.
    assert!(
        (p.outcome.depth_scale.factor - 1.0).abs() < FACTOR_TOL,
        "{:?}",
        p.outcome.depth_scale
    );
    // The box stands on the table: its grasp is a few centimetres up.
    assert!(want.z > 0.01 && want.z < 0.08, "{want}");
    // dex's factor has a std of 3.2 %: two sigma either way, and more.
    for factor in [0.93, 0.968, 1.032, 1.07] {
        let noisy = scaled(&exact, factor);
        let (got, p) = grasp_base_m(&noisy, &calibrated);
        let ds = &p.outcome.depth_scale;
        assert_eq!(ds.source, DepthScaleSource::SupportPlane);
        assert!(
            (ds.factor - factor).abs() < FACTOR_TOL,
            "{} for {factor}",
            ds.factor
        );
        assert!(
            (got.z - want.z).abs() < 0.002 && (got - want).norm() < 0.005,
            "factor {factor}: grasp at {got} m, {want} m on the exact depth"
        );
        // Uncorrected, the same grasp is centimetres off (the test can fail).
        let (off, p) = grasp_base_m(&noisy, &ctx(None, ArmSettings::default()));
        assert_eq!(p.outcome.depth_scale.source, DepthScaleSource::Uncalibrated);
        assert!(
            (off.z - want.z).abs() > 0.01,
            "factor {factor}: {off} vs {want}"
        );
    }
}

#[test]
fn a_calibrated_frame_calibrates_the_depth_and_an_assumed_one_cannot() {
    let exact = fixture();
    let t = exact.t_base_cam.unwrap();
    let mut bare = scaled(&exact, 1.04);
    bare.t_base_cam = None;
    // The same camera pose from [arm.calibration].
    let m = t.to_homogeneous();
    let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
    let arm = ArmSettings {
        calibration: Some(Calibration {
            t_base_cam: Some(rows),
            ..Calibration::default()
        }),
        ..ArmSettings::default()
    };
    let p = propose(&bare, RED_BOX, &ctx(Some(0.0), arm), 1).unwrap();
    let ds = &p.outcome.depth_scale;
    assert_eq!(ds.source, DepthScaleSource::SupportPlane);
    assert!((ds.factor - 1.04).abs() < FACTOR_TOL, "{ds:?}");

    // No calibration at all: the frame is assumed from the table, so the table cannot
    // check the depth; the plan is the uncalibrated one and says why.
    let assumed = propose(&bare, RED_BOX, &ctx(Some(0.0), ArmSettings::default()), 1).unwrap();
    let plain = propose(&bare, RED_BOX, &ctx(None, ArmSettings::default()), 1).unwrap();
    assert!(assumed.base.unwrap().source.is_assumed());
    let ds = &assumed.outcome.depth_scale;
    assert_eq!(ds.source, DepthScaleSource::Uncalibrated);
    assert!(ds.note.as_deref().unwrap().contains("assumed"), "{ds:?}");
    assert_eq!(
        assumed.outcome.grasp().unwrap().t_cam_grasp,
        plain.outcome.grasp().unwrap().t_cam_grasp
    );
}

#[test]
fn nonsense_scales_are_refused_rather_than_planned_on() {
    let exact = fixture();
    // A wrong height: the table said to be 0.2 m up puts the camera 0.29 m above it.
    let p = propose(&exact, RED_BOX, &ctx(Some(0.2), ArmSettings::default()), 1).unwrap();
    assert!(
        matches!(
            p.outcome.declined(),
            Some(Declined::DepthScale(DepthScaleError::OutOfRange {
                min: 0.8,
                max: 1.25,
                ..
            }))
        ),
        "{:?}",
        p.outcome.reason()
    );
    assert!(p.outcome.grasp().is_none() && p.reach.is_none());
    // A sensor 30 % off.
    let p = propose(
        &scaled(&exact, 1.3),
        RED_BOX,
        &ctx(Some(0.0), ArmSettings::default()),
        1,
    )
    .unwrap();
    match p.outcome.declined() {
        Some(Declined::DepthScale(DepthScaleError::OutOfRange { factor, .. })) => {
            assert!((factor - 1.3).abs() < 0.005, "{factor}")
        }
        other => panic!("{other:?}"),
    }
    assert!(p.outcome.reason().unwrap().contains("1.30"));
    // No table in view: only the box itself, raised off the table by the sensor.
    let mut floating = exact.clone();
    for (i, r) in std::sync::Arc::make_mut(&mut floating.depth)
        .raw
        .iter_mut()
        .enumerate()
    {
        let (u, v) = (i as u32 % 640, i as u32 / 640);
        if !RED_BOX.contains(u as f64, v as f64) {
            *r = 0;
        }
    }
    let p = propose(
        &floating,
        RED_BOX,
        &ctx(Some(0.0), ArmSettings::default()),
        1,
    )
    .unwrap();
    assert!(
        matches!(
            p.outcome.declined(),
            Some(Declined::DepthScale(DepthScaleError::NoPlaneAround { .. }))
        ),
        "{:?}",
        p.outcome.reason()
    );
    assert!(p.outcome.reason().unwrap().starts_with("depth scale:"));
}

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_qwengrasp"))
}

fn plan_cli(scene: &Path, config: Option<&Path>) -> Value {
    let b = RED_BOX;
    let mut cmd = Command::new(bin());
    cmd.args(["plan", scene.to_str().unwrap(), "--box"])
        .arg(format!("{},{},{},{}", b.x1, b.y1, b.x2, b.y2))
        .arg("--json")
        .env_remove("QWENGRASP_CONFIG")
        .env("XDG_CONFIG_HOME", scene);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    plan_cli::plan_json(cmd)
}

/// `plan --json` on a scene written to disk: the JSON's `depth_scale`, `grasp_base` at
/// the exact depth's height, and the card showing the plan's own factor.
#[test]
fn the_plan_json_and_the_card_report_the_factor() {
    let tmp = tempfile::tempdir().unwrap();
    let exact = fixture();
    let noisy = scaled(&exact, 0.96);
    let dir = tmp.path().join("scaled");
    let color = exact.load_color().unwrap();
    write_scene(&dir, &noisy.meta, &color, &noisy.depth.raw, None).unwrap();
    let cfg = tmp.path().join("calibrated.toml");
    std::fs::write(&cfg, "[grasp]\nsupport_plane_z_base = 0\n").unwrap();

    let plain = plan_cli(&dir, None);
    assert_eq!(
        plain["depth_scale"],
        serde_json::json!({"factor": 1.0, "source": "uncalibrated"})
    );
    let v = plan_cli(&dir, Some(&cfg));
    assert_eq!(v["depth_scale"]["source"], "support_plane", "{v}");
    assert_eq!(v["depth_scale"]["support_plane_z_base_m"], 0.0, "{v}");
    let factor = v["depth_scale"]["factor"].as_f64().unwrap();
    assert!((factor - 0.96).abs() < FACTOR_TOL, "{v}");
    assert!(v["timing_ms"]["depth_scale"].is_number(), "{v}");
    // The contract's fields are all still there.
    for key in ["frame", "grasp", "grasp_base", "candidates", "timing_ms"] {
        assert!(!v[key].is_null(), "{key} missing: {v}");
    }
    let exact_z = plan_cli(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three"),
        None,
    )["grasp_base"]["position"][2]
        .as_f64()
        .unwrap();
    let z = v["grasp_base"]["position"][2].as_f64().unwrap();
    let z_plain = plain["grasp_base"]["position"][2].as_f64().unwrap();
    assert!((z - exact_z).abs() < 0.002, "{z} vs {exact_z}");
    assert!((z_plain - exact_z).abs() > 0.01, "{z_plain} vs {exact_z}");

    // The terminal's card carries the plan's value, and its JSON says the same.
    let loaded = Scene::load(&dir).unwrap();
    let ctx = ctx(Some(0.0), ArmSettings::default());
    let on = FrameId {
        scene_index: 0,
        generation: 1,
    };
    let (card, _) =
        qwengrasp::session::card::plan_for_card(&loaded, on, RED_BOX, None, &ctx).unwrap();
    assert_eq!(
        card.depth_scale.factor,
        card.plan_json["depth_scale"]["factor"]
    );
    // (The JSON is parsed back to within a unit of the last place.)
    assert!((card.depth_scale.factor - factor).abs() < 1e-12);
    assert!(
        card.depth_scale
            .to_string()
            .starts_with(&format!("x{factor:.4}"))
    );
}
