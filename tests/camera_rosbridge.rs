//! Live frames through rosbridge against the tests' own rosbridge server
//! (tests/common/rosbridge_server.rs), which publishes a fixture scene as
//! `sensor_msgs/msg/Image` + `CameraInfo` + `tf2_msgs/msg/TFMessage`: the captured scene
//! equals the fixture (pixels exact, intrinsics exact, `camera_to_base` within 1e-9)
//! for every colour and depth encoding; out-of-sync pairs, missing topics, wrong sizes,
//! unknown encodings and a server that goes away each give one clear line and leave no
//! folder behind; `qwengrasp capture` writes a scene that `plan` plans on.

#[path = "common/rosbridge_server.rs"]
mod rosbridge_server;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::arm::ArmModel;
use qwengrasp::camera::capture::CaptureFault;
use qwengrasp::camera::write::WriteError;
use qwengrasp::camera::{CameraSettings, RosbridgeCamera, write_frame};
use qwengrasp::scene::Scene;
use rosbridge_server::{CameraFeed, DETECTIONS_TOPIC, camera_server};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three")
}

/// A camera for an arm whose base frame is `base_link` itself (the COBOTTA's): the
/// capture's `camera_to_base` is the tree's base_link -> camera, the fixture's.
fn camera(port: u16, timeout_s: f64) -> RosbridgeCamera {
    camera_for(port, timeout_s, "cobotta")
}

fn camera_for(port: u16, timeout_s: f64, arm: &str) -> RosbridgeCamera {
    CameraSettings {
        url: format!("rosbridge://127.0.0.1:{port}"),
        timeout_s,
        tf_wait_s: 0.5,
        ..CameraSettings::default()
    }
    .camera(&ArmModel::builtin(arm).unwrap().base_frame)
    .unwrap()
    .unwrap()
}

/// UR's Base in ROS base_link: pi about z (ur_description's base_link-base_fixed_joint).
fn t_base_link_ur_base() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
    )
}

/// Captures from a server publishing `feed` into a fresh folder: the scene, or the
/// error with the check that nothing was left in the folder's parent.
async fn capture(feed: CameraFeed, timeout_s: f64) -> (tempfile::TempDir, Result<Scene, String>) {
    let port = camera_server(&fixture(), feed, 0).await;
    capture_from(camera(port, timeout_s)).await
}

async fn capture_from(cam: RosbridgeCamera) -> (tempfile::TempDir, Result<Scene, String>) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("captured");
    let r = match cam.capture().await {
        Ok(frame) => write_frame(&frame, &out).map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    if r.is_err() {
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert!(left.is_empty(), "left behind after a failure: {left:?}");
    }
    (dir, r)
}

/// Pixels and intrinsics exact, camera_to_base within 1e-9.
fn assert_same_scene(got: &Scene, want: &Scene) {
    assert_same_scene_in(got, want, &Isometry3::identity());
}

/// [`assert_same_scene`] with the capture's `camera_to_base` expected to be
/// `t_got_want` times the fixture's (the fixture's base frame is the tree's base_link).
fn assert_same_scene_in(got: &Scene, want: &Scene, t_got_want: &Isometry3<f64>) {
    assert_eq!(got.meta.camera, want.meta.camera, "intrinsics");
    assert_eq!(got.depth.scale_m, want.depth.scale_m);
    assert!(got.depth.raw == want.depth.raw, "depth pixels differ");
    assert!(
        got.load_color().unwrap() == want.load_color().unwrap(),
        "colour pixels differ"
    );
    let w = (t_got_want * want.t_base_cam.unwrap()).to_homogeneous();
    let w: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| w[(r, c)]));
    let g = got.meta.camera_to_base.expect("camera_to_base from tf");
    let d = (0..4)
        .flat_map(|r| (0..4).map(move |c| (g[r][c] - w[r][c]).abs()))
        .fold(0.0, f64::max);
    assert!(d < 1e-9, "camera_to_base off by {d:e}");
}

