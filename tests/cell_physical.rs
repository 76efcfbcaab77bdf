//! A cell per backend, end to end and physical: a UR cell's camera (rosbridge, the tf
//! tree ur_description publishes: `base_link -> base` turned pi about z, and an
//! eye-to-hand `base_link -> camera_link`) is captured, the red box of
//! `synth-table-three` planned on the capture as the terminal plans its card, and the
//! card's motion sent to each backend's stand-in controller. Each stand-in keeps its
//! vendor's conventions, written from their documents, not from this crate's code:
//!
//! * URScript (the URScript manual: `set_tcp(pose)` sets the active TCP, `movel(pose)`
//!   moves the active TCP to `pose` in the Base frame, `movej(q)` moves the joints; the
//!   flange follows from UR's DH table, typed here from UR's article, and Base is
//!   base_link turned pi about z, ur_description's `base_link-base_fixed_joint`);
//! * b-CAP (`Robot_Change("ToolN")` selects the tool, N = 0 the flange; `Robot_Move`
//!   with `P(x, y, z, rx, ry, rz)` in mm/degrees moves the active tool, `J(...)` the
//!   joints, in degrees);
//! * rosbridge (a `PoseStamped` in `header.frame_id`; the bridge node is told whose
//!   pose it is: the flange `tool0` or the TCP).
//!
//! The physical jaw is the controller's flange times the mount of the arm file (the
//! gripper's TCP 0.15 m along tool0 z), put into the world through base_link's pose
//! there (turned 150 degrees and moved); it must lie within 1 mm / 0.5 degrees of the
//! planned grasp in the world, the camera's grasp through the tree's base_link.

#[path = "common/card.rs"]
mod card;
#[path = "common/fake_bcap.rs"]
mod fake_bcap;
#[path = "common/rosbridge_server.rs"]
mod rosbridge_server;

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::arm::bcap::{Variant, func};
use qwengrasp::arm::{ArmModel, ArmSettings, MotionPlan, urscript};
use qwengrasp::camera::{CameraSettings, write_frame};
use qwengrasp::scene::Scene;
use qwengrasp::tui::card::PlannedGrasp;
use regex::Regex;
use serde_json::Value;
use tokio::sync::mpsc::unbounded_channel;
use tokio_util::sync::CancellationToken;

use fake_bcap::{FakeConfig, FakeController};
use rosbridge_server::{CameraFeed, camera_server, cell_node};

const PI: f64 = std::f64::consts::PI;

fn fixture() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three")
}

/// base_link in the world: turned 150 degrees about z and moved.
fn t_world_base_link() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.31, -0.12, 0.02),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 150f64.to_radians()),
    )
}

/// UR's Base in base_link (ur_description, base_link-base_fixed_joint: rpy 0 0 pi).
fn t_base_link_ur_base() -> Isometry3<f64> {
    Isometry3::rotation(Vector3::z() * PI)
}

/// The UR5e's flange (tool0) from its joints: UR's DH article, UR5e table
/// (a, d, alpha), T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i), in UR's Base frame.
fn ur5e_fk_flange(q: &[f64]) -> Isometry3<f64> {
    let a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
    let d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
    let alpha = [PI / 2.0, 0.0, 0.0, PI / 2.0, -PI / 2.0, 0.0];
    let mut t = Isometry3::identity();
    for i in 0..6 {
        t = t
            * Isometry3::rotation(Vector3::z() * q[i])
            * Isometry3::translation(a[i], 0.0, d[i])
            * Isometry3::rotation(Vector3::x() * alpha[i]);
    }
    t
}

/// The gripper on the flange as the arm file describes the hardware.
fn mount() -> Isometry3<f64> {
    ArmModel::builtin("ur5e").unwrap().gripper.t_flange_tcp
}

/// The grasp frame in the world, with the turned twin (a parallel jaw's grasp is the
/// same turned pi about its approach axis).
fn planned_world(card: &PlannedGrasp, t_base_link_cam: &Isometry3<f64>) -> Isometry3<f64> {
    let g = &card.plan_json["grasp"];
    let p: Vec<f64> = g["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let r: Vec<Vec<f64>> = g["rotation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| {
            row.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        })
        .collect();
    let m = Matrix3::from_fn(|i, j| r[i][j]);
    let t_cam_grasp = Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
    );
    t_world_base_link() * t_base_link_cam * t_cam_grasp
}

