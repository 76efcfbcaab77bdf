//! The `urscript` backend against an in-process stand-in for a UR controller's secondary
//! interface (TCP, hand-written robot-state / robot-message packets): the script's poses,
//! limits and order, halt, refusals, a lost connection.

use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::arm::link::LinkError;
use qwengrasp::arm::urscript::{
    ASSUMED_FRAME_REFUSAL, GripperHooks, UrMotionLimits, UrPacket, UrScriptArm, parse_packet,
    script,
};
use qwengrasp::arm::{
    ArmBackend, ArmError, ArmEvent, ArmMode, ArmModel, FrameSource, MotionPlan, WorkspaceBox,
};
use regex::Regex;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc::{UnboundedReceiver, unbounded_channel};
use tokio_util::sync::CancellationToken;

fn ur5e() -> ArmModel {
    ArmModel::builtin("ur5e").expect("ur5e.toml loads")
}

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

fn grasp_pose() -> Isometry3<f64> {
    top_down(0.4, 0.0, 0.05, 0.3)
}

/// `a`'s plan of the grasp 0.4 m in front (its speed and gripper hooks in it).
fn plan_of(a: &UrScriptArm) -> MotionPlan {
    a.check(&grasp_pose(), 0.05, FrameSource::Scene)
        .plan
        .expect("the UR5e reaches a top-down grasp 0.4 m in front")
}

// ---- hand-written secondary-interface packets ---------------------------------

fn packet(kind: u8, body: &[u8]) -> Vec<u8> {
    let mut p = ((body.len() + 5) as u32).to_be_bytes().to_vec();
    p.push(kind);
    p.extend_from_slice(body);
    p
}

fn version_packet() -> Vec<u8> {
    let mut b = 1234u64.to_be_bytes().to_vec();
    b.push(0xFE); // source -2
    b.push(3); // version message
    b.push(9);
    b.extend_from_slice(b"URControl");
    b.push(5); // major
    b.push(11); // minor
    b.extend_from_slice(&3i32.to_be_bytes());
    b.extend_from_slice(&12345i32.to_be_bytes());
    b.extend_from_slice(b"01-02-2023, 10:00:00");
    packet(20, &b)
}

/// The UR5e's home pose (its arm file), radians: where the stand-in's arm stands.
fn ur5e_home() -> Vec<f64> {
    ArmModel::builtin("ur5e").unwrap().home_rad
}

fn state_packet(running: bool, protective: bool) -> Vec<u8> {
    state_packet_at(running, protective, &ur5e_home())
}

/// Robot mode data and joint data with the joints at `q_rad`.
fn state_packet_at(running: bool, protective: bool, q_rad: &[f64]) -> Vec<u8> {
    // Robot mode data: timestamp, 7 flags, robot mode, control mode, 3 doubles.
    let mut mode = 5678u64.to_be_bytes().to_vec();
    mode.extend_from_slice(&[1, 1, 1, 0, protective as u8, running as u8, 0]);
    mode.push(7); // RUNNING
    mode.push(0);
    for v in [1.0f64, 1.0, 1.0] {
        mode.extend_from_slice(&v.to_be_bytes());
    }
    let mut body = ((mode.len() + 5) as u32).to_be_bytes().to_vec();
    body.push(0);
    body.extend_from_slice(&mode);
    // Joint data (type 1), 41 bytes a joint: q_actual, q_target, qd_actual (f64),
    // I_actual, V_actual, T_motor, T_micro (f32), jointMode (u8).
    let mut joints = Vec::new();
    for q in q_rad {
        joints.extend_from_slice(&q.to_be_bytes());
        joints.extend_from_slice(&q.to_be_bytes());
        joints.extend_from_slice(&0f64.to_be_bytes());
        joints.extend_from_slice(&[0u8; 16]);
        joints.push(253); // JOINT_RUNNING_MODE
    }
    body.extend_from_slice(&((joints.len() + 5) as u32).to_be_bytes());
    body.push(1);
    body.extend_from_slice(&joints);
    packet(16, &body)
}