fn assert_one_line(e: &str, needles: &[&str]) {
    assert!(!e.contains('\n'), "more than one line: {e}");
    assert!(e.starts_with("camera rosbridge://127.0.0.1:"), "{e}");
    for n in needles {
        assert!(e.contains(n), "{e:?} lacks {n:?}");
    }
}

/// Every colour encoding with each depth encoding (and padded rows for some): the
/// capture is the fixture. The depth images before and after the nearest carry other
/// values, so equality also says the nearest in time was taken.
#[tokio::test]
async fn the_captured_scene_is_the_fixture_for_every_encoding() {
    let want = Scene::load(&fixture()).unwrap();
    for (i, color) in ["rgb8", "bgr8", "rgba8", "bgra8"].iter().enumerate() {
        for depth in ["16UC1", "32FC1"] {
            let feed = CameraFeed {
                color_encoding: color.to_string(),
                depth_encoding: depth.into(),
                row_padding: if i % 2 == 1 { 8 } else { 0 },
                ..CameraFeed::default()
            };
            let (_dir, r) = capture(feed, 3.0).await;
            let got = r.unwrap_or_else(|e| panic!("{color} + {depth}: {e}"));
            assert_same_scene(&got, &want);
            assert!(got.meta.objects.is_empty());
            let source = got.meta.source.unwrap();
            assert!(source.contains(color) && source.contains(depth), "{source}");
            assert!(
                source.contains("tf base_link -> camera_link -> camera_color_optical_frame"),
                "{source}"
            );
        }
    }
}

/// A UR cell's tree (ur_description's `base_link -> base`, pi about z): the capture's
/// `camera_to_base` is in UR's Base, the frame the UR5e's arm file (and URScript)
/// poses are in, not in base_link; scene.json names the frame. Without the edge in the
/// tree the arm file's own edge is composed, to the same matrix.
#[tokio::test]
async fn a_ur_capture_is_in_the_arm_files_base_frame() {
    let want = Scene::load(&fixture()).unwrap();
    let t = t_base_link_ur_base().inverse();
    for (edge, chain) in [
        (
            true,
            "tf base -> base_link -> camera_link -> camera_color_optical_frame",
        ),
        (
            false,
            "tf base (arm file: base_link) -> camera_link -> camera_color_optical_frame",
        ),
    ] {
        let feed = CameraFeed {
            ur_base_edge: edge,
            ..CameraFeed::default()
        };
        let port = camera_server(&fixture(), feed, 0).await;
        let (_dir, r) = capture_from(camera_for(port, 3.0, "ur5e")).await;
        let got = r.unwrap();
        assert_same_scene_in(&got, &want, &t);
        assert_eq!(got.meta.base_frame.as_deref(), Some("base"));
        let source = got.meta.source.clone().unwrap();
        assert!(source.contains(chain), "{source}");
        assert_eq!(
            got.meta.base_frame_via.as_deref(),
            chain.strip_prefix("tf ")
        );
        // x and y change sign between base_link and UR's Base.
        let (g, f) = (got.t_base_cam.unwrap(), want.t_base_cam.unwrap());
        assert!((g.translation.x + f.translation.x).abs() < 1e-9);
        assert!((g.translation.y + f.translation.y).abs() < 1e-9);
        assert!((g.translation.z - f.translation.z).abs() < 1e-9);
    }
}

/// Depth only from before the colour image: the nearest is taken at the timeout.
#[tokio::test]
async fn depth_from_before_the_colour_image_is_paired_at_the_timeout() {
    let feed = CameraFeed {
        depths: vec![(-45.0, false), (-20.0, true)],
        ..CameraFeed::default()
    };
    let (_dir, r) = capture(feed, 0.5).await;
    assert_same_scene(&r.unwrap(), &Scene::load(&fixture()).unwrap());
}

