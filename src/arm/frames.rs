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
//!   projected onto the plane) moved by `base_offset_m` in this frame. The default
//!   (-0.25, 0, 0) puts the base 0.25 m on the camera's side of the target, so the
//!   target lies 0.25 m along the arm's +x.
//!
//! Poses expressed in this frame are guesses: callers mark them "assumed", and a real
//! arm backend refuses them.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::cloud::Plane;

/// Where the assumed base stands relative to the workspace centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AssumedBaseOffset {
    /// Base origin minus the workspace centre on the plane, in the assumed base frame
    /// (x forward away from the camera, z up), metres.
    pub base_offset_m: Vector3<f64>,
}

impl Default for AssumedBaseOffset {
    fn default() -> Self {
        AssumedBaseOffset {
            base_offset_m: Vector3::new(-0.25, 0.0, 0.0),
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
