//! Depth-scale calibration against the support plane's known height.
//!
//! A depth sensor whose scale is off (GIGA's "dex" noise model; a stereo camera with a
//! drifted baseline) reports `z_meas = s * z_true` at every pixel, one factor `s` for
//! the image. Deprojection is linear in z (`p = z * ((u - cx) / fx, (v - cy) / fy, 1)`),
//! so every camera-frame point moves along its ray: `p_meas = s * p_true`. A plane
//! `n . p = d` becomes `n . p_meas = s * d`: its normal is unchanged and its offset
//! (the camera's distance to it) is multiplied by `s`.
//!
//! In a calibrated cell the table's height `h` in the base frame is known. With
//! `T_base_cam = (R, t)`, a camera point's base height is `e_z . (R p) + t_z`, so the
//! true table is `n_up . p = h - t_z` with `n_up = R^T e_z` (up, in the camera frame).
//! The fitted support plane (normal toward the camera, i.e. up) has offset
//! `d_fit = s * (h - t_z)`, hence
//!
//! ```text
//! s = d_fit / (h - t_z)
//! ```
//!
//! and dividing the depth image by `s` (its metres-per-unit scale, exactly) puts the
//! table back at `h` and every object at its true size and place. This corrects only
//! the multiplicative part; additive noise stays.
//!
//! A factor far from 1, a tilted plane or no plane at all means the setting, the
//! calibration or the view is wrong, not the sensor: the plan is refused with the
//! reason rather than made on a wrong scale. An assumed base frame is itself derived
//! from the table, so it cannot check the table's height: the depth stays as it is and
//! the plan says why.

use std::time::Instant;

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use super::SceneCloud;
use super::declined::Declined;
use super::pipeline::{Pipeline, PlanOutcome};
use crate::scene::{PixelBox, PixelMask, Scene};

/// Where the depth scale of a plan came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthScaleSource {
    /// Estimated from the fitted support plane against `[grasp] support_plane_z_base`.
    SupportPlane,
    /// Not estimated: the depth was used as the sensor gave it.
    Uncalibrated,
}

/// The depth scale a plan was made with (the plan JSON's `depth_scale`, the card's
/// line).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DepthScale {
    /// Measured depth over true depth; the plan's depth was divided by it (1 when
    /// uncalibrated: nothing estimated, nothing corrected).
    pub factor: f64,
    pub source: DepthScaleSource,
    /// The support plane's height it was estimated against, metres, base frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub support_plane_z_base_m: Option<f64>,
    /// Why the depth stayed uncalibrated although `support_plane_z_base` is set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl DepthScale {
    /// The depth as the sensor gave it.
    pub fn uncalibrated() -> DepthScale {
        DepthScale {
            factor: 1.0,
            source: DepthScaleSource::Uncalibrated,
            support_plane_z_base_m: None,
            note: None,
        }
    }
}

impl Default for DepthScale {
    fn default() -> Self {
        DepthScale::uncalibrated()
    }
}

impl std::fmt::Display for DepthScale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.source, self.support_plane_z_base_m) {
            (DepthScaleSource::SupportPlane, Some(z)) => write!(
                f,
                "x{:.4} from the support plane at z = {z:.3} m (base)",
                self.factor
            ),
            (DepthScaleSource::SupportPlane, None) => {
                write!(f, "x{:.4} from the support plane", self.factor)
            }
            (DepthScaleSource::Uncalibrated, _) => match &self.note {
                Some(n) => write!(f, "uncalibrated ({n})"),
                None => f.write_str("uncalibrated"),
            },
        }
    }
}

/// What a factor must satisfy to be believed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthScaleLimits {
    /// Accepted factors; outside, the plan is refused. A sensor 20 % off is broken or
    /// the height is wrong: correcting it would plan on a guess.
    pub min_factor: f64,
    pub max_factor: f64,
    /// Largest angle between the fitted plane's normal and the base frame's up axis,
    /// radians: a plane tilted more than this is not the level table at
    /// `support_plane_z_base` (or the calibration is off).
    pub max_tilt_rad: f64,
    /// The camera must stand at least this far above the support plane, metres.
    pub min_camera_height_m: f64,
    /// Points within this of the plane are its inliers, metres (the pipeline's RANSAC
    /// threshold).
    pub inlier_m: f64,
    /// A plane is the table only if at least this many of the points around the box
    /// (outside it), and this share of them, lie on it (the pipeline's rule for
    /// accepting its RANSAC plane). A plane fitted on the box's own points (no table
    /// around it) could be the object's top: it is not the table at the known height.
    pub min_inliers: usize,
    pub min_inlier_share: f64,
}