#[tokio::test]
async fn out_of_sync_pairs_are_refused() {
    for depths in [vec![(80.0, true)], vec![(-120.0, true), (60.0, true)]] {
        let feed = CameraFeed {
            depths,
            ..CameraFeed::default()
        };
        let (_dir, r) = capture(feed, 2.0).await;
        let e = r.unwrap_err();
        assert_one_line(&e, &["ms apart", "50 ms tolerance", "pair_tolerance_ms"]);
    }
}

#[tokio::test]
async fn missing_topics_time_out_with_their_names() {
    let (_d, r) = capture(
        CameraFeed {
            publish_depth: false,
            ..CameraFeed::default()
        },
        0.4,
    )
    .await;
    assert_one_line(
        &r.unwrap_err(),
        &[
            "no depth image on /camera/camera/aligned_depth_to_color/image_raw within 0.4 s",
            "ros2 topic list",
        ],
    );
    let (_d, r) = capture(
        CameraFeed {
            publish_info: false,
            ..CameraFeed::default()
        },
        0.4,
    )
    .await;
    assert_one_line(
        &r.unwrap_err(),
        &["no camera info on /camera/camera/color/camera_info"],
    );
}

#[tokio::test]
async fn wrong_sizes_and_encodings_are_refused() {
    let cases = [
        (
            CameraFeed {
                depth_shrink_px: 8,
                ..CameraFeed::default()
            },
            "the colour image is 640x480 but the depth image is 632x472",
        ),
        (
            CameraFeed {
                info_width: Some(320),
                ..CameraFeed::default()
            },
            "the camera info says 320x480",
        ),
        (
            CameraFeed {
                color_encoding: "yuv422".into(),
                ..CameraFeed::default()
            },
            "colour encoding 'yuv422' is not supported",
        ),
        (
            CameraFeed {
                depth_encoding: "mono16".into(),
                ..CameraFeed::default()
            },
            "depth encoding 'mono16' is not supported (16UC1 in mm, 32FC1 in m)",
        ),
    ];
    for (feed, want) in cases {
        let (_d, r) = capture(feed, 2.0).await;
        assert_one_line(&r.unwrap_err(), &[want]);
    }
}

#[tokio::test]
async fn a_server_that_goes_away_mid_capture_is_one_line() {
    let (_d, r) = capture(
        CameraFeed {
            drop_after_color: true,
            ..CameraFeed::default()
        },
        3.0,
    )
    .await;
    let e = r.unwrap_err();
    assert_one_line(
        &e,
        &[
            "closed the connection during the capture",
            "still waiting for the depth image",
            "nothing was written",
        ],
    );
    // Nobody listening at all.
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = free.local_addr().unwrap().port();
    drop(free);
    let (_d, r) = capture_from(camera(port, 1.0)).await;
    assert_one_line(&r.unwrap_err(), &["cannot connect to ws://127.0.0.1:"]);
    // The cause as a type: a connect failure, naming the server tried.
    let e = camera(port, 1.0).capture().await.unwrap_err();
    assert!(
        matches!(&e.fault, CaptureFault::Connect { url, .. } if url.contains(&port.to_string())),
        "{e:?}"
    );
}

/// Without tf the frame is still a scene, without `camera_to_base`, and says so; with
/// a detections topic the boxes become the scene's labelled objects.
#[tokio::test]
async fn without_tf_no_camera_to_base_and_detections_become_objects() {
    let port = camera_server(
        &fixture(),
        CameraFeed {
            publish_tf: false,
            publish_detections: true,
            ..CameraFeed::default()
        },
        0,
    )
    .await;
    let mut cam = camera(port, 2.0);
    cam.detections_topic = Some(DETECTIONS_TOPIC.into());
    let frame = cam.capture().await.unwrap();
    assert!(frame.t_base_cam.is_none());
    assert!(
        frame
            .notes
            .iter()
            .any(|n| n.contains("no tf from base_link to 'camera_color_optical_frame'")),
        "{:?}",
        frame.notes
    );
    let want = Scene::load(&fixture()).unwrap();
    let got: Vec<_> = frame
        .objects
        .iter()
        .map(|o| (o.label.as_str(), o.bbox))
        .collect();
    let expected: Vec<_> = want
        .meta
        .objects
        .iter()
        .map(|o| (o.label.as_str(), o.bbox))
        .collect();
    assert_eq!(got, expected);
}