fn text_packet(text: &str) -> Vec<u8> {
    let mut b = 99u64.to_be_bytes().to_vec();
    b.push(0xFE);
    b.push(0); // text message
    b.extend_from_slice(text.as_bytes());
    packet(20, &b)
}

#[test]
fn packets_parse() {
    match parse_packet(&version_packet()).unwrap() {
        UrPacket::RobotMessage(m) => {
            let v = m.version.expect("version");
            assert_eq!(
                v.to_string(),
                "URControl 5.11.3.12345 (01-02-2023, 10:00:00)"
            );
        }
        other => panic!("{other:?}"),
    }
    match parse_packet(&state_packet(true, false)).unwrap() {
        UrPacket::RobotState {
            sub_packages,
            mode,
            joints_rad,
        } => {
            assert_eq!(sub_packages.iter().map(|s| s.0).collect::<Vec<_>>(), [0, 1]);
            assert_eq!(joints_rad, Some(ur5e_home()));
            let m = mode.expect("robot mode data");
            assert!(m.program_running && m.robot_power_on && !m.protective_stopped);
            assert_eq!(m.robot_mode, 7);
        }
        other => panic!("{other:?}"),
    }
    let mut bad = state_packet(false, false);
    bad[3] += 1; // length no longer matches
    assert!(parse_packet(&bad).is_err());
}

// ---- the stand-in controller ------------------------------------------------------

#[derive(Clone, Copy, PartialEq)]
enum Behaviour {
    /// Echo the script's textmsg markers as text messages (with program running), done.
    Run,
    /// Receive the script, then say nothing (the program "runs").
    Hold,
    /// Receive the script, then close the socket.
    Drop,
}

struct Server {
    port: u16,
    /// Every program received, in order ("def ... end\n").
    programs: UnboundedReceiver<String>,
}

async fn server(behaviour: Behaviour) -> Server {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let (tx, programs) = unbounded_channel();
    tokio::spawn(async move {
        let (sock, _) = listener.accept().await.unwrap();
        let (rd, mut wr) = sock.into_split();
        wr.write_all(&version_packet()).await.unwrap();
        wr.write_all(&state_packet(false, false)).await.unwrap();
        let mut rd = BufReader::new(rd);
        loop {
            // One program: lines up to "end".
            let mut program = String::new();
            loop {
                let mut line = String::new();
                if rd.read_line(&mut line).await.unwrap_or(0) == 0 {
                    return;
                }
                program.push_str(&line);
                if line.trim_end() == "end" {
                    break;
                }
            }
            let markers: Vec<String> = program
                .lines()
                .filter_map(|l| {
                    let l = l.trim();
                    l.strip_prefix("textmsg(\"")
                        .and_then(|r| r.strip_suffix("\")"))
                        .map(str::to_string)
                })
                .collect();
            let _ = tx.send(program);
            match behaviour {
                Behaviour::Run => {
                    wr.write_all(&state_packet(true, false)).await.unwrap();
                    for m in markers {
                        wr.write_all(&text_packet(&m)).await.unwrap();
                    }
                    wr.write_all(&state_packet(false, false)).await.unwrap();
                }
                Behaviour::Hold => {
                    wr.write_all(&state_packet(true, false)).await.unwrap();
                }
                Behaviour::Drop => return,
            }
        }
    });
    Server { port, programs }
}

fn arm(port: u16) -> UrScriptArm {
    let m = ur5e();
    let ws = m.workspace;
    UrScriptArm::new("127.0.0.1", port, m, ws)
        .with_limits(UrMotionLimits {
            speed_m_s: 0.08,
            accel_m_s2: 0.4,
            ..UrMotionLimits::default()
        })
        .unwrap()
        .with_gripper_hooks(GripperHooks::robotiq())
        .with_start_timeout(Duration::from_secs(20))
}

fn drain(rx: &mut UnboundedReceiver<ArmEvent>) -> Vec<ArmEvent> {
    let mut v = Vec::new();
    while let Ok(e) = rx.try_recv() {
        v.push(e);
    }
    v
}

