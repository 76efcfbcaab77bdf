//! The arm module: FK against the check values of shared/arm/kinematics.md, IK round
//! trips, reachability, the workspace box, the simulated execution and the assumed
//! base frame.

use std::f64::consts::{FRAC_PI_2, PI};
use std::time::{Duration, Instant};

use nalgebra::{
    Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
};
use qwengrasp::arm::{
    ArmBackend, ArmEvent, ArmMode, ArmModel, ArmPlanning, AssumedBaseOffset, FrameSource,
    IkOptions, SimArm, Unreachable, Waypoint, WorkspaceBox, assumed_t_base_cam, plan_grasp,
};
use qwengrasp::cloud::Plane;
use tokio_util::sync::CancellationToken;

fn cobotta() -> ArmModel {
    ArmModel::builtin("cobotta").expect("cobotta.toml loads")
}

fn ur5e() -> ArmModel {
    ArmModel::builtin("ur5e").expect("ur5e.toml loads")
}

fn assert_vec(got: Vector3<f64>, want: [f64; 3], tol: f64, what: &str) {
    let d = (got - Vector3::from(want)).amax();
    assert!(d < tol, "{what}: got {got:?}, want {want:?} (diff {d:e})");
}

/// Splitmix64: deterministic samples without a dependency on rand's API.
struct Rng(u64);
impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    fn in_limits(&mut self, m: &ArmModel) -> Vec<f64> {
        m.joints
            .iter()
            .map(|j| j.lower_rad + (j.upper_rad - j.lower_rad) * self.next_f64())
            .collect()
    }
}

/// A top-down grasp (approach = base -z) at `p`, closing axis at `yaw` in the x-y plane.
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

// ---- forward kinematics ------------------------------------------------------

#[test]
fn cobotta_fk_matches_kinematics_md_1_3() {
    let m = cobotta();
    assert_eq!(m.dof(), 6);
    let cases: [([f64; 6], [f64; 3], [f64; 3]); 3] = [
        ([0.0; 6], [-0.012, -0.0445, 0.5645], [0.0, 0.0, 1.0]),
        (
            [0.0, 0.0, FRAC_PI_2, 0.0, FRAC_PI_2, 0.0],
            [0.1775, -0.0445, 0.315],
            [0.0, 0.0, -1.0],
        ),
        (
            [0.3, -0.4, 1.2, 0.5, 0.8, -0.6],
            [0.117055, 0.013014, 0.443485],
            [0.794844, 0.605872, 0.033796],
        ),
    ];
    for (q, p, z) in cases {
        let t = m.fk_flange(&q);
        assert_vec(t.translation.vector, p, 1e-5, "cobotta flange position");
        let r = t.rotation.to_rotation_matrix().into_inner();
        assert_vec(r.column(2).into_owned(), z, 1e-5, "cobotta flange z axis");
    }
    let want = [
        [0.17527, -0.58095, 0.794844],
        [-0.175903, 0.775872, 0.605872],
        [-0.968679, -0.246007, 0.033796],
    ];
    let r = m
        .fk_flange(&[0.3, -0.4, 1.2, 0.5, 0.8, -0.6])
        .rotation
        .to_rotation_matrix()
        .into_inner();
    for (i, row) in want.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            assert!((r[(i, j)] - v).abs() < 1e-5, "R[{i}][{j}] = {}", r[(i, j)]);
        }
    }
    // q = 0 is outside the limits (joint_3 >= 0.314); the home pose is inside.
    assert!(!m.within_limits(&[0.0; 6]));
    assert!(m.within_limits(&m.home_rad));
}

#[test]
fn ur5e_fk_matches_kinematics_md_2_5() {
    let m = ur5e();
    // UR base frame (DH), then ROS base_link = base turned pi about z (tool0 positions).
    let cases: [([f64; 6], [f64; 3]); 3] = [
        ([0.0; 6], [-0.8172, -0.2329, 0.0628]),
        (
            [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0],
            [0.0, -0.2329, 1.0794],
        ),
        (
            [0.3, -1.2, 1.0, -0.8, 0.5, 0.7],
            [-0.55391, -0.40237, 0.622847],
        ),
    ];
    let t_baselink_base = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI),
    );
    for (q, p) in cases {
        let t = m.fk_flange(&q);
        assert_vec(t.translation.vector, p, 1e-5, "ur5e flange (UR base)");
        let t_ros = t_baselink_base * t;
        assert_vec(
            t_ros.translation.vector,
            [-p[0], -p[1], p[2]],
            1e-5,
            "ur5e tool0 (ROS base_link)",
        );
    }
    let r0 = m.fk_flange(&[0.0; 6]).rotation.to_rotation_matrix();
    assert_vec(
        r0.matrix().column(2).into_owned(),
        [0.0, -1.0, 0.0],
        1e-9,
        "z at q=0",
    );
    let r0_ros = (t_baselink_base.rotation * m.fk_flange(&[0.0; 6]).rotation).to_rotation_matrix();
    assert_vec(
        r0_ros.matrix().column(2).into_owned(),
        [0.0, 1.0, 0.0],
        1e-9,
        "ROS z",
    );
    let want = [
        [0.972702, 0.231756, 0.011878],
        [-0.082936, 0.394984, -0.914937],
        [-0.216733, 0.888975, 0.403423],
    ];
    let r = m
        .fk_flange(&[0.3, -1.2, 1.0, -0.8, 0.5, 0.7])
        .rotation
        .to_rotation_matrix()
        .into_inner();
    for (i, row) in want.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            assert!((r[(i, j)] - v).abs() < 1e-5, "R[{i}][{j}] = {}", r[(i, j)]);
        }
    }
}

