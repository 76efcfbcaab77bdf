//! Issue 29, point 5: the workspace box holds the whole tool and the way there: the
//! adapter and the wrist up to the flange (the arm file's `[mount]`), besides the palm
//! and fingers, and the joint move from where the arm stands at confirm to pre-grasp
//! (sampled, the tool checked at each sample), before anything moves. The sim arm and
//! the b-CAP backend (against the fake controller, which answers `CurJnt` with the
//! arm's joints) are driven as the terminal drives them.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use qwengrasp::arm::bcap::{BcapArm, BcapSettings, func};
use qwengrasp::arm::{
    ArmBackend, ArmError, ArmEvent, ArmModel, FrameSource, SimArm, Unreachable, WorkspaceBox,
};
use tokio_util::sync::CancellationToken;

#[path = "common/fake_bcap.rs"]
mod fake_bcap;

/// A top-down grasp (approach = base -z) at `p`, closing axis along base x.
fn top_down(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    let gx = Vector3::x();
    let gz = -Vector3::z();
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[gx, gz.cross(&gx), gz]));
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// `q` with the base joint turned half a turn (toward 0, within the UR's +-2 pi).
fn turned_half(q: &[f64]) -> Vec<f64> {
    let mut v = q.to_vec();
    v[0] += if v[0] > 0.0 { -PI } else { PI };
    v
}

/// `q` with the base joint turned 10 degrees.
fn beside(q: &[f64]) -> Vec<f64> {
    let mut v = q.to_vec();
    v[0] -= 10f64.to_radians();
    v
}

fn ur5e() -> ArmModel {
    ArmModel::builtin("ur5e").unwrap()
}

/// A roof 0.02 m above the palm's back at the lift (TCP 0.18 m, palm and fingers 0.075
/// m above it) holds the palm and fingers all the way but not the adapter to tool0
/// (0.15 m above the TCP): refused, naming the adapter; under the model's own box it
/// plans.
#[test]
fn the_adapter_must_be_inside_the_box() {
    let m = ur5e();
    let g = top_down(0.45, 0.0, 0.03);
    let roof = 0.18 + 0.075 + 0.02;
    let ws = WorkspaceBox::new(-0.85, 0.85, -0.85, 0.85, -0.05, roof).unwrap();
    match SimArm::new(m.clone())
        .with_workspace(ws)
        .check(&g, 0.03, FrameSource::Scene)
        .plan
    {
        Err(Unreachable::OutsideWorkspace { part, p_base_m, .. }) => {
            assert_eq!(part, "adapter");
            assert!(p_base_m.z > roof - 0.035, "{p_base_m}");
        }
        other => panic!("{other:?}"),
    }
    assert!(
        SimArm::new(m)
            .check(&g, 0.03, FrameSource::Scene)
            .is_reachable()
    );
}

/// The wrist's links (wrist 2 -> wrist 3 -> tool0 for the UR5e) are checked at the
/// solved joints: a box whose side passes beyond the palm and fingers but through the
/// wrist (which stands off the tool axis by more than 0.1 m) refuses, naming a wrist
/// joint.
#[test]
fn the_wrist_must_be_inside_the_box() {
    let m = ur5e();
    let g = top_down(0.45, 0.0, 0.03);
    let plan = SimArm::new(m.clone())
        .check(&g, 0.03, FrameSource::Scene)
        .plan
        .unwrap();
    // Where the wrist reaches farthest from the TCP across the approach, at pre-grasp:
    // the box's face on that side is put 0.01 m inside the wrist's surface.
    let pts = m.link_points_base_m(&plan.q_pre_grasp_rad);
    let n = pts.len();
    let tcp = plan.pre_grasp.translation.vector;
    let (axis, p) = (0..2)
        .flat_map(|k| pts[n - 4..n - 1].iter().map(move |p| (k, *p)))
        .max_by(|(i, a), (j, b)| (a[*i] - tcp[*i]).abs().total_cmp(&(b[*j] - tcp[*j]).abs()))
        .unwrap();
    let d = p[axis] - tcp[axis];
    // Past the palm and fingers (0.06 m from the TCP across the approach).
    assert!(d.abs() > 0.09, "the wrist is only {d} m off the tool axis");
    let mut b = [-0.85, 0.85, -0.85, 0.85, -0.05, 1.0];
    if d > 0.0 {
        b[2 * axis + 1] = p[axis] + 0.035;
    } else {
        b[2 * axis] = p[axis] - 0.035;
    }
    let ws = WorkspaceBox::new(b[0], b[1], b[2], b[3], b[4], b[5]).unwrap();
    match SimArm::new(m)
        .with_workspace(ws)
        .check(&g, 0.03, FrameSource::Scene)
        .plan
    {
        Err(Unreachable::OutsideWorkspace { part, .. }) => {
            assert!(part.starts_with("wrist ("), "{part}")
        }
        other => panic!("{other:?}"),
    }
}

