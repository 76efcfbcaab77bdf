//! The `rosbridge` backend against an in-process WebSocket server (tokio-tungstenite's
//! handshake, frames checked on the wire: tests/common/rosbridge_server.rs, shared with
//! the camera's tests): op sequence, topics, types, PoseStamped values, action
//! results, halt, refusals.

#[path = "common/rosbridge_server.rs"]
mod rosbridge_server;

use std::f64::consts::PI;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::arm::link::LinkError;
use qwengrasp::arm::rosbridge::{
    ASSUMED_FRAME_REFUSAL, ActionSpec, RosbridgeArm, RosbridgeConfig, TopicSpec,
};
use qwengrasp::arm::{
    ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, FrameSource, MotionPlan, WorkspaceBox,
};
use serde_json::{Value, json};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpListener;
use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};
use tokio_util::sync::CancellationToken;

use rosbridge_server::{accept_handshake, client_frame, server_frame};

fn ur5e() -> ArmModel {
    ArmModel::builtin("ur5e").expect("ur5e.toml loads")
}

fn top_down(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    let gx = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let gz = -Vector3::z();
    let gy = gz.cross(&gx);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[gx, gy, gz]));
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn grasp_pose() -> Isometry3<f64> {
    top_down(0.4, 0.0, 0.05, 0.3)
}

/// `a`'s plan of the grasp 0.4 m in front (its frame and gripper in it).
fn plan_of(a: &RosbridgeArm) -> MotionPlan {
    a.check(&grasp_pose(), 0.05, FrameSource::Scene)
        .plan
        .expect("reachable")
}

// ---- the stand-in rosbridge server --------------------------------------------

#[derive(Clone, Copy, PartialEq)]
enum Behaviour {
    /// Record, and in topic mode say "succeeded" on the status topic once the lift pose
    /// is in (as a cell's node does when the motion ends).
    Record,
    /// Record only: the cell never says how the motion ended.
    Silent,
    /// Answer `send_action_goal` with an `action_result` (result, status).
    Answer(bool, i64),
    /// Close the TCP socket after the goal arrives.
    DropOnGoal,
}

struct Server {
    port: u16,
    /// Every JSON message received, plus `{"pong": ...}` for pongs.
    msgs: UnboundedReceiver<Value>,
}

async fn server(behaviour: Behaviour) -> Server {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let (tx, msgs) = unbounded_channel();
    tokio::spawn(async move {
        let (mut sock, _) = listener.accept().await.unwrap();
        accept_handshake(&mut sock).await;
        sock.write_all(&server_frame(0x9, b"hi")).await.unwrap();
        while let Some((op, p)) = client_frame(&mut sock).await {
            match op {
                0x1 => {
                    let v: Value = serde_json::from_slice(&p).expect("JSON text");
                    let _ = tx.send(v.clone());
                    if v["op"] == "publish"
                        && v["topic"].as_str().is_some_and(|t| t.contains("lift"))
                        && matches!(behaviour, Behaviour::Record)
                    {
                        let st = json!({"op": "publish", "topic": "/qwengrasp/status",
                                        "msg": {"data": "succeeded"}});
                        sock.write_all(&server_frame(0x1, st.to_string().as_bytes()))
                            .await
                            .unwrap();
                    }
                    if v["op"] == "send_action_goal" {
                        match behaviour {
                            Behaviour::Answer(ok, status) => {
                                let r = json!({
                                    "op": "action_result", "id": v["id"], "action": v["action"],
                                    "values": {"success": ok, "message": "test"},
                                    "status": status, "result": ok,
                                });
                                // Another goal's result first: must be ignored.
                                let other = json!({"op": "action_result", "id": "other",
                                    "status": 6, "result": false, "values": {}});
                                sock.write_all(&server_frame(0x1, other.to_string().as_bytes()))
                                    .await
                                    .unwrap();
                                sock.write_all(&server_frame(0x1, r.to_string().as_bytes()))
                                    .await
                                    .unwrap();
                            }
                            Behaviour::DropOnGoal => return,
                            Behaviour::Record | Behaviour::Silent => {}
                        }
                    }
                }
                0xA => {
                    let _ = tx.send(json!({"pong": String::from_utf8_lossy(&p)}));
                }
                0x8 => return,
                _ => {}
            }
        }
    });
    Server { port, msgs }
}

fn config(port: u16) -> RosbridgeConfig {
    let mut c = RosbridgeConfig::new("127.0.0.1", &ur5e());
    c.port = port;
    c
}