/// The other two arms of kinematics.md (3.6 Panda, 4.5 xArm6) as inline descriptions:
/// they exercise the `modified_dh` convention, a fixed flange joint and a 7-joint chain.
const PANDA: &str = r#"
[arm]
name = "panda"
source = "frankaemika/docs@1da6bd33 control_parameters.rst; frankaemika/franka_description@b299b39d"
convention = "modified_dh"
home = [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
mdh = [
  [0.0,     0.333, 0.0],
  [0.0,     0.0,   -1.5707963267948966],
  [0.0,     0.316, 1.5707963267948966],
  [0.0825,  0.0,   1.5707963267948966],
  [-0.0825, 0.384, -1.5707963267948966],
  [0.0,     0.0,   1.5707963267948966],
  [0.088,   0.0,   1.5707963267948966],
]
flange_xyz = [0.0, 0.0, 0.107]
lower = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
upper = [ 2.8973,  1.7628,  2.8973, -0.0698,  2.8973,  3.7525,  2.8973]
velocity = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
[[arm.check]]
q = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
flange_xyz = [0.088, 0.0, 0.926]
flange_z = [0.0, 0.0, -1.0]
[gripper]
name = "franka_hand"
closing_axis = [0.7071067811865476, 0.7071067811865476, 0.0]  # hand y = link8 Rz(-pi/4) y
approach_axis = [0, 0, 1]
tcp_xyz = [0.0, 0.0, 0.1034]
max_gap = 0.08
speed_m_s = 0.2
[workspace]
box_m = [-0.9, 0.9, -0.9, 0.9, -0.1, 1.2]
"#;

const XARM6: &str = r#"
[arm]
name = "xarm6"
source = "xArm-Developer/ufactory_docs@a77fb6d8 xarm-6.md"
convention = "modified_dh"
home = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
mdh = [
  [0.0,        0.267,  0.0,                 0.0],
  [0.0,        0.0,    -1.5707963267948966, -1.3849179],
  [0.28948866, 0.0,    0.0,                 1.3849179],
  [0.0775,     0.3425, -1.5707963267948966, 0.0],
  [0.0,        0.0,    1.5707963267948966,  0.0],
  [0.076,      0.097,  -1.5707963267948966, 0.0],
]
lower = [-6.283185307179586, -2.059, -3.927, -6.283185307179586, -1.69297, -6.283185307179586]
upper = [ 6.283185307179586,  2.0944, 0.19198, 6.283185307179586,  3.141592653589793, 6.283185307179586]
velocity = [3.14, 3.14, 3.14, 3.14, 3.14, 3.14]
[gripper]
name = "generic"
closing_axis = [1, 0, 0]
approach_axis = [0, 0, 1]
tcp_xyz = [0.0, 0.0, 0.15]
max_gap = 0.08
speed_m_s = 0.1
[workspace]
box_m = [-0.7, 0.7, -0.7, 0.7, -0.1, 1.0]
"#;

#[test]
fn panda_and_xarm6_fk_match_kinematics_md_3_4_and_4_4() {
    let p = ArmModel::from_toml_str(PANDA).unwrap();
    assert_eq!(p.dof(), 7);
    let cases: [([f64; 7], [f64; 3], [f64; 3]); 3] = [
        ([0.0; 7], [0.088, 0.0, 0.926], [0.088, 0.0, 0.8226]),
        (
            [
                0.0,
                -PI / 4.0,
                0.0,
                -3.0 * PI / 4.0,
                0.0,
                FRAC_PI_2,
                PI / 4.0,
            ],
            [0.306891, 0.0, 0.590282],
            [0.306891, 0.0, 0.486882],
        ),
        (
            [0.3, -0.5, 0.2, -2.0, 0.4, 1.8, 0.6],
            [0.339647, 0.249705, 0.681516],
            [0.351713, 0.290081, 0.587093],
        ),
    ];
    for (q, flange, tcp) in cases {
        assert_vec(
            p.fk_flange(&q).translation.vector,
            flange,
            1e-5,
            "panda flange",
        );
        assert_vec(p.fk_tcp(&q).translation.vector, tcp, 1e-5, "panda hand TCP");
    }
    let x = ArmModel::from_toml_str(XARM6).unwrap();
    let cases: [([f64; 6], [f64; 3], [f64; 3]); 2] = [
        ([0.0; 6], [0.207, 0.0, 0.112], [0.0, 0.0, -1.0]),
        (
            [0.3, -0.5, -0.8, 0.4, 0.9, -0.6],
            [0.349866, 0.119941, 0.46782],
            [0.297682, 0.411387, -0.861479],
        ),
    ];
    for (q, flange, z) in cases {
        let t = x.fk_flange(&q);
        assert_vec(t.translation.vector, flange, 1e-5, "xarm6 flange");
        let r = t.rotation.to_rotation_matrix().into_inner();
        assert_vec(r.column(2).into_owned(), z, 1e-5, "xarm6 flange z");
    }
    // The 7-joint chain solves too.
    let (ok, _) = round_trip(&p, 3);
    assert!(ok >= 190, "panda: {ok}/200");
}

#[test]
fn tcp_frames_follow_the_grasp_convention() {
    // COBOTTA: closing axis = flange y, approach = flange z, TCP 0.05 m out.
    let m = cobotta();
    let t = m.gripper.t_flange_tcp;
    let r = t.rotation.to_rotation_matrix().into_inner();
    assert_vec(
        r.column(0).into_owned(),
        [0.0, 1.0, 0.0],
        1e-12,
        "cobotta TCP x",
    );
    assert_vec(
        r.column(2).into_owned(),
        [0.0, 0.0, 1.0],
        1e-12,
        "cobotta TCP z",
    );
    assert_vec(
        t.translation.vector,
        [0.0, 0.0, 0.05],
        1e-12,
        "cobotta TCP offset",
    );
    assert!((m.gripper.max_opening_m - 0.030).abs() < 1e-12);
    // At home the flange points down, so the TCP is 0.05 m below it.
    let home_tcp = m.fk_tcp(&m.home_rad).translation.vector;
    assert_vec(home_tcp, [0.1775, -0.0445, 0.265], 1e-9, "cobotta home TCP");
    let u = ur5e();
    assert_vec(
        u.gripper.t_flange_tcp.translation.vector,
        [0.0, 0.0, 0.15],
        1e-12,
        "ur5e TCP offset",
    );
}

#[test]
fn arm_files_are_validated_with_file_and_field_in_errors() {
    let text = ArmModel::builtin_text("cobotta").unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let bad_limits = text.replace(
        "lower = -1.047198, upper = 1.745329",
        "lower = 1.9, upper = 1.745329",
    );
    assert_ne!(bad_limits, text);
    let p = dir.path().join("bad-limits.toml");
    std::fs::write(&p, bad_limits).unwrap();
    let e = ArmModel::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("bad-limits.toml") && e.contains("arm.joints[1]"),
        "{e}"
    );

    let bad_check = text.replace(
        "flange_xyz = [0.1775, -0.0445, 0.315]",
        "flange_xyz = [0.1775, -0.0445, 0.316]",
    );
    let p = dir.path().join("bad-check.toml");
    std::fs::write(&p, bad_check).unwrap();
    let e = ArmModel::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("bad-check.toml") && e.contains("arm.check[1]"),
        "{e}"
    );

    let unknown = text.replace("max_gap = 0.030", "max_gap = 0.030\nmax_gapp = 1.0");
    let p = dir.path().join("unknown.toml");
    std::fs::write(&p, unknown).unwrap();
    let e = ArmModel::load(&p).unwrap_err().to_string();
    assert!(e.contains("unknown.toml") && e.contains("max_gapp"), "{e}");

    let bad_box = text.replace("box_m = [0.05, 0.42,", "box_m = [0.5, 0.42,");
    let p = dir.path().join("bad-box.toml");
    std::fs::write(&p, bad_box).unwrap();
    let e = ArmModel::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("bad-box.toml") && e.contains("workspace.box_m"),
        "{e}"
    );

    assert!(ArmModel::builtin("../etc/passwd").is_err());
    assert!(
        ArmModel::builtin("no-such-arm")
            .unwrap_err()
            .to_string()
            .contains("no-such-arm.toml")
    );
}

