//! The end of the arm that the workspace box must hold, besides the gripper's palm and
//! fingers: the adapter between the flange and the palm, and the wrist's last links up
//! to the flange (both from the arm file's `[mount]`), checked at a joint pose and
//! along a joint move (the move from the arm's pose at confirm to pre-grasp is a joint
//! move: URScript `movej` and b-CAP `Move` PTP interpolate the joints linearly).
//!
//! The adapter and each wrist link are capsules (a segment grown by a radius). A capsule
//! is inside an axis-aligned box exactly when both its end points are inside the box
//! shrunk by the radius (the box is convex), so the check needs no sampling of the
//! surface.

use nalgebra::{Isometry3, Point3};
use serde::Deserialize;

use super::plan::Unreachable;
use super::{ArmModel, WorkspaceBox};

/// The arm file's `[mount]`: the adapter and wrist sizes, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct MountSpec {
    /// Radius of the adapter, a cylinder on the approach axis from the flange to the
    /// back of the palm.
    pub adapter_radius_m: f64,
    /// Radius of the wrist's links.
    pub wrist_radius_m: f64,
    /// How many links before the flange are the wrist (segments between joint origins,
    /// the last ending at the flange).
    pub wrist_links: usize,
    pub source: String,
}

/// `[mount]` as written in an arm file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct MountSection {
    adapter_radius_m: f64,
    wrist_radius_m: f64,
    wrist_links: usize,
    #[serde(default)]
    source: String,
}

impl MountSpec {
    /// For arm files without `[mount]`: an adapter and a one-link wrist as wide as the
    /// palm's narrower side.
    pub fn default_for(palm_size_m: [f64; 3]) -> MountSpec {
        let r = palm_size_m[0].min(palm_size_m[1]) / 2.0;
        MountSpec {
            adapter_radius_m: r,
            wrist_radius_m: r,
            wrist_links: 1,
            source: "no [mount] in the arm file: adapter and wrist as wide as the palm".into(),
        }
    }

    pub(super) fn from_section(m: &MountSection, joints: usize) -> anyhow::Result<MountSpec> {
        for (k, v) in [
            ("mount.adapter_radius_m", m.adapter_radius_m),
            ("mount.wrist_radius_m", m.wrist_radius_m),
        ] {
            anyhow::ensure!(
                v.is_finite() && (0.0..=0.5).contains(&v),
                "{k}: {v} is not a radius in [0, 0.5] m"
            );
        }
        anyhow::ensure!(
            (1..=joints).contains(&m.wrist_links),
            "mount.wrist_links: {} is not in [1, {joints}] (the arm's joints)",
            m.wrist_links
        );
        Ok(MountSpec {
            adapter_radius_m: m.adapter_radius_m,
            wrist_radius_m: m.wrist_radius_m,
            wrist_links: m.wrist_links,
            source: m.source.clone(),
        })
    }
}

impl WorkspaceBox {
    /// True when the ball of `radius_m` about `p_base` is inside (faces included).
    pub fn contains_ball(&self, p_base: &Point3<f64>, radius_m: f64) -> bool {
        (self.x0 + radius_m..=self.x1 - radius_m).contains(&p_base.x)
            && (self.y0 + radius_m..=self.y1 - radius_m).contains(&p_base.y)
            && (self.z0 + radius_m..=self.z1 - radius_m).contains(&p_base.z)
    }
}

/// The adapter's axis in the TCP frame (G): from the flange to the back of the palm.
pub fn adapter_axis_g(model: &ArmModel) -> [Point3<f64>; 2] {
    let flange_g = model.gripper.t_flange_tcp.inverse() * Point3::origin();
    let body = &model.gripper.body;
    let palm_back_z = body.root_z_m() - body.palm_size_m[2];
    [flange_g, Point3::new(0.0, 0.0, palm_back_z)]
}

/// The adapter at TCP pose `t_base_tcp` must be inside `workspace`.
pub fn check_adapter(
    model: &ArmModel,
    workspace: &WorkspaceBox,
    t_base_tcp: &Isometry3<f64>,
    at: &str,
) -> Result<(), Unreachable> {
    let r = model.mount.adapter_radius_m;
    for p in adapter_axis_g(model) {
        let p = t_base_tcp * p;
        if !workspace.contains_ball(&p, r) {
            return Err(outside(at, "adapter", p, workspace));
        }
    }
    Ok(())
}