fn arm(c: RosbridgeConfig) -> RosbridgeArm {
    let m = ur5e();
    let ws = m.workspace;
    RosbridgeArm::new(c, m, ws)
}

fn drain(rx: &mut UnboundedReceiver<Value>) -> Vec<Value> {
    let mut v = Vec::new();
    while let Ok(e) = rx.try_recv() {
        if e.get("pong").is_none() {
            v.push(e);
        }
    }
    v
}

async fn wait_for(rx: &mut UnboundedReceiver<Value>, n: usize) -> Vec<Value> {
    let mut v = Vec::new();
    while v.len() < n {
        let e = tokio::time::timeout(Duration::from_secs(3), rx.recv())
            .await
            .expect("message arrives")
            .expect("server alive");
        if e.get("pong").is_none() {
            v.push(e);
        }
    }
    v
}

fn assert_pose_stamped(msg: &Value, want: &Isometry3<f64>, frame: &str) {
    assert_eq!(msg["header"]["frame_id"], frame);
    let p = &msg["pose"]["position"];
    let o = &msg["pose"]["orientation"];
    let f = |v: &Value| v.as_f64().expect("number");
    let pos = Vector3::new(f(&p["x"]), f(&p["y"]), f(&p["z"]));
    let dp = (pos - want.translation.vector).amax();
    assert!(dp < 1e-6, "position off by {dp:e}: {msg}");
    let q = Quaternion::new(f(&o["w"]), f(&o["x"]), f(&o["y"]), f(&o["z"]));
    assert!((q.norm() - 1.0).abs() < 1e-9);
    let w = want.rotation.quaternion();
    // Sign-insensitive: q and -q are the same rotation.
    let d = (q.coords - w.coords)
        .amax()
        .min((q.coords + w.coords).amax());
    assert!(d < 1e-6, "quaternion off by {d:e}: {msg}");
}

fn ops(v: &[Value]) -> Vec<String> {
    v.iter()
        .map(|m| {
            format!(
                "{} {}",
                m["op"].as_str().unwrap(),
                m["topic"].as_str().unwrap_or("")
            )
        })
        .collect()
}