fn assert_jaw(jaw_world: &Isometry3<f64>, want_world: &Isometry3<f64>, what: &str) {
    let dp = (jaw_world.translation.vector - want_world.translation.vector).norm();
    let turned = want_world * Isometry3::rotation(Vector3::z() * PI);
    let da = jaw_world
        .rotation
        .angle_to(&want_world.rotation)
        .min(jaw_world.rotation.angle_to(&turned.rotation))
        .to_degrees();
    eprintln!(
        "{what}: jaw {:.2} mm, {:.3} deg from the planned grasp",
        dp * 1e3,
        da
    );
    assert!(
        dp < 1e-3 && da < 0.5,
        "{what}: jaw {dp:e} m, {da} deg off the planned grasp"
    );
}

/// The UR cell's camera captured into the UR5e's frame, and the base_link -> camera
/// transform the tree published (the fixture's camera_to_base).
async fn captured() -> (tempfile::TempDir, Scene, Isometry3<f64>) {
    let port = camera_server(
        &fixture(),
        CameraFeed {
            ur_base_edge: true,
            ..CameraFeed::default()
        },
        0,
    )
    .await;
    let cam = CameraSettings {
        url: format!("rosbridge://127.0.0.1:{port}"),
        ..CameraSettings::default()
    }
    .camera(&ArmModel::builtin("ur5e").unwrap().base_frame)
    .unwrap()
    .unwrap();
    let frame = cam.capture().await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let scene = write_frame(&frame, &dir.path().join("live")).unwrap();
    let t_base_link_cam = Scene::load(&fixture()).unwrap().t_base_cam.unwrap();
    (dir, scene, t_base_link_cam)
}

