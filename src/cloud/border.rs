//! What the camera saw along the image border.

use nalgebra::Point3;

use super::*;
use crate::scene::{CameraIntrinsics, DepthImage};

/// What the camera saw along the image border, so a gripper part that projects outside
/// the image can be judged: a single view cannot see past its border, and an object
/// cut off there most likely continues beyond it.
#[derive(Debug, Clone)]
pub struct ImageBorder {
    width: u32,
    height: u32,
    /// Camera-frame point of the outermost valid pixel in each column (top, bottom) and
    /// row (left, right) within `BAND_PX` of the edge; `None` where none has a reading
    /// inside the workspace.
    top: Vec<Option<Point3<f64>>>,
    bottom: Vec<Option<Point3<f64>>>,
    left: Vec<Option<Point3<f64>>>,
    right: Vec<Option<Point3<f64>>>,
}

impl ImageBorder {
    /// Pixels from the edge that are the border: searched for a reading here, and
    /// where a target lies cut off by it (`grasp/refine/cut_off.rs`).
    pub const BAND_PX: u32 = 3;

    pub fn new(depth: &DepthImage, cam: &CameraIntrinsics, workspace: &DepthBand) -> ImageBorder {
        let (w, h) = (depth.width, depth.height);
        let at = |u: u32, v: u32| {
            depth
                .z_m(u, v)
                .map(|z| cam.deproject(u as f64, v as f64, z))
                .filter(|p| workspace.contains_cam(p))
        };
        let band = Self::BAND_PX.min(w).min(h);
        // The first reading walking inward from the edge, over `band` pixels.
        let inward = |edge: &dyn Fn(u32) -> (u32, u32)| {
            (0..band).find_map(|k| {
                let (u, v) = edge(k);
                at(u, v)
            })
        };
        ImageBorder {
            width: w,
            height: h,
            top: (0..w).map(|u| inward(&|k| (u, k))).collect(),
            bottom: (0..w).map(|u| inward(&|k| (u, h - 1 - k))).collect(),
            left: (0..h).map(|v| inward(&|k| (k, v))).collect(),
            right: (0..h).map(|v| inward(&|k| (w - 1 - k, v))).collect(),
        }
    }

    /// The surfaces seen at the border where pixel (u, v), outside the image, leaves it:
    /// the column or row it is clamped to, `window_px` either side. `None` for a pixel
    /// inside the image. Entries are `None` where the border pixel had no reading.
    pub fn beyond(&self, u_px: f64, v_px: f64, window_px: u32) -> Option<Vec<Option<Point3<f64>>>> {
        let (w, h) = (self.width as f64, self.height as f64);
        let inside_u = u_px >= -0.5 && u_px < w - 0.5;
        let inside_v = v_px >= -0.5 && v_px < h - 0.5;
        if inside_u && inside_v {
            return None;
        }
        let mut out = Vec::new();
        let mut take = |line: &[Option<Point3<f64>>], at: f64| {
            let c = at.round().clamp(0.0, (line.len() - 1) as f64) as i64;
            let lo = (c - window_px as i64).max(0) as usize;
            let hi = ((c + window_px as i64) as usize).min(line.len() - 1);
            out.extend_from_slice(&line[lo..=hi]);
        };
        if !inside_v {
            take(if v_px < 0.0 { &self.top } else { &self.bottom }, u_px);
        }
        if !inside_u {
            take(if u_px < 0.0 { &self.left } else { &self.right }, v_px);
        }
        Some(out)
    }
}
