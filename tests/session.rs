//! One way from a box to a plan: `qwengrasp plan`, `qwengrasp ask` and the terminal's
//! card (the session's `propose`) give the same plan for the same scene, box and
//! config, for the UR5e's 80 mm jaw and for the COBOTTA's 30 mm gripper; and the
//! headless `plan` honours `[arm.calibration]`.

use qwengrasp::session::card::CardError;
use std::path::{Path, PathBuf};
use std::process::Command;

use qwengrasp::config::AppConfig;
use qwengrasp::scene::{PixelBox, Scene};
use qwengrasp::session::ArmContext;
use qwengrasp::tui::app::FrameId;
use serde_json::Value;

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_qwengrasp"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/scenes")
        .join(name)
}

/// The red box of synth-table-three: what the offline grounder boxes for "give me the
/// red box" (checked below), and what `plan --box` gets.
const RED_BOX: PixelBox = PixelBox {
    x1: 375,
    y1: 202,
    x2: 446,
    y2: 294,
};

fn run_json(args: &[&str]) -> Value {
    let out = Command::new(bin()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "qwengrasp {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn plan_cli(scene: &Path, config: &Path) -> Value {
    let b = RED_BOX;
    run_json(&[
        "plan",
        scene.to_str().unwrap(),
        "--box",
        &format!("{},{},{},{}", b.x1, b.y1, b.x2, b.y2),
        "--json",
        "--config",
        config.to_str().unwrap(),
    ])
}

fn ask_cli(scene: &Path, config: &Path) -> Value {
    let v = run_json(&[
        "ask",
        scene.to_str().unwrap(),
        "give me the red box",
        "--offline",
        "--json",
        "--config",
        config.to_str().unwrap(),
    ]);
    assert_eq!(v["kind"], "grasp", "{v}");
    let b = RED_BOX;
    assert_eq!(v["box"], serde_json::json!([b.x1, b.y1, b.x2, b.y2]), "{v}");
    v["plan"].clone()
}

/// The terminal's card for the same box: `Ok(plan JSON)` or `Err(reason)`, through
/// the same text round trip as the commands' output (serde_json's parser may read a
/// float one ulp off its text, so an in-memory value and a parsed one can differ).
fn card(scene: &Path, config: &Path) -> Result<Value, CardError> {
    let cfg = AppConfig::load(Some(config)).unwrap();
    let ctx = ArmContext::from_config(&cfg, None).unwrap();
    let scene = Scene::load(scene).unwrap();
    let on = FrameId {
        scene_index: 0,
        generation: 1,
    };
    qwengrasp::session::card::plan_for_card(&scene, on, RED_BOX, None, &ctx)
        .map(|(p, _)| serde_json::from_str(&p.plan_json.to_string()).unwrap())
}

fn config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// The plan's decision, without the timings (which differ run to run).
fn decision(v: &Value) -> Value {
    let mut v = v.clone();
    if let Value::Object(m) = &mut v {
        m.remove("timing_ms");
    }
    v
}

#[test]
fn plan_ask_and_the_terminal_make_the_same_plan() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = fixture("synth-table-three");

    // UR5e: the 80 mm jaw grasps the red box.
    let ur = config(tmp.path(), "ur5e.toml", "[arm]\nmodel = \"ur5e\"\n");
    let plan = decision(&plan_cli(&scene, &ur));
    assert!(plan["grasp"].is_object(), "{plan}");
    assert_eq!(plan["gripper"], "parallel-jaw-80", "{plan}");
    assert_eq!(plan["base_frame"], "scene");
    assert_eq!(plan["arm"]["model"], "ur5e");
    assert_eq!(plan["arm"]["reach"]["reachable"], true, "{plan}");
    assert_eq!(
        decision(&ask_cli(&scene, &ur)),
        plan,
        "ask differs from plan"
    );
    assert_eq!(
        decision(&card(&scene, &ur).expect("a card")),
        plan,
        "the terminal's card differs from plan"
    );

    // COBOTTA: its 30 mm gripper fits none of the red box; every entry point says so
    // for that gripper (ask used to plan for the 80 mm jaw whatever the arm).
    let cobotta = config(tmp.path(), "cobotta.toml", "[arm]\nmodel = \"cobotta\"\n");
    let plan = decision(&plan_cli(&scene, &cobotta));
    assert!(plan["grasp"].is_null(), "{plan}");
    assert_eq!(plan["gripper"], "cobotta", "{plan}");
    let reason = plan["reason"].as_str().unwrap().to_string();
    assert_eq!(plan["kind"], "no_collision_free", "{plan}");
    assert!(
        reason.contains("wider than the 0.030 m opening"),
        "{reason}"
    );
    assert_eq!(
        decision(&ask_cli(&scene, &cobotta)),
        plan,
        "ask differs from plan"
    );
    match card(&scene, &cobotta) {
        Err(CardError::Declined(d)) => {
            assert_eq!(d.kind(), "no_collision_free");
            assert_eq!(d.to_string(), reason);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn headless_plan_uses_the_configured_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let src = fixture("synth-table-three");
    let scene = tmp.path().join("uncalibrated");
    std::fs::create_dir(&scene).unwrap();
    for f in ["color.png", "depth.png"] {
        std::fs::copy(src.join(f), scene.join(f)).unwrap();
    }
    let mut meta: Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("scene.json")).unwrap()).unwrap();
    let t_base_cam = meta
        .as_object_mut()
        .unwrap()
        .remove("camera_to_base")
        .unwrap();
    std::fs::write(scene.join("scene.json"), meta.to_string()).unwrap();

    let bare = config(tmp.path(), "bare.toml", "[arm]\nmodel = \"ur5e\"\n");
    let guessed = plan_cli(&scene, &bare);
    assert_eq!(guessed["base_frame"], "assumed", "{guessed}");
    assert!(
        guessed.get("grasp_base").is_none(),
        "a guessed frame is not written as grasp_base: {guessed}"
    );

    let rows: Vec<String> = t_base_cam
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.to_string())
        .collect();
    let calibrated = config(
        tmp.path(),
        "calibrated.toml",
        &format!(
            "[arm]\nmodel = \"ur5e\"\n[arm.calibration]\nt_base_cam = [{}]\n",
            rows.join(", ")
        ),
    );
    let with_calibration = plan_cli(&scene, &calibrated);
    assert_eq!(with_calibration["base_frame"], "calibration");
    let reference = plan_cli(&src, &bare);
    let (a, b) = (&with_calibration["grasp_base"], &reference["grasp_base"]);
    assert!(a.is_object(), "{with_calibration}");
    for (x, y) in a["position"]
        .as_array()
        .unwrap()
        .iter()
        .zip(b["position"].as_array().unwrap())
    {
        assert!(
            (x.as_f64().unwrap() - y.as_f64().unwrap()).abs() < 1e-9,
            "{a} vs {b}"
        );
    }
}
