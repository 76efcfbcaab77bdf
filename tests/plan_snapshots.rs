//! Plan regression snapshots (issue 31): `qwengrasp plan DIR --box B --json --top 3
//! --planner geometric` on every labelled object of the fixture scenes and, where
//! `../shared` is present, of the shared real scenes, pinned by `insta`. A change that
//! moves a grasp, changes its width or score, or turns a grasp into a refusal shows
//! here as a diff.
//!
//! Timings are removed; numbers are rounded (positions to 0.1 mm, rotations, widths
//! and scores to 1e-4) so last-bit float noise does not flap the snapshots while any
//! real move of a grasp does. The planner is named: the default is `both` where
//! tools/setup_cgn.sh has run (CI) and `geometric` where it has not, and one snapshot
//! must hold on both (the network's plans are checked in tests/cgn.rs). After an
//! intended change: `cargo insta review` (or
//! `INSTA_UPDATE=always cargo test --release --test plan_snapshots`), and read the diff.

use std::path::Path;
use std::process::Command;

use qwengrasp::scene::{Scene, scene_list};
use serde_json::Value;

#[path = "common/shared.rs"]
mod shared;

/// `v` with `timing_ms` removed and every float rounded to 4 decimals (positions are
/// metres: 0.1 mm).
fn pinned(v: Value) -> Value {
    match v {
        Value::Object(m) => Value::Object(
            m.into_iter()
                .filter(|(k, _)| k != "timing_ms")
                .map(|(k, x)| (k, pinned(x)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.into_iter().map(pinned).collect()),
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            let r = (x * 1e4).round() / 1e4;
            // -0.0 and 0.0 are one value here.
            serde_json::json!(if r == 0.0 { 0.0 } else { r })
        }
        other => other,
    }
}

/// The plan of each labelled object of the scenes under `root`: a line naming scene
/// and object, then each key of its plan JSON on a line of its own.
fn plans_under(root: &Path) -> String {
    let mut out = String::new();
    for dir in scene_list(root).unwrap() {
        let scene = Scene::load(&dir).unwrap();
        for o in &scene.meta.objects {
            let b = o.bbox;
            let run = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
                .args(["plan", dir.to_str().unwrap(), "--box"])
                .arg(format!("{},{},{},{}", b.x1, b.y1, b.x2, b.y2))
                .args(["--json", "--top", "3", "--planner", "geometric"])
                .env_remove("QWENGRASP_CONFIG")
                .env_remove("QWENGRASP_CGN_DIR")
                .env("XDG_CONFIG_HOME", "/nonexistent")
                .output()
                .unwrap();
            assert!(
                run.status.success(),
                "{}",
                String::from_utf8_lossy(&run.stderr)
            );
            let v: Value = serde_json::from_slice(&run.stdout).unwrap();
            // One line per key of the plan, so a diff names what moved.
            out.push_str(&format!("{} / {} ({})\n", scene.name(), o.label, o.id));
            if let Value::Object(m) = pinned(v) {
                for (k, x) in m {
                    out.push_str(&format!("  {k}: {x}\n"));
                }
            }
        }
    }
    out
}

#[test]
fn plans_of_the_fixture_scenes_are_pinned() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes");
    insta::assert_snapshot!("fixture_scenes", plans_under(&root));
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn plans_of_the_shared_scenes_are_pinned() {
    let root = shared::shared("data/scenes");
    insta::assert_snapshot!("shared_scenes", plans_under(&root));
}

/// The pinning itself: a grasp moved by a millimetre changes the pinned text; float
/// noise at 1e-9 does not.
#[test]
fn a_moved_grasp_changes_the_pinned_text() {
    let v =
        serde_json::json!({"grasp": {"position": [0.1, 0.2, 0.5]}, "timing_ms": {"total": 3.0}});
    let noisy = serde_json::json!({"grasp": {"position": [0.1 + 1e-9, 0.2, 0.5]}, "timing_ms": {"total": 4.0}});
    let moved =
        serde_json::json!({"grasp": {"position": [0.101, 0.2, 0.5]}, "timing_ms": {"total": 3.0}});
    assert_eq!(pinned(v.clone()), pinned(noisy));
    assert_ne!(pinned(v.clone()), pinned(moved));
    assert!(pinned(v).get("timing_ms").is_none());
}