struct Movel {
    pose: Isometry3<f64>,
    a: f64,
    v: f64,
    line: usize,
}

fn movels(program: &str) -> Vec<Movel> {
    let re = Regex::new(r"movel\(p\[([^\]]*)\],\s*a=([^,\s]+),\s*v=([^)\s]+)\)").unwrap();
    program
        .lines()
        .enumerate()
        .filter_map(|(i, l)| {
            let c = re.captures(l)?;
            let n: Vec<f64> = c[1].split(',').map(|t| t.trim().parse().unwrap()).collect();
            assert_eq!(n.len(), 6, "{l}");
            let rv = Vector3::new(n[3], n[4], n[5]);
            assert!(
                rv.norm() <= std::f64::consts::PI + 1e-9,
                "angle above pi: {l}"
            );
            Some(Movel {
                pose: Isometry3::from_parts(
                    Translation3::new(n[0], n[1], n[2]),
                    UnitQuaternion::from_scaled_axis(rv),
                ),
                a: c[2].parse().unwrap(),
                v: c[3].parse().unwrap(),
                line: i,
            })
        })
        .collect()
}

/// The program's `set_tcp(p[...])` pose, its `movej([...])` joints, and their lines.
fn set_tcp_and_movej(program: &str) -> (Isometry3<f64>, Vec<f64>, (usize, usize)) {
    let nums = |t: &str| -> Vec<f64> { t.split(',').map(|x| x.trim().parse().unwrap()).collect() };
    let tcp = Regex::new(r"^\s*set_tcp\(p\[([^\]]*)\]\)$").unwrap();
    let movej = Regex::new(r"^\s*movej\(\[([^\]]*)\],\s*a=[^,]+,\s*v=[^)]+\)$").unwrap();
    let (mut t, mut q) = (None, None);
    for (i, l) in program.lines().enumerate() {
        if let Some(c) = tcp.captures(l) {
            let n = nums(&c[1]);
            t = Some((
                i,
                Isometry3::from_parts(
                    Translation3::new(n[0], n[1], n[2]),
                    UnitQuaternion::from_scaled_axis(Vector3::new(n[3], n[4], n[5])),
                ),
            ));
        }
        if let Some(c) = movej.captures(l) {
            q = Some((i, nums(&c[1])));
        }
    }
    let (ti, t) = t.unwrap_or_else(|| panic!("no set_tcp in {program}"));
    let (qi, q) = q.unwrap_or_else(|| panic!("no movej in {program}"));
    assert_eq!(q.len(), 6);
    (t, q, (ti, qi))
}

fn assert_pose(got: &Isometry3<f64>, want: &Isometry3<f64>, what: &str) {
    let dp = (got.translation.vector - want.translation.vector).amax();
    let dr = got.rotation.angle_to(&want.rotation);
    assert!(dp < 1e-6, "{what}: position off by {dp:e} m");
    assert!(dr < 1e-6, "{what}: rotation off by {dr:e} rad");
}

