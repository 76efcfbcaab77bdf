//! Imports the GraspNet-1Billion sample frame and checks it against the hand-made scene
//! in `shared/data/scenes/graspnet-1billion-example` (same frame, intrinsics copied
//! from its meta.mat). Ignored by a plain `cargo test` (it needs ../shared); run by
//! `cargo test --release -- --ignored`, as in CI.

use std::path::PathBuf;

use qwengrasp::scene::{Scene, graspnet};

fn sample_dir() -> PathBuf {
    shared::shared("data/raw/graspnet-1billion-example")
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn graspnet_sample_meta_mat_parses() {
    let src = sample_dir();
    let arrays = graspnet::read_mat(&src.join("meta.mat")).unwrap();
    let by = |n: &str| {
        arrays
            .iter()
            .find(|a| a.name == n)
            .unwrap_or_else(|| panic!("no {n}"))
    };
    assert_eq!(by("intrinsic_matrix").dims, [3, 3]);
    assert_eq!(by("factor_depth").data, [1000.0]);
    // The other variables: object poses (single, 3x4xN) and class indices (int64).
    let poses = by("poses");
    assert_eq!(poses.dims.len(), 3);
    assert_eq!(poses.dims[..2], [3, 4]);
    let n = poses.dims[2];
    assert_eq!(by("cls_indexes").data.len(), n);
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn graspnet_sample_frame_imports() {
    let src = sample_dir();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("graspnet-1billion-example");
    graspnet::import(&src, &out).unwrap();

    let scene = Scene::load(&out).unwrap();
    assert_eq!(scene.name(), "graspnet-1billion-example");
    let c = scene.camera();
    assert_eq!((c.width, c.height), (1280, 720));
    for (got, want, what) in [
        (c.fx, 631.54864502, "fx"),
        (c.fy, 631.20751953, "fy"),
        (c.cx, 638.43517329, "cx"),
        (c.cy, 366.49904066, "cy"),
    ] {
        assert!((got - want).abs() < 1e-6, "{what}: got {got}, want {want}");
    }
    assert!(
        (scene.meta.depth_scale - 0.001).abs() < 1e-12,
        "depth_scale {}",
        scene.meta.depth_scale
    );
    assert!(scene.meta.camera_to_base.is_none());
    assert!(
        scene.mask_path.is_none(),
        "the workspace mask is not an instance mask"
    );

    // Depth is copied unchanged.
    let raw = image::open(src.join("depth.png"))
        .unwrap()
        .into_luma16()
        .into_raw();
    assert_eq!(scene.depth.raw, raw);
    assert!(scene.depth.raw.iter().any(|&d| d != 0));
    assert_eq!(scene.load_color().unwrap().dimensions(), (1280, 720));
}

#[path = "common/shared.rs"]
mod shared;