// ---- inverse kinematics ------------------------------------------------------

fn round_trip(m: &ArmModel, seed: u64) -> (usize, Duration) {
    let mut rng = Rng(seed);
    let opts = IkOptions::default();
    let mut ok = 0;
    let started = Instant::now();
    for _ in 0..200 {
        let q = rng.in_limits(m);
        let target = m.fk_tcp(&q);
        if let Ok(sol) = m.solve_ik(&target, None, &opts) {
            assert!(m.within_limits(&sol.q_rad));
            let got = m.fk_tcp(&sol.q_rad);
            let dp = (got.translation.vector - target.translation.vector).norm();
            let dr = got.rotation.angle_to(&target.rotation);
            assert!(dp < 1e-3 && dr < 1f64.to_radians(), "{dp} m, {dr} rad");
            ok += 1;
        }
    }
    (ok, started.elapsed())
}

#[test]
fn ik_round_trips_cobotta() {
    let m = cobotta();
    let (ok, t) = round_trip(&m, 1);
    eprintln!(
        "cobotta IK: {ok}/200 solved, {:.2} ms per solve",
        t.as_secs_f64() * 1e3 / 200.0
    );
    assert!(ok >= 190, "only {ok}/200 solved");
}

/// Seven joints: the IK's heap-matrix path (six joints run on stack matrices).
#[test]
fn ik_round_trips_panda() {
    let m = ArmModel::from_toml_str(PANDA).unwrap();
    assert_eq!(m.dof(), 7);
    let (ok, t) = round_trip(&m, 3);
    eprintln!(
        "panda IK: {ok}/200 solved, {:.2} ms per solve",
        t.as_secs_f64() * 1e3 / 200.0
    );
    assert!(ok >= 190, "only {ok}/200 solved");
}

#[test]
fn ik_round_trips_ur5e() {
    let m = ur5e();
    let (ok, t) = round_trip(&m, 2);
    eprintln!(
        "ur5e IK: {ok}/200 solved, {:.2} ms per solve",
        t.as_secs_f64() * 1e3 / 200.0
    );
    assert!(ok >= 190, "only {ok}/200 solved");
}

