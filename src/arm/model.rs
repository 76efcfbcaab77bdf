//! Arm descriptions (`models/arms/<name>.toml`): the joint chain, its limits, the
//! flange-to-TCP transform of the mounted gripper and a default workspace box.
//!
//! Every chain convention of `shared/arm/kinematics.md` section 0 is turned into one
//! form, a product over the joints of `pre_i * Rot(axis_i, q_i + offset_i) * post_i`,
//! followed by a fixed last-joint-to-flange transform and the flange-to-TCP transform:
//!
//! * `urdf`: `pre = Trans(xyz) * Rz(yaw) * Ry(pitch) * Rx(roll)`, `post = I`.
//! * `standard_dh` (`dh = [[a, d, alpha, offset], ..]`): `pre = I`, axis z,
//!   `post = Tz(d) * Tx(a) * Rx(alpha)`.
//! * `modified_dh` (`mdh = [[a_{i-1}, d_i, alpha_{i-1}(, offset)], ..]`):
//!   `pre = Rx(alpha) * Tx(a)`, axis z, `post = Tz(d)`.
//!
//! The TCP frame: origin at the gripper's grasp point, z = approach axis (out of the
//! flange toward the object), x = closing axis, y = z x x. It coincides with the grasp
//! frame G of [`crate::grasp::gripper`] when the arm executes a grasp.

use std::path::PathBuf;

use nalgebra::{Isometry3, Translation3, Unit, Vector3};
use serde::Deserialize;

use super::WorkspaceBox;
use crate::grasp::gripper::GripperProfile;

/// One revolute joint in the `pre * Rot(axis, q + offset) * post` form.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Parent frame to the joint frame (before the rotation).
    pub t_parent_joint: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Added to q before the rotation (DH theta offsets), radians.
    pub offset_rad: f64,
    /// Fixed transform after the rotation (DH d/a/alpha), identity for URDF.
    pub t_post: Isometry3<f64>,
    pub lower_rad: f64,
    pub upper_rad: f64,
    pub velocity_rad_s: f64,
}

/// The parallel gripper mounted on the flange.
#[derive(Debug, Clone, PartialEq)]
pub struct GripperSpec {
    pub name: String,
    pub source: String,
    /// Largest jaw gap, metres.
    pub max_opening_m: f64,
    /// Jaw speed (total gap change), metres per second.
    pub speed_m_s: f64,
    /// Flange to TCP (grasp point, z = approach, x = closing axis).
    pub t_flange_tcp: Isometry3<f64>,
    /// The gripper's body (palm and fingers in the TCP frame G, `models/grippers/`):
    /// the planner plans for it and the workspace check keeps all of it inside the box.
    pub body: GripperProfile,
}

/// A forward-kinematics check value carried by the arm file (verified on load).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckValue {
    pub q: Vec<f64>,
    /// Flange position, base frame, metres.
    pub flange_xyz: [f64; 3],
    /// Flange z axis in the base frame (optional).
    #[serde(default)]
    pub flange_z: Option<[f64; 3]>,
    /// Rows of the base <- flange rotation (optional).
    #[serde(default)]
    pub flange_rot: Option<[[f64; 3]; 3]>,
}

/// The frame the arm's poses are in, by name: what the controller calls it, what the
/// ROS tree calls it and how it hangs from the tree. The camera looks the camera up in
/// it, calibrations say whether they are in it, and the card names it.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmBaseFrame {
    /// Its name in the ROS tree (`arm.base`: UR `base`, COBOTTA `base_link`).
    pub ros_name: String,
    /// For a person ("UR Base").
    pub label: String,
    /// A fixed edge `parent -> ros_name` of the arm's ROS description, for trees that
    /// lack the frame or calibrations given in the parent.
    pub tie: Option<BaseTie>,
}

/// `t_parent_base`: the arm's base frame in `parent`.
#[derive(Debug, Clone, PartialEq)]
pub struct BaseTie {
    pub parent: String,
    pub t_parent_base: Isometry3<f64>,
    pub source: String,
}

impl ArmBaseFrame {
    /// `t_base_frame` maps points of the named frame `frame` into the arm's base frame:
    /// identity for the base itself, the tie's inverse for its parent; `None` for any
    /// other frame (it cannot be tied to the arm's, and is not guessed).
    pub fn t_base_from(&self, frame: &str) -> Option<Isometry3<f64>> {
        let f = frame.trim_start_matches('/');
        if f == self.ros_name {
            return Some(Isometry3::identity());
        }
        self.tie
            .as_ref()
            .filter(|t| t.parent == f)
            .map(|t| t.t_parent_base.inverse())
    }