/// The UR5e stands at the pre-grasp's joints turned half a turn about the base (the
/// tool behind the base): the joint move to the pre-grasp in front sweeps the tool
/// around the base, through |y| = 0.45 m or so. Under a box 0.6 m wide in y the grasp itself plans, the
/// arm's start pose is inside, and the sweep is not: the sim refuses before moving, and
/// says where along the move it left the box. From 10 degrees beside it executes.
#[tokio::test]
async fn the_joint_move_from_the_arms_pose_to_pre_grasp_is_checked() {
    let m = ur5e();
    let ws = WorkspaceBox::new(-0.85, 0.85, -0.3, 0.3, -0.05, 1.0).unwrap();
    let g = top_down(0.45, 0.0, 0.03);
    let plan = SimArm::new(m.clone())
        .with_workspace(ws)
        .check(&g, 0.03, FrameSource::Scene)
        .plan
        .unwrap();
    let behind = turned_half(&plan.q_pre_grasp_rad);
    qwengrasp::arm::body::check_at_joints(&m, &ws, &behind, 0.08, "start").unwrap();
    let arm = SimArm::new(m.clone())
        .with_workspace(ws)
        .with_time_scale(0.0)
        .with_joints(behind.clone());
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let r = arm
        .execute(plan.clone(), tx, CancellationToken::new())
        .await;
    let Err(ArmError::Refused(why)) = &r else {
        panic!("{r:?}")
    };
    assert!(
        why.contains("arm's pose now -> pre-grasp (")
            && !why.contains("(0 %")
            && !why.contains("(100 %"),
        "{why}"
    );
    assert_eq!(arm.state().q_rad, behind, "the sim moved");
    let mut events = Vec::new();
    while let Ok(e) = rx.try_recv() {
        events.push(e);
    }
    assert!(
        matches!(events.as_slice(), [ArmEvent::Failed(e)] if e.contains("nothing was moved")),
        "{events:?}"
    );
    // From 10 degrees beside the pre-grasp the same plan executes.
    let arm = SimArm::new(m)
        .with_workspace(ws)
        .with_time_scale(0.0)
        .with_joints(beside(&plan.q_pre_grasp_rad));
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    arm.execute(plan, tx, CancellationToken::new())
        .await
        .unwrap();
}

