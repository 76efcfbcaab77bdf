//! The Rerun log from the headless commands, as a user runs them: `ask`/`plan` with
//! `--rerun save=FILE.rrd` read back with rerun's query engine and checked with the
//! `rerun rrd verify` of rerun-sdk 0.36.3; `--rerun off` writes nothing; a bad sink is
//! one clear line; a viewer that cannot be reached does not hold the log's close.

mod common {
    pub mod rrd;
}
use common::rrd;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use qwengrasp::scene::Scene;
use qwengrasp::viz::{RerunSink, Viz};

fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_qwengrasp"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/scenes")
        .join(name)
}

/// Runs the binary with a private state folder; (status ok, stdout, stderr).
fn run(args: &[&str], state: &Path) -> (bool, String, String) {
    let out = Command::new(bin())
        .args(args)
        .env("XDG_STATE_HOME", state)
        .env("XDG_CONFIG_HOME", state.join("no-config"))
        .env_remove("QWENGRASP_CONFIG")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The `rerun` command of rerun-sdk (`pip install rerun-sdk==0.36.3`): `$RERUN_BIN` (the
/// bundled binary itself, so a test can stop the process it started), else `rerun` on
/// PATH. `.ci/run` installs it and sets QWENGRASP_REQUIRE_RERUN_CLI=1,
/// so there a missing CLI fails the test instead of skipping the check.
fn rerun_cli() -> Option<PathBuf> {
    let found = std::env::var_os("RERUN_BIN")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("PATH").and_then(|p| {
                std::env::split_paths(&p)
                    .map(|d| d.join("rerun"))
                    .find(|c| c.is_file())
            })
        });
    if found.is_none() {
        assert!(
            std::env::var_os("QWENGRASP_REQUIRE_RERUN_CLI").is_none(),
            "the rerun CLI is required here: pip install rerun-sdk==0.36.3"
        );
        eprintln!(
            "rerun CLI not found: `rerun rrd verify` not run (pip install rerun-sdk==0.36.3)"
        );
    }
    found
}