fn assert_program(program: &str, plan: &MotionPlan) {
    assert!(program.starts_with("def qwengrasp_grasp():\n"), "{program}");
    assert!(
        program.ends_with("end\n"),
        "not newline-terminated: {program:?}"
    );
    // The pre-grasp is a joint move to the reach check's solution, after set_tcp with
    // the arm file's TCP; the approach and the lift are movels.
    let (tcp, q, jl) = set_tcp_and_movej(program);
    assert_pose(&tcp, &ur5e().gripper.t_flange_tcp, "set_tcp");
    for (a, b) in q.iter().zip(&plan.q_pre_grasp_rad) {
        assert!(
            (a - b).abs() < 1e-8,
            "movej {q:?} vs {:?}",
            plan.q_pre_grasp_rad
        );
    }
    let m = movels(program);
    assert_eq!(m.len(), 2, "{program}");
    assert!(
        jl.0 < jl.1 && jl.1 < m[0].line,
        "set_tcp, then movej, then movel: {program}"
    );
    assert_pose(&m[0].pose, &plan.grasp, "grasp");
    assert_pose(&m[1].pose, &plan.lift, "lift");
    for mv in &m {
        assert!((mv.a - 0.4).abs() < 1e-12 && (mv.v - 0.08).abs() < 1e-12);
    }
    let lines: Vec<&str> = program.lines().collect();
    let close = lines
        .iter()
        .position(|l| l.trim() == "rq_move_and_wait_mm(50.000)")
        .expect("close hook with the plan's width in mm");
    let open = lines
        .iter()
        .position(|l| l.trim() == "rq_move_and_wait_mm(80.000)")
        .expect("open hook with the full opening");
    assert!(open < jl.1, "open before the pre-grasp move");
    assert!(m[0].line < close && close < m[1].line);
    for step in ["pre-grasp", "approach", "close", "lift", "done"] {
        assert!(
            program.contains(&format!("textmsg(\"qwengrasp: {step}\")")),
            "{step} marker"
        );
    }
}

#[test]
fn script_has_the_plan_poses_limits_and_order() {
    let p = plan_of(&arm(1));
    let s = script(&p, "").unwrap();
    assert_program(&s, &p);
    // No hooks configured: comments, and the plan (the card) says so.
    let bare = UrScriptArm::new("127.0.0.1", 1, ur5e(), ur5e().workspace);
    let p = plan_of(&bare);
    let s = script(&p, "").unwrap();
    assert!(s.contains("# gripper close to 50.000 mm"), "{s}");
    assert!(!s.contains("rq_"));
    assert_eq!(p.delivery.gripper, qwengrasp::arm::GripperCommand::None);
    assert!(
        p.delivery
            .gripper
            .describe(p.open_width_m, p.width_m)
            .starts_with("none configured")
    );
    // A preamble goes first inside the program.
    let s = bare
        .with_preamble("def rq_move_and_wait_mm(w):\n  sleep(0.1)\nend")
        .script(&p)
        .unwrap();
    let lines: Vec<&str> = s.lines().collect();
    assert_eq!(lines[1].trim(), "def rq_move_and_wait_mm(w):", "{s}");
    // A plan of another backend's delivery is refused.
    let mut other = p.clone();
    other.delivery.speed = qwengrasp::arm::MotionSpeed::RosNode;
    assert!(script(&other, "").is_err());
}