/// A folder that exists is never written into.
#[tokio::test]
async fn an_existing_folder_is_refused() {
    let port = camera_server(&fixture(), CameraFeed::default(), 0).await;
    let frame = camera(port, 2.0).capture().await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("taken");
    std::fs::create_dir(&out).unwrap();
    let e = write_frame(&frame, &out).unwrap_err();
    assert!(
        matches!(&e, WriteError::Exists(f) if f.ends_with("taken")),
        "{e}"
    );
    assert!(e.to_string().contains("already exists"), "{e}");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(left.len(), 1, "{left:?}");
}

/// `qwengrasp capture --camera URL OUT`, then `plan` on OUT as on any scene; a capture
/// that fails exits non-zero with one line and no folder.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_capture_command_writes_a_scene_that_plan_plans_on() {
    let port = camera_server(&fixture(), CameraFeed::default(), 0).await;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("frame");
    let bin = env!("CARGO_BIN_EXE_qwengrasp");
    let home = dir.path().to_path_buf();
    let run = |args: Vec<String>| {
        let home = home.clone();
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(bin)
                .args(&args)
                .env_remove("QWENGRASP_CONFIG")
                .env("XDG_CONFIG_HOME", &home)
                .output()
                .unwrap()
        })
    };
    let url = format!("rosbridge://127.0.0.1:{port}");
    let o = run(vec![
        "capture".into(),
        "--camera".into(),
        url.clone(),
        out.display().to_string(),
    ])
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout
            .contains("640x480, colour rgb8, depth 16UC1 -10.0 ms from it, camera_to_base from tf"),
        "{stdout}"
    );
    // The default arm is the UR5e: the capture is in UR's Base (the tree's base_link
    // turned pi about z, composed from the arm file since the tree lacks `base`).
    let captured = Scene::load(&out).unwrap();
    assert_same_scene_in(
        &captured,
        &Scene::load(&fixture()).unwrap(),
        &t_base_link_ur_base().inverse(),
    );
    assert_eq!(captured.meta.base_frame.as_deref(), Some("base"));
    // The red box of synth-table-three, planned on the capture as on the fixture.
    let plan = |scene: &Path| {
        run(vec![
            "plan".into(),
            scene.display().to_string(),
            "--box".into(),
            "375,202,446,294".into(),
            "--json".into(),
            // The network's frame is the base frame (its z-up input), and this
            // capture's base (UR's Base) is a half turn from the fixture's: the learned
            // planner, the default once it is set up, sees the cloud turned and
            // proposes other grasps. The geometric planner reads only "up".
            "--planner".into(),
            "geometric".into(),
        ])
    };
    let on_capture = plan(&out).await.unwrap();
    let on_fixture = plan(&fixture()).await.unwrap();
    assert!(on_capture.status.success());
    let a: serde_json::Value = serde_json::from_slice(&on_capture.stdout).unwrap();
    let b: serde_json::Value = serde_json::from_slice(&on_fixture.stdout).unwrap();
    assert!(a["grasp"].is_object(), "{a}");
    assert_eq!(a["grasp"], b["grasp"]);
    assert_eq!(a["base_frame"], "scene");
    // A capture that fails: one line, non-zero, nothing written.
    let out2 = dir.path().join("frame2");
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let dead = free.local_addr().unwrap().port();
    drop(free);
    let o = run(vec![
        "capture".into(),
        "--camera".into(),
        format!("rosbridge://127.0.0.1:{dead}"),
        out2.display().to_string(),
    ])
    .await
    .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("cannot connect"), "{stderr}");
    assert!(!out2.exists());
}