/// At joints `q_rad` (jaw gap `gap_m`): the gripper's palm and fingers, the adapter and
/// the wrist's links up to the flange must be inside `workspace`.
pub fn check_at_joints(
    model: &ArmModel,
    workspace: &WorkspaceBox,
    q_rad: &[f64],
    gap_m: f64,
    at: &str,
) -> Result<(), Unreachable> {
    // [base, each joint's origin..., flange, TCP]
    let pts = model.link_points_base_m(q_rad);
    let flange = pts.len() - 2;
    let r = model.mount.wrist_radius_m;
    let first = flange.saturating_sub(model.mount.wrist_links);
    for (i, p) in pts.iter().enumerate().take(flange + 1).skip(first) {
        if !workspace.contains_ball(p, r) {
            return Err(outside(at, &wrist_part(model, i), *p, workspace));
        }
    }
    let t_base_tcp = model.fk_tcp(q_rad);
    check_adapter(model, workspace, &t_base_tcp, at)?;
    super::plan::gripper_in_workspace(&model.gripper.body, workspace, &t_base_tcp, gap_m, at)
}

/// The joint move from `q_from_rad` to `q_to_rad` (linear in the joints, as `movej`
/// and PTP moves are), jaw gap `gap_m`: [`check_at_joints`] at samples no more than
/// 1 degree of any joint apart, ends included. `what` names the move ("current ->
/// pre-grasp").
pub fn check_joint_move(
    model: &ArmModel,
    workspace: &WorkspaceBox,
    q_from_rad: &[f64],
    q_to_rad: &[f64],
    gap_m: f64,
    what: &str,
) -> Result<(), Unreachable> {
    if q_from_rad.len() != q_to_rad.len() || q_from_rad.len() != model.joints.len() {
        return Err(Unreachable::Refused(format!(
            "{what}: {} joints from the arm, {} planned, the model has {}",
            q_from_rad.len(),
            q_to_rad.len(),
            model.joints.len()
        )));
    }
    if q_from_rad.iter().any(|q| !q.is_finite()) {
        return Err(Unreachable::Refused(format!(
            "{what}: the arm reported joints that are not numbers"
        )));
    }
    let span = q_from_rad
        .iter()
        .zip(q_to_rad)
        .map(|(a, b)| (b - a).abs())
        .fold(0.0, f64::max);
    let n = ((span / 1f64.to_radians()).ceil() as usize).max(1);
    for k in 0..=n {
        let f = k as f64 / n as f64;
        let q: Vec<f64> = q_from_rad
            .iter()
            .zip(q_to_rad)
            .map(|(a, b)| a + (b - a) * f)
            .collect();
        let at = format!("{what} ({:.0} % of the joint move)", f * 100.0);
        check_at_joints(model, workspace, &q, gap_m, &at)?;
    }
    Ok(())
}

/// "wrist (wrist_3_joint)" for link point `i` of [`ArmModel::link_points_base_m`]
/// (point 0 is the base, point `k` the origin of joint `k - 1`, the one before the TCP
/// the flange).
fn wrist_part(model: &ArmModel, i: usize) -> String {
    match i.checked_sub(1).and_then(|k| model.joints.get(k)) {
        Some(j) => format!("wrist ({})", j.name),
        None if i > model.joints.len() => "wrist (flange)".into(),
        None => "wrist (base)".into(),
    }
}