#[tokio::test]
async fn topic_mode_advertises_then_publishes_the_poses() {
    let mut srv = server(Behaviour::Record).await;
    let mut c = config(srv.port);
    c.gripper = Some(TopicSpec::new("/gripper/width", "std_msgs/msg/Float64"));
    let a = arm(c.clone());
    assert_eq!((a.name(), a.mode()), ("rosbridge", ArmMode::Real));
    let info = a.check_connection().await.unwrap();
    assert_eq!(
        info.identity.as_deref(),
        Some("WebSocket server TornadoServer/6.1")
    );
    let p = plan_of(&a);
    let (tx, mut ev) = unbounded_channel();
    a.execute(p.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let got = wait_for(&mut srv.msgs, 10).await;
    assert_eq!(
        ops(&got),
        [
            "subscribe /qwengrasp/status",
            "advertise /qwengrasp/pregrasp_pose",
            "advertise /qwengrasp/grasp_pose",
            "advertise /qwengrasp/lift_pose",
            "advertise /gripper/width",
            "publish /gripper/width",
            "publish /qwengrasp/pregrasp_pose",
            "publish /qwengrasp/grasp_pose",
            "publish /gripper/width",
            "publish /qwengrasp/lift_pose",
        ]
    );
    for m in &got[1..4] {
        assert_eq!(m["type"], "geometry_msgs/msg/PoseStamped");
    }
    assert_eq!(got[4]["type"], "std_msgs/msg/Float64");
    // Opened to the full opening before the approach.
    assert_eq!(got[5]["msg"]["data"].as_f64(), Some(p.open_width_m));
    // UR's base frame is base_link turned pi about z: x and y change sign.
    let rz = Isometry3::rotation(Vector3::z() * PI);
    assert_pose_stamped(&got[6]["msg"], &(rz * p.pre_grasp), "base_link");
    assert_pose_stamped(&got[7]["msg"], &(rz * p.grasp), "base_link");
    let gx = got[7]["msg"]["pose"]["position"]["x"].as_f64().unwrap();
    assert!((gx + p.grasp.translation.x).abs() < 1e-9);
    assert_eq!(got[8]["msg"]["data"].as_f64(), Some(0.05));
    assert_pose_stamped(&got[9]["msg"], &(rz * p.lift), "base_link");
    let mut evs = Vec::new();
    while let Ok(e) = ev.try_recv() {
        evs.push(e);
    }
    // Five publishing steps, "running" until the cell's word, then Done.
    assert_eq!(evs.last(), Some(&ArmEvent::Done));
    assert_eq!(evs.len(), 7, "{evs:?}");
    // The log has every message, with the poses.
    let log = a.sent();
    // ... and the status topic unsubscribed once the cell has spoken.
    assert_eq!(log.len(), 11);
    assert!(log[10].text.contains("unsubscribe"), "{}", log[10].text);
    assert_eq!(log[7].poses.len(), 1);
    assert!(
        (log[7].poses[0].1.translation.vector - (rz * p.grasp).translation.vector).norm() < 1e-12
    );
}

#[tokio::test]
async fn topic_mode_in_the_model_frame_and_ros1_type() {
    let mut srv = server(Behaviour::Record).await;
    let mut c = config(srv.port);
    c.frame_id = "base".into();
    c.t_frame_base = Isometry3::identity();
    c.pose_type = "geometry_msgs/PoseStamped".into();
    c.lift_topic = "/qwengrasp/lift_pose".into();
    let a = arm(c);
    a.connect().await.unwrap();
    let p = plan_of(&a);
    let (tx, _ev) = unbounded_channel();
    a.execute(p.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let got = wait_for(&mut srv.msgs, 7).await;
    assert_eq!(
        ops(&got)[4..],
        [
            "publish /qwengrasp/pregrasp_pose",
            "publish /qwengrasp/grasp_pose",
            "publish /qwengrasp/lift_pose",
        ]
    );
    assert!(
        got[1..4]
            .iter()
            .all(|m| m["type"] == "geometry_msgs/PoseStamped")
    );
    assert_pose_stamped(&got[4]["msg"], &p.pre_grasp, "base");
    assert_pose_stamped(&got[5]["msg"], &p.grasp, "base");
    assert_pose_stamped(&got[6]["msg"], &p.lift, "base");
}

fn action_config(port: u16) -> RosbridgeConfig {
    let mut c = config(port);
    c.action = Some(ActionSpec {
        name: "/qwengrasp/execute_grasp".into(),
        action_type: "qwengrasp_msgs/action/ExecuteGrasp".into(),
        result_timeout: Duration::from_secs(20),
    });
    c
}

#[tokio::test]
async fn action_mode_success_and_failure() {
    for (ok, status) in [(true, 4), (false, 6), (true, 5)] {
        let mut srv = server(Behaviour::Answer(ok, status)).await;
        let a = arm(action_config(srv.port));
        a.connect().await.unwrap();
        let p = plan_of(&a);
        let (tx, mut ev) = unbounded_channel();
        let r = tokio::time::timeout(
            Duration::from_secs(5),
            a.execute(p.clone(), tx, CancellationToken::new()),
        )
        .await
        .expect("result in time");
        let got = wait_for(&mut srv.msgs, 1).await;
        let g = &got[0];
        assert_eq!(g["op"], "send_action_goal");
        assert_eq!(g["action"], "/qwengrasp/execute_grasp");
        assert_eq!(g["action_type"], "qwengrasp_msgs/action/ExecuteGrasp");
        let rz = Isometry3::rotation(Vector3::z() * PI);
        assert_pose_stamped(&g["args"]["pre_grasp"], &(rz * p.pre_grasp), "base_link");
        assert_pose_stamped(&g["args"]["grasp"], &(rz * p.grasp), "base_link");
        assert_pose_stamped(&g["args"]["lift"], &(rz * p.lift), "base_link");
        assert_eq!(g["args"]["width_m"].as_f64(), Some(0.05));
        let mut evs = Vec::new();
        while let Ok(e) = ev.try_recv() {
            evs.push(e);
        }
        if ok && status == 4 {
            assert_eq!(r, Ok(()));
            assert_eq!(evs.last(), Some(&ArmEvent::Done));
        } else {
            match r {
                Err(ArmError::Failed(e)) => {
                    let want = if status == 6 { "aborted" } else { "canceled" };
                    assert!(e.contains(want), "{e}");
                }
                other => panic!("{other:?}"),
            }
            assert!(matches!(evs.last(), Some(ArmEvent::Failed(_))));
        }
    }
}

#[tokio::test]
async fn halt_cancels_the_action_goal() {
    let mut srv = server(Behaviour::Record).await;
    let a = arm(action_config(srv.port));
    a.connect().await.unwrap();
    let (tx, mut ev) = unbounded_channel();
    let halt = CancellationToken::new();
    let h = halt.clone();
    let run = a.execute(plan_of(&a), tx, halt);
    let test = async {
        let goal = wait_for(&mut srv.msgs, 1).await.remove(0);
        let t0 = Instant::now();
        h.cancel();
        let cancel = wait_for(&mut srv.msgs, 1).await.remove(0);
        (goal, cancel, t0.elapsed())
    };
    let (r, (goal, cancel, dt)) = tokio::join!(run, test);
    assert_eq!(r, Err(ArmError::Halted));
    assert_eq!(cancel["op"], "cancel_action_goal");
    assert_eq!(cancel["id"], goal["id"]);
    assert_eq!(cancel["action"], "/qwengrasp/execute_grasp");
    assert!(dt < Duration::from_millis(500));
    let mut evs = Vec::new();
    while let Ok(e) = ev.try_recv() {
        evs.push(e);
    }
    assert_eq!(evs.last(), Some(&ArmEvent::Halted));
}

#[tokio::test]
async fn halt_in_topic_mode_publishes_the_stop_message() {
    let mut srv = server(Behaviour::Record).await;
    let a = arm(config(srv.port));
    a.connect().await.unwrap();
    let halt = CancellationToken::new();
    halt.cancel();
    let (tx, _ev) = unbounded_channel();
    let r = a.execute(plan_of(&a), tx, halt).await;
    assert_eq!(r, Err(ArmError::Halted));
    let got = wait_for(&mut srv.msgs, 2).await;
    assert_eq!(
        ops(&got),
        ["advertise /qwengrasp/stop", "publish /qwengrasp/stop"]
    );
    assert_eq!(got[0]["type"], "std_msgs/msg/Bool");
    assert_eq!(got[1]["msg"], json!({"data": true}));
    // Nothing else (no pose) was sent.
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(drain(&mut srv.msgs).is_empty());
    // stop() on its own sends it too.
    a.stop().await.unwrap();
    assert_eq!(
        ops(&wait_for(&mut srv.msgs, 2).await)[1],
        "publish /qwengrasp/stop"
    );
}

#[tokio::test]
async fn ping_is_answered_with_pong() {
    let mut srv = server(Behaviour::Record).await;
    let a = arm(config(srv.port));
    a.connect().await.unwrap();
    let pong = tokio::time::timeout(Duration::from_secs(3), srv.msgs.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(pong, json!({"pong": "hi"}));
}

/// A message of exactly 16 MiB is taken; one byte more ends the connection, said so.
#[tokio::test]
async fn messages_up_to_16_mib_are_taken() {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    tokio::spawn(async move {
        let (mut sock, _) = listener.accept().await.unwrap();
        accept_handshake(&mut sock).await;
        for len in [16 << 20, (16 << 20) + 1] {
            // A JSON string of `len` bytes.
            let mut text = vec![b'a'; len];
            (text[0], text[len - 1]) = (b'"', b'"');
            sock.write_all(&server_frame(0x1, &text)).await.unwrap();
        }
        // Hold the socket until the client gives up.
        while client_frame(&mut sock).await.is_some() {}
    });
    let a = arm(config(port));
    a.connect().await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while a.is_connected() && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let info = a.identify();
    assert!(
        info.state
            .as_deref()
            .is_some_and(|s| s.starts_with("disconnected: message too long")),
        "{info}"
    );
    assert!(
        info.notes.contains(&"1 messages received".to_string()),
        "{info}"
    );
}

#[tokio::test]
async fn connection_lost_during_the_action_fails_at_once() {
    let srv = server(Behaviour::DropOnGoal).await;
    let a = arm(action_config(srv.port));
    a.connect().await.unwrap();
    let (tx, _ev) = unbounded_channel();
    let t0 = Instant::now();
    let r = tokio::time::timeout(
        Duration::from_secs(5),
        a.execute(plan_of(&a), tx, CancellationToken::new()),
    )
    .await
    .expect("well before the 20 s result timeout");
    assert!(
        matches!(r, Err(ArmError::Link(LinkError::Lost(_)))),
        "{r:?}"
    );
    assert!(t0.elapsed() < Duration::from_secs(2));
    assert!(!a.is_connected());
}

#[tokio::test]
async fn refusals() {
    let m = ur5e();
    let a = arm(config(1));
    let r = a.check(&grasp_pose(), 0.05, FrameSource::Assumed);
    assert!(r.reason().unwrap().contains(ASSUMED_FRAME_REFUSAL));
    assert!(
        a.check(&grasp_pose(), 0.05, FrameSource::Scene)
            .is_reachable()
    );
    let small = WorkspaceBox::new(-0.2, 0.2, -0.2, 0.2, 0.0, 0.5).unwrap();
    let b = RosbridgeArm::new(config(1), m.clone(), small);
    assert!(
        b.check(&grasp_pose(), 0.05, FrameSource::Scene)
            .reason()
            .unwrap()
            .contains("outside the workspace box")
    );
    let (tx, _ev) = unbounded_channel();
    let r = a.execute(plan_of(&a), tx, CancellationToken::new()).await;
    assert!(matches!(r, Err(ArmError::Refused(e)) if e.contains("not connected")));
    // Out of the box at execution: nothing is sent.
    let mut srv = server(Behaviour::Record).await;
    let c = RosbridgeArm::new(config(srv.port), m, small);
    c.connect().await.unwrap();
    let (tx, _ev) = unbounded_channel();
    let r = c.execute(plan_of(&a), tx, CancellationToken::new()).await;
    assert!(matches!(r, Err(ArmError::InvalidPlan(_))), "{r:?}");
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(drain(&mut srv.msgs).is_empty());
    assert!(c.sent().is_empty());
}

#[path = "common/card.rs"]
mod card;

/// Issue 11, points 3-5 for rosbridge: the backend `connect::open` builds from `[arm]`
/// and `[arm.rosbridge]` (its own topics, a gripper topic, waypoints 0.07 m back / 0.11 m
/// up; before, `open` dropped the waypoints) plans the card; the bridge receives exactly
/// the card's three poses in `base_link` (1e-6), on the configured topics, and the
/// gripper width the card names. In action mode the goal carries the same poses. An
/// assumed frame is refused at execute, nothing sent.
#[tokio::test]
async fn the_bridge_gets_the_cards_poses_topics_and_gripper() {
    let mut srv = server(Behaviour::Record).await;
    let mut s = card::settings(&format!("rosbridge://127.0.0.1:{}", srv.port));
    s.rosbridge.pregrasp_topic = "/cell/pre".into();
    s.rosbridge.grasp_topic = "/cell/grasp".into();
    s.rosbridge.lift_topic = "/cell/lift".into();
    s.rosbridge.gripper_topic = "/cell/gripper".into();
    let arm = qwengrasp::arm::connect::open(&s).unwrap();
    arm.connect_and_identify().await.unwrap();
    let card = card::card(&arm, &s);
    let m = card::motion(&card, &s);
    let shown = m.delivery.gripper.describe(m.open_width_m, m.width_m);
    assert!(shown.contains("/cell/gripper"), "{shown}");
    assert_eq!(
        m.delivery.speed.to_string(),
        "set by the ROS node (none sent)"
    );
    let mut assumed = m.clone();
    assumed.frame = FrameSource::Assumed;
    let (tx, _ev) = unbounded_channel();
    let r = arm.execute(assumed, tx, CancellationToken::new()).await;
    assert!(
        matches!(&r, Err(ArmError::Refused(e)) if e.contains(ASSUMED_FRAME_REFUSAL)),
        "{r:?}"
    );
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(
        drain(&mut srv.msgs).is_empty(),
        "nothing sent for an assumed frame"
    );
    let (tx, _ev) = unbounded_channel();
    arm.execute(m.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let got = wait_for(&mut srv.msgs, 10).await;
    let published: Vec<&Value> = got.iter().filter(|v| v["op"] == "publish").collect();
    let topics: Vec<&str> = published
        .iter()
        .map(|v| v["topic"].as_str().unwrap())
        .collect();
    assert_eq!(
        topics,
        [
            "/cell/gripper",
            "/cell/pre",
            "/cell/grasp",
            "/cell/gripper",
            "/cell/lift"
        ]
    );
    // UR base -> base_link, as the card's units say (the TCP's poses by default).
    let sent = |t: &Isometry3<f64>| m.delivery.sent(t);
    let rz = Isometry3::rotation(Vector3::z() * PI);
    card::assert_close(&sent(&m.grasp), &(rz * m.grasp), "base_link");
    assert_eq!(published[0]["msg"]["data"].as_f64(), Some(m.open_width_m));
    assert_pose_stamped(&published[1]["msg"], &sent(&m.pre_grasp), "base_link");
    assert_pose_stamped(&published[2]["msg"], &sent(&m.grasp), "base_link");
    assert_eq!(published[3]["msg"]["data"].as_f64(), Some(m.width_m));
    assert_pose_stamped(&published[4]["msg"], &sent(&m.lift), "base_link");

    // Action mode from the config: one goal with the same three poses.
    let mut srv = server(Behaviour::Answer(true, 4)).await;
    let mut s = card::settings(&format!("rosbridge://127.0.0.1:{}", srv.port));
    s.rosbridge.action = "/cell/execute_grasp".into();
    let arm = qwengrasp::arm::connect::open(&s).unwrap();
    arm.connect_and_identify().await.unwrap();
    let m = card::motion(&card::card(&arm, &s), &s);
    assert!(
        m.delivery
            .gripper
            .describe(m.open_width_m, m.width_m)
            .contains("/cell/execute_grasp")
    );
    let (tx, _ev) = unbounded_channel();
    arm.execute(m.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let goal = wait_for(&mut srv.msgs, 1).await.remove(0);
    assert_eq!(goal["action"], "/cell/execute_grasp");
    let sent = |t: &Isometry3<f64>| m.delivery.sent(t);
    assert_eq!(goal["args"]["pose_frame"], "qwengrasp_tcp");
    assert_pose_stamped(&goal["args"]["pre_grasp"], &sent(&m.pre_grasp), "base_link");
    assert_pose_stamped(&goal["args"]["grasp"], &sent(&m.grasp), "base_link");
    assert_pose_stamped(&goal["args"]["lift"], &sent(&m.lift), "base_link");
    assert_eq!(goal["args"]["width_m"].as_f64(), Some(m.width_m));
}

/// Topic mode: once the poses are published the motion is running (a "running" step,
/// no Done, execute still pending) until the cell says on its status topic how it
/// ended; the halt meanwhile publishes the stop message and ends it Halted. A cell
/// that says "failed: ..." makes it a failure with its words, never "executed".
#[tokio::test]
async fn topic_mode_is_running_until_the_cell_reports_and_halts() {
    let mut srv = server(Behaviour::Silent).await;
    let a = arm(config(srv.port));
    a.check_connection().await.unwrap();
    let p = plan_of(&a);
    let (tx, mut ev) = unbounded_channel();
    let halt = CancellationToken::new();
    let exec = a.execute(p, tx, halt.clone());
    tokio::pin!(exec);
    let mut seen = Vec::new();
    loop {
        tokio::select! {
            r = &mut exec => panic!("ended before the cell reported: {r:?} after {seen:?}"),
            e = ev.recv() => {
                let e = e.expect("events");
                let running = matches!(&e, ArmEvent::Step { name, .. } if name == "running");
                seen.push(e);
                if running {
                    break;
                }
            }
        }
    }
    tokio::select! {
        r = &mut exec => panic!("ended without the cell's word: {r:?}"),
        _ = tokio::time::sleep(Duration::from_millis(300)) => {}
    }
    assert!(!seen.contains(&ArmEvent::Done), "{seen:?}");
    let subscribed = drain(&mut srv.msgs);
    assert_eq!(subscribed[0]["op"], "subscribe");
    assert_eq!(subscribed[0]["topic"], "/qwengrasp/status");
    halt.cancel();
    assert_eq!(exec.await, Err(ArmError::Halted));
    let mut rest = Vec::new();
    while let Ok(e) = ev.try_recv() {
        rest.push(e);
    }
    assert!(rest.contains(&ArmEvent::Halted), "{rest:?}");
    assert!(!rest.contains(&ArmEvent::Done), "{rest:?}");
    let stop = wait_for(&mut srv.msgs, 2).await;
    assert_eq!(
        ops(&stop),
        ["advertise /qwengrasp/stop", "publish /qwengrasp/stop"]
    );
    assert_eq!(stop[1]["msg"]["data"], true);

    // A cell that reports a failure.
    let (port, _msgs) = rosbridge_server::cell_node("failed: planning failed").await;
    let a = arm(config(port));
    a.check_connection().await.unwrap();
    let p = plan_of(&a);
    let (tx, _ev) = unbounded_channel();
    let r = a.execute(p, tx, CancellationToken::new()).await;
    assert!(
        matches!(&r, Err(ArmError::Failed(e)) if e.contains("failed: planning failed")),
        "{r:?}"
    );
}
