//! Grasp Region stage (REGNet's GRN): seed centres by farthest-point sampling over the
//! target, and per centre gripper proposals in REGNet's parameterisation (centre,
//! closing axis, rotation angle about it): a set of approach directions around "down
//! onto the support plane" and the surface normal, each with closing axes every
//! `pi / angles` about the approach.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::gripper::GripperProfile;
use super::{RegionProposal, SceneCloud, Target};

pub trait RegionStage: Send + Sync {
    fn name(&self) -> &str;
    fn propose(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        gripper: &GripperProfile,
    ) -> Vec<RegionProposal>;
}

#[derive(Debug, Clone, Copy)]
pub struct GeometricRegion {
    /// Seed centres from farthest-point sampling (the centroid is always added).
    pub seeds: usize,
    /// Closing-axis angles per approach over [0, pi).
    pub angles: usize,
    /// Tilts of the approach away from straight down, radians.
    pub tilts_rad: [f64; 2],
    /// Azimuths per tilt.
    pub azimuths: usize,
    /// Radius around the approach line within which target points decide the depth, metres.
    pub line_radius_m: f64,
    /// Fingertips stop this far above the support plane, metres.
    pub table_clearance_m: f64,
    /// The palm face stays this far from the target's first surface, metres.
    pub palm_clearance_m: f64,
}

impl Default for GeometricRegion {
    fn default() -> Self {
        GeometricRegion {
            seeds: 10,
            angles: 12,
            tilts_rad: [0.35, 0.7],
            azimuths: 4,
            line_radius_m: 0.012,
            table_clearance_m: 0.004,
            palm_clearance_m: 0.006,
        }
    }
}

/// Indices of `k` points of `pts` spread by farthest-point sampling, from `pts[first]`.
pub fn farthest_point_sample(pts: &[Point3<f64>], k: usize, first: usize) -> Vec<usize> {
    if pts.is_empty() || k == 0 {
        return Vec::new();
    }
    let mut chosen = vec![first];
    let mut d2: Vec<f64> = pts
        .iter()
        .map(|p| (p - pts[first]).norm_squared())
        .collect();
    while chosen.len() < k.min(pts.len()) {
        let (far, dist) = d2
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, d)| (i, *d))
            .unwrap_or((0, 0.0));
        if dist <= 0.0 {
            break;
        }
        chosen.push(far);
        for (d, p) in d2.iter_mut().zip(pts) {
            *d = d.min((p - pts[far]).norm_squared());
        }
    }
    chosen
}

/// Two unit vectors spanning the plane orthogonal to unit `a`.
pub fn orthonormal_basis(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = a.cross(&helper).normalize();
    let e2 = a.cross(&e1);
    (e1, e2)
}

/// The pose of G with approach `a` (unit) and closing axis `x` (unit, orthogonal).
pub fn grasp_pose(origin: &Point3<f64>, x: &Vector3<f64>, a: &Vector3<f64>) -> Isometry3<f64> {
    let y = a.cross(x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[*x, y, *a]));
    Isometry3::from_parts(
        Translation3::from(origin.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

impl RegionStage for GeometricRegion {
    fn name(&self) -> &str {
        "fps-multi-approach"
    }

    fn propose(
        &self,
        cloud: &SceneCloud,
        target: &Target,
        gripper: &GripperProfile,
    ) -> Vec<RegionProposal> {
        let up = cloud.up();
        let pts: Vec<Point3<f64>> = target.indices.iter().map(|&i| cloud.p_cam_m[i]).collect();
        if pts.is_empty() {
            return Vec::new();
        }
        // Seed centres: the centroid, then FPS over well-scored points.
        let nearest_centroid = pts
            .iter()
            .enumerate()
            .min_by(|a, b| {
                (a.1 - target.centroid_m)
                    .norm_squared()
                    .total_cmp(&(b.1 - target.centroid_m).norm_squared())
            })
            .map(|(i, _)| i)
            .unwrap_or(0);
        let mut seeds: Vec<(Point3<f64>, Option<Vector3<f64>>)> = vec![(target.centroid_m, None)];
        for i in farthest_point_sample(&pts, self.seeds, nearest_centroid) {
            if target.scores[i] > 0.5 {
                seeds.push((pts[i], Some(target.normals.get(i).into_inner())));
            }
        }

        // Approach directions: straight down, tilted rings, and against the normal.
        let down = -up;
        let (e1, e2) = orthonormal_basis(&down);
        let mut approaches = vec![down];
        for &tilt in &self.tilts_rad {
            for k in 0..self.azimuths {
                let phi = std::f64::consts::TAU * k as f64 / self.azimuths as f64;
                let side = e1 * phi.cos() + e2 * phi.sin();
                approaches.push((down * tilt.cos() + side * tilt.sin()).normalize());
            }
        }

        let tip = gripper.tip_z_m();
        let mut out = Vec::new();
        for (seed, normal) in &seeds {
            let mut dirs = approaches.clone();
            if let Some(n) = normal {
                let a = -n;
                // Against the surface normal, if it does not come from below the table.
                if a.dot(&up) < 0.2 && dirs.iter().all(|d| d.dot(&a) < 0.97) {
                    dirs.push(a);
                }
            }
            for a in dirs {
                let Some(tip_t) = self.tip_depth(cloud, &pts, seed, &a, gripper) else {
                    continue;
                };
                let origin = seed + a * (tip_t - tip);
                let (b1, b2) = orthonormal_basis(&a);
                for j in 0..self.angles {
                    let th = std::f64::consts::PI * j as f64 / self.angles as f64;
                    let x = b1 * th.cos() + b2 * th.sin();
                    out.push(RegionProposal {
                        confidence: None,
                        contact: None,
                        t_cam_grasp: grasp_pose(&origin, &x, &a),
                    });
                }
            }
        }
        out
    }
}

impl GeometricRegion {
    /// Where along the approach line through `seed` the fingertips should stop
    /// (distance from `seed` along `a`): as deep as the fingers allow without the palm
    /// touching the target's first surface, and above the table.
    pub fn tip_depth(
        &self,
        cloud: &SceneCloud,
        pts: &[Point3<f64>],
        seed: &Point3<f64>,
        a: &Vector3<f64>,
        gripper: &GripperProfile,
    ) -> Option<f64> {
        let r2 = self.line_radius_m * self.line_radius_m;
        let mut first = f64::INFINITY;
        let mut last = f64::NEG_INFINITY;
        for p in pts {
            let d = p - seed;
            let t = d.dot(a);
            if (d - a * t).norm_squared() < r2 {
                first = first.min(t);
                last = last.max(t);
            }
        }
        if !first.is_finite() {
            return None;
        }
        let deepest = first + gripper.finger_length_m - self.palm_clearance_m;
        // Distance along a to the support plane (a points down into it when a . up < 0).
        let descent = -a.dot(&cloud.up());
        let to_table = if descent > 0.2 {
            cloud.plane.signed_distance_m(seed) / descent - self.table_clearance_m / descent
        } else {
            // Side approach: stop at the far side of what the camera saw.
            last.max(first + gripper.pad_length_m)
        };
        let t = deepest.min(to_table);
        // The pads must reach the surface at least a little.
        (t > first + 0.004).then_some(t)
    }
}