fn outside(at: &str, part: &str, p: Point3<f64>, workspace: &WorkspaceBox) -> Unreachable {
    Unreachable::OutsideWorkspace {
        at: at.to_string(),
        part: part.to_string(),
        p_base_m: p,
        workspace: *workspace,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ur5e() -> ArmModel {
        ArmModel::builtin("ur5e").unwrap()
    }

    /// A ball is inside only when it clears every face by its radius.
    #[test]
    fn a_ball_must_clear_each_face_by_its_radius() {
        let ws = WorkspaceBox::new(0.0, 1.0, 0.0, 1.0, 0.0, 1.0).unwrap();
        assert!(ws.contains_ball(&Point3::new(0.5, 0.5, 0.5), 0.5));
        assert!(!ws.contains_ball(&Point3::new(0.5, 0.5, 0.95), 0.06));
        assert!(!ws.contains_ball(&Point3::new(0.5, 0.5, 0.5), 0.51));
    }

    /// The UR5e's adapter runs from tool0 (0.15 m behind the TCP) to the palm's back
    /// (0.075 m behind it): a box that holds the palm and fingers but ends 0.10 m above
    /// the TCP of a top-down grasp cuts the adapter, and the wrist above it.
    #[test]
    fn the_adapter_and_the_wrist_are_checked_above_the_palm() {
        let m = ur5e();
        let [flange, back] = adapter_axis_g(&m);
        assert!((flange.z + 0.15).abs() < 1e-12 && (back.z + 0.075).abs() < 1e-12);
        // Home: tool pointing down. TCP height from FK.
        let q = m.home_rad.clone();
        let tcp = m.fk_tcp(&q).translation.vector;
        let roomy = WorkspaceBox::new(-0.9, 0.9, -0.9, 0.9, -0.1, 1.2).unwrap();
        check_at_joints(&m, &roomy, &q, 0.08, "home").unwrap();
        let low = WorkspaceBox::new(-0.9, 0.9, -0.9, 0.9, -0.1, tcp.z + 0.10).unwrap();
        match check_at_joints(&m, &low, &q, 0.08, "home") {
            Err(Unreachable::OutsideWorkspace { part, .. }) => {
                assert!(part.starts_with("wrist") || part == "adapter", "{part}")
            }
            other => panic!("{other:?}"),
        }
        // The gripper alone (palm back 0.075 m above the TCP) fits that box.
        let t = m.fk_tcp(&q);
        for b in m.gripper.body.collision_boxes(0.08, 0.0) {
            for c in b.corners() {
                assert!(low.contains(&(t * c)));
            }
        }
        match check_adapter(&m, &low, &t, "home") {
            Err(Unreachable::OutsideWorkspace { part, .. }) => assert_eq!(part, "adapter"),
            other => panic!("{other:?}"),
        }
    }

    /// Both ends of a joint move inside the box, its middle outside: refused, and the
    /// failure names the move and how far along it.
    #[test]
    fn a_joint_move_is_checked_between_its_ends() {
        let m = ur5e();
        let a = m.home_rad.clone();
        let mut b = a.clone();
        // Base joint half a turn: the tool swings around the base through +y.
        b[0] += std::f64::consts::PI;
        let pa = m.fk_tcp(&a).translation.vector;
        let pb = m.fk_tcp(&b).translation.vector;
        let ws = WorkspaceBox::new(-0.9, 0.9, -0.9, 0.9, -0.1, 1.2).unwrap();
        check_at_joints(&m, &ws, &a, 0.08, "a").unwrap();
        check_at_joints(&m, &ws, &b, 0.08, "b").unwrap();
        check_joint_move(&m, &ws, &a, &b, 0.08, "a -> b").unwrap();
        // The swing's middle is beyond both ends in y (by R - |y| of the ends): a box
        // that ends 0.15 m past the ends' y on that side holds both ends, not the middle.
        let mid: Vec<f64> = a.iter().zip(&b).map(|(x, y)| (x + y) / 2.0).collect();
        let pm = m.fk_tcp(&mid).translation.vector;
        let cut = if pm.y > pa.y.max(pb.y) {
            let y1 = pa.y.max(pb.y) + 0.15;
            assert!(pm.y > y1 + 0.05, "{pm:?}");
            WorkspaceBox::new(-0.9, 0.9, -0.9, y1, -0.1, 1.2).unwrap()
        } else {
            let y0 = pa.y.min(pb.y) - 0.15;
            assert!(pm.y < y0 - 0.05, "{pm:?}");
            WorkspaceBox::new(-0.9, 0.9, y0, 0.9, -0.1, 1.2).unwrap()
        };
        check_at_joints(&m, &cut, &a, 0.08, "a").unwrap();
        check_at_joints(&m, &cut, &b, 0.08, "b").unwrap();
        match check_joint_move(&m, &cut, &a, &b, 0.08, "current -> pre-grasp") {
            Err(Unreachable::OutsideWorkspace { at, .. }) => {
                assert!(at.starts_with("current -> pre-grasp ("), "{at}")
            }
            other => panic!("{other:?}"),
        }
        // Wrong joint counts and NaN joints are refused, not checked.
        assert!(check_joint_move(&m, &ws, &a[..5], &b, 0.08, "x").is_err());
        let mut nan = a.clone();
        nan[2] = f64::NAN;
        assert!(check_joint_move(&m, &ws, &nan, &b, 0.08, "x").is_err());
    }
}
