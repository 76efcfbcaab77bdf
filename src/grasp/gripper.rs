//! Parallel-jaw gripper profiles (`models/grippers/*.toml`) and their box collision
//! model in the grasp frame G.
//!
//! G (the `plan` contract): origin at the centre of the two fingertip pads, z the
//! approach direction (palm toward object), x the closing direction, y = z x x.
//! Along z: the fingertips are at `+pad_length/2`, the finger roots (palm face) at
//! `tip - finger_length`, the palm behind that.

use std::path::Path;

use anyhow::Context;
use nalgebra::{Isometry3, Point3};
use parry3d::math::{Pose, Vector};
use parry3d::query::PointQuery;
use parry3d::shape::{Cuboid, HalfSpace};
use serde::{Deserialize, Serialize};

use crate::cloud::Plane;

/// Dimensions of a parallel-jaw gripper, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperProfile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Where the numbers come from.
    #[serde(default)]
    pub source: String,
    /// Largest finger gap.
    pub max_opening_m: f64,
    /// Finger length along the approach axis, root to tip.
    pub finger_length_m: f64,
    /// Finger size along the closing axis (x).
    pub finger_thickness_m: f64,
    /// Finger size along y.
    pub finger_width_m: f64,
    /// Contact pad length at the tip; G's origin is the pad centre.
    pub pad_length_m: f64,
    /// Palm box behind the finger roots: [x (closing), y, z (approach)].
    pub palm_size_m: [f64; 3],
    /// Extra opening an executor adds when it pre-opens the gripper before approaching.
    #[serde(default)]
    pub preopen_margin_m: f64,
    /// Straight approach path behind the grasp that must be free (the pre-grasp
    /// distance); the fingers and palm sweep through it.
    #[serde(default)]
    pub approach_clearance_m: f64,
}

impl GripperProfile {
    /// The default profile: a parallel jaw with 0.08 m opening and 0.05 m fingers (the
    /// graspsim harness gripper).
    pub fn default_parallel() -> GripperProfile {
        toml::from_str(include_str!("../../models/grippers/parallel-jaw-80.toml"))
            .expect("the built-in gripper profile parses")
    }

    /// A profile by name: the operator's `<name>.toml` if there is one (see
    /// [`crate::shipped::builtin_model_file`]), else the built-in copy of
    /// `models/grippers/<name>.toml`.
    pub fn builtin(name: &str) -> anyhow::Result<GripperProfile> {
        match crate::shipped::builtin_model_file("grippers", name)? {
            crate::shipped::ModelFile::Path(p) => Self::load(&p),
            crate::shipped::ModelFile::BuiltIn(text) => {
                let label = format!("built-in gripper file models/grippers/{name}.toml");
                let p: GripperProfile = toml::from_str(text)
                    .with_context(|| format!("{label}: not a gripper profile"))?;
                p.validate()
                    .with_context(|| format!("{label}: invalid gripper profile"))?;
                Ok(p)
            }
        }
    }

