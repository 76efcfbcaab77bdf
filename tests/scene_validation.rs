//! Every rejection rule of the scene format: the error names the file and the problem.

use std::fs;
use std::path::{Path, PathBuf};

use qwengrasp::scene::{Scene, scene_list};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three")
}

/// A copy of the fixture in a temp dir, with `edit` applied to its scene.json.
fn copy_with(edit: impl FnOnce(&mut serde_json::Value)) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dst = tmp.path().join("scene");
    fs::create_dir(&dst).unwrap();
    for f in ["color.png", "depth.png", "mask.png"] {
        fs::copy(fixture().join(f), dst.join(f)).unwrap();
    }
    let mut v: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(fixture().join("scene.json")).unwrap()).unwrap();
    edit(&mut v);
    fs::write(dst.join("scene.json"), v.to_string()).unwrap();
    (tmp, dst)
}

fn err(dir: &Path) -> String {
    Scene::load(dir).map(|_| ()).unwrap_err().to_string()
}

#[test]
fn fixture_loads() {
    let s = Scene::load(&fixture()).unwrap();
    assert_eq!((s.camera().width, s.camera().height), (640, 480));
    assert!(s.t_base_cam.is_some());
}

#[test]
fn missing_required_files() {
    for f in ["scene.json", "color.png", "depth.png"] {
        let (_t, d) = copy_with(|_| {});
        fs::remove_file(d.join(f)).unwrap();
        let e = err(&d);
        assert!(e.contains(f) && e.contains("missing"), "{f}: {e}");
    }
}

#[test]
fn size_mismatch_and_bit_depth() {
    let (_t, d) = copy_with(|v| {
        v["camera"]["width"] = 320.into();
        v["objects"] = serde_json::json!([]);
    });
    let e = err(&d);
    assert!(e.contains("color.png") && e.contains("640x480"), "{e}");

    let (_t, d) = copy_with(|_| {});
    image::GrayImage::new(640, 480)
        .save(d.join("depth.png"))
        .unwrap();
    let e = err(&d);
    assert!(e.contains("depth.png") && e.contains("16-bit"), "{e}");

    let (_t, d) = copy_with(|_| {});
    image::GrayImage::new(10, 10)
        .save(d.join("mask.png"))
        .unwrap();
    let e = err(&d);
    assert!(e.contains("mask.png") && e.contains("10x10"), "{e}");

    let (_t, d) = copy_with(|_| {});
    fs::write(d.join("depth.png"), b"not a png").unwrap();
    assert!(err(&d).contains("depth.png"));
}

type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;

#[test]
fn metadata_rules() {
    let cases: Vec<(Edit, &str)> = vec![
        (
            Box::new(|v| v["format"] = "qwengrasp-scene/9".into()),
            "unknown format",
        ),
        (
            Box::new(|v| v["camera"]["fx"] = 0.0.into()),
            "focal lengths must be positive",
        ),
        (
            Box::new(|v| v["camera"]["fy"] = (-5.0).into()),
            "focal lengths must be positive",
        ),
        (
            Box::new(|v| v["camera_to_base"][0][0] = 2.0.into()),
            "not a rigid transform",
        ),
        (
            Box::new(|v| v["camera_to_base"][3][0] = 0.5.into()),
            "not a rigid transform",
        ),
        (
            Box::new(|v| v["objects"][0]["box"] = serde_json::json!([10, 10, 700, 20])),
            "outside",
        ),
        (
            Box::new(|v| v["objects"][0]["box"] = serde_json::json!([10, 10, 10, 20])),
            "empty",
        ),
        (
            Box::new(|v| v["objects"][0]["box"] = serde_json::json!([10, 30, 20, 20])),
            "empty",
        ),
    ];
    for (edit, want) in cases {
        let (_t, d) = copy_with(edit);
        let e = err(&d);
        assert!(
            e.contains("scene.json") && e.contains(want),
            "want '{want}': {e}"
        );
    }
    let (_t, d) = copy_with(|_| {});
    fs::write(d.join("scene.json"), "{ not json").unwrap();
    assert!(err(&d).contains("not valid scene JSON"));
}

#[test]
fn unknown_fields_are_ignored_and_lists_are_sorted() {
    let (t, d) = copy_with(|v| {
        v["note"] = "anything".into();
        v["labelled_by"] = "someone".into();
    });
    Scene::load(&d).unwrap();
    fs::create_dir(t.path().join("a-first")).unwrap();
    for f in ["scene.json", "color.png", "depth.png"] {
        fs::copy(d.join(f), t.path().join("a-first").join(f)).unwrap();
    }
    let list = scene_list(t.path()).unwrap();
    let names: Vec<_> = list
        .iter()
        .map(|p| p.file_name().unwrap().to_str().unwrap().to_string())
        .collect();
    assert_eq!(names, ["a-first", "scene"]);
    assert!(scene_list(&t.path().join("a-first")).unwrap().len() == 1);
}
