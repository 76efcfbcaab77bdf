//! Point clouds from depth images, in the camera frame (OpenCV: x right, y down,
//! z forward), metres: deprojection, workspace crop, voxel downsampling, kNN-PCA
//! normals and the RANSAC support plane.

mod border;
pub mod crease;
pub mod grid;
mod index;
mod normals;
pub mod par;
mod plane;
mod voxel;

#[cfg(test)]
mod tests;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::scene::{CameraIntrinsics, DepthImage, PixelBox};

pub use border::*;
pub use grid::PointGrid;
pub use index::*;
pub use normals::*;
pub use plane::*;
pub use voxel::{deproject_voxels, voxel_downsample};

/// Points in the camera frame with the pixel each came from.
#[derive(Debug, Clone, Default)]
pub struct CameraCloud {
    pub p_cam_m: Vec<Point3<f64>>,
    /// (u, v) pixel of each point (the first pixel of a voxel after downsampling).
    pub pixel: Vec<(u32, u32)>,
}

impl CameraCloud {
    pub fn len(&self) -> usize {
        self.p_cam_m.len()
    }
    pub fn is_empty(&self) -> bool {
        self.p_cam_m.is_empty()
    }
}

/// The depth band of the camera the planner may look at and grasp in. Points outside are dropped
/// before planning, so a far background or sensor artefacts cannot attract a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthBand {
    /// Nearest optical-axis depth kept, metres.
    pub min_depth_m: f64,
    /// Farthest optical-axis depth kept, metres.
    pub max_depth_m: f64,
}

impl Default for DepthBand {
    fn default() -> Self {
        DepthBand {
            min_depth_m: 0.1,
            max_depth_m: 3.0,
        }
    }
}

impl DepthBand {
    #[inline]
    pub fn contains_cam(&self, p_cam_m: &Point3<f64>) -> bool {
        p_cam_m.z >= self.min_depth_m && p_cam_m.z <= self.max_depth_m
    }
}

/// Deprojects the valid depth pixels of `region` (every `stride`-th pixel in u and v)
/// and keeps those inside the workspace. Depth is optical-axis z, so a pixel centre
/// (u, v) maps to ((u - cx) z / fx, (v - cy) z / fy, z).
pub fn deproject(
    depth: &DepthImage,
    cam: &CameraIntrinsics,
    region: PixelBox,
    stride: u32,
    workspace: &DepthBand,
) -> CameraCloud {
    let stride = stride.max(1);
    let mut out = CameraCloud::default();
    let x2 = region.x2.min(depth.width);
    let y2 = region.y2.min(depth.height);
    let mut v = region.y1;
    while v < y2 {
        let row = (v * depth.width) as usize;
        let mut u = region.x1;
        while u < x2 {
            let r = depth.raw[row + u as usize];
            if r != 0 {
                let z = r as f64 * depth.scale_m;
                let p = cam.deproject(u as f64, v as f64, z);
                if workspace.contains_cam(&p) {
                    out.p_cam_m.push(p);
                    out.pixel.push((u, v));
                }
            }
            u += stride;
        }
        v += stride;
    }
    out
}