impl Default for DepthScaleLimits {
    fn default() -> Self {
        DepthScaleLimits {
            min_factor: 0.8,
            max_factor: 1.25,
            max_tilt_rad: 8f64.to_radians(),
            min_camera_height_m: 0.05,
            inlier_m: 0.004,
            min_inliers: 50,
            min_inlier_share: 0.1,
        }
    }
}

/// Why the depth scale could not be checked against the support plane.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DepthScaleError {
    #[error("no depth readings around the box to check the depth scale with")]
    NoDepthAround,
    #[error(
        "no support plane in view around the box to check the depth scale against ({inliers} of {around} points there on the plane, {needed} needed): aim the camera at the table or remove [grasp] support_plane_z_base"
    )]
    NoPlaneAround {
        inliers: usize,
        around: usize,
        needed: usize,
    },
    #[error(
        "the support plane is tilted {tilt_deg:.1} deg from the base frame's up axis (at most {max_deg:.1} accepted): it is not the level table at support_plane_z_base, or the camera calibration is off"
    )]
    Tilted { tilt_deg: f64, max_deg: f64 },
    #[error(
        "the camera stands {camera_height_m:.3} m above support_plane_z_base = {z_base_m:.3} m: it must look down on the table from above; check the setting"
    )]
    CameraNotAbove { camera_height_m: f64, z_base_m: f64 },
    #[error(
        "the support plane is {plane_m:.3} m from the camera but support_plane_z_base = {z_base_m:.3} m puts it {camera_height_m:.3} m away: a depth scale of {factor:.3}, outside [{min}, {max}]; check support_plane_z_base, the camera calibration and the depth units"
    )]
    OutOfRange {
        plane_m: f64,
        z_base_m: f64,
        camera_height_m: f64,
        factor: f64,
        min: f64,
        max: f64,
    },
}

/// The factor `s` (measured over true depth) from the planning cloud's support plane
/// around `bbox` and the known height `z_base_m` of that plane; `Err` in words when the
/// plane is not one to trust or the factor is out of `limits`. See the module docs for
/// the formula.
pub fn estimate_factor(
    cloud: &SceneCloud,
    bbox: PixelBox,
    t_base_cam: &Isometry3<f64>,
    z_base_m: f64,
    limits: &DepthScaleLimits,
) -> Result<f64, DepthScaleError> {
    let plane = &cloud.plane;
    let (mut around, mut inliers) = (0usize, 0usize);
    for (&(u, v), h) in cloud.pixel.iter().zip(&cloud.height_m) {
        if !bbox.contains(u as f64, v as f64) {
            around += 1;
            inliers += usize::from(h.abs() < limits.inlier_m);
        }
    }
    let needed = limits
        .min_inliers
        .max((limits.min_inlier_share * around as f64).ceil() as usize);
    if inliers < needed {
        return Err(DepthScaleError::NoPlaneAround {
            inliers,
            around,
            needed,
        });
    }
    let up_cam: Vector3<f64> = t_base_cam.rotation.inverse() * Vector3::z();
    let tilt = plane.normal.dot(&up_cam).clamp(-1.0, 1.0).acos();
    if tilt > limits.max_tilt_rad {
        return Err(DepthScaleError::Tilted {
            tilt_deg: tilt.to_degrees(),
            max_deg: limits.max_tilt_rad.to_degrees(),
        });
    }
    let camera_height_m = t_base_cam.translation.vector.z - z_base_m;
    if camera_height_m < limits.min_camera_height_m {
        return Err(DepthScaleError::CameraNotAbove {
            camera_height_m,
            z_base_m,
        });
    }
    // Both offsets are negative (the plane lies below the camera, its normal up).
    let factor = plane.d_m / -camera_height_m;
    if !(limits.min_factor..=limits.max_factor).contains(&factor) {
        return Err(DepthScaleError::OutOfRange {
            plane_m: -plane.d_m,
            z_base_m,
            camera_height_m,
            factor,
            min: limits.min_factor,
            max: limits.max_factor,
        });
    }
    Ok(factor)
}