/// A straight move is followed from where the arm is: along 10 cm down from a solved
/// pose the joints change a little at each step and end on the target; a move that
/// leaves the reach stops with the fraction of the way it made.
#[test]
fn straight_moves_stay_on_the_branch_the_arm_is_on() {
    let m = ur5e();
    let opts = IkOptions::default();
    let from = top_down(0.4, 0.1, 0.2, 0.3);
    let q_from = m.solve_ik(&from, None, &opts).unwrap().q_rad;
    let to = top_down(0.4, 0.1, 0.1, 0.3);
    let q_to = m.solve_straight(&from, &q_from, &to, &opts).unwrap().q_rad;
    let (dp, dr) = qwengrasp::arm::kinematics::pose_error(&to, &m.fk_tcp(&q_to));
    assert!(dp.norm() < opts.position_tol_m && dr.norm() < opts.orientation_tol_rad);
    // Each centimetre of the way solved from the one before: no joint jumps.
    let mut q = q_from.clone();
    for k in 1..=10 {
        let pose = from.lerp_slerp(&to, k as f64 / 10.0);
        let next = m
            .solve_straight(&from, &q_from, &pose, &opts)
            .unwrap()
            .q_rad;
        let turn = q
            .iter()
            .zip(&next)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(turn < 15f64.to_radians(), "step {k}: {turn} rad");
        q = next;
    }
    assert_eq!(q, q_to);
    let far = top_down(1.5, 0.1, 0.1, 0.3);
    let e = m.solve_straight(&from, &q_from, &far, &opts).unwrap_err();
    assert!(e.to_string().contains("of the way"), "{e}");
}

#[test]
fn ik_fails_with_a_reason_for_unreachable_targets() {
    for m in [cobotta(), ur5e()] {
        let target = top_down(2.0, 0.0, 0.1, 0.0);
        let e = m
            .solve_ik(&target, None, &IkOptions::default())
            .unwrap_err();
        assert!(e.beyond_reach, "{e}");
        assert!(e.to_string().contains("beyond"), "{e}");
    }
    // Inside the reach bound but not reachable (COBOTTA at 0.55 m): the IK itself fails.
    let m = cobotta();
    let e = m
        .solve_ik(&top_down(0.55, 0.0, 0.05, 0.0), None, &IkOptions::default())
        .unwrap_err();
    assert!(!e.beyond_reach);
    assert!(e.best_position_error_m > 1e-3, "{e}");
    assert!(e.to_string().contains("no joint solution"), "{e}");
}

// ---- reachability ------------------------------------------------------------

#[test]
fn top_down_grasp_in_front_of_cobotta_is_reachable() {
    let arm = SimArm::new(cobotta());
    let g = top_down(0.30, 0.0, 0.02, FRAC_PI_2);
    let started = Instant::now();
    let reach = arm.check(&g, 0.02, FrameSource::Scene);
    let dt = started.elapsed();
    eprintln!("cobotta reach check: {:.2} ms", dt.as_secs_f64() * 1e3);
    let plan = reach.plan.as_ref().unwrap_or_else(|e| panic!("{e}"));
    assert!(reach.notes.iter().all(|n| !n.contains("assumed")));
    let m = arm.model();
    for (w, t, q) in plan.waypoints() {
        assert!(m.within_limits(q), "{w}");
        let got = m.fk_tcp(q);
        assert!(
            (got.translation.vector - t.translation.vector).norm() < 1e-3,
            "{w}"
        );
        assert!(
            got.rotation.angle_to(&t.rotation) < 1f64.to_radians(),
            "{w}"
        );
    }
    // Waypoints: pre-grasp 0.10 m back along the approach (= up), lift 0.15 m up.
    assert_vec(
        plan.grasp.translation.vector,
        [0.30, 0.0, 0.02],
        1e-12,
        "grasp",
    );
    assert_vec(
        plan.pre_grasp.translation.vector,
        [0.30, 0.0, 0.12],
        1e-12,
        "pre-grasp",
    );
    assert_vec(
        plan.lift.translation.vector,
        [0.30, 0.0, 0.17],
        1e-12,
        "lift",
    );
    assert!((plan.width_m - 0.02).abs() < 1e-12);
}

#[test]
fn far_grasps_are_not_reachable() {
    // The default box refuses it first...
    let arm = SimArm::new(cobotta());
    let reach = arm.check(&top_down(1.0, 0.0, 0.02, 0.0), 0.02, FrameSource::Scene);
    assert!(!reach.is_reachable());
    assert!(matches!(
        reach.plan,
        Err(Unreachable::OutsideWorkspace { ref at, .. }) if at == "pre-grasp"
    ));
    // ... and with the box out of the way, the IK does.
    let big = WorkspaceBox::new(-2.0, 2.0, -2.0, 2.0, -1.0, 2.0).unwrap();
    let arm = SimArm::new(cobotta()).with_workspace(big);
    let started = Instant::now();
    let reach = arm.check(&top_down(1.0, 0.0, 0.02, 0.0), 0.02, FrameSource::Scene);
    eprintln!(
        "cobotta unreachable check: {:.3} ms",
        started.elapsed().as_secs_f64() * 1e3
    );
    match &reach.plan {
        Err(Unreachable::IkFailed { waypoint, failure }) => {
            assert_eq!(*waypoint, Waypoint::PreGrasp);
            assert!(failure.beyond_reach);
        }
        other => panic!("{other:?}"),
    }
    assert!(reach.reason().unwrap().contains("IK failed for pre-grasp"));
    // Within the bound but too far for the COBOTTA (0.5 m out): IK fails too, after
    // every seed and both grasp orientations (the slowest kind of check).
    let started = Instant::now();
    let reach = arm.check(&top_down(0.5, 0.0, 0.02, 0.0), 0.02, FrameSource::Scene);
    let dt = started.elapsed().as_secs_f64() * 1e3;
    eprintln!("cobotta IK-failure check (0.5 m): {dt:.2} ms");
    assert!(dt < 200.0, "{dt} ms");
    assert!(
        matches!(reach.plan, Err(Unreachable::IkFailed { .. })),
        "{:?}",
        reach.plan
    );
}

