//! The assumed base frame, for scenes recorded without a `camera_to_base` calibration.
//!
//! The arm is assumed to stand on the support plane next to the workspace:
//!
//! * base z = the plane's normal (up, toward the camera side);
//! * base x = the camera's forward axis (camera +z, OpenCV) projected onto the plane, so
//!   x points away from the camera across the table; when the camera looks straight
//!   down the normal, the image's "up" (camera -y) projected onto the plane is used;
//! * base y = z x x;
//! * base origin = the workspace centre (the grasp point, or the target's position,
//!   projected onto the plane) moved by `base_offset_m` in this frame. Unless the config
//!   sets it, the arm's `assumed_base_distance_m` puts the base that far on the camera's
//!   side of the target, so the target lies that far along the arm's +x: 0.40 m for the
//!   UR5e (at 0.25 m its wrist falls inside the arm's inner cylinder for grasps tilted
//!   toward the base: 8 of the 65 shared objects were out of reach), 0.25 m otherwise.
//!
//! Poses expressed in this frame are guesses: callers mark them "assumed", and a real
//! arm backend refuses them.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::cloud::Plane;

use super::FrameSource;

/// Where the robot base is relative to the camera, and how that is known. Here (not in
/// `session`, which decides it) so the viewer can draw in the frame the confirm card
/// uses without depending on the session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseFrame {
    pub t_base_cam: Isometry3<f64>,
    pub source: FrameSource,
}

/// Where the assumed base stands relative to the workspace centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssumedBaseOffset {
    /// Base origin minus the workspace centre on the plane, in the assumed base frame
    /// (x forward away from the camera, z up), metres.
    pub base_offset_m: Vector3<f64>,
}

/// The assumed base's distance from the target for an arm file that names none, metres.
pub const DEFAULT_ASSUMED_BASE_DISTANCE_M: f64 = 0.25;

impl Default for AssumedBaseOffset {
    fn default() -> Self {
        AssumedBaseOffset::at_distance(DEFAULT_ASSUMED_BASE_DISTANCE_M)
    }
}

impl AssumedBaseOffset {
    /// The base `distance_m` on the camera's side of the target.
    pub fn at_distance(distance_m: f64) -> AssumedBaseOffset {
        AssumedBaseOffset {
            base_offset_m: Vector3::new(-distance_m, 0.0, 0.0),
        }
    }
}

/// `t_base_cam` (maps camera-frame points into the assumed base frame) for a support
/// `plane` (camera frame) and a workspace centre `centre_cam` (camera frame, e.g. the
/// grasp point); see the module documentation.
pub fn assumed_t_base_cam(
    plane: &Plane,
    centre_cam: &Point3<f64>,
    offset: &AssumedBaseOffset,
) -> Isometry3<f64> {
    let z = plane.normal.into_inner();
    let project = |v: Vector3<f64>| v - z * z.dot(&v);
    let mut x = project(Vector3::z());
    if x.norm() < 1e-3 {
        x = project(-Vector3::y());
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let r_cam_base = Matrix3::from_columns(&[x, y, z]);
    let on_plane = centre_cam - z * plane.signed_distance_m(centre_cam);
    let origin = on_plane + r_cam_base * offset.base_offset_m;
    let t_cam_base = Isometry3::from_parts(
        Translation3::from(origin.coords),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r_cam_base)),
    );
    t_cam_base.inverse()
}

/// A hand-eye calibration from the config, for scenes without `camera_to_base`.
/// Eye-to-hand (a fixed camera): `t_base_cam`. Eye-in-hand (a wrist camera): the flange
/// pose when the image was taken, `t_base_flange`, times `t_flange_cam`. Matrices are
/// row-major 4x4 rigid transforms, metres.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Calibration {
    /// The tf name of the frame the matrices' "base" is (`base_link` for a calibration
    /// made in ROS on a UR); empty = the arm file's base frame. A frame the arm file
    /// does not tie to its base is refused.
    pub frame: String,
    pub t_base_cam: Option<[[f64; 4]; 4]>,
    pub t_base_flange: Option<[[f64; 4]; 4]>,
    pub t_flange_cam: Option<[[f64; 4]; 4]>,
}