/// The scene with its depth divided by `factor` (exactly: the metres per raw unit).
pub fn corrected_scene(scene: &Scene, factor: f64) -> Scene {
    let mut out = scene.clone();
    std::sync::Arc::make_mut(&mut out.depth).scale_m = scene.depth.scale_m / factor;
    out
}

/// Plans on `scene` with the depth scale calibrated when `z_base_m`
/// (`[grasp] support_plane_z_base`) is set and the base frame is known (the scene's
/// `t_base_cam`: its `camera_to_base`, or the `[arm.calibration]` the session put
/// there; `None` for an assumed one). Without the setting this is exactly
/// [`Pipeline::plan`]. The estimate is timed as `depth_scale` in the outcome's stage
/// times.
pub fn plan_with_depth_scale(
    pipeline: &Pipeline,
    scene: &Scene,
    bbox: PixelBox,
    mask: Option<&PixelMask>,
    z_base_m: Option<f64>,
) -> PlanOutcome {
    let Some(z_base_m) = z_base_m else {
        return pipeline.plan_masked(scene, bbox, mask);
    };
    let Some(t_base_cam) = scene.t_base_cam.as_ref() else {
        let mut out = pipeline.plan_masked(scene, bbox, mask);
        out.depth_scale.note = Some(
            "support_plane_z_base needs a known base frame (camera_to_base or [arm.calibration]); this one is assumed from the table".into(),
        );
        return out;
    };
    let t0 = Instant::now();
    let estimate = match pipeline.cloud_for(scene, bbox) {
        Some(cloud) => estimate_factor(
            &cloud,
            bbox,
            t_base_cam,
            z_base_m,
            &DepthScaleLimits::default(),
        ),
        None => Err(DepthScaleError::NoDepthAround),
    };
    let estimate_ms = t0.elapsed().as_secs_f64() * 1e3;
    let factor = match estimate {
        Ok(f) => f,
        Err(e) => return refused(pipeline, e.into(), estimate_ms),
    };
    let mut out = pipeline.plan_masked(&corrected_scene(scene, factor), bbox, mask);
    out.timings_ms.insert(0, ("depth_scale", estimate_ms));
    out.depth_scale = DepthScale {
        factor,
        source: DepthScaleSource::SupportPlane,
        support_plane_z_base_m: Some(z_base_m),
        note: None,
    };
    out
}

