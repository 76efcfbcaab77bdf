//! REGNet's grasp 8-vector: `[centre(3), axis_y(3), angle, score]`.
//!
//! Decoded exactly as REGNet's `inv_transform_grasp` (vis/vis_grasp.py, the same code
//! as `get_regiondataset._inv_transform_grasp`): with y the closing axis,
//! `x0 = normalize(y1, -y0, 0)`, `z0 = x0 x y`, `M = [x0 y z0] * R1(angle)` where
//! `R1 = [[cos, 0, -sin], [0, 1, 0], [sin, 0, cos]]`; the approach is `M[:, 0]` and the
//! minor normal `approach x y`. REGNet's centre is the palm face (the fingers reach
//! from it `depth` along the approach), not the pad centre of our grasp frame G.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::gripper::GripperProfile;

/// A decoded REGNet grasp in the frame of its point cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegnetGrasp {
    /// Palm-face centre, metres.
    pub center_m: Point3<f64>,
    /// Unit approach (REGNet's x).
    pub approach: Vector3<f64>,
    /// Unit closing axis (REGNet's y).
    pub closing: Vector3<f64>,
    /// approach x closing (REGNet's z).
    pub minor: Vector3<f64>,
    pub score: f64,
}

fn normalized_or(v: Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n == 0.0 { fallback } else { v / n }
}

/// Decodes one 8-vector; `None` for REGNet's "no grasp" rows (score == -1) and for
/// non-finite input.
pub fn decode(v: &[f64; 8]) -> Option<RegnetGrasp> {
    if v[7] == -1.0 || v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let center = Point3::new(v[0], v[1], v[2]);
    let y = normalized_or(Vector3::new(v[3], v[4], v[5]), Vector3::y());
    let x0 = normalized_or(Vector3::new(y.y, -y.x, 0.0), Vector3::x());
    let z0 = normalized_or(x0.cross(&y), Vector3::z());
    let (s, c) = v[6].sin_cos();
    let m = Matrix3::from_columns(&[x0, y, z0]);
    let r1 = Matrix3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c);
    let mr = m * r1;
    let approach = normalized_or(mr.column(0).into_owned(), Vector3::x());
    let minor = approach.cross(&y);
    Some(RegnetGrasp {
        center_m: center,
        approach,
        closing: y,
        minor,
        score: v[7],
    })
}

/// Encodes a grasp as REGNet's label code does (`_transform_grasp`): the closing axis
/// is flipped to y[0] >= 0 (the symmetric jaw) with the angle mirrored to pi - angle,
/// and the angle wrapped to (-pi, pi].
pub fn encode(g: &RegnetGrasp) -> [f64; 8] {
    let mut y = g.closing;
    let mut angle = g.approach.z.atan2(g.minor.z);
    if y.x < 0.0 {
        angle = std::f64::consts::PI - angle;
        y = -y;
    }
    if angle > std::f64::consts::PI {
        angle -= 2.0 * std::f64::consts::PI;
    } else if angle <= -std::f64::consts::PI {
        angle += 2.0 * std::f64::consts::PI;
    }
    [
        g.center_m.x,
        g.center_m.y,
        g.center_m.z,
        y.x,
        y.y,
        y.z,
        angle,
        g.score,
    ]
}

impl RegnetGrasp {
    /// This grasp as a pose of our grasp frame G (`T_frame_G`) for `profile`: G's z is
    /// the approach, x the closing axis, and the origin the pad centre, which lies
    /// `finger_length - pad_length / 2` in front of the palm face.
    pub fn t_frame_grasp(&self, profile: &GripperProfile) -> Isometry3<f64> {
        let z = self.approach;
        let x = self.closing;
        let y = z.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let origin = self.center_m + z * (profile.finger_length_m - profile.pad_length_m / 2.0);
        Isometry3::from_parts(
            Translation3::from(origin.coords),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_is_orthonormal_and_reencodes() {
        let v = [
            -0.115, 0.3182, 0.830, 0.6156, 0.4196, 0.5139, -1.6504, 0.562,
        ];
        let g = decode(&v).unwrap();
        let m = Matrix3::from_columns(&[g.approach, g.closing, g.minor]);
        assert!((m.transpose() * m - Matrix3::identity()).abs().max() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
        let e = encode(&g);
        let y = Vector3::new(v[3], v[4], v[5]).normalize();
        assert!((Vector3::new(e[3], e[4], e[5]) - y).norm() < 1e-12);
        assert!((e[6] - v[6]).abs() < 1e-12);
    }

    #[test]
    fn zero_angle_approach_is_horizontal() {
        let g = decode(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.9]).unwrap();
        // y = (0,1,0): x0 = (1, 0, 0), approach = x0.
        assert!((g.approach - Vector3::x()).norm() < 1e-12);
        assert!(decode(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0]).is_none());
    }
}