/// Why `[arm.calibration]` gives no camera pose in the arm's base frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error(
        "arm.calibration.frame '{frame}' cannot be tied to the arm's base frame ({base}): name one of {known} or leave it empty"
    )]
    UntiedFrame {
        frame: String,
        base: String,
        known: String,
    },
    #[error("arm.calibration.{name}: {why}")]
    Matrix {
        name: &'static str,
        why: crate::scene::RigidError,
    },
    #[error("arm.calibration is empty")]
    Empty,
    #[error(
        "arm.calibration: give either t_base_cam (eye-to-hand) or both t_base_flange and t_flange_cam (eye-in-hand)"
    )]
    Mixed,
}

impl Calibration {
    /// `t_base_cam` in the arm's base frame `arm_base` (the calibration's own frame
    /// composed with the arm file's fixed edge when it is the tie's parent), or why the
    /// calibration cannot give one.
    pub fn t_base_cam(
        &self,
        arm_base: &super::ArmBaseFrame,
    ) -> Result<Isometry3<f64>, CalibrationError> {
        let t_base_frame = if self.frame.trim().is_empty() {
            Isometry3::identity()
        } else {
            arm_base.t_base_from(self.frame.trim()).ok_or_else(|| {
                CalibrationError::UntiedFrame {
                    frame: self.frame.trim().to_string(),
                    base: arm_base.label.to_string(),
                    known: arm_base.known_names(),
                }
            })?
        };
        Ok(t_base_frame * self.t_frame_cam()?)
    }

    /// The camera in the calibration's own frame.
    fn t_frame_cam(&self) -> Result<Isometry3<f64>, CalibrationError> {
        let rigid = |name: &'static str, m: &[[f64; 4]; 4]| {
            crate::scene::rigid_from_rows(m).map_err(|e| CalibrationError::Matrix { name, why: e })
        };
        match (&self.t_base_cam, &self.t_base_flange, &self.t_flange_cam) {
            (Some(m), None, None) => rigid("t_base_cam", m),
            (None, Some(a), Some(b)) => Ok(rigid("t_base_flange", a)? * rigid("t_flange_cam", b)?),
            (None, None, None) => Err(CalibrationError::Empty),
            _ => Err(CalibrationError::Mixed),
        }
    }
}

#[cfg(test)]
mod calibration_tests {
    use super::*;

    #[test]
    fn eye_in_hand_composes_and_bad_input_is_named() {
        let flange = [
            [1.0, 0.0, 0.0, 0.3],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.5],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let cam = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.05],
            [0.0, 0.0, 1.0, 0.02],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let c = Calibration {
            t_base_flange: Some(flange),
            t_flange_cam: Some(cam),
            ..Default::default()
        };
        let ur = crate::arm::ArmModel::builtin("ur5e").unwrap().base_frame;
        let t = c.t_base_cam(&ur).unwrap();
        // The same matrices given in ROS base_link: x and y change sign in UR's Base.
        let in_base_link = Calibration {
            frame: "base_link".into(),
            ..c.clone()
        };
        let tl = in_base_link.t_base_cam(&ur).unwrap();
        assert!((tl.translation.vector - Vector3::new(-0.3, 0.05, 0.48)).norm() < 1e-12);
        let elsewhere = Calibration {
            frame: "world".into(),
            ..c.clone()
        };
        assert!(matches!(
            elsewhere.t_base_cam(&ur).unwrap_err(),
            CalibrationError::UntiedFrame { frame, .. } if frame == "world"
        ));
        // Camera origin: flange origin + R_flange * (0, 0.05, 0.02) = (0.3, -0.05, 0.48).
        assert!((t.translation.vector - Vector3::new(0.3, -0.05, 0.48)).norm() < 1e-12);
        let half = Calibration {
            t_base_flange: Some(flange),
            ..Default::default()
        };
        assert_eq!(half.t_base_cam(&ur).unwrap_err(), CalibrationError::Mixed);
        assert!(CalibrationError::Mixed.to_string().contains("eye-in-hand"));
        let mut skew = cam;
        skew[0][0] = 2.0;
        let bad = Calibration {
            t_base_cam: Some(skew),
            ..Default::default()
        };
        assert!(matches!(
            bad.t_base_cam(&ur).unwrap_err(),
            CalibrationError::Matrix {
                name: "t_base_cam",
                why: crate::scene::RigidError::NotRigid { .. }
            }
        ));
    }
}