    /// The frames a matrix may be given in: the base, and its tie's parent.
    pub fn known_names(&self) -> String {
        match &self.tie {
            Some(t) => format!("'{}' or '{}'", self.ros_name, t.parent),
            None => format!("'{}'", self.ros_name),
        }
    }
}

/// A loaded, validated arm.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    /// Short name ("cobotta", "ur5e").
    pub name: String,
    /// Manufacturer model designation.
    pub model: String,
    /// Where the numbers come from.
    pub source: String,
    /// The file it was read from, if any.
    pub path: Option<PathBuf>,
    pub joints: Vec<Joint>,
    /// Last joint frame to flange (identity unless the description has a fixed flange joint).
    pub t_last_flange: Isometry3<f64>,
    /// The frame every pose of this arm is in (`t_base_*`), by name.
    pub base_frame: ArmBaseFrame,
    /// The flange's name in the ROS tree (`arm.flange`: UR `tool0`, COBOTTA `J6`).
    pub flange_frame: String,
    pub gripper: GripperSpec,
    /// The adapter and the wrist the workspace box must hold ([`super::body`]).
    pub mount: super::body::MountSpec,
    /// Ready pose, radians, within the limits; the first IK seed.
    pub home_rad: Vec<f64>,
    /// How far from the target the base is assumed to stand in a scene without a
    /// calibration (`arm.assumed_base_distance_m`;
    /// [`super::frames::DEFAULT_ASSUMED_BASE_DISTANCE_M`] when the file has none),
    /// metres, on the support plane.
    pub assumed_base_distance_m: f64,
    /// Default workspace, base frame.
    pub workspace: WorkspaceBox,
    pub checks: Vec<CheckValue>,
}

mod file;

impl ArmModel {
    /// Compares FK with a check value (1e-5 on positions and rotation entries).
    pub fn verify_check(&self, c: &CheckValue) -> anyhow::Result<()> {
        anyhow::ensure!(
            c.q.len() == self.dof(),
            "q has {} values for {} joints",
            c.q.len(),
            self.dof()
        );
        let t = self.fk_flange(&c.q);
        let p = t.translation.vector;
        let want = Vector3::from(c.flange_xyz);
        anyhow::ensure!(
            (p - want).amax() < 1e-5,
            "flange at {:?}, expected {:?}",
            p.as_slice(),
            c.flange_xyz
        );
        let r = t.rotation.to_rotation_matrix().into_inner();
        if let Some(zw) = c.flange_z {
            let z = r.column(2).into_owned();
            anyhow::ensure!(
                (z - Vector3::from(zw)).amax() < 1e-5,
                "flange z axis {:?}, expected {zw:?}",
                z.as_slice()
            );
        }
        if let Some(rows) = c.flange_rot {
            for (i, row) in rows.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    anyhow::ensure!(
                        (r[(i, j)] - v).abs() < 1e-5,
                        "flange rotation [{i}][{j}] = {}, expected {v}",
                        r[(i, j)]
                    );
                }
            }
        }
        Ok(())
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn lower_rad(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.lower_rad).collect()
    }

    pub fn upper_rad(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.upper_rad).collect()
    }

    /// True when every joint is within its position limits (and `q` has `dof` values).
    pub fn within_limits(&self, q_rad: &[f64]) -> bool {
        q_rad.len() == self.dof()
            && q_rad
                .iter()
                .zip(&self.joints)
                .all(|(q, j)| *q >= j.lower_rad && *q <= j.upper_rad)
    }

    /// Clamps `q` into the position limits.
    pub fn clamp(&self, q_rad: &mut [f64]) {
        for (q, j) in q_rad.iter_mut().zip(&self.joints) {
            *q = q.clamp(j.lower_rad, j.upper_rad);
        }
    }

    /// Replaces the flange-to-TCP offset (the COBOTTA TCP is UNVERIFIED: 0.048 / 0.050 /
    /// 0.060 m); keeps the TCP orientation.
    pub fn with_tcp_offset_m(mut self, tcp_xyz_m: Vector3<f64>) -> ArmModel {
        self.gripper.t_flange_tcp.translation = Translation3::from(tcp_xyz_m);
        self
    }
}