/// The card planned on `scene` for the backend `s` names, connected, and its motion
/// executed against that backend's stand-in.
async fn executed(s: &ArmSettings, scene: &Scene) -> (PlannedGrasp, MotionPlan) {
    let arm = qwengrasp::arm::connect::open(s).unwrap();
    arm.connect_and_identify().await.unwrap();
    let card = card::card_on(&arm, s, scene);
    let m = card.motion.clone().expect("reachable");
    let (tx, _ev) = unbounded_channel();
    arm.execute(m.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    (card, m)
}

fn settings(url: &str) -> ArmSettings {
    ArmSettings {
        url: url.into(),
        model: "ur5e".into(),
        ..ArmSettings::default()
    }
}

fn pose_of(n: &[f64]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(n[0], n[1], n[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(n[3], n[4], n[5])),
    )
}

/// URScript: what a UR controller does with the program, move by move: the flange
/// pose (Base frame) of each move, and the index of the move before the gripper close.
fn ur_controller(program: &str, close_line: &str) -> (Vec<Isometry3<f64>>, usize) {
    let nums = |t: &str| -> Vec<f64> { t.split(',').map(|x| x.trim().parse().unwrap()).collect() };
    let set_tcp = Regex::new(r"^set_tcp\(p\[([^\]]*)\]\)$").unwrap();
    let movel = Regex::new(r"^movel\(p\[([^\]]*)\].*\)$").unwrap();
    let movej = Regex::new(r"^movej\(\[([^\]]*)\].*\)$").unwrap();
    // The active TCP is the flange until the program sets one.
    let mut tcp = Isometry3::identity();
    let (mut flanges, mut grasp) = (Vec::new(), None);
    for l in program.lines().map(str::trim) {
        if let Some(c) = set_tcp.captures(l) {
            tcp = pose_of(&nums(&c[1]));
        } else if let Some(c) = movel.captures(l) {
            flanges.push(pose_of(&nums(&c[1])) * tcp.inverse());
        } else if let Some(c) = movej.captures(l) {
            flanges.push(ur5e_fk_flange(&nums(&c[1])));
        } else if l == close_line {
            grasp = Some(flanges.len() - 1);
        }
    }
    (flanges, grasp.expect("a gripper close"))
}

/// URScript: the program the UR backend sends for the card, run by the controller
/// above: the jaw at the grasp (and at the pre-grasp, a joint move) where the plan says.
#[tokio::test]
async fn urscript_jaw_reaches_the_planned_grasp_in_the_world() {
    let (_dir, scene, t_bl_cam) = captured().await;
    let mut s = settings("urscript://127.0.0.1:1");
    s.urscript.gripper_open = "qg_open({width_mm})".into();
    s.urscript.gripper_close = "qg_close({width_mm})".into();
    let arm = qwengrasp::arm::connect::open(&s).unwrap();
    let card = card::card_on(&arm, &s, &scene);
    let m = card.motion.clone().expect("reachable");
    let ur = urscript::UrScriptArm::from_settings(
        "127.0.0.1",
        1,
        qwengrasp::arm::connect::planning_for(&s.url.parse().unwrap(), &s).unwrap(),
        &s.urscript,
    )
    .unwrap();
    let program = ur.script(&m).unwrap();
    assert!(program.contains("set_tcp(p["), "{program}");
    let close = format!("qg_close({:.3})", m.width_m * 1e3);
    let (flanges, at) = ur_controller(&program, &close);
    assert_eq!(flanges.len(), 3, "pre-grasp, grasp, lift: {program}");
    let to_world =
        |flange: &Isometry3<f64>| t_world_base_link() * t_base_link_ur_base() * flange * mount();
    assert_jaw(
        &to_world(&flanges[at]),
        &planned_world(&card, &t_bl_cam),
        "urscript grasp",
    );
    // The pre-grasp joint move puts the jaw on the approach, 0.1 m back.
    let pre_world = t_world_base_link() * t_base_link_ur_base() * m.pre_grasp;
    assert_jaw(
        &to_world(&flanges[0]),
        &pre_world,
        "urscript pre-grasp (movej)",
    );
    // Without set_tcp the flange would go to the grasp pose: the jaw 0.15 m beyond.
    let bare = program
        .lines()
        .filter(|l| !l.contains("set_tcp"))
        .collect::<Vec<_>>()
        .join("\n");
    let (f, at) = ur_controller(&bare, &close);
    let off = (to_world(&f[at]).translation.vector
        - planned_world(&card, &t_bl_cam).translation.vector)
        .norm();
    assert!(off > 0.1, "the check sees a missing set_tcp ({off} m)");
}

/// `P(x, y, z, rx, ry, rz)` in mm/degrees (rx, ry, rz: roll, pitch, yaw about the
/// fixed base axes, as the backend's documentation states it), or `J(...)` in degrees.
fn bcap_target(text: &str) -> (char, Vec<f64>) {
    let kind = text.chars().next().unwrap();
    let nums = text[2..text.len() - 1]
        .split(',')
        .map(|t| t.trim().parse().unwrap())
        .collect();
    (kind, nums)
}

/// b-CAP with tool 0 (flange poses) and with tool 2 (defined on the controller as the
/// arm file's TCP): the jaw at the grasp, where the plan says, in the world.
#[tokio::test]
async fn bcap_jaw_reaches_the_planned_grasp_in_the_world() {
    let (_dir, scene, t_bl_cam) = captured().await;
    for tool in [0u32, 2] {
        let fake = FakeController::start(FakeConfig {
            joints_deg: fake_bcap::home_deg("ur5e"),
            ..FakeConfig::default()
        })
        .await
        .unwrap();
        let mut s = settings(&format!("bcap://{}", fake.addr()));
        s.bcap.tool = tool;
        let (card, m) = executed(&s, &scene).await;
        // The controller: the active tool, then each move's flange.
        let tcp_of_tool = |n: u32| {
            if n == 0 {
                Isometry3::identity()
            } else {
                mount()
            }
        };
        let mut active = Isometry3::identity();
        let mut selected = None;
        let mut flanges = Vec::new();
        let mut close_after = None;
        let model = ArmModel::builtin("ur5e").unwrap();
        for r in fake.received() {
            let a = &r.packet.args;
            match r.packet.id {
                func::ROBOT_CHANGE => {
                    let name = a[1].as_str().unwrap();
                    let n: u32 = name.strip_prefix("Tool").unwrap().parse().unwrap();
                    active = tcp_of_tool(n);
                    selected = Some(n);
                }
                func::ROBOT_MOVE => {
                    let (kind, v) = bcap_target(a[2].as_str().unwrap());
                    flanges.push(match kind {
                        'P' => {
                            let t = Isometry3::from_parts(
                                Translation3::new(v[0] / 1e3, v[1] / 1e3, v[2] / 1e3),
                                UnitQuaternion::from_euler_angles(
                                    v[3].to_radians(),
                                    v[4].to_radians(),
                                    v[5].to_radians(),
                                ),
                            );
                            t * active.inverse()
                        }
                        'J' => {
                            let q: Vec<f64> = v.iter().map(|d| d.to_radians()).collect();
                            model.fk_flange(&q)
                        }
                        k => panic!("move target {k}"),
                    });
                }
                func::ROBOT_EXECUTE
                    if a[1].as_str() == Some("HandMoveA")
                        && matches!(&a[2], Variant::ArrayVariant(v) if matches!(v[0], Variant::R8(w) if (w - m.width_m * 1e3).abs() < 1e-9)) =>
                {
                    close_after = Some(flanges.len() - 1);
                }
                _ => {}
            }
        }
        assert_eq!(
            selected,
            Some(tool),
            "Robot_Change Tool{tool} before the moves"
        );
        assert_eq!(flanges.len(), 3);
        let at = close_after.expect("HandMoveA close");
        let to_world =
            |f: &Isometry3<f64>| t_world_base_link() * t_base_link_ur_base() * f * mount();
        assert_jaw(
            &to_world(&flanges[at]),
            &planned_world(&card, &t_bl_cam),
            &format!("b-CAP tool {tool} grasp"),
        );
        let pre_world = t_world_base_link() * t_base_link_ur_base() * m.pre_grasp;
        assert_jaw(
            &to_world(&flanges[0]),
            &pre_world,
            &format!("b-CAP tool {tool} pre-grasp (J)"),
        );
    }
}

/// rosbridge, poses of the flange (`pose_of = "flange"`) and of the TCP: the node
/// moves the named frame to the PoseStamped in its frame_id (base_link): the jaw at the
/// grasp, where the plan says, in the world.
#[tokio::test]
async fn rosbridge_jaw_reaches_the_planned_grasp_in_the_world() {
    let (_dir, scene, t_bl_cam) = captured().await;
    for flange in [true, false] {
        let (port, mut node) = cell_node("succeeded").await;
        let mut s = settings(&format!("rosbridge://127.0.0.1:{port}"));
        if flange {
            s.rosbridge.pose_of = qwengrasp::arm::rosbridge::PoseOf::Flange;
        }
        let (card, _) = executed(&s, &scene).await;
        let msg = loop {
            let v = node.recv().await.unwrap();
            if v["op"] == "publish" && v["topic"] == "/qwengrasp/grasp_pose" {
                break v["msg"].clone();
            }
        };
        assert_eq!(msg["header"]["frame_id"], "base_link");
        let f = |v: &Value| v.as_f64().unwrap();
        let (p, o) = (&msg["pose"]["position"], &msg["pose"]["orientation"]);
        let t_bl_pose = Isometry3::from_parts(
            Translation3::new(f(&p["x"]), f(&p["y"]), f(&p["z"])),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f(&o["w"]),
                f(&o["x"]),
                f(&o["y"]),
                f(&o["z"]),
            )),
        );
        let jaw = if flange {
            t_bl_pose * mount()
        } else {
            t_bl_pose
        };
        assert_jaw(
            &(t_world_base_link() * jaw),
            &planned_world(&card, &t_bl_cam),
            &format!(
                "rosbridge pose of {}",
                if flange { "tool0" } else { "the TCP" }
            ),
        );
    }
}