/// The b-CAP backend reads the arm's joints (`Robot_Execute(robot, "CurJnt", "")`, 8
/// doubles in degrees) before TakeArm and checks the PTP move from there: from the turned
/// pose nothing but connection traffic and that read reaches the controller; from 10
/// degrees beside the pre-grasp the grasp is sent. A controller whose CurJnt is not an array refuses too.
#[tokio::test]
async fn bcap_reads_the_joints_and_refuses_a_move_that_leaves_the_box() {
    use fake_bcap::{FailRule, FakeConfig, FakeController};
    let ws = WorkspaceBox::new(-0.85, 0.85, -0.3, 0.3, -0.05, 1.0).unwrap();
    let run = |joints_deg: Vec<f64>, fail: Vec<FailRule>| async move {
        let fake = FakeController::start(FakeConfig {
            joints_deg,
            fail,
            ..FakeConfig::default()
        })
        .await
        .unwrap();
        let arm = BcapArm::new(BcapSettings::new(&fake.addr().to_string()), ur5e())
            .unwrap()
            .with_workspace(ws);
        arm.connect().await.unwrap();
        let plan = arm
            .check(&top_down(0.45, 0.0, 0.03), 0.03, FrameSource::Scene)
            .plan
            .unwrap();
        let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
        let r = arm.execute(plan, tx, CancellationToken::new()).await;
        let sent: Vec<String> = fake
            .received()
            .iter()
            .map(|p| p.packet.describe_request())
            .collect();
        (r, sent)
    };
    let plan = SimArm::new(ur5e())
        .with_workspace(ws)
        .check(&top_down(0.45, 0.0, 0.03), 0.03, FrameSource::Scene)
        .plan
        .unwrap();
    let behind: Vec<f64> = turned_half(&plan.q_pre_grasp_rad)
        .iter()
        .map(|q| q.to_degrees())
        .collect();
    let (r, sent) = run(behind, Vec::new()).await;
    assert!(
        matches!(&r, Err(ArmError::Refused(e)) if e.contains("arm's pose now -> pre-grasp")),
        "{r:?}"
    );
    assert!(sent.iter().any(|s| s.contains("CurJnt")), "{sent:?}");
    for never in ["TakeArm", "Motor", "Robot_Move", "HandMoveA"] {
        assert!(!sent.iter().any(|s| s.contains(never)), "{never}: {sent:?}");
    }
    let near: Vec<f64> = beside(&plan.q_pre_grasp_rad)
        .iter()
        .map(|q| q.to_degrees())
        .collect();
    let (r, sent) = run(near.clone(), Vec::new()).await;
    assert!(r.is_ok(), "{r:?}");
    let at = |needle: &str| sent.iter().position(|s| s.contains(needle)).unwrap();
    assert!(at("CurJnt") < at("TakeArm") && at("TakeArm") < at("Robot_Move"));
    // CurJnt failing: refused with the controller's code, nothing moved.
    let fail = vec![FailRule {
        function: func::ROBOT_EXECUTE,
        command: Some("CurJnt".into()),
        code: qwengrasp::arm::bcap::codec::E_FAIL,
    }];
    let (r, sent) = run(near, fail).await;
    assert!(r.is_err(), "{r:?}");
    assert!(!sent.iter().any(|s| s.contains("TakeArm")), "{sent:?}");
}

/// The wrist along the straight approach and lift is checked on the joint interpolation
/// between the waypoints' solutions, not on the controller's straight line: how far the
/// TCP strays from that line under the interpolation, for top-down UR5e grasps across
/// the table (0.10 m approach, 0.15 m lift): 9.1 mm at most on this build. Printed,
/// and held under 1 cm.
#[test]
fn the_joint_interpolation_stays_near_the_straight_moves() {
    let m = ur5e();
    let mut worst = 0.0f64;
    for (x, y) in [
        (0.45, 0.0),
        (0.35, -0.25),
        (0.55, 0.2),
        (0.3, 0.3),
        (0.6, -0.1),
    ] {
        let plan = SimArm::new(m.clone())
            .check(&top_down(x, y, 0.03), 0.03, FrameSource::Scene)
            .plan
            .unwrap();
        for (qa, qb, a, b) in [
            (
                &plan.q_pre_grasp_rad,
                &plan.q_grasp_rad,
                plan.pre_grasp,
                plan.grasp,
            ),
            (&plan.q_grasp_rad, &plan.q_lift_rad, plan.grasp, plan.lift),
        ] {
            let (pa, pb) = (a.translation.vector, b.translation.vector);
            for k in 0..=20 {
                let f = k as f64 / 20.0;
                let q: Vec<f64> = qa.iter().zip(qb).map(|(a, b)| a + (b - a) * f).collect();
                let p = m.fk_tcp(&q).translation.vector;
                // Distance from the segment pa -> pb.
                let d = pb - pa;
                let t = ((p - pa).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                worst = worst.max((p - (pa + d * t)).norm());
            }
        }
    }
    println!(
        "joint interpolation strays {:.2} mm from the straight moves at most",
        worst * 1e3
    );
    assert!(worst < 0.01, "{worst} m");
}
