//! The b-CAP backend: golden frames written from the protocol layout
//! (`shared/arm/protocols.md`, DENSORobot/orin_bcap bcapclient.py), hand-written replies,
//! and the backend against the in-process fake controller on loopback.

use std::time::{Duration, Instant};

use fake_bcap::{CONTROLLER_HANDLE, FailRule, FakeConfig, FakeController, ROBOT_HANDLE};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::arm::bcap::codec::{DecodeError, Packet, Variant};
use qwengrasp::arm::bcap::{BcapArm, BcapSettings};
use qwengrasp::arm::link::LinkError;
use qwengrasp::arm::{ArmBackend, ArmError, ArmEvent, FrameSource, MotionPlan, WorkspaceBox};
use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};
use tokio_util::sync::CancellationToken;

// ---- an independent frame writer: fields one by one, per the layout ---------------

fn u16le(v: u16) -> [u8; 2] {
    v.to_le_bytes()
}
fn u32le(v: u32) -> [u8; 4] {
    v.to_le_bytes()
}
/// VARIANT type, count 1, data.
fn scalar(vt: u16, data: &[u8]) -> Vec<u8> {
    [&u16le(vt)[..], &u32le(1), data].concat()
}
fn utf16(s: &str) -> Vec<u8> {
    s.encode_utf16().flat_map(|u| u.to_le_bytes()).collect()
}
fn bstr(s: &str) -> Vec<u8> {
    let b = utf16(s);
    scalar(8, &[&u32le(b.len() as u32)[..], &b].concat())
}
fn i4(v: i32) -> Vec<u8> {
    scalar(3, &v.to_le_bytes())
}
fn r4(v: f32) -> Vec<u8> {
    scalar(4, &v.to_le_bytes())
}
fn r8(v: f64) -> Vec<u8> {
    scalar(5, &v.to_le_bytes())
}
fn boolean(b: bool) -> Vec<u8> {
    scalar(11, &(if b { -1i16 } else { 0 }).to_le_bytes())
}
fn empty() -> Vec<u8> {
    scalar(0, &[])
}
/// VT_VARIANT | VT_ARRAY: count, then whole values without length prefixes.
fn variant_array(elems: &[Vec<u8>]) -> Vec<u8> {
    [
        &u16le(12 | 0x2000)[..],
        &u32le(elems.len() as u32),
        &elems.concat(),
    ]
    .concat()
}
/// 0x01 | u32 total | u16 serial | i16 version 0 | i32 id | u16 argc | (u32 len, value)* | 0x04
fn frame(serial: u16, id: i32, args: &[Vec<u8>]) -> Vec<u8> {
    let body: Vec<u8> = args
        .iter()
        .flat_map(|a| [&u32le(a.len() as u32)[..], a].concat())
        .collect();
    let total = 1 + 4 + 2 + 2 + 4 + 2 + body.len() + 1;
    [
        &[0x01u8][..],
        &u32le(total as u32),
        &u16le(serial),
        &0i16.to_le_bytes(),
        &id.to_le_bytes(),
        &u16le(args.len() as u16),
        &body,
        &[0x04],
    ]
    .concat()
}

