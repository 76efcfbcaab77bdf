//! Did the grasp work? After the lift a new camera frame is compared with the frame
//! the grasp was planned on: the target's volume (the points inside its box standing
//! above the table, base frame) should be gone from where it stood: the rays through
//! the box now read the table, or something above the volume (the lifted object in
//! the gripper).
//!
//! The table is the median height of the box's border (before), the volume the box's
//! points from 1 cm above it to the highest of them; "gone" is fewer than a quarter of
//! the volume's points left in it.

use nalgebra::{Isometry3, Point3};

use crate::scene::{PixelBox, Scene};

/// Points above the table by less than this are the table, metres.
const ABOVE_TABLE_M: f64 = 0.01;
/// The volume's top, past its highest point (noise), metres.
const TOP_MARGIN_M: f64 = 0.005;
/// Lifted when at most this fraction of the volume's points is still in it.
const LEFT_FRACTION: f64 = 0.25;
/// Fewer object points than this before: nothing to compare.
const MIN_POINTS: usize = 30;

/// The verdict on one target.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftCheck {
    /// The target left the table.
    pub lifted: bool,
    /// Points of the box in the target's volume before and after.
    pub before_points: usize,
    pub after_points: usize,
    /// The table's height and the volume's top, base frame z, metres.
    pub table_z_m: f64,
    pub top_z_m: f64,
}

impl LiftCheck {
    /// One sentence for the operator about `target`.
    pub fn say(&self, target: &str) -> String {
        let (a, b) = (self.after_points, self.before_points);
        // `+ 0.0` turns a rounded -0 into 0.
        let mm = |m: f64| (m * 1e3).round() + 0.0;
        if self.lifted {
            format!(
                "Checked on a new frame: the {target} left the table ({a} of {b} points still in its volume, {} to {} mm in base z).",
                mm(self.table_z_m),
                mm(self.top_z_m)
            )
        } else {
            format!(
                "Checked on a new frame: the {target} is STILL ON THE TABLE ({a} of {b} points still in its volume): the grasp did not hold it."
            )
        }
    }
}

/// The points of `scene` in `bbox`, base frame.
fn points_in_box(scene: &Scene, bbox: &PixelBox, t_base_cam: &Isometry3<f64>) -> Vec<Point3<f64>> {
    let cam = scene.camera();
    let mut out = Vec::new();
    for v in bbox.y1..bbox.y2.min(cam.height) {
        for u in bbox.x1..bbox.x2.min(cam.width) {
            if let Some(z) = scene.depth.z_m(u, v) {
                out.push(t_base_cam * cam.deproject(u as f64, v as f64, z));
            }
        }
    }
    out
}

/// The table's height from the ring of pixels just outside the box (up to 6 px), base z.
fn table_z(scene: &Scene, bbox: &PixelBox, t_base_cam: &Isometry3<f64>) -> Option<f64> {
    let cam = scene.camera();
    let pad = 6i64;
    let (x1, y1) = (bbox.x1 as i64 - pad, bbox.y1 as i64 - pad);
    let (x2, y2) = (bbox.x2 as i64 + pad, bbox.y2 as i64 + pad);
    let mut z: Vec<f64> = Vec::new();
    for v in y1.max(0)..y2.min(cam.height as i64) {
        for u in x1.max(0)..x2.min(cam.width as i64) {
            let inside = u >= bbox.x1 as i64
                && u < bbox.x2 as i64
                && v >= bbox.y1 as i64
                && v < bbox.y2 as i64;
            if inside {
                continue;
            }
            if let Some(d) = scene.depth.z_m(u as u32, v as u32) {
                z.push((t_base_cam * cam.deproject(u as f64, v as f64, d)).z);
            }
        }
    }
    if z.len() < MIN_POINTS {
        return None;
    }
    z.sort_by(f64::total_cmp);
    Some(z[z.len() / 2])
}

/// Why the lift could not be checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NotChecked {
    #[error("not checked: a frame has no camera_to_base")]
    NoCameraToBase,
    #[error("not checked: the new frame's camera differs from the planned one's")]
    OtherCamera,
    #[error("not checked: too few depth readings around the target's box")]
    NoTableAround,
    #[error("not checked: only {points} points of the box stood above the table before")]
    TooFewPoints { points: usize },
}

/// Compares the frame before the grasp with the one after the lift, both with
/// `camera_to_base`, for the target in `bbox` (pixels of the frame before; the camera
/// is the same). `Err` says why it cannot tell.
pub fn check_lift(before: &Scene, after: &Scene, bbox: &PixelBox) -> Result<LiftCheck, NotChecked> {
    let (Some(t0), Some(t1)) = (before.t_base_cam, after.t_base_cam) else {
        return Err(NotChecked::NoCameraToBase);
    };
    if before.camera() != after.camera() {
        return Err(NotChecked::OtherCamera);
    }
    let table_z_m = table_z(before, bbox, &t0).ok_or(NotChecked::NoTableAround)?;
    let floor = table_z_m + ABOVE_TABLE_M;
    let mut zs: Vec<f64> = points_in_box(before, bbox, &t0)
        .iter()
        .map(|p| p.z)
        .filter(|z| *z > floor)
        .collect();
    if zs.len() < MIN_POINTS {
        return Err(NotChecked::TooFewPoints { points: zs.len() });
    }
    zs.sort_by(f64::total_cmp);
    // The 98th percentile: a stray reading does not raise the volume's top.
    let top_z_m = zs[(zs.len() - 1) * 98 / 100] + TOP_MARGIN_M;
    let in_volume = |z: f64| z > floor && z <= top_z_m;
    let before_points = zs.iter().filter(|z| in_volume(**z)).count();
    let after_points = points_in_box(after, bbox, &t1)
        .iter()
        .filter(|p| in_volume(p.z))
        .count();
    Ok(LiftCheck {
        lifted: (after_points as f64) <= LEFT_FRACTION * before_points as f64,
        before_points,
        after_points,
        table_z_m,
        top_z_m,
    })
}