#[tokio::test]
async fn connect_reads_version_and_state_then_executes_the_script() {
    let mut srv = server(Behaviour::Run).await;
    let a = arm(srv.port);
    assert_eq!((a.name(), a.mode()), ("urscript", ArmMode::Real));
    let info = a.check_connection().await.unwrap();
    assert_eq!(
        info.identity.as_deref(),
        Some("URControl 5.11.3.12345 (01-02-2023, 10:00:00)"),
        "{info}"
    );
    assert!(
        info.state.as_deref().unwrap().contains("robot mode 7"),
        "{info}"
    );
    let p = plan_of(&a);
    let (tx, mut rx) = unbounded_channel();
    tokio::time::timeout(
        Duration::from_secs(10),
        a.execute(p.clone(), tx, CancellationToken::new()),
    )
    .await
    .expect("done in time")
    .unwrap();
    let program = srv.programs.recv().await.unwrap();
    assert_program(&program, &p);
    let ev = drain(&mut rx);
    let names: Vec<&str> = ev
        .iter()
        .filter_map(|e| match e {
            ArmEvent::Step { name, .. } => Some(name.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(names, ["pre-grasp", "approach", "close", "lift"]);
    assert_eq!(ev.last(), Some(&ArmEvent::Done));
    let log = a.sent();
    assert_eq!(log.len(), 1);
    assert_eq!(log[0].text, program);
    assert_eq!(log[0].poses.len(), 3);
    assert_pose(&log[0].poses[1].1, &p.grasp, "logged grasp");
}

#[tokio::test]
async fn halt_sends_stopl_at_once() {
    let mut srv = server(Behaviour::Hold).await;
    let a = arm(srv.port);
    a.connect().await.unwrap();
    let (tx, mut rx) = unbounded_channel();
    let halt = CancellationToken::new();
    let h = halt.clone();
    let run = a.execute(plan_of(&a), tx, halt);
    let test = async {
        let program = srv.programs.recv().await.unwrap();
        assert!(program.starts_with("def qwengrasp_grasp"));
        tokio::time::sleep(Duration::from_millis(50)).await;
        let t0 = Instant::now();
        h.cancel();
        let stop = tokio::time::timeout(Duration::from_secs(2), srv.programs.recv())
            .await
            .expect("stop arrives")
            .unwrap();
        (stop, t0.elapsed())
    };
    let (r, (stop, dt)) = tokio::join!(run, test);
    assert_eq!(r, Err(ArmError::Halted));
    assert!(stop.contains("stopl(2.000000000)"), "{stop}");
    assert!(stop.starts_with("def qwengrasp_stop():") && stop.ends_with("end\n"));
    assert!(dt < Duration::from_millis(500), "stop after {dt:?}");
    assert!(drain(&mut rx).contains(&ArmEvent::Halted));
    let log = a.sent();
    assert_eq!(log.last().unwrap().label, "stop");
}

#[tokio::test]
async fn connection_lost_during_execution_fails_at_once() {
    let mut srv = server(Behaviour::Drop).await;
    let a = arm(srv.port);
    a.connect().await.unwrap();
    let (tx, mut rx) = unbounded_channel();
    let t0 = Instant::now();
    let r = tokio::time::timeout(
        Duration::from_secs(5),
        a.execute(plan_of(&a), tx, CancellationToken::new()),
    )
    .await
    .expect("fails well before the 20 s start timeout");
    assert!(srv.programs.recv().await.is_some());
    assert!(
        matches!(r, Err(ArmError::Link(LinkError::Lost(_)))),
        "{r:?}"
    );
    assert!(t0.elapsed() < Duration::from_secs(2));
    assert!(matches!(drain(&mut rx).last(), Some(ArmEvent::Failed(_))));
    assert!(!a.is_connected());
}

#[tokio::test]
async fn protective_stop_fails() {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    tokio::spawn(async move {
        let (mut sock, _): (TcpStream, _) = listener.accept().await.unwrap();
        sock.write_all(&version_packet()).await.unwrap();
        let mut buf = vec![0u8; 4096];
        use tokio::io::AsyncReadExt;
        let _ = sock.read(&mut buf).await;
        sock.write_all(&state_packet(false, true)).await.unwrap();
        tokio::time::sleep(Duration::from_secs(5)).await;
    });
    let a = arm(port);
    a.connect().await.unwrap();
    let (tx, _rx) = unbounded_channel();
    let r = tokio::time::timeout(
        Duration::from_secs(3),
        a.execute(plan_of(&a), tx, CancellationToken::new()),
    )
    .await
    .unwrap();
    match r {
        Err(ArmError::Failed(e)) => assert!(e.contains("PROTECTIVE STOP"), "{e}"),
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn refusals() {
    let m = ur5e();
    let ws = m.workspace;
    let a = UrScriptArm::new("127.0.0.1", 1, m.clone(), ws);
    // Assumed frame: refused before any planning.
    let r = a.check(&grasp_pose(), 0.05, FrameSource::Assumed);
    assert!(!r.is_reachable());
    assert!(
        r.reason().unwrap().contains(ASSUMED_FRAME_REFUSAL),
        "{:?}",
        r.reason()
    );
    // The same grasp in a calibrated frame is reachable.
    assert!(
        a.check(&grasp_pose(), 0.05, FrameSource::Scene)
            .is_reachable()
    );
    // Outside the box.
    let small = WorkspaceBox::new(-0.2, 0.2, -0.2, 0.2, 0.0, 0.5).unwrap();
    let b = UrScriptArm::new("127.0.0.1", 1, m.clone(), small);
    let r = b.check(&grasp_pose(), 0.05, FrameSource::Scene);
    assert!(r.reason().unwrap().contains("outside the workspace box"));
    // Above the speed cap.
    let too_fast = UrScriptArm::new("127.0.0.1", 1, m.clone(), ws).with_limits(UrMotionLimits {
        speed_m_s: 0.3,
        accel_m_s2: 0.4,
        ..UrMotionLimits::default()
    });
    assert!(matches!(too_fast, Err(ArmError::Refused(e)) if e.contains("above the cap")));
    let capped = UrScriptArm::new("127.0.0.1", 1, m.clone(), ws)
        .with_caps(0.5, 1.0)
        .unwrap()
        .with_limits(UrMotionLimits {
            speed_m_s: 0.3,
            accel_m_s2: 0.4,
            ..UrMotionLimits::default()
        });
    assert!(capped.is_ok());
    // Disconnected.
    let (tx, mut rx) = unbounded_channel();
    let r = a.execute(plan_of(&a), tx, CancellationToken::new()).await;
    assert!(matches!(r, Err(ArmError::Refused(e)) if e.contains("not connected")));
    assert!(matches!(drain(&mut rx).as_slice(), [ArmEvent::Failed(_)]));
    assert!(a.sent().is_empty());
    // A plan outside the box is refused at execution too (nothing sent).
    let mut srv = server(Behaviour::Run).await;
    let c = UrScriptArm::new("127.0.0.1", srv.port, m, small);
    c.connect().await.unwrap();
    let (tx, _rx) = unbounded_channel();
    let r = c.execute(plan_of(&a), tx, CancellationToken::new()).await;
    assert!(matches!(r, Err(ArmError::InvalidPlan(e)) if e.contains("outside the workspace box")));
    assert!(c.sent().is_empty());
    assert!(srv.programs.try_recv().is_err());
}

#[path = "common/card.rs"]
mod card;

/// Issue 11, points 2-5 for URScript: the backend `connect::open` builds from `[arm]`
/// and `[arm.urscript]` (tool speed 0.07 m/s, 0.3 m/s^2, Robotiq hooks, waypoints 0.07 m
/// back / 0.11 m up) plans the card; the card shows that speed and those hooks; the
/// program the controller receives has exactly the card's poses (1e-6), speed and
/// gripper lines. An assumed frame is refused at execute, nothing sent.
#[tokio::test]
async fn the_program_has_the_cards_speed_hooks_and_poses() {
    let mut srv = server(Behaviour::Run).await;
    let mut s = card::settings(&format!("urscript://127.0.0.1:{}", srv.port));
    s.urscript.speed_m_s = 0.07;
    s.urscript.accel_m_s2 = 0.3;
    s.urscript.gripper_open = "rq_move_and_wait_mm({width_mm})".into();
    s.urscript.gripper_close = "rq_move_and_wait_mm({width_mm})\nsleep(0.2)".into();
    let arm = qwengrasp::arm::connect::open(&s).unwrap();
    arm.connect_and_identify().await.unwrap();
    let card = card::card(&arm, &s);
    let m = card::motion(&card, &s);
    assert_eq!(
        m.delivery.speed.to_string(),
        "movel v = 0.07 m/s, a = 0.3 m/s^2; movej v = 0.35 rad/s, a = 0.7 rad/s^2"
    );
    let close_mm = format!("rq_move_and_wait_mm({:.3})", m.width_m * 1e3);
    let shown = m.delivery.gripper.describe(m.open_width_m, m.width_m);
    assert!(shown.contains("rq_move_and_wait_mm(80.000)"), "{shown}");
    assert!(shown.contains(&close_mm), "{shown}");
    let mut assumed = m.clone();
    assumed.frame = FrameSource::Assumed;
    let (tx, _rx) = unbounded_channel();
    let r = arm.execute(assumed, tx, CancellationToken::new()).await;
    assert!(
        matches!(&r, Err(ArmError::Refused(e)) if e.contains(ASSUMED_FRAME_REFUSAL)),
        "{r:?}"
    );
    assert!(
        srv.programs.try_recv().is_err(),
        "nothing sent for an assumed frame"
    );
    let (tx, _rx) = unbounded_channel();
    tokio::time::timeout(
        Duration::from_secs(10),
        arm.execute(m.clone(), tx, CancellationToken::new()),
    )
    .await
    .unwrap()
    .unwrap();
    let program = srv.programs.recv().await.unwrap();
    let mv = movels(&program);
    assert_eq!(mv.len(), 2, "{program}");
    let (_, q, (_, movej_line)) = set_tcp_and_movej(&program);
    assert_eq!(q.len(), m.q_pre_grasp_rad.len());
    for (got, (w, want, _)) in mv.iter().zip(m.waypoints().into_iter().skip(1)) {
        card::assert_close(&got.pose, want, &format!("{w}"));
        assert!((got.v - 0.07).abs() < 1e-12 && (got.a - 0.3).abs() < 1e-12);
    }
    let lines: Vec<&str> = program.lines().map(str::trim).collect();
    let open = lines
        .iter()
        .position(|l| *l == "rq_move_and_wait_mm(80.000)");
    let close = lines.iter().position(|l| *l == close_mm);
    assert!(
        open.unwrap() < movej_line && mv[0].line < close.unwrap(),
        "{program}"
    );
    assert_eq!(lines[close.unwrap() + 1], "sleep(0.2)");
    // Without hooks in the config the card says so.
    let mut bare = s.clone();
    bare.urscript = Default::default();
    let arm = qwengrasp::arm::connect::open(&bare).unwrap();
    let m = card::motion(&card::card(&arm, &bare), &bare);
    assert!(
        m.delivery
            .gripper
            .describe(m.open_width_m, m.width_m)
            .starts_with("none configured")
    );
}

/// `[arm.urscript]` and `[arm.rosbridge]` are read from the config file; an unknown key
/// or a speed above its cap is a clear error.
#[test]
fn arm_sections_come_from_the_config_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("config.toml");
    std::fs::write(
        &path,
        r#"
[arm]
url = "urscript://10.0.0.2"
[arm.waypoints]
pregrasp_m = 0.08
lift_m = 0.2
[arm.urscript]
gripper_open = "rq_move_and_wait_mm({width_mm})"
gripper_close = "rq_move_and_wait_mm({width_mm})"
speed_m_s = 0.1
[arm.rosbridge]
pregrasp_topic = "/cell/pre"
grasp_topic = "/cell/grasp"
lift_topic = "/cell/lift"
gripper_topic = "/cell/gripper"
action = "/cell/execute_grasp"
"#,
    )
    .unwrap();
    let c = qwengrasp::config::AppConfig::load(Some(&path)).unwrap();
    assert_eq!(
        c.arm.urscript.gripper_open,
        "rq_move_and_wait_mm({width_mm})"
    );
    assert_eq!(c.arm.urscript.speed_m_s, 0.1);
    assert_eq!(c.arm.rosbridge.lift_topic, "/cell/lift");
    assert_eq!(c.arm.rosbridge.gripper_topic, "/cell/gripper");
    assert_eq!(c.arm.rosbridge.action, "/cell/execute_grasp");
    assert_eq!(c.arm.waypoints.lift_m, 0.2);
    std::fs::write(&path, "[arm.urscript]\ngripper = \"x\"\n").unwrap();
    let e = qwengrasp::config::AppConfig::load(Some(&path)).unwrap_err();
    assert!(e.to_string().contains("gripper"), "{e}");
    let mut s = qwengrasp::arm::ArmSettings {
        url: "urscript://127.0.0.1:1".into(),
        ..Default::default()
    };
    s.urscript.speed_m_s = 0.5;
    let e = qwengrasp::arm::connect::open(&s).err().unwrap();
    assert!(e.to_string().contains("above the cap"), "{e}");
}