fn hex(s: &str) -> Vec<u8> {
    let s: String = s.split_whitespace().collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

// ---- golden request frames --------------------------------------------------------

#[test]
fn golden_service_start_hex() {
    // 44 bytes: header 15, one argument (4 + 2 + 4 + 4 + 14), end 1.
    let want = hex("01 2c000000 0100 0000 01000000 0100
                    18000000 0800 01000000 0e000000
                    5700 4400 5400 3d00 3400 3000 3000
                    04");
    let got = Packet::request(1, 1, vec![Variant::str("WDT=400")]).encode();
    assert_eq!(got, want);
    assert_eq!(
        frame(1, 1, &[bstr("WDT=400")]),
        want,
        "the test's writer agrees"
    );
}

#[test]
fn golden_request_frames() {
    let s = Variant::str;
    let rob = ROBOT_HANDLE;
    let cases: Vec<(Packet, Vec<u8>)> = vec![
        (
            Packet::request(
                2,
                3,
                vec![s(""), s("CaoProv.DENSO.RC8"), s("localhost"), s("")],
            ),
            frame(
                2,
                3,
                &[
                    bstr(""),
                    bstr("CaoProv.DENSO.RC8"),
                    bstr("localhost"),
                    bstr(""),
                ],
            ),
        ),
        (
            Packet::request(3, 7, vec![Variant::I4(CONTROLLER_HANDLE), s("Arm"), s("")]),
            frame(3, 7, &[i4(CONTROLLER_HANDLE), bstr("Arm"), bstr("")]),
        ),
        (
            Packet::request(4, 64, vec![Variant::I4(rob), s("TakeArm"), Variant::Empty]),
            frame(4, 64, &[i4(rob), bstr("TakeArm"), empty()]),
        ),
        (
            Packet::request(5, 64, vec![Variant::I4(rob), s("Motor"), Variant::I4(1)]),
            frame(5, 64, &[i4(rob), bstr("Motor"), i4(1)]),
        ),
        (
            Packet::request(
                6,
                64,
                vec![Variant::I4(rob), s("ExtSpeed"), Variant::R4(10.0)],
            ),
            frame(6, 64, &[i4(rob), bstr("ExtSpeed"), r4(10.0)]),
        ),
        (
            Packet::request(
                7,
                64,
                vec![Variant::I4(rob), s("MotionPreparation"), Variant::Empty],
            ),
            frame(7, 64, &[i4(rob), bstr("MotionPreparation"), empty()]),
        ),
        (
            Packet::request(
                8,
                64,
                vec![
                    Variant::I4(rob),
                    s("HandMoveA"),
                    Variant::ArrayVariant(vec![Variant::R8(20.5), Variant::I4(50)]),
                ],
            ),
            frame(
                8,
                64,
                &[
                    i4(rob),
                    bstr("HandMoveA"),
                    variant_array(&[r8(20.5), i4(50)]),
                ],
            ),
        ),
        (
            Packet::request(
                9,
                72,
                vec![
                    Variant::I4(rob),
                    Variant::I4(2),
                    s("P(250, 0, 150, 180, 0, 90)"),
                    s(""),
                ],
            ),
            frame(
                9,
                72,
                &[i4(rob), i4(2), bstr("P(250, 0, 150, 180, 0, 90)"), bstr("")],
            ),
        ),
        (
            Packet::request(10, 70, vec![Variant::I4(rob), s("")]),
            frame(10, 70, &[i4(rob), bstr("")]),
        ),
        (
            Packet::request(11, 62, vec![Variant::I4(rob), s("@LOCK"), s("")]),
            frame(11, 62, &[i4(rob), bstr("@LOCK"), bstr("")]),
        ),
        (
            Packet::request(12, 102, vec![Variant::I4(0x0B01), Variant::Bool(true)]),
            frame(12, 102, &[i4(0x0B01), boolean(true)]),
        ),
        (
            Packet::request(13, 64, vec![Variant::I4(rob), s("GiveArm"), Variant::Empty]),
            frame(13, 64, &[i4(rob), bstr("GiveArm"), empty()]),
        ),
    ];
    for (p, want) in cases {
        assert_eq!(p.encode(), want, "{}", p.describe_request());
        assert_eq!(Packet::decode(&want).unwrap(), Some((p, want.len())));
    }
    // Robot_Halt by hand, byte for byte: handle 0x0A01, empty option.
    assert_eq!(
        frame(10, 70, &[i4(ROBOT_HANDLE), bstr("")]),
        hex("01 2c000000 0a00 0000 46000000 0200
             0a000000 0300 01000000 010a0000
             0a000000 0800 01000000 00000000
             04")
    );
}

#[test]
fn decode_hand_written_replies() {
    // A handle reply: serial 2, S_OK, one VT_I4 = 0x0C01.
    let b = hex("01 1e000000 0200 0000 00000000 0100 0a000000 0300 01000000 010c0000 04");
    let (p, n) = Packet::decode(&b).unwrap().unwrap();
    assert_eq!(n, b.len());
    assert_eq!(
        (p.serial, p.id, p.args.clone()),
        (2, 0, vec![Variant::I4(0x0C01)])
    );
    assert!(!p.is_interim() && !p.is_error());
    // An interim reply: serial 9, S_EXECUTING (0x900), no arguments.
    let b = hex("01 10000000 0900 0000 00090000 0000 04");
    let (p, _) = Packet::decode(&b).unwrap().unwrap();
    assert!(p.is_interim());
    assert_eq!(p.serial, 9);
    // An error reply: serial 5, E_FAIL 0x80004005.
    let b = hex("01 10000000 0500 0000 05400080 0000 04");
    let (p, _) = Packet::decode(&b).unwrap().unwrap();
    assert!(p.is_error());
    assert_eq!(p.id as u32, 0x8000_4005);
    // A string reply split across reads: None until the end byte is in.
    let b = frame(4, 0, &[bstr("COBOTTA")]);
    assert_eq!(Packet::decode(&b[..b.len() - 1]).unwrap(), None);
    assert_eq!(
        Packet::decode(&b).unwrap().unwrap().0.args,
        vec![Variant::str("COBOTTA")]
    );
    // Broken frames name the problem.
    let mut bad = b.clone();
    bad[0] = 0x7f;
    assert_eq!(Packet::decode(&bad), Err(DecodeError::BadStart(0x7f)));
    let mut bad = b.clone();
    *bad.last_mut().unwrap() = 0x05;
    assert_eq!(Packet::decode(&bad), Err(DecodeError::BadEnd(0x05)));
    let bad = frame(4, 0, &[scalar(0x99, &[])]);
    assert_eq!(Packet::decode(&bad), Err(DecodeError::UnknownType(0x99)));
}

// ---- the backend on loopback --------------------------------------------------------

/// A top-down grasp (approach = base -z) at `(x, y, z)`, closing axis at `yaw`.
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

fn settings(fake: &FakeController) -> BcapSettings {
    let mut s = BcapSettings::new(&fake.addr().to_string());
    s.call_timeout = Duration::from_secs(2);
    s.move_timeout = Duration::from_secs(5);
    s
}

fn plan_for(arm: &BcapArm) -> MotionPlan {
    let width = arm.model().gripper.max_opening_m * 0.5;
    let reach = arm.check(&top_down(0.25, 0.0, 0.05, 0.3), width, FrameSource::Scene);
    reach.plan.expect("reachable grasp")
}

async fn connected(cfg: FakeConfig, dry_run: bool) -> (FakeController, BcapArm) {
    let fake = FakeController::start(cfg).await.unwrap();
    let mut s = settings(&fake);
    s.dry_run = dry_run;
    let arm = BcapArm::cobotta(s).unwrap();
    let id = arm.connect().await.unwrap();
    assert_eq!(id.controller_handle, CONTROLLER_HANDLE);
    assert_eq!(id.robot_handle, ROBOT_HANDLE);
    (fake, arm)
}

fn drain(rx: &mut UnboundedReceiver<ArmEvent>) -> Vec<ArmEvent> {
    let mut v = Vec::new();
    while let Ok(e) = rx.try_recv() {
        v.push(e);
    }
    v
}

/// Parses "P(x, y, z, rx, ry, rz)" and rebuilds the pose (mm, deg,
/// R = Rz(rz) Ry(ry) Rx(rx)) independently of the backend's conversion.
fn parse_pose(s: &str) -> Isometry3<f64> {
    let inner = s
        .strip_prefix("P(")
        .and_then(|s| s.strip_suffix(')'))
        .unwrap();
    let v: Vec<f64> = inner
        .split(',')
        .map(|t| t.trim().parse().unwrap())
        .collect();
    assert_eq!(v.len(), 6, "{s}");
    let rot = |axis: Vector3<f64>, deg: f64| {
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), deg.to_radians())
    };
    let r = rot(Vector3::z(), v[5]) * rot(Vector3::y(), v[4]) * rot(Vector3::x(), v[3]);
    Isometry3::from_parts(Translation3::new(v[0] / 1e3, v[1] / 1e3, v[2] / 1e3), r)
}

fn assert_pose(got: &Isometry3<f64>, want: &Isometry3<f64>, what: &str) {
    let dp = (got.translation.vector - want.translation.vector).norm();
    let dr = got.rotation.angle_to(&want.rotation);
    assert!(dp < 1e-6 && dr < 1e-6, "{what}: {dp:e} m, {dr:e} rad off");
}

#[tokio::test]
async fn connect_sends_only_connection_traffic() {
    let (fake, arm) = connected(FakeConfig::default(), false).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(fake.function_ids(), vec![1, 3, 7]);
    let r = fake.received();
    assert_eq!(r[0].packet.args, vec![Variant::str("WDT=400")]);
    assert_eq!(
        r[1].packet.args,
        vec![
            Variant::str(""),
            Variant::str("CaoProv.DENSO.RC8"),
            Variant::str("localhost"),
            Variant::str("")
        ]
    );
    assert_eq!(
        r[2].packet.args,
        vec![
            Variant::I4(CONTROLLER_HANDLE),
            Variant::str("Arm"),
            Variant::str("")
        ]
    );
    // check() talks to nobody.
    let _ = plan_for(&arm);
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert_eq!(fake.function_ids(), vec![1, 3, 7]);
    // identify() reads @TYPE_NAME.
    let id = arm.identify().await.unwrap();
    assert_eq!(id.type_name.as_deref(), Some("COBOTTA"));
    assert_eq!(fake.function_ids(), vec![1, 3, 7, 62, 101, 111]);
}

#[tokio::test]
async fn full_grasp_sequence() {
    let (fake, arm) = connected(FakeConfig::default(), false).await;
    let plan = plan_for(&arm);
    let (tx, mut rx) = unbounded_channel();
    arm.execute(plan.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let cmds: Vec<String> = fake.commands();
    let rob = ROBOT_HANDLE;
    let open = arm.model().gripper.max_opening_m * 1e3;
    let width = plan.width_m * 1e3;
    let want_prefix = [
        "Service_Start(\"WDT=400\")".to_string(),
        "Controller_Connect(\"\", \"CaoProv.DENSO.RC8\", \"localhost\", \"\")".to_string(),
        format!("Controller_GetRobot({CONTROLLER_HANDLE}, \"Arm\", \"\")"),
        // The arm's joints for the check of the joint move to pre-grasp, first.
        format!("Robot_Execute({rob}, \"CurJnt\", \"\")"),
        format!("Robot_Execute({rob}, \"TakeArm\", EMPTY)"),
        format!("Robot_Execute({rob}, \"Motor\", 1)"),
        format!("Robot_Execute({rob}, \"ExtSpeed\", 10)"),
        format!("Robot_Execute({rob}, \"MotionPreparation\", EMPTY)"),
        format!("Robot_Change({rob}, \"Tool0\")"),
        format!("Robot_Execute({rob}, \"HandMoveA\", [{open}, 50])"),
    ];
    assert_eq!(&cmds[..10], &want_prefix[..], "{cmds:#?}");
    let ids = fake.function_ids();
    assert_eq!(
        ids,
        vec![1, 3, 7, 64, 64, 64, 64, 64, 66, 64, 72, 72, 64, 72, 64]
    );
    assert_eq!(
        cmds[12],
        format!("Robot_Execute({rob}, \"HandMoveA\", [{width}, 50])")
    );
    assert_eq!(
        cmds[14],
        format!("Robot_Execute({rob}, \"GiveArm\", EMPTY)")
    );
    // Moves: PTP to the pre-grasp's joints (degrees), lines to the grasp and the lift;
    // with tool 0 (the flange) the poses are the flange's: the plan's TCP pose times the
    // arm file's TCP-to-flange.
    let r = fake.received();
    let moves: Vec<&Packet> = r.iter().map(|r| &r.packet).filter(|p| p.id == 72).collect();
    let j = moves[0].args[2].as_str().unwrap();
    let q: Vec<f64> = j
        .strip_prefix("J(")
        .and_then(|s| s.strip_suffix(')'))
        .unwrap()
        .split(',')
        .map(|t| t.trim().parse::<f64>().unwrap().to_radians())
        .collect();
    assert_eq!(q.len(), plan.q_pre_grasp_rad.len());
    for (a, b) in q.iter().zip(&plan.q_pre_grasp_rad) {
        assert!((a - b).abs() < 1e-7, "{j}");
    }
    assert_eq!(moves[0].args[1], Variant::I4(1));
    let tcp_to_flange = arm.model().gripper.t_flange_tcp.inverse();
    let want = [
        (2, plan.grasp * tcp_to_flange),
        (2, plan.lift * tcp_to_flange),
    ];
    for (m, (comp, pose)) in moves[1..].iter().zip(want) {
        assert_eq!(m.args[0], Variant::I4(rob));
        assert_eq!(m.args[1], Variant::I4(comp));
        assert_eq!(m.args[3], Variant::str(""));
        assert_pose(&parse_pose(m.args[2].as_str().unwrap()), &pose, "move pose");
    }
    // The client's log: every command, moves with the plan's pose.
    let sent = arm.sent();
    assert_eq!(sent.iter().map(|c| c.function).collect::<Vec<_>>(), ids);
    let logged: Vec<_> = sent.iter().filter_map(|c| c.pose_m).collect();
    assert_eq!(logged, vec![plan.pre_grasp, plan.grasp, plan.lift]);
    assert!(
        sent[10].text.starts_with("Robot_Move("),
        "{}",
        sent[10].text
    );
    // Events: four steps, then Done.
    let ev = drain(&mut rx);
    let names: Vec<String> = ev
        .iter()
        .filter_map(|e| match e {
            ArmEvent::Step { name, total: 4, .. } => Some(name.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(names, ["pre-grasp", "approach", "close", "lift"]);
    assert_eq!(ev.last(), Some(&ArmEvent::Done));
}

#[tokio::test]
async fn dry_run_sets_machine_lock_before_motor() {
    let (fake, arm) = connected(FakeConfig::default(), true).await;
    let (tx, _rx) = unbounded_channel();
    arm.execute(plan_for(&arm), tx, CancellationToken::new())
        .await
        .unwrap();
    let ids = fake.function_ids();
    assert_eq!(&ids[..8], &[1, 3, 7, 64, 64, 62, 102, 64]);
    let r = fake.received();
    assert_eq!(r[5].packet.args[1], Variant::str("@LOCK"));
    assert_eq!(r[6].packet.args[1], Variant::Bool(true));
    assert_eq!(r[7].packet.args[1], Variant::str("Motor"));
    assert_eq!(fake.variable("@LOCK"), Some(Variant::Bool(true)));
}

#[tokio::test]
async fn halt_mid_move_sends_robot_halt_at_once() {
    let cfg = FakeConfig {
        move_duration: Duration::from_secs(3),
        ..FakeConfig::default()
    };
    let (fake, arm) = connected(cfg, false).await;
    let plan = plan_for(&arm);
    let (tx, mut rx) = unbounded_channel();
    let halt = CancellationToken::new();
    let h2 = halt.clone();
    let run = tokio::spawn(async move {
        let r = arm.execute(plan, tx, h2).await;
        (r, arm)
    });
    // Wait for the first move to be pending at the fake.
    let t0 = Instant::now();
    while !fake.function_ids().contains(&72) {
        assert!(t0.elapsed() < Duration::from_secs(2), "no move arrived");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let halted_at = Instant::now();
    halt.cancel();
    let (result, _arm) = run.await.unwrap();
    assert_eq!(result, Err(ArmError::Halted));
    assert!(
        halted_at.elapsed() < Duration::from_secs(1),
        "halt took {:?}",
        halted_at.elapsed()
    );
    let ev = drain(&mut rx);
    assert_eq!(ev.last(), Some(&ArmEvent::Halted), "{ev:?}");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let r = fake.received();
    let i = r
        .iter()
        .position(|r| r.packet.id == 70)
        .expect("Robot_Halt sent");
    assert!(
        r[i].moves_pending >= 1,
        "halt arrived while the move was pending"
    );
    assert_eq!(
        r[i].packet.args,
        vec![Variant::I4(ROBOT_HANDLE), Variant::str("")]
    );
    assert_eq!(r.iter().filter(|r| r.packet.id == 72).count(), 1);
    assert_eq!(i, r.len() - 1, "nothing after the halt");
}

#[tokio::test]
async fn error_reply_fails_naming_it_and_stops() {
    let cfg = FakeConfig {
        fail: vec![FailRule {
            function: 64,
            command: Some("Motor".into()),
            code: 0x8000_4005_u32 as i32,
        }],
        ..FakeConfig::default()
    };
    let (fake, arm) = connected(cfg, false).await;
    let (tx, mut rx) = unbounded_channel();
    let r = arm
        .execute(plan_for(&arm), tx, CancellationToken::new())
        .await;
    let Err(ArmError::Failed(msg)) = r else {
        panic!("expected Failed, got {r:?}");
    };
    assert!(
        msg.contains("Robot_Execute(Motor)") && msg.contains("0x80004005"),
        "{msg}"
    );
    assert_eq!(drain(&mut rx), vec![ArmEvent::Failed(msg)]);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        fake.function_ids(),
        vec![1, 3, 7, 64, 64, 64],
        "nothing after the error"
    );
}

#[tokio::test]
async fn dropped_connection_is_reported_at_once() {
    let cfg = FakeConfig {
        move_duration: Duration::from_millis(50),
        drop_on_move: Some(2),
        ..FakeConfig::default()
    };
    let (_fake, arm) = connected(cfg, false).await;
    let (tx, mut rx) = unbounded_channel();
    let t0 = Instant::now();
    let r = tokio::time::timeout(
        Duration::from_secs(3),
        arm.execute(plan_for(&arm), tx, CancellationToken::new()),
    )
    .await;
    let Ok(Err(ArmError::Link(LinkError::Lost(msg)))) = r else {
        panic!("expected a lost link soon, got {r:?}");
    };
    assert!(msg.contains("connection lost during approach"), "{msg}");
    assert!(t0.elapsed() < Duration::from_secs(2));
    assert_eq!(drain(&mut rx).last(), Some(&ArmEvent::Failed(msg)));
    assert!(!arm.is_connected());
}

#[tokio::test]
async fn dropped_connection_during_the_first_move() {
    let cfg = FakeConfig {
        drop_on_move: Some(1),
        ..FakeConfig::default()
    };
    let (_fake, arm) = connected(cfg, false).await;
    let (tx, _rx) = unbounded_channel();
    let r = arm
        .execute(plan_for(&arm), tx, CancellationToken::new())
        .await;
    assert!(
        matches!(&r, Err(ArmError::Link(LinkError::Lost(m))) if m.contains("connection lost during pre-grasp")),
        "{r:?}"
    );
}

#[tokio::test]
async fn execute_refused_while_disconnected() {
    let fake = FakeController::start(FakeConfig::default()).await.unwrap();
    let arm = BcapArm::cobotta(settings(&fake)).unwrap();
    let plan = plan_for(&arm);
    let (tx, _rx) = unbounded_channel();
    let r = arm.execute(plan, tx, CancellationToken::new()).await;
    assert_eq!(r, Err(ArmError::Refused("not connected".into())));
    assert!(fake.received().is_empty());
}

#[test]
fn speed_above_the_cap_is_refused() {
    let mut s = BcapSettings::new("127.0.0.1:5007");
    s.speed_pct = 30.0;
    s.max_speed_pct = 25.0;
    assert!(BcapArm::cobotta(s.clone()).is_err());
    s.speed_pct = 0.0;
    assert!(BcapArm::cobotta(s).is_err());
}

// ---- check --------------------------------------------------------------------------

fn offline_arm() -> BcapArm {
    BcapArm::cobotta(BcapSettings::new("127.0.0.1:5007")).unwrap()
}

#[test]
fn check_refuses_assumed_frames() {
    let arm = offline_arm();
    assert_eq!(arm.name(), "bcap");
    assert_eq!(arm.mode(), qwengrasp::arm::ArmMode::Real);
    let r = arm.check(&top_down(0.25, 0.0, 0.05, 0.0), 0.01, FrameSource::Assumed);
    assert!(!r.is_reachable());
    assert!(r.assumed_frame());
    let why = r.reason().unwrap();
    assert!(
        why.contains("assumed frame: calibrate camera_to_base first"),
        "{why}"
    );
}

#[test]
fn check_refuses_grasps_outside_the_box() {
    let arm =
        offline_arm().with_workspace(WorkspaceBox::new(0.3, 0.4, -0.1, 0.1, 0.0, 0.4).unwrap());
    let r = arm.check(&top_down(0.25, 0.0, 0.05, 0.0), 0.01, FrameSource::Scene);
    assert!(
        matches!(
            r.plan,
            Err(qwengrasp::arm::Unreachable::OutsideWorkspace { .. })
        ),
        "{:?}",
        r.reason()
    );
}

#[test]
fn check_accepts_a_reachable_grasp() {
    let arm = offline_arm();
    let r = arm.check(&top_down(0.25, 0.0, 0.05, 0.0), 0.01, FrameSource::Scene);
    assert!(r.is_reachable(), "{:?}", r.reason());
    assert!(!r.assumed_frame());
}

#[path = "common/fake_bcap.rs"]
mod fake_bcap;

#[path = "common/card.rs"]
mod card;

/// Issue 11, points 2, 3 and 5 for b-CAP: the backend `connect::open` builds from
/// `[arm]` (speed 12 %, waypoints 0.07 m back / 0.11 m up) plans the card, the card
/// shows ExtSpeed 12 % in the controller's unit, and the controller receives exactly
/// ExtSpeed 12 and the card's poses (mm/deg, 1e-6). The same plan marked as in an
/// assumed frame is refused at execute with nothing sent.
#[tokio::test]
async fn the_controller_gets_the_cards_speed_and_poses() {
    let fake = FakeController::start(FakeConfig {
        move_duration: Duration::from_millis(10),
        joints_deg: fake_bcap::home_deg("ur5e"),
        ..FakeConfig::default()
    })
    .await
    .unwrap();
    let mut s = card::settings(&format!("bcap://{}", fake.addr()));
    s.real_speed_percent = 12.0;
    let arm = qwengrasp::arm::connect::open(&s).unwrap();
    arm.connect_and_identify().await.unwrap();
    let card = card::card(&arm, &s);
    let m = card::motion(&card, &s);
    assert_eq!(
        m.delivery.speed,
        qwengrasp::arm::MotionSpeed::ExtSpeedPercent {
            percent: 12.0,
            cap_percent: 25.0
        }
    );
    assert!(m.delivery.speed.to_string().starts_with("ExtSpeed 12 %"));
    // Refused in an assumed frame, before anything is sent.
    let before = fake.function_ids().len();
    let mut assumed = m.clone();
    assumed.frame = FrameSource::Assumed;
    let (tx, _rx) = unbounded_channel();
    let r = arm.execute(assumed, tx, CancellationToken::new()).await;
    assert!(
        matches!(&r, Err(ArmError::Refused(e)) if e.contains("assumed frame")),
        "{r:?}"
    );
    // A plan of other settings (a speed the card did not show) is refused too.
    let mut faster = m.clone();
    faster.delivery.speed = qwengrasp::arm::MotionSpeed::ExtSpeedPercent {
        percent: 20.0,
        cap_percent: 25.0,
    };
    let (tx, _rx) = unbounded_channel();
    let r = arm.execute(faster, tx, CancellationToken::new()).await;
    assert!(matches!(&r, Err(ArmError::Refused(_))), "{r:?}");
    assert_eq!(fake.function_ids().len(), before, "{:?}", fake.commands());
    // The card's plan: ExtSpeed 12 and its three poses.
    let (tx, _rx) = unbounded_channel();
    arm.execute(m.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let received = fake.received();
    let speed: Vec<&Packet> = received
        .iter()
        .map(|r| &r.packet)
        .filter(|p| p.args.get(1).and_then(Variant::as_str) == Some("ExtSpeed"))
        .collect();
    assert_eq!(speed.len(), 1);
    assert_eq!(speed[0].args[2], Variant::R4(12.0));
    let moves: Vec<&Packet> = received
        .iter()
        .map(|r| &r.packet)
        .filter(|p| p.id == 72)
        .collect();
    assert_eq!(moves.len(), 3);
    // The pre-grasp is a joint move (J, degrees); the others are the poses the card
    // shows: with tool 0, the flange's.
    assert!(moves[0].args[2].as_str().unwrap().starts_with("J("));
    for (p, (w, tcp, _)) in moves.iter().zip(m.waypoints()).skip(1) {
        let want = &m.delivery.sent(tcp);
        let sent = p.args[2].as_str().unwrap();
        card::assert_close(&parse_pose(sent), want, &format!("{w}"));
        // The card shows the same numbers (one decimal) in the same unit.
        let shown = m.delivery.show(tcp);
        let v = qwengrasp::arm::bcap::pose_mm_deg(want);
        assert!(
            shown.starts_with(&format!("P({:.1}, {:.1}, {:.1}", v[0], v[1], v[2])),
            "{shown}"
        );
    }
}

/// `[arm.bcap] tool = 2`: `Robot_Change "Tool2"` before the moves, TCP poses sent, and
/// the controller's definition of tool 2 read and checked against the arm file's TCP:
/// as the arm file says, the grasp runs ("checked" on the step); 5 mm off, nothing
/// moves and the refusal says both; not reported, it runs and the step says so.
#[tokio::test]
async fn a_controller_tool_is_checked_against_the_arm_file() {
    let cobotta = qwengrasp::arm::ArmModel::builtin("cobotta").unwrap();
    let tcp = qwengrasp::arm::bcap::pose_mm_deg(&cobotta.gripper.t_flange_tcp);
    let def = |dz: f64| {
        format!(
            "P({}, {}, {}, {}, {}, {})",
            tcp[0],
            tcp[1],
            tcp[2] + dz,
            tcp[3],
            tcp[4],
            tcp[5]
        )
    };
    for (defs, ok, says) in [
        (vec![(2, def(0.0))], true, "checked against the arm file"),
        (vec![(2, def(5.0))], false, "off the arm file's TCP"),
        (vec![], true, "not reported by the controller"),
    ] {
        let fake = FakeController::start(FakeConfig {
            tool_defs: defs,
            ..FakeConfig::default()
        })
        .await
        .unwrap();
        let mut s = settings(&fake);
        s.tool = 2;
        let arm = BcapArm::cobotta(s).unwrap();
        arm.connect().await.unwrap();
        let plan = plan_for(&arm);
        assert!(plan.delivery.tool.describe().contains("controller tool 2"));
        let (tx, mut rx) = unbounded_channel();
        let r = arm
            .execute(plan.clone(), tx, CancellationToken::new())
            .await;
        let cmds = fake.commands();
        assert!(
            cmds.iter()
                .any(|c| c.contains("Robot_Change") && c.contains("\"Tool2\"")),
            "{cmds:#?}"
        );
        let ev = drain(&mut rx);
        let text = format!("{ev:?} {r:?}");
        assert!(text.contains(says), "{text}");
        let moves: Vec<String> = cmds
            .into_iter()
            .filter(|c| c.starts_with("Robot_Move"))
            .collect();
        if ok {
            r.unwrap();
            // Tool 2 is the TCP: the grasp's pose is the plan's TCP pose.
            let grasp = fake
                .received()
                .into_iter()
                .filter(|r| r.packet.id == 72)
                .nth(1)
                .unwrap();
            assert_pose(
                &parse_pose(grasp.packet.args[2].as_str().unwrap()),
                &plan.grasp,
                "TCP pose",
            );
        } else {
            assert!(matches!(&r, Err(ArmError::Refused(_))), "{r:?}");
            assert!(moves.is_empty(), "nothing moves: {moves:?}");
        }
    }
}