#[test]
fn too_wide_grasps_are_refused() {
    let arm = SimArm::new(cobotta());
    let reach = arm.check(&top_down(0.30, 0.0, 0.02, 0.0), 0.035, FrameSource::Scene);
    assert!(matches!(reach.plan, Err(Unreachable::TooWide { .. })));
    assert!(
        reach.reason().unwrap().contains("30.0 mm"),
        "{:?}",
        reach.reason()
    );
    assert!(
        !arm.check(
            &top_down(0.30, 0.0, 0.02, 0.0),
            f64::NAN,
            FrameSource::Scene
        )
        .is_reachable()
    );
}

#[test]
fn reach_checks_are_fast() {
    // 40 top-down grasps over the COBOTTA's table area, various closing directions.
    let arm = SimArm::new(cobotta());
    let mut n = 0;
    let mut reachable = 0;
    let mut worst = Duration::ZERO;
    let started = Instant::now();
    for i in 0..5 {
        for k in 0..8 {
            let x = 0.18 + 0.04 * i as f64;
            let y = -0.12 + 0.03 * k as f64;
            let yaw = 0.4 * (i * 8 + k) as f64;
            let t0 = Instant::now();
            let r = arm.check(&top_down(x, y, 0.03, yaw), 0.02, FrameSource::Scene);
            worst = worst.max(t0.elapsed());
            n += 1;
            reachable += r.is_reachable() as usize;
        }
    }
    let mean = started.elapsed().as_secs_f64() * 1e3 / n as f64;
    eprintln!(
        "cobotta reach: {reachable}/{n} reachable, mean {mean:.2} ms, worst {:.2} ms",
        worst.as_secs_f64() * 1e3
    );
    assert!(reachable >= n * 3 / 4, "{reachable}/{n}");
    // Generous (debug builds, loaded CI); the target is < 20 ms in release.
    assert!(mean < 100.0, "mean {mean} ms");

    let arm = SimArm::new(ur5e());
    let started = Instant::now();
    let mut reachable = 0;
    for i in 0..20 {
        let a = 0.3 * i as f64;
        let r = arm.check(
            &top_down(0.5 * a.cos(), 0.5 * a.sin(), 0.05, a),
            0.05,
            FrameSource::Scene,
        );
        reachable += r.is_reachable() as usize;
    }
    let mean = started.elapsed().as_secs_f64() * 1e3 / 20.0;
    eprintln!("ur5e reach: {reachable}/20 reachable, mean {mean:.2} ms");
    assert!(reachable >= 18, "{reachable}/20");
}

#[test]
fn grasps_are_turned_about_the_approach_when_only_that_solves() {
    // Restrict joint_6 to +-0.5 rad: a grasp whose closing axis is 180 degrees from a
    // reachable one can only be done turned around (the gripper is symmetric).
    let mut m = cobotta();
    m.joints[5].lower_rad = -0.5;
    m.joints[5].upper_rad = 0.5;
    m.joints[3].lower_rad = -0.3;
    m.joints[3].upper_rad = 0.3;
    let planning = ArmPlanning::new(m.clone());
    let direct = plan_grasp(
        &planning,
        &top_down(0.28, 0.0, 0.03, FRAC_PI_2),
        0.02,
        FrameSource::Scene,
        SimArm::new(m.clone()).delivery(),
    )
    .expect("direct grasp reachable");
    assert!(!direct.flipped);
    let turned = plan_grasp(
        &planning,
        &top_down(0.28, 0.0, 0.03, -FRAC_PI_2),
        0.02,
        FrameSource::Scene,
        SimArm::new(m.clone()).delivery(),
    )
    .expect("turned grasp reachable");
    assert!(turned.flipped);
    // The plan's grasp is the requested one turned by pi about its z (approach).
    let want = top_down(0.28, 0.0, 0.03, FRAC_PI_2);
    assert!(turned.grasp.rotation.angle_to(&want.rotation) < 1e-9);
    let arm = SimArm::new(m);
    let r = arm.check(
        &top_down(0.28, 0.0, 0.03, -FRAC_PI_2),
        0.02,
        FrameSource::Scene,
    );
    assert!(r.notes.iter().any(|n| n.contains("180")), "{:?}", r.notes);
}

// ---- workspace box -----------------------------------------------------------