    pub fn load(path: &Path) -> anyhow::Result<GripperProfile> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let p: GripperProfile = toml::from_str(&text)
            .with_context(|| format!("{}: not a gripper profile", path.display()))?;
        p.validate()
            .with_context(|| format!("{}: invalid gripper profile", path.display()))?;
        Ok(p)
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        let pos = [
            ("max_opening_m", self.max_opening_m),
            ("finger_length_m", self.finger_length_m),
            ("finger_thickness_m", self.finger_thickness_m),
            ("finger_width_m", self.finger_width_m),
            ("pad_length_m", self.pad_length_m),
        ];
        for (k, v) in pos {
            anyhow::ensure!(v.is_finite() && v > 0.0, "{k} must be positive, got {v}");
        }
        anyhow::ensure!(
            self.pad_length_m <= self.finger_length_m,
            "pad_length_m must not exceed finger_length_m"
        );
        anyhow::ensure!(
            self.palm_size_m.iter().all(|v| v.is_finite() && *v >= 0.0),
            "palm_size_m must be non-negative"
        );
        Ok(())
    }

    /// z of the fingertips in G.
    pub fn tip_z_m(&self) -> f64 {
        self.pad_length_m / 2.0
    }

    /// z of the finger roots (palm face) in G.
    pub fn root_z_m(&self) -> f64 {
        self.tip_z_m() - self.finger_length_m
    }

    /// The boxes of the gripper in G, opened to `opening_m`, with the approach path
    /// (`sweep_m` behind the grasp) included.
    pub fn collision_boxes(&self, opening_m: f64, sweep_m: f64) -> [GripperBox; 3] {
        let tip = self.tip_z_m();
        let root = self.root_z_m();
        let half_open = opening_m / 2.0;
        let t = self.finger_thickness_m;
        let fw = self.finger_width_m;
        let finger = |sign: f64, part| GripperBox {
            part,
            min: Point3::new(
                if sign > 0.0 {
                    half_open
                } else {
                    -half_open - t
                },
                -fw / 2.0,
                root - sweep_m,
            ),
            max: Point3::new(
                if sign > 0.0 {
                    half_open + t
                } else {
                    -half_open
                },
                fw / 2.0,
                tip,
            ),
        };
        let [px, py, pz] = self.palm_size_m;
        let px = px.max(opening_m + 2.0 * t);
        [
            finger(1.0, GripperPart::FingerPositiveX),
            finger(-1.0, GripperPart::FingerNegativeX),
            GripperBox {
                part: GripperPart::Palm,
                min: Point3::new(-px / 2.0, -py / 2.0, root - pz - sweep_m),
                max: Point3::new(px / 2.0, py / 2.0, root),
            },
        ]
    }

    /// The gripper drawn as line segments in G (the 12 edges of each box, no approach
    /// sweep), with the jaws `opening_m` apart: for the terminal's overlay and the viewer.
    pub fn wireframe_g(&self, opening_m: f64) -> Vec<[Point3<f64>; 2]> {
        let mut out = Vec::with_capacity(36);
        for b in self.collision_boxes(opening_m, 0.0) {
            let c = b.corners();
            // Corners are ordered by (x, y, z) bits; edges join corners one bit apart.
            for i in 0..8usize {
                for bit in [1usize, 2, 4] {
                    let j = i ^ bit;
                    if j > i {
                        out.push([c[i], c[j]]);
                    }
                }
            }
        }
        out
    }

    /// The jaw opening drawn for a grasp of width `width_m` (the pre-open margin added,
    /// capped at the stroke).
    pub fn drawn_opening_m(&self, width_m: f64) -> f64 {
        (width_m + self.preopen_margin_m).min(self.max_opening_m)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperPart {
    FingerPositiveX,
    FingerNegativeX,
    Palm,
}

/// An axis-aligned box in G (metres) backed by a parry3d cuboid for the queries.
#[derive(Debug, Clone, Copy)]
pub struct GripperBox {
    pub part: GripperPart,
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl GripperBox {
    fn centre(&self) -> Point3<f64> {
        nalgebra::center(&self.min, &self.max)
    }

    /// The box grown by `margin_m` across the approach (x and y of G), not along it: a
    /// part that passes an observed surface by less than the margin grazes it. Along
    /// the approach the fingertips are meant to come close to the table and to the
    /// target's low parts; the support plane test decides there.
    pub fn grown_across(&self, margin_m: f64) -> GripperBox {
        let m = nalgebra::Vector3::new(margin_m, margin_m, 0.0);
        GripperBox {
            part: self.part,
            min: self.min - m,
            max: self.max + m,
        }
    }

    /// The eight corners, G frame.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        box_corners(&self.min, &self.max)
    }

    fn cuboid(&self) -> Cuboid {
        let h = (self.max - self.min) / 2.0;
        Cuboid::new(Vector::new(h.x as f32, h.y as f32, h.z as f32))
    }

    /// True when the G-frame point lies inside the box.
    #[inline]
    pub fn contains_g(&self, p_g: &Point3<f64>) -> bool {
        let c = self.centre();
        let local = p_g - c;
        self.cuboid().contains_local_point(Vector::new(
            local.x as f32,
            local.y as f32,
            local.z as f32,
        ))
    }

    /// Whether the box at grasp pose `t_frame_g` reaches below `plane` (same frame)
    /// by more than `tolerance_m`.
    pub fn penetrates_plane(
        &self,
        t_frame_g: &Isometry3<f64>,
        plane: &Plane,
        tolerance_m: f64,
    ) -> bool {
        // The half-space "below the plane, lowered by the tolerance".
        let n = plane.normal.into_inner();
        let below = HalfSpace::new(Vector::new(n.x as f32, n.y as f32, n.z as f32));
        let origin = n * (plane.d_m - tolerance_m);
        let pose_plane = Pose::from_translation(Vector::new(
            origin.x as f32,
            origin.y as f32,
            origin.z as f32,
        ));
        let box_pose =
            t_frame_g * Isometry3::translation(self.centre().x, self.centre().y, self.centre().z);
        let q = box_pose.rotation;
        let pose_box = Pose::from_parts(
            Vector::new(
                box_pose.translation.x as f32,
                box_pose.translation.y as f32,
                box_pose.translation.z as f32,
            ),
            parry3d::math::Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
        );
        // parry's half-space is the side opposite its normal: {x . n <= 0}.
        parry3d::query::intersection_test(&pose_plane, &below, &pose_box, &self.cuboid())
            .map(|i| i.intersecting)
            .unwrap_or(true)
    }
}

/// The axis-aligned bounds, in the frame `t_frame_g` maps into, of the G-frame box
/// [`min_g`, `max_g`]: the box's eight corners mapped and bounded.
pub fn bounds_in_frame(
    t_frame_g: &Isometry3<f64>,
    min_g: &Point3<f64>,
    max_g: &Point3<f64>,
) -> (Point3<f64>, Point3<f64>) {
    let (mut lo, mut hi) = (
        Point3::from(nalgebra::Vector3::repeat(f64::INFINITY)),
        Point3::from(nalgebra::Vector3::repeat(f64::NEG_INFINITY)),
    );
    for c in box_corners(min_g, max_g) {
        let w = t_frame_g * c;
        lo = lo.inf(&w);
        hi = hi.sup(&w);
    }
    (lo, hi)
}

/// The eight corners of the axis-aligned box [`a`, `b`].
fn box_corners(a: &Point3<f64>, b: &Point3<f64>) -> [Point3<f64>; 8] {
    [
        Point3::new(a.x, a.y, a.z),
        Point3::new(b.x, a.y, a.z),
        Point3::new(a.x, b.y, a.z),
        Point3::new(b.x, b.y, a.z),
        Point3::new(a.x, a.y, b.z),
        Point3::new(b.x, a.y, b.z),
        Point3::new(a.x, b.y, b.z),
        Point3::new(b.x, b.y, b.z),
    ]
}

/// The closing region in G: between the pads, over the pad length.
pub fn in_closing_region(profile: &GripperProfile, opening_m: f64, p_g: &Point3<f64>) -> bool {
    p_g.x.abs() < opening_m / 2.0
        && p_g.y.abs() < profile.finger_width_m / 2.0
        && p_g.z <= profile.tip_z_m()
        && p_g.z >= profile.tip_z_m() - profile.pad_length_m
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Unit, Vector3};

    #[test]
    fn default_profile_matches_harness_gripper() {
        let p = GripperProfile::default_parallel();
        p.validate().unwrap();
        assert!((p.tip_z_m() - 0.015).abs() < 1e-12);
        assert!((p.root_z_m() + 0.035).abs() < 1e-12);
        let boxes = p.collision_boxes(0.06, 0.0);
        assert!(boxes[0].contains_g(&Point3::new(0.035, 0.0, 0.0)));
        assert!(!boxes[0].contains_g(&Point3::new(0.025, 0.0, 0.0)));
        assert!(boxes[2].contains_g(&Point3::new(0.0, 0.0, -0.05)));
        assert!(in_closing_region(&p, 0.06, &Point3::new(0.0, 0.0, 0.0)));
    }

    #[test]
    fn growing_across_the_approach_keeps_the_length() {
        let p = GripperProfile::default_parallel();
        let b = p.collision_boxes(0.06, 0.0)[0];
        let g = b.grown_across(0.002);
        assert!(g.contains_g(&Point3::new(0.030 + 0.015 + 0.0015, 0.0, 0.0)));
        assert!(!b.contains_g(&Point3::new(0.030 + 0.015 + 0.0015, 0.0, 0.0)));
        assert!(g.contains_g(&Point3::new(0.035, 0.0115, 0.0)));
        assert!(!g.contains_g(&Point3::new(0.035, 0.0, p.tip_z_m() + 0.001)));
        assert_eq!(g.part, b.part);
    }

    #[test]
    fn plane_penetration() {
        let p = GripperProfile::default_parallel();
        let plane = Plane {
            normal: Unit::new_normalize(Vector3::z()),
            d_m: 0.0,
        };
        // Top-down grasp (approach -z) with the tips 2 mm above the table.
        let rot =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let at = |z: f64| Isometry3::from_parts(nalgebra::Translation3::new(0.0, 0.0, z), rot);
        let fingers = p.collision_boxes(0.06, 0.0);
        assert!(!fingers[0].penetrates_plane(&at(0.017), &plane, 0.0));
        assert!(fingers[0].penetrates_plane(&at(0.013), &plane, 0.0));
        assert!(!fingers[0].penetrates_plane(&at(0.013), &plane, 0.003));
    }
}
