//! The arm file's layout (TOML) and its reading: every chain convention turned into the one
//! form of [`ArmModel`], the gripper and the workspace, each value checked, the FK check
//! values verified on load.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Deserialize;

use super::*;
use crate::arm::WorkspaceBox;
use crate::grasp::gripper::GripperProfile;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmFile {
    arm: ArmSection,
    gripper: GripperSection,
    workspace: WorkspaceSection,
    /// The adapter and the wrist ([`super::body`]); absent: as wide as the palm.
    #[serde(default)]
    mount: Option<super::super::body::MountSection>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmSection {
    name: String,
    #[serde(default)]
    model: String,
    source: String,
    convention: String,
    #[serde(default)]
    base: String,
    /// What the card calls the base frame ("UR Base"); empty = `base`.
    #[serde(default)]
    base_label: String,
    /// The fixed edge that ties `base` to a frame of the ROS tree (UR: `base_link`).
    #[serde(default)]
    base_in_ros: Option<RosEdgeSection>,
    #[serde(default)]
    flange: String,
    home: Vec<f64>,
    #[serde(default)]
    assumed_base_distance_m: Option<f64>,
    /// `urdf` only.
    #[serde(default)]
    joints: Vec<UrdfJoint>,
    /// `standard_dh` only: `[a, d, alpha, offset]` rows.
    #[serde(default)]
    dh: Vec<Vec<f64>>,
    /// `modified_dh` only: `[a_{i-1}, d_i, alpha_{i-1}]` or with a fourth `offset`.
    #[serde(default)]
    mdh: Vec<Vec<f64>>,
    /// Fixed last-joint-to-flange transform (modified DH: Panda's `d = 0.107`).
    #[serde(default)]
    flange_xyz: Option<[f64; 3]>,
    #[serde(default)]
    flange_rpy: Option<[f64; 3]>,
    /// DH forms: per-joint limits.
    #[serde(default)]
    lower: Vec<f64>,
    #[serde(default)]
    upper: Vec<f64>,
    #[serde(default)]
    velocity: Vec<f64>,
    /// Informational (not used as torque limits).
    #[serde(default)]
    effort: Vec<f64>,
    #[serde(default)]
    check: Vec<CheckValue>,
}

/// `[arm.base_in_ros]`: `base` is `parent` moved by `xyz` and turned by `rpy` (URDF
/// fixed-axis roll, pitch, yaw), as a fixed joint of the ROS description puts it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RosEdgeSection {
    parent: String,
    #[serde(default)]
    xyz: [f64; 3],
    #[serde(default)]
    rpy: [f64; 3],
    #[serde(default)]
    source: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct UrdfJoint {
    name: String,
    #[serde(default)]
    parent: String,
    #[serde(default)]
    child: String,
    xyz: [f64; 3],
    #[serde(default)]
    rpy: [f64; 3],
    axis: [f64; 3],
    lower: f64,
    upper: f64,
    velocity: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GripperSection {
    name: String,
    #[serde(default)]
    source: String,
    /// Closing axis, flange frame (becomes TCP x).
    closing_axis: [f64; 3],
    /// Approach axis, flange frame (becomes TCP z).
    approach_axis: [f64; 3],
    /// TCP origin, flange frame, metres.
    tcp_xyz: [f64; 3],
    max_gap: f64,
    speed_m_s: f64,
    #[serde(default)]
    finger_travel: Option<[f64; 2]>,
    #[serde(default)]
    force_range_n: Option<[f64; 2]>,
    /// The gripper profile (`models/grippers/<profile>.toml`) with the body's boxes;
    /// default `parallel-jaw-80`. Its opening must equal `max_gap`.
    #[serde(default)]
    profile: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorkspaceSection {
    /// `[x0, x1, y0, y1, z0, z1]`, base frame, metres.
    box_m: [f64; 6],
}

fn rpy(r: [f64; 3]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(r[0], r[1], r[2])
}

fn rx(a: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a),
    )
}

impl ArmModel {
    /// Reads and validates an arm file; errors name the file and the field.
    pub fn load(path: &Path) -> anyhow::Result<ArmModel> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read arm file {}: {e}", path.display()))?;
        let mut m = Self::from_toml_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "arm file {}: {}",
                path.display(),
                e.to_string()
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        })?;
        m.path = Some(path.to_path_buf());
        Ok(m)
    }

    /// An arm by name ("cobotta", "ur5e"): the operator's `<name>.toml` if there is one
    /// (see [`crate::shipped::builtin_model_file`]), else the built-in copy of
    /// `models/arms/<name>.toml`.
    pub fn builtin(name: &str) -> anyhow::Result<ArmModel> {
        match crate::shipped::builtin_model_file("arms", name)? {
            crate::shipped::ModelFile::Path(p) => Self::load(&p),
            crate::shipped::ModelFile::BuiltIn(text) => Self::from_toml_str(text).map_err(|e| {
                anyhow::anyhow!(
                    "built-in arm file models/arms/{name}.toml: {}",
                    e.to_string()
                        .split_whitespace()
                        .collect::<Vec<_>>()
                        .join(" ")
                )
            }),
        }
    }

    /// The text of the built-in `models/arms/<name>.toml`.
    pub fn builtin_text(name: &str) -> Option<&'static str> {
        crate::shipped::builtin_text("arms", name)
    }

    /// Parses and validates an arm description (no file name in the errors).
    pub fn from_toml_str(text: &str) -> anyhow::Result<ArmModel> {
        let f: ArmFile = toml::from_str(text)?;
        Self::from_file(f)
    }

    fn from_file(f: ArmFile) -> anyhow::Result<ArmModel> {
        use anyhow::{bail, ensure};
        let a = &f.arm;
        let mut joints = Vec::new();
        let mut t_last_flange = Isometry3::identity();
        let lim = |i: usize| -> anyhow::Result<(f64, f64, f64)> {
            let get = |v: &Vec<f64>, k: &str| {
                v.get(i)
                    .copied()
                    .ok_or_else(|| anyhow::anyhow!("arm.{k}: no value for joint {}", i + 1))
            };
            Ok((
                get(&a.lower, "lower")?,
                get(&a.upper, "upper")?,
                get(&a.velocity, "velocity")?,
            ))
        };
        match a.convention.as_str() {
            "urdf" => {
                ensure!(
                    !a.joints.is_empty(),
                    "arm.joints: empty for convention urdf"
                );
                ensure!(
                    a.dh.is_empty() && a.mdh.is_empty(),
                    "arm.dh / arm.mdh: not allowed with convention urdf"
                );
                for (i, j) in a.joints.iter().enumerate() {
                    let expected_parent = match i {
                        0 => a.base.as_str(),
                        _ => a.joints[i - 1].child.as_str(),
                    };
                    ensure!(
                        j.parent.is_empty()
                            || expected_parent.is_empty()
                            || j.parent == expected_parent,
                        "arm.joints[{i}].parent: {:?} does not continue the chain ({:?})",
                        j.parent,
                        expected_parent
                    );
                    let axis = Vector3::from(j.axis);
                    ensure!(
                        axis.norm() > 1e-9 && axis.iter().all(|v| v.is_finite()),
                        "arm.joints[{i}].axis: must be a non-zero vector"
                    );
                    joints.push(Joint {
                        name: j.name.clone(),
                        t_parent_joint: Isometry3::from_parts(
                            Translation3::from(Vector3::from(j.xyz)),
                            rpy(j.rpy),
                        ),
                        axis: Unit::new_normalize(axis),
                        offset_rad: 0.0,
                        t_post: Isometry3::identity(),
                        lower_rad: j.lower,
                        upper_rad: j.upper,
                        velocity_rad_s: j.velocity,
                    });
                }
            }
            "standard_dh" => {
                ensure!(!a.dh.is_empty(), "arm.dh: empty for convention standard_dh");
                for (i, row) in a.dh.iter().enumerate() {
                    ensure!(
                        row.len() == 4,
                        "arm.dh[{i}]: expected [a, d, alpha, offset]"
                    );
                    let (lo, hi, v) = lim(i)?;
                    joints.push(Joint {
                        name: format!("joint_{}", i + 1),
                        t_parent_joint: Isometry3::identity(),
                        axis: Vector3::z_axis(),
                        offset_rad: row[3],
                        t_post: Isometry3::translation(0.0, 0.0, row[1])
                            * Isometry3::translation(row[0], 0.0, 0.0)
                            * rx(row[2]),
                        lower_rad: lo,
                        upper_rad: hi,
                        velocity_rad_s: v,
                    });
                }
            }
            "modified_dh" => {
                ensure!(
                    !a.mdh.is_empty(),
                    "arm.mdh: empty for convention modified_dh"
                );
                for (i, row) in a.mdh.iter().enumerate() {
                    ensure!(
                        row.len() == 3 || row.len() == 4,
                        "arm.mdh[{i}]: expected [a, d, alpha] or [a, d, alpha, offset]"
                    );
                    let (lo, hi, v) = lim(i)?;
                    joints.push(Joint {
                        name: format!("joint_{}", i + 1),
                        t_parent_joint: rx(row[2]) * Isometry3::translation(row[0], 0.0, 0.0),
                        axis: Vector3::z_axis(),
                        offset_rad: row.get(3).copied().unwrap_or(0.0),
                        t_post: Isometry3::translation(0.0, 0.0, row[1]),
                        lower_rad: lo,
                        upper_rad: hi,
                        velocity_rad_s: v,
                    });
                }
            }
            other => bail!("arm.convention: {other:?} is not urdf, standard_dh or modified_dh"),
        }
        if let Some(xyz) = a.flange_xyz {
            t_last_flange = Isometry3::from_parts(
                Translation3::from(Vector3::from(xyz)),
                rpy(a.flange_rpy.unwrap_or([0.0; 3])),
            );
        }
        for (k, v) in [
            ("lower", &a.lower),
            ("upper", &a.upper),
            ("velocity", &a.velocity),
        ] {
            if a.convention != "urdf" {
                ensure!(
                    v.len() == joints.len(),
                    "arm.{k}: {} values for {} joints",
                    v.len(),
                    joints.len()
                );
            }
        }
        for (i, j) in joints.iter().enumerate() {
            let field = if a.convention == "urdf" {
                format!("arm.joints[{i}]")
            } else {
                format!("arm.lower/upper/velocity[{i}]")
            };
            ensure!(
                j.lower_rad.is_finite() && j.upper_rad.is_finite() && j.lower_rad < j.upper_rad,
                "{field}: lower ({}) must be below upper ({})",
                j.lower_rad,
                j.upper_rad
            );
            ensure!(
                j.velocity_rad_s.is_finite() && j.velocity_rad_s > 0.0,
                "{field}: velocity must be positive, got {}",
                j.velocity_rad_s
            );
        }
        ensure!(
            a.home.len() == joints.len(),
            "arm.home: {} values for {} joints",
            a.home.len(),
            joints.len()
        );
        for (i, (q, j)) in a.home.iter().zip(&joints).enumerate() {
            ensure!(
                *q >= j.lower_rad && *q <= j.upper_rad,
                "arm.home[{i}]: {q} outside the limits [{}, {}]",
                j.lower_rad,
                j.upper_rad
            );
        }

        let g = &f.gripper;
        let z = Vector3::from(g.approach_axis);
        let x = Vector3::from(g.closing_axis);
        ensure!(
            z.norm() > 1e-9 && x.norm() > 1e-9,
            "gripper.approach_axis / closing_axis: must be non-zero"
        );
        let (z, x) = (z.normalize(), x.normalize());
        ensure!(
            z.dot(&x).abs() < 1e-6,
            "gripper.closing_axis: must be perpendicular to approach_axis"
        );
        let y = z.cross(&x);
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ));
        ensure!(
            g.max_gap.is_finite() && g.max_gap > 0.0,
            "gripper.max_gap: must be positive, got {}",
            g.max_gap
        );
        ensure!(
            g.speed_m_s.is_finite() && g.speed_m_s > 0.0,
            "gripper.speed_m_s: must be positive, got {}",
            g.speed_m_s
        );
        if let Some([lo, hi]) = g.finger_travel {
            ensure!(
                ((hi - lo) * 2.0 - g.max_gap).abs() < 1e-9,
                "gripper.finger_travel: 2 x travel ({}) differs from max_gap ({})",
                2.0 * (hi - lo),
                g.max_gap
            );
        }
        if let Some([lo, hi]) = g.force_range_n {
            ensure!(lo <= hi, "gripper.force_range_n: lower above upper");
        }
        let body = match &g.profile {
            None => GripperProfile::default_parallel(),
            Some(name) => GripperProfile::builtin(name)
                .map_err(|e| anyhow::anyhow!("gripper.profile: {e:#}"))?,
        };
        ensure!(
            (body.max_opening_m - g.max_gap).abs() < 1e-9,
            "gripper.profile {:?}: its opening {} m differs from max_gap {} m",
            body.name,
            body.max_opening_m,
            g.max_gap
        );
        let gripper = GripperSpec {
            name: g.name.clone(),
            source: g.source.clone(),
            max_opening_m: g.max_gap,
            speed_m_s: g.speed_m_s,
            t_flange_tcp: Isometry3::from_parts(Translation3::from(Vector3::from(g.tcp_xyz)), rot),
            body,
        };
        let mount = match &f.mount {
            None => super::super::body::MountSpec::default_for(gripper.body.palm_size_m),
            Some(m) => super::super::body::MountSpec::from_section(m, joints.len())?,
        };
        let b = f.workspace.box_m;
        let workspace = WorkspaceBox::new(b[0], b[1], b[2], b[3], b[4], b[5])
            .map_err(|e| anyhow::anyhow!("workspace.box_m: {e}"))?;

        if a.convention == "urdf"
            && let Some(last) = a.joints.last()
        {
            ensure!(
                a.flange.is_empty() || last.child.is_empty() || last.child == a.flange,
                "arm.flange: {:?} is not the last joint's child {:?}",
                a.flange,
                last.child
            );
        }
        let _ = &a.effort;
        let assumed_base_distance_m = a
            .assumed_base_distance_m
            .unwrap_or(super::super::frames::DEFAULT_ASSUMED_BASE_DISTANCE_M);
        anyhow::ensure!(
            assumed_base_distance_m.is_finite() && assumed_base_distance_m > 0.0,
            "arm.assumed_base_distance_m: {assumed_base_distance_m} is not a distance in metres above 0"
        );
        let base_name = if a.base.is_empty() {
            "base_link".to_string()
        } else {
            a.base.clone()
        };
        let tie = match &a.base_in_ros {
            None => None,
            Some(e) => {
                ensure!(
                    !e.parent.trim().is_empty() && e.parent != base_name,
                    "arm.base_in_ros.parent: {:?} must name another frame than arm.base {:?}",
                    e.parent,
                    base_name
                );
                ensure!(
                    e.xyz.iter().chain(&e.rpy).all(|v| v.is_finite()),
                    "arm.base_in_ros: non-finite xyz or rpy"
                );
                Some(BaseTie {
                    parent: e.parent.trim().to_string(),
                    t_parent_base: Isometry3::from_parts(
                        Translation3::from(Vector3::from(e.xyz)),
                        UnitQuaternion::from_euler_angles(e.rpy[0], e.rpy[1], e.rpy[2]),
                    ),
                    source: e.source.clone(),
                })
            }
        };
        let model = ArmModel {
            name: a.name.clone(),
            model: a.model.clone(),
            source: a.source.clone(),
            path: None,
            joints,
            t_last_flange,
            base_frame: ArmBaseFrame {
                label: if a.base_label.trim().is_empty() {
                    base_name.clone()
                } else {
                    a.base_label.trim().to_string()
                },
                ros_name: base_name,
                tie,
            },
            flange_frame: a.flange.clone(),
            gripper,
            mount,
            home_rad: a.home.clone(),
            assumed_base_distance_m,
            workspace,
            checks: a.check.clone(),
        };
        for (i, c) in model.checks.iter().enumerate() {
            model
                .verify_check(c)
                .map_err(|e| anyhow::anyhow!("arm.check[{i}]: {e}"))?;
        }
        Ok(model)
    }
}