#[test]
fn workspace_box_parses_and_refuses() {
    let b: WorkspaceBox = "0.1, 0.4,-0.3,0.3,0,0.5".parse().unwrap();
    assert_eq!(b, WorkspaceBox::new(0.1, 0.4, -0.3, 0.3, 0.0, 0.5).unwrap());
    assert!(b.contains(&Point3::new(0.2, 0.0, 0.1)));
    assert!(b.contains(&Point3::new(0.1, -0.3, 0.0)));
    assert!(!b.contains(&Point3::new(0.05, 0.0, 0.1)));
    assert!(!b.contains(&Point3::new(0.2, 0.31, 0.1)));
    assert!(!b.contains(&Point3::new(0.2, 0.0, 0.6)));
    assert_eq!(b.to_string().parse::<WorkspaceBox>().unwrap(), b);
    assert!(
        "0.1,0.4,-0.3,0.3,0"
            .parse::<WorkspaceBox>()
            .unwrap_err()
            .contains("6 numbers")
    );
    assert!(
        "0.4,0.1,-0.3,0.3,0,0.5"
            .parse::<WorkspaceBox>()
            .unwrap_err()
            .contains("x0")
    );
    assert!(
        "a,0.1,-0.3,0.3,0,0.5"
            .parse::<WorkspaceBox>()
            .unwrap_err()
            .contains("\"a\"")
    );

    // A grasp inside the arm's reach but outside a tight box is refused by the box,
    // naming the waypoint that leaves it (here the lift, 0.15 m up).
    let tight: WorkspaceBox = "0.1,0.4,-0.3,0.3,-0.05,0.15".parse().unwrap();
    let arm = SimArm::new(cobotta()).with_workspace(tight);
    let r = arm.check(
        &top_down(0.3, 0.0, 0.02, FRAC_PI_2),
        0.02,
        FrameSource::Scene,
    );
    match &r.plan {
        Err(Unreachable::OutsideWorkspace { at, part, .. }) => {
            assert_eq!((at.as_str(), part.as_str()), ("lift", "TCP"))
        }
        other => panic!("{other:?}"),
    }
    assert!(r.reason().unwrap().contains("outside the workspace box"));
    let r = arm.check(
        &top_down(0.3, 0.35, 0.02, FRAC_PI_2),
        0.02,
        FrameSource::Scene,
    );
    assert!(matches!(
        r.plan,
        Err(Unreachable::OutsideWorkspace { ref at, .. }) if at == "pre-grasp"
    ));
}

// ---- simulated execution -----------------------------------------------------

fn a_plan(arm: &SimArm) -> qwengrasp::arm::MotionPlan {
    arm.check(
        &top_down(0.30, 0.05, 0.02, FRAC_PI_2),
        0.02,
        FrameSource::Scene,
    )
    .plan
    .expect("reachable")
}

#[tokio::test]
async fn sim_execution_reports_four_steps_then_done() {
    let arm = SimArm::new(cobotta()).with_time_scale(0.0);
    assert_eq!(arm.name(), "sim");
    assert_eq!(arm.mode(), ArmMode::Sim);
    let plan = a_plan(&arm);
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    arm.execute(plan.clone(), tx, CancellationToken::new())
        .await
        .unwrap();
    let mut events = Vec::new();
    while let Ok(e) = rx.try_recv() {
        events.push(e);
    }
    assert_eq!(events.len(), 5, "{events:?}");
    let names = ["pre-grasp", "approach", "close", "lift"];
    let targets = [
        &plan.q_pre_grasp_rad,
        &plan.q_grasp_rad,
        &plan.q_grasp_rad,
        &plan.q_lift_rad,
    ];
    for (i, name) in names.iter().enumerate() {
        match &events[i] {
            ArmEvent::Step {
                index,
                total,
                name: n,
                detail,
                q_rad,
            } => {
                assert_eq!((*index, *total, n.as_str()), (i, 4, *name));
                assert_eq!(q_rad.as_ref(), Some(targets[i]), "step {name}");
                assert!(
                    detail.contains("tcp = (") && detail.contains(" s"),
                    "{detail}"
                );
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(events[4], ArmEvent::Done);
    // The sim ends at the lift with the gripper closed to the width.
    let st = arm.state();
    assert_eq!(st.q_rad, plan.q_lift_rad);
    assert!((st.opening_m - 0.02).abs() < 1e-12);
    // Durations come from the velocity limits: the home -> pre-grasp move is not instant.
    assert!(arm.move_duration_s(&arm.model().home_rad, &plan.q_pre_grasp_rad) > 0.1);
}

#[tokio::test]
async fn halting_stops_promptly_with_no_further_steps() {
    // Simulated seconds run 10x faster than real time: each move still takes > 50 ms.
    let arm = SimArm::new(cobotta())
        .with_time_scale(0.1)
        .with_speed_fraction(0.5);
    let plan = a_plan(&arm);
    let first = arm.move_duration_s(&arm.model().home_rad, &plan.q_pre_grasp_rad) * 0.1;
    assert!(first > 0.05, "first move {first} s");
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let halt = CancellationToken::new();
    let h = halt.clone();
    let halter = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(20)).await;
        h.cancel();
        Instant::now()
    });
    let result = arm.execute(plan, tx, halt).await;
    let ended = Instant::now();
    let cancelled_at = halter.await.unwrap();
    assert_eq!(result, Err(qwengrasp::arm::ArmError::Halted));
    assert!(ended.duration_since(cancelled_at) < Duration::from_millis(50));
    let mut events = Vec::new();
    while let Ok(e) = rx.try_recv() {
        events.push(e);
    }
    assert_eq!(events.len(), 2, "{events:?}");
    assert!(matches!(&events[0], ArmEvent::Step { index: 0, .. }));
    assert_eq!(events[1], ArmEvent::Halted);
    // Stopped part-way between home and the pre-grasp.
    let st = arm.state();
    assert_ne!(st.q_rad, arm.model().home_rad);
}

#[tokio::test]
async fn invalid_plans_fail_without_moving() {
    let arm = SimArm::new(cobotta()).with_time_scale(0.0);
    let mut plan = a_plan(&arm);
    plan.q_grasp_rad[2] = 3.0; // outside joint_3's limits
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let r = arm.execute(plan, tx, CancellationToken::new()).await;
    assert!(
        matches!(r, Err(qwengrasp::arm::ArmError::InvalidPlan(_))),
        "{r:?}"
    );
    assert!(matches!(rx.try_recv(), Ok(ArmEvent::Failed(_))));
    assert_eq!(arm.state().q_rad, arm.model().home_rad);
}