fn verify(rrd_path: &Path) {
    let Some(cli) = rerun_cli() else { return };
    let out = Command::new(cli)
        .args(["rrd", "verify"])
        .arg(rrd_path)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rerun rrd verify rejected {}:\n{}\n{}",
        rrd_path.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn ask_and_check(scene: &Path, instruction: &str, label: &str) {
    let state = tempfile::tempdir().unwrap();
    let rrd_path = state.path().join("ask.rrd");
    let sink = format!("save={}", rrd_path.display());
    let (ok, stdout, stderr) = run(
        &[
            "ask",
            scene.to_str().unwrap(),
            instruction,
            "--offline",
            "--json",
            "--rerun",
            &sink,
        ],
        state.path(),
    );
    assert!(ok, "ask failed: {stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["kind"], "grasp", "{v}");
    let b: Vec<f32> = v["box"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect();
    let log = rrd::read(&rrd_path);
    rrd::assert_scene_and_grasp_logged(&log);
    assert!(rrd::has(
        &log,
        "world/grasp/chosen",
        rerun::LineStrips3D::descriptor_labels().component
    ));
    let rows = rrd::boxes(&log, "world/camera/image/detections");
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_eq!(rows[0].turn, 1);
    assert_eq!(
        rows[0].boxes,
        vec![([b[0], b[1], b[2], b[3]], format!("{label} · grasp"))]
    );
    // The chosen grasp's label is the plan's score and width.
    let g = &v["plan"]["grasp"];
    let chat = rrd::texts(&log, "chat");
    let want = format!(
        "score {:.2} · width {:.1} mm",
        g["score"].as_f64().unwrap(),
        g["width"].as_f64().unwrap() * 1e3
    );
    assert!(
        chat.iter().any(|(_, s)| s.contains(&want)),
        "no '{want}' in {chat:#?}"
    );
    // Frames: the approach arrow ends at the grasp, which is where the logged camera pose
    // puts the plan's camera-frame grasp in the log's world frame (the scene's base frame
    // when it has camera_to_base: then that is the plan's grasp_base), and the logged
    // cloud has the target's surface within 2 cm of it.
    let tip = rrd::arrow_tip(&log, "world/grasp/chosen/approach").expect("approach arrow");
    let want = g_world(&log, &v["plan"]);
    assert!(d(tip, want) < 1e-4, "arrow tip {tip:?} vs grasp {want:?}");
    let look = rrd::blueprint_look_target(&rrd_path).expect("an eye in the blueprint");
    assert!(
        d(look, want) < 1e-4,
        "eye looks at {look:?}, grasp {want:?}"
    );
    let nearest = rrd::points(&log, "world/points")
        .iter()
        .map(|p| d(*p, want))
        .fold(f64::INFINITY, f64::min);
    assert!(
        nearest < 0.02,
        "nearest logged point {nearest} m from the grasp"
    );
    verify(&rrd_path);
}

fn d(a: [f32; 3], b: [f64; 3]) -> f64 {
    ((a[0] as f64 - b[0]).powi(2) + (a[1] as f64 - b[1]).powi(2) + (a[2] as f64 - b[2]).powi(2))
        .sqrt()
}

/// The log's camera pose in its world frame (`world/camera` on the last turn).
fn t_world_cam(log: &rrd::Rrd) -> Isometry3<f64> {
    let (t, q) = rrd::transform(log, "world/camera").expect("a camera pose");
    Isometry3::from_parts(
        Translation3::new(t[0] as f64, t[1] as f64, t[2] as f64),
        UnitQuaternion::from_quaternion(Quaternion::new(
            q[3] as f64,
            q[0] as f64,
            q[1] as f64,
            q[2] as f64,
        )),
    )
}

fn position(g: &serde_json::Value) -> [f64; 3] {
    let p: Vec<f64> = g["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    [p[0], p[1], p[2]]
}

/// The chosen grasp's position in the log's world frame: the plan's camera-frame grasp
/// through the logged camera pose; equal to `grasp_base` when the plan has it.
fn g_world(log: &rrd::Rrd, plan: &serde_json::Value) -> [f64; 3] {
    let [x, y, z] = position(&plan["grasp"]);
    let w = t_world_cam(log) * Point3::new(x, y, z);
    if plan["grasp_base"].is_object() {
        let b = position(&plan["grasp_base"]);
        let gap = d([w.x as f32, w.y as f32, w.z as f32], b);
        assert!(gap < 1e-4, "world {w:?} vs grasp_base {b:?}");
    }
    [w.x, w.y, w.z]
}

#[test]
fn ask_offline_saves_a_recording_that_reads_back_and_verifies() {
    ask_and_check(
        &fixture("synth-table-three"),
        "give me the red box",
        "red box",
    );
}

/// The issue's own command, on the real scene of ../shared when it is there.
#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn ask_blue_mug_recording_verifies() {
    let scene = shared::shared("data/scenes/6dof-blue-mug");
    ask_and_check(&scene, "give me the blue mug", "blue mug");
}

#[test]
fn plan_saves_the_box_and_grasps() {
    let state = tempfile::tempdir().unwrap();
    let rrd_path = state.path().join("plan.rrd");
    let sink = format!("save={}", rrd_path.display());
    let scene = fixture("synth-table-three");
    let (ok, _, stderr) = run(
        &[
            "plan",
            scene.to_str().unwrap(),
            "--box",
            "375,202,446,294",
            "--json",
            "--rerun",
            &sink,
        ],
        state.path(),
    );
    assert!(ok, "{stderr}");
    let log = rrd::read(&rrd_path);
    let rows = rrd::boxes(&log, "world/camera/image/detections");
    assert_eq!(
        rows[0].boxes,
        vec![([375.0, 202.0, 446.0, 294.0], "box · grasp".to_string())]
    );
    assert!(log.entities.contains("world/grasp/chosen"));
}

/// `--rerun off` (the default of the headless commands) writes no recording anywhere.
#[test]
fn plan_and_ask_default_to_no_log() {
    let state = tempfile::tempdir().unwrap();
    let scene = fixture("synth-table-three");
    let s = scene.to_str().unwrap();
    assert!(run(&["plan", s, "--box", "375,202,446,294"], state.path()).0);
    assert!(
        run(
            &["ask", s, "give me the red box", "--offline"],
            state.path()
        )
        .0
    );
    assert!(
        run(
            &["plan", s, "--box", "375,202,446,294", "--rerun", "off"],
            state.path()
        )
        .0
    );
    let files: Vec<_> = walk(state.path());
    assert!(
        files
            .iter()
            .all(|p| p.extension().is_none_or(|e| e != "rrd")),
        "{files:?}"
    );
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn bad_sinks_are_one_clear_line() {
    let state = tempfile::tempdir().unwrap();
    let scene = fixture("synth-table-three");
    let s = scene.to_str().unwrap();
    let (ok, _, err) = run(
        &["plan", s, "--box", "375,202,446,294", "--rerun", "viewer"],
        state.path(),
    );
    assert!(!ok);
    assert!(err.contains("not a Rerun sink"), "{err}");
    let missing = state.path().join("no/such/dir/x.rrd");
    let (ok, _, err) = run(
        &[
            "plan",
            s,
            "--box",
            "375,202,446,294",
            "--rerun",
            &format!("save={}", missing.display()),
        ],
        state.path(),
    );
    assert!(!ok, "writing into a missing folder must fail");
    assert!(err.contains("cannot write the Rerun recording"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // spawn with no viewer to start: one line saying how to get it.
    let out = Command::new(bin())
        .args(["plan", s, "--box", "375,202,446,294", "--rerun", "spawn"])
        .env("PATH", state.path().join("empty"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("no `rerun` on PATH") && err.contains("pip install rerun-sdk==0.36.3"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// A gRPC sink with nothing listening: logging never blocks the caller, and the close
/// gives up within its bound.
#[test]
fn unreachable_viewer_never_blocks() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let viz = Viz::open(
        &RerunSink::Connect(format!("rerun+http://127.0.0.1:{port}/proxy")),
        || unreachable!(),
    )
    .unwrap();
    let scene = Scene::load(&fixture("synth-table-three")).unwrap();
    let color = Arc::new(scene.load_color().unwrap());
    let scene = Arc::new(scene);
    let t0 = Instant::now();
    for i in 0..5 {
        viz.scene(i, scene.clone(), color.clone());
        viz.turn(i as u64 + 1, "give me the red box");
    }
    let sent = t0.elapsed();
    assert!(sent < Duration::from_millis(100), "logging took {sent:?}");
    let t1 = Instant::now();
    viz.close(Duration::from_millis(500));
    let closed = t1.elapsed();
    assert!(closed < Duration::from_secs(1), "close took {closed:?}");
}

/// A real gRPC sink: `rerun --save FILE --port P` (rerun-sdk's CLI, which listens like a
/// viewer and writes what it receives) takes `ask --rerun connect=127.0.0.1:P`.
#[ignore = "needs the rerun CLI (pip install rerun-sdk==0.36.3; .ci/run installs it and runs it)"]
#[test]
fn connect_streams_to_a_listening_rerun() {
    let cli = rerun_cli().expect("the rerun CLI: pip install rerun-sdk==0.36.3, or set RERUN_BIN");
    let dir = tempfile::tempdir().unwrap();
    let got = dir.path().join("received.rrd");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut server = Command::new(cli)
        .arg("--save")
        .arg(&got)
        .args(["--port", &port.to_string()])
        .env("RERUN_ANALYTICS", "0")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "rerun did not listen"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let scene = fixture("synth-table-three");
    let (ok, _, err) = run(
        &[
            "ask",
            scene.to_str().unwrap(),
            "give me the red box",
            "--offline",
            "--rerun",
            &format!("connect=127.0.0.1:{port}"),
        ],
        dir.path(),
    );
    assert!(ok, "{err}");
    // The server writes what it receives as it comes (no footer until it stops): read
    // the file until the grasp's box is in it.
    let t1 = Instant::now();
    let (log, rows) = loop {
        if let Ok(log) = rrd::try_read(&got) {
            let rows = rrd::boxes(&log, "world/camera/image/detections");
            if !rows.is_empty() && log.entities.contains("world/grasp/chosen") {
                break (log, rows);
            }
        }
        assert!(
            t1.elapsed() < Duration::from_secs(15),
            "the listening rerun did not receive the grasp"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let _ = server.kill();
    let _ = server.wait();
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_eq!(rows[0].boxes[0].1, "red box · grasp");
    assert!(log.entities.contains("world/grasp/chosen"));
}

/// `ask ... --json --rerun save=F.rrd | head -c 300` and the same for `plan`: the reader
/// closes stdout before the command writes. The command ends quietly (status 0, nothing
/// on stderr, no panic) and its recording is complete: it reads back with the grasp and
/// `rerun rrd verify` accepts it.
#[test]
fn a_closed_stdout_ends_quietly_and_the_recording_is_complete() {
    let scene = fixture("synth-table-three");
    let s = scene.to_str().unwrap();
    for (name, args) in [
        (
            "ask",
            vec!["ask", s, "give me the red box", "--offline", "--json"],
        ),
        (
            "plan",
            vec!["plan", s, "--box", "375,202,446,294", "--json"],
        ),
        ("plan summary", vec!["plan", s, "--box", "375,202,446,294"]),
    ] {
        let state = tempfile::tempdir().unwrap();
        let rrd_path = state.path().join("out.rrd");
        let sink = format!("save={}", rrd_path.display());
        let mut child = Command::new(bin())
            .args(&args)
            .args(["--rerun", &sink])
            .env("XDG_STATE_HOME", state.path())
            .env("XDG_CONFIG_HOME", state.path().join("no-config"))
            .env_remove("QWENGRASP_CONFIG")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // The reader goes away before the command has planned anything.
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{name}: {:?} {err}", out.status);
        assert!(err.trim().is_empty(), "{name}: stderr {err}");
        let log = rrd::read(&rrd_path);
        rrd::assert_scene_and_grasp_logged(&log);
        verify(&rrd_path);
    }
}

/// A scene without `camera_to_base` (the fixture with it taken out): from its plan on,
/// the log's world frame is the base frame the plan was made in, the one the confirm
/// card shows (the session's `propose` asked in-process on the same box gives the very
/// camera pose the log holds), z up from the fitted table and labelled as assumed; the
/// table's points lie at z = 0 and the approach arrow ends at the grasp.
#[test]
fn a_scene_without_camera_to_base_is_logged_in_the_assumed_base_frame() {
    let state = tempfile::tempdir().unwrap();
    let src = fixture("synth-table-three");
    let dir = state.path().join("uncalibrated");
    std::fs::create_dir_all(&dir).unwrap();
    for f in ["color.png", "depth.png", "mask.png"] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("scene.json")).unwrap()).unwrap();
    meta.as_object_mut().unwrap().remove("camera_to_base");
    std::fs::write(dir.join("scene.json"), meta.to_string()).unwrap();

    let rrd_path = state.path().join("assumed.rrd");
    let sink = format!("save={}", rrd_path.display());
    let (ok, stdout, stderr) = run(
        &[
            "ask",
            dir.to_str().unwrap(),
            "give me the red box",
            "--offline",
            "--json",
            "--rerun",
            &sink,
        ],
        state.path(),
    );
    assert!(ok, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(v["plan"]["base_frame"], "assumed", "{v}");
    let b: Vec<u32> = v["box"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as u32)
        .collect();

    // The frame the confirm card shows for this box: the session's own value.
    let scene = Scene::load(&dir).unwrap();
    let ctx =
        qwengrasp::session::ArmContext::from_config(&qwengrasp::config::AppConfig::default(), None)
            .unwrap();
    let bbox = qwengrasp::scene::PixelBox::from([b[0], b[1], b[2], b[3]]);
    let proposal = qwengrasp::session::propose(&scene, bbox, &ctx, 1).unwrap();
    let base = proposal.base.expect("an assumed base frame");
    assert!(base.source.is_assumed());

    let log = rrd::read(&rrd_path);
    let logged = t_world_cam(&log);
    let dt = (logged.translation.vector - base.t_base_cam.translation.vector).norm();
    let dr = logged.rotation.angle_to(&base.t_base_cam.rotation);
    assert!(
        dt < 1e-5 && dr < 1e-5,
        "logged {logged:?} vs the card's {base:?}"
    );
    assert_eq!(
        rrd::view_coordinates(&log, "world"),
        Some(rerun::components::ViewCoordinates::RIGHT_HAND_Z_UP)
    );
    let labels = rrd::texts_of(
        &log,
        "world/frame",
        rerun::Arrows3D::descriptor_labels().component,
    );
    assert!(
        labels.iter().any(|(_, l)| l.contains("ASSUMED")),
        "{labels:?}"
    );
    // The table stands level: most of the cloud lies within 5 mm of z = 0.
    let pts = rrd::points(&log, "world/points");
    let level = pts.iter().filter(|p| p[2].abs() < 0.005).count();
    assert!(
        level * 2 > pts.len(),
        "{level} of {} points at table height",
        pts.len()
    );
    let tip = rrd::arrow_tip(&log, "world/grasp/chosen/approach").expect("approach arrow");
    let want = g_world(&log, &v["plan"]);
    assert!(d(tip, want) < 1e-4, "arrow tip {tip:?} vs grasp {want:?}");
    // The 3D view opens looking at the grasp (the blueprint's eye).
    let look = rrd::blueprint_look_target(&rrd_path).expect("an eye in the blueprint");
    assert!(
        d(look, want) < 1e-4,
        "eye looks at {look:?}, grasp {want:?}"
    );
    verify(&rrd_path);
}

#[path = "common/shared.rs"]
mod shared;

/// A frame without labels: `ask --rerun` logs the marks as their own entity, a
/// segmentation image at `world/camera/image/marks` (class id = mark number) and the
/// boxes at `world/camera/image/marks/boxes` labelled with number, colour and shape,
/// the same marks `ask --json` lists; `rerun rrd verify` accepts the file.
#[test]
fn marks_of_a_frame_without_labels_are_logged_as_their_own_entity() {
    let state = tempfile::tempdir().unwrap();
    let rrd_path = state.path().join("marks.rrd");
    let sink = format!("save={}", rrd_path.display());
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/unlabelled/scene_001");
    let (ok, stdout, stderr) = run(
        &[
            "ask",
            scene.to_str().unwrap(),
            "grab number 4",
            "--offline",
            "--json",
            "--rerun",
            &sink,
        ],
        state.path(),
    );
    assert!(ok, "ask failed: {stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    let marks = v["marks"].as_array().expect("marks");
    let log = rrd::read(&rrd_path);
    assert!(rrd::has(
        &log,
        "world/camera/image/marks",
        rerun::SegmentationImage::descriptor_buffer().component
    ));
    let rows = rrd::boxes(&log, "world/camera/image/marks/boxes");
    assert_eq!(rows.len(), 1, "{rows:?}");
    let logged = &rows[0].boxes;
    assert_eq!(logged.len(), marks.len());
    for (m, (b, label)) in marks.iter().zip(logged) {
        let want: Vec<f32> = m["box"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        assert_eq!(b.to_vec(), want, "{label}");
        assert!(
            label.starts_with(&format!("{} {} ", m["mark"], m["colour"].as_str().unwrap())),
            "{label} vs {m}"
        );
    }
    // The grasp's box is mark 4's.
    let det = rrd::boxes(&log, "world/camera/image/detections");
    assert_eq!(det[0].boxes[0].0.to_vec(), logged[3].0.to_vec());
    verify(&rrd_path);
}