/// No plan: the depth scale could not be trusted.
fn refused(pipeline: &Pipeline, reason: Declined, estimate_ms: f64) -> PlanOutcome {
    let mut out = PlanOutcome::none(reason, vec![("depth_scale", estimate_ms)]);
    out.planner = pipeline.kind();
    out.ranker = pipeline.config.ranker.kind();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{DepthBand, ImageBorder, Plane};
    use crate::scene::{CameraIntrinsics, DepthImage};
    use nalgebra::{Point3, Translation3, Unit, UnitQuaternion};

    /// A box away from the test clouds' pixel (0, 0).
    const AWAY: PixelBox = PixelBox {
        x1: 2,
        y1: 2,
        x2: 4,
        y2: 4,
    };

    /// A camera `height_m` above the base, looking straight down (camera z = -base z).
    fn t_down(height_m: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.5, 0.0, height_m),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    /// A planning cloud of `n` points on the plane, `off` points off it.
    fn cloud_on(plane: Plane, n: usize, off: usize) -> SceneCloud {
        let cam = CameraIntrinsics {
            width: 4,
            height: 4,
            fx: 600.0,
            fy: 600.0,
            cx: 2.0,
            cy: 2.0,
        };
        let depth = DepthImage {
            width: 4,
            height: 4,
            raw: vec![0; 16],
            scale_m: 0.001,
        };
        let foot = Point3::from(plane.normal.into_inner() * plane.d_m);
        let mut p = vec![foot; n];
        p.extend(vec![foot + plane.normal.into_inner() * 0.05; off]);
        let height_m: Vec<f64> = p.iter().map(|q| plane.signed_distance_m(q)).collect();
        SceneCloud {
            camera: cam,
            pixel: vec![(0, 0); p.len()],
            p_cam_m: p,
            height_m,
            plane,
            t_base_cam: None,
            border: ImageBorder::new(&depth, &cam, &DepthBand::default()),
            depth: std::sync::Arc::new(depth),
            valley_step_px: 2,
            learned: None,
        }
    }

    /// The table 0.6 m below the camera, as a sensor with scale `s` sees it.
    fn table_seen(s: f64) -> Plane {
        Plane {
            normal: Unit::new_normalize(-Vector3::z()),
            d_m: -0.6 * s,
        }
    }

    #[test]
    fn the_factor_is_the_planes_offset_over_the_camera_height() {
        let limits = DepthScaleLimits::default();
        for s in [0.9, 0.97, 1.0, 1.04, 1.2] {
            let f = estimate_factor(
                &cloud_on(table_seen(s), 100, 0),
                AWAY,
                &t_down(0.6),
                0.0,
                &limits,
            )
            .unwrap();
            assert!((f - s).abs() < 1e-12, "{f} for {s}");
        }
        // The same view with the table known at 0.1 m: the camera is 0.5 m above it.
        let f = estimate_factor(
            &cloud_on(table_seen(1.0), 100, 0),
            AWAY,
            &t_down(0.6),
            0.1,
            &limits,
        )
        .unwrap();
        assert!((f - 1.2).abs() < 1e-12, "{f}");
    }

    #[test]
    fn nonsense_is_refused_with_its_cause() {
        let limits = DepthScaleLimits::default();
        let t = t_down(0.6);
        let e = estimate_factor(&cloud_on(table_seen(1.3), 100, 0), AWAY, &t, 0.0, &limits)
            .unwrap_err();
        assert!(
            matches!(e, DepthScaleError::OutOfRange { factor, min: 0.8, max: 1.25, .. } if (factor - 1.3).abs() < 1e-9),
            "{e:?}"
        );
        let w = e.to_string();
        assert!(w.contains("1.300") && w.contains("[0.8, 1.25]"), "{w}");
        let e = estimate_factor(&cloud_on(table_seen(0.75), 100, 0), AWAY, &t, 0.0, &limits)
            .unwrap_err();
        assert!(
            matches!(e, DepthScaleError::OutOfRange { factor, .. } if (factor - 0.75).abs() < 1e-9),
            "{e:?}"
        );
        // Too few points on the plane: no table in view.
        let e = estimate_factor(&cloud_on(table_seen(1.0), 40, 400), AWAY, &t, 0.0, &limits)
            .unwrap_err();
        assert!(
            matches!(e, DepthScaleError::NoPlaneAround { inliers, needed, .. } if inliers < needed),
            "{e:?}"
        );
        // A plane only inside the box (its pixels all there): not the table.
        let inside = PixelBox {
            x1: 0,
            y1: 0,
            x2: 4,
            y2: 4,
        };
        let e = estimate_factor(&cloud_on(table_seen(1.0), 100, 0), inside, &t, 0.0, &limits)
            .unwrap_err();
        assert!(
            matches!(
                e,
                DepthScaleError::NoPlaneAround {
                    inliers: 0,
                    around: 0,
                    ..
                }
            ),
            "{e:?}"
        );
        // A plane tilted 20 degrees from the base frame's up axis.
        let tilted = Plane {
            normal: Unit::new_normalize(Vector3::new(20f64.to_radians().tan(), 0.0, -1.0)),
            d_m: -0.6,
        };
        let e = estimate_factor(&cloud_on(tilted, 100, 0), AWAY, &t, 0.0, &limits).unwrap_err();
        assert!(
            matches!(e, DepthScaleError::Tilted { tilt_deg, .. } if (tilt_deg - 20.0).abs() < 1e-6),
            "{e:?}"
        );
        assert!(e.to_string().contains("tilted 20.0 deg"));
        // The table said to be above the camera.
        let e = estimate_factor(&cloud_on(table_seen(1.0), 100, 0), AWAY, &t, 0.7, &limits)
            .unwrap_err();
        assert!(
            matches!(e, DepthScaleError::CameraNotAbove { camera_height_m, .. } if camera_height_m < 0.0),
            "{e:?}"
        );
        assert!(!e.to_string().contains('\n'));
    }

    #[test]
    fn the_json_says_where_the_scale_came_from() {
        let v = serde_json::to_value(DepthScale::uncalibrated()).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"factor": 1.0, "source": "uncalibrated"})
        );
        let v = serde_json::to_value(DepthScale {
            factor: 0.97,
            source: DepthScaleSource::SupportPlane,
            support_plane_z_base_m: Some(0.0),
            note: None,
        })
        .unwrap();
        assert_eq!(
            v,
            serde_json::json!({"factor": 0.97, "source": "support_plane", "support_plane_z_base_m": 0.0})
        );
    }
}