// ---- assumed base frame ------------------------------------------------------

/// Without `[arm.assumed_base]` the assumed base stands the arm file's
/// `assumed_base_distance_m` from the target (the UR5e's 0.40 m, the COBOTTA's file
/// names none: 0.25 m); the config's offset, when given, wins.
#[test]
fn assumed_base_distance_comes_from_the_arm_unless_configured() {
    use qwengrasp::arm::ArmSettings;
    use qwengrasp::session::ArmContext;
    let context = |model: ArmModel, settings: &ArmSettings| {
        ArmContext::new(
            std::sync::Arc::new(SimArm::new(model)),
            settings,
            qwengrasp::grasp::GraspSettings::default(),
            None,
        )
        .unwrap()
        .assumed_base
    };
    let plain = ArmSettings::default();
    assert_eq!(
        context(ur5e(), &plain),
        AssumedBaseOffset::at_distance(0.40)
    );
    assert_eq!(context(cobotta(), &plain), AssumedBaseOffset::default());
    let set = ArmSettings {
        assumed_base: Some(AssumedBaseOffset::at_distance(0.3)),
        ..ArmSettings::default()
    };
    assert_eq!(context(ur5e(), &set), AssumedBaseOffset::at_distance(0.3));
}

#[test]
fn assumed_frame_stands_on_the_plane() {
    // A camera 0.8 m above a tilted table, looking forward-down.
    let n = Unit::new_normalize(Vector3::new(0.1, -0.8, -0.5));
    let on_table = Point3::new(0.05, 0.1, 0.9);
    let plane = Plane {
        normal: n,
        d_m: n.dot(&on_table.coords),
    };
    assert!(plane.signed_distance_m(&on_table).abs() < 1e-12);
    let offset = AssumedBaseOffset::default();
    let t_base_cam = assumed_t_base_cam(&plane, &on_table, &offset);
    // Base z (in the camera frame) is the plane normal.
    let z_cam = t_base_cam.inverse().rotation * Vector3::z();
    assert!((z_cam - n.into_inner()).norm() < 1e-12);
    // The grasp point on the plane is at height 0, 0.25 m along the base's +x.
    let p = t_base_cam * on_table;
    assert!(p.z.abs() < 1e-12, "{p}");
    assert!(
        (p.coords - Vector3::new(0.25, 0.0, 0.0)).norm() < 1e-12,
        "{p}"
    );
    // A point 5 cm above the plane is 5 cm up in the base frame.
    let above = t_base_cam * (on_table + n.into_inner() * 0.05);
    assert!((above.z - 0.05).abs() < 1e-12);
    // Base x points away from the camera: the camera's forward axis has +x in the base.
    let fwd = t_base_cam.rotation * Vector3::z();
    assert!(fwd.x > 0.0 && fwd.y.abs() < 1e-12);
    // Deterministic.
    assert_eq!(t_base_cam, assumed_t_base_cam(&plane, &on_table, &offset));
    // A point above the plane is projected before the offset is applied.
    let t2 = assumed_t_base_cam(&plane, &(on_table + n.into_inner() * 0.1), &offset);
    assert!((t2.translation.vector - t_base_cam.translation.vector).norm() < 1e-12);

    // Looking straight down the normal: x falls back to the image's up direction.
    let plane = Plane {
        normal: Unit::new_normalize(Vector3::new(0.0, 0.0, -1.0)),
        d_m: -0.7,
    };
    let c = Point3::new(0.0, 0.0, 0.7);
    let t = assumed_t_base_cam(&plane, &c, &offset);
    let img_up = t.rotation * -Vector3::y();
    assert!((img_up - Vector3::x()).norm() < 1e-12, "{img_up}");
    assert!((t * c).z.abs() < 1e-12);
}

#[test]
fn sim_accepts_assumed_frames_and_says_so() {
    // A top-down grasp on a table seen by a camera: with the assumed base the grasp
    // lands 0.25 m in front of the COBOTTA, within reach.
    let n = Unit::new_normalize(Vector3::new(0.0, -0.6, -0.8));
    let grasp_cam = Point3::new(0.0, 0.05, 0.6);
    let plane = Plane {
        normal: n,
        d_m: n.dot(&grasp_cam.coords) - 0.02, // grasp 2 cm above the table
    };
    let t_base_cam = assumed_t_base_cam(&plane, &grasp_cam, &AssumedBaseOffset::default());
    let p = t_base_cam * grasp_cam;
    assert!((p.z - 0.02).abs() < 1e-12);
    let g = top_down(p.x, p.y, p.z, FRAC_PI_2);
    let arm = SimArm::new(cobotta());
    let r = arm.check(&g, 0.02, FrameSource::Assumed);
    assert!(r.is_reachable(), "{:?}", r.reason());
    assert!(r.assumed_frame());
    assert!(
        r.notes.iter().any(|n| n.contains("assumed frame")),
        "{:?}",
        r.notes
    );
}

/// The viewer's drawing of the arm: base, one point per joint, flange, TCP; the last two
/// are FK's flange and TCP, and every link keeps its length whatever the joint angles.
#[test]
fn link_polyline_ends_at_the_flange_and_tcp() {
    for m in [cobotta(), ur5e()] {
        let q0 = vec![0.0; m.dof()];
        let q = [0.3, -0.4, 1.2, 0.5, 0.8, -0.6];
        let p0 = m.link_points_base_m(&q0);
        let p = m.link_points_base_m(&q);
        assert_eq!(p.len(), m.dof() + 3);
        assert_eq!(p[0], nalgebra::Point3::origin());
        let n = p.len();
        assert!((p[n - 2].coords - m.fk_flange(&q).translation.vector).norm() < 1e-12);
        assert!((p[n - 1].coords - m.fk_tcp(&q).translation.vector).norm() < 1e-12);
        for i in 1..n {
            let a = (p[i] - p[i - 1]).norm();
            let b = (p0[i] - p0[i - 1]).norm();
            assert!((a - b).abs() < 1e-9, "{}: link {i} {a} vs {b}", m.name);
        }
    }
}

#[path = "common/card.rs"]
mod card;

/// Issue 11, points 2 and 3 for the sim arm: the backend `connect::open` builds from
/// `[arm]` (speed fraction 0.9, waypoints 0.07 m back / 0.11 m up) plans the card; the
/// card shows 90 % of the joint limits, and the simulated motion steps to exactly the
/// card's joint targets, whose TCP poses are the card's poses.
#[tokio::test]
async fn the_sim_moves_to_the_cards_waypoints_at_its_speed() {
    let mut s = card::settings("sim");
    s.speed_fraction = 0.9;
    let arm = qwengrasp::arm::connect::open(&s).unwrap();
    let card = card::card(&arm, &s);
    let m = card::motion(&card, &s);
    assert_eq!(
        m.delivery.speed.to_string(),
        "90 % of the joint speed limits (sim)"
    );
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    tokio::time::timeout(
        Duration::from_secs(20),
        arm.execute(m.clone(), tx, CancellationToken::new()),
    )
    .await
    .unwrap()
    .unwrap();
    let mut steps = Vec::new();
    while let Ok(e) = rx.try_recv() {
        if let ArmEvent::Step { name, q_rad, .. } = e {
            steps.push((name, q_rad.unwrap()));
        }
    }
    let want = [
        ("pre-grasp", &m.q_pre_grasp_rad, &m.pre_grasp),
        ("approach", &m.q_grasp_rad, &m.grasp),
        ("close", &m.q_grasp_rad, &m.grasp),
        ("lift", &m.q_lift_rad, &m.lift),
    ];
    assert_eq!(steps.len(), 4);
    for ((name, q), (wn, wq, pose)) in steps.iter().zip(want) {
        assert_eq!((name.as_str(), q), (wn, wq));
        let (dp, dr) = qwengrasp::arm::kinematics::pose_error(pose, &arm.model().fk_tcp(q));
        assert!(dp.norm() < 1e-4 && dr.norm() < 1e-3, "{wn}: {dp:?} {dr:?}");
    }
}

/// Issue 11, point 6: the workspace box holds the gripper's body, not only the TCP. A
/// lift whose TCP is inside but whose palm leaves the top of the box on the way up, and
/// a grasp whose TCP
/// is inside but whose fingertips go below the floor of the box, are refused, naming the
/// part; a plan made under a looser box is refused at execute.
#[tokio::test]
async fn the_box_holds_the_gripper_body_at_every_waypoint() {
    let model = ur5e();
    let body = &model.gripper.body;
    let g = top_down(0.45, 0.0, 0.03, 0.0);
    // The lift TCP is at z = 0.18; the palm's top 0.075 m above it.
    let palm_top = 0.18 + (body.finger_length_m - body.pad_length_m / 2.0) + body.palm_size_m[2];
    assert!(palm_top > 0.22);
    let low_roof: WorkspaceBox = "-0.85,0.85,-0.85,0.85,-0.05,0.22".parse().unwrap();
    let arm = SimArm::new(model.clone()).with_workspace(low_roof);
    match arm.check(&g, 0.03, FrameSource::Scene).plan {
        Err(Unreachable::OutsideWorkspace {
            at, part, p_base_m, ..
        }) => {
            // It leaves the box on the way up, before the lift waypoint itself.
            assert_eq!(
                (at.as_str(), part.as_str()),
                ("grasp (closed) -> lift", "palm")
            );
            assert!(p_base_m.z > 0.22 && p_base_m.z < palm_top, "{p_base_m}");
        }
        other => panic!("{other:?}"),
    }
    // Fingertips 0.015 m below the TCP at z = 0.03: under a floor at 0.02.
    let high_floor: WorkspaceBox = "-0.85,0.85,-0.85,0.85,0.02,1.0".parse().unwrap();
    let arm = SimArm::new(model.clone()).with_workspace(high_floor);
    match arm.check(&g, 0.03, FrameSource::Scene).plan {
        Err(Unreachable::OutsideWorkspace { at, part, .. }) => {
            assert_eq!(at, "grasp (open)");
            assert!(part.starts_with("finger"), "{part}");
        }
        other => panic!("{other:?}"),
    }
    // Planned under the model's box, executed by an arm with the low roof: refused,
    // nothing moves.
    let plan = SimArm::new(model.clone())
        .check(&g, 0.03, FrameSource::Scene)
        .plan
        .unwrap();
    let arm = SimArm::new(model.clone())
        .with_workspace(low_roof)
        .with_time_scale(0.0);
    let before = arm.state();
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    let r = arm.execute(plan, tx, CancellationToken::new()).await;
    assert!(
        matches!(&r, Err(qwengrasp::arm::ArmError::InvalidPlan(e)) if e.contains("palm at grasp (closed) -> lift")),
        "{r:?}"
    );
    assert_eq!(arm.state(), before);
}
