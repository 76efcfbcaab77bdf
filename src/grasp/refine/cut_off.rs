//! A target the image border cuts off: the camera saw only part of it, so the centroid
//! of what it saw lies short of the object's centre, on the side away from the border.
//! A grasp nearer the border than that centroid may well be nearer the true centre;
//! centring gives it the benefit of the doubt, up to [`CutOff::MAX_SHIFT_M`].

use nalgebra::Vector3;

use crate::cloud::ImageBorder;
use crate::grasp::{SceneCloud, Target};

/// The image borders that cut a target off, as directions on the table.
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct CutOff {
    /// Unit vectors in the camera frame, in the support plane, pointing from the
    /// target toward each border that cuts it off.
    toward_border: Vec<Vector3<f64>>,
}

impl CutOff {
    /// The border cuts the target off when this share of its points or more lie there.
    const MIN_SHARE: f64 = 0.02;
    /// The most of a grasp's offset toward the border that centring forgives, metres.
    /// On the graspsim frames (seeds 1-5 and 101-102, all three noise models, 93 targets
    /// at a border) 1 cm and 2 cm gave the same grasps; forgiving all of it moved a
    /// grasp onto a teddy's narrow far end.
    pub(super) const MAX_SHIFT_M: f64 = 0.02;

    pub(super) fn of(cloud: &SceneCloud, target: &Target) -> CutOff {
        let (w, h) = (cloud.depth.width, cloud.depth.height);
        let b = ImageBorder::BAND_PX;
        let up = cloud.up();
        // Points at the top, bottom, left and right edges; image top is -y in the
        // camera frame, left is -x.
        let mut at = [0usize; 4];
        for &i in &target.indices {
            let (u, v) = cloud.pixel[i];
            at[0] += usize::from(v < b);
            at[1] += usize::from(v + b >= h);
            at[2] += usize::from(u < b);
            at[3] += usize::from(u + b >= w);
        }
        let toward = [-Vector3::y(), Vector3::y(), -Vector3::x(), Vector3::x()];
        let n = target.indices.len() as f64;
        let toward_border = at
            .into_iter()
            .zip(toward)
            .filter(|&(k, _)| k > 0 && k as f64 >= CutOff::MIN_SHARE * n)
            .filter_map(|(_, dir)| {
                let on_table = dir - up * dir.dot(&up);
                (on_table.norm() > 1e-6).then(|| on_table.normalize())
            })
            .collect();
        CutOff { toward_border }
    }

    /// The horizontal offset `d_h` (grasp minus target centroid, metres) with its part
    /// toward a cutting border taken off, up to [`CutOff::MAX_SHIFT_M`].
    pub(super) fn forgive(&self, mut d_h: Vector3<f64>) -> Vector3<f64> {
        for c in &self.toward_border {
            let along = d_h.dot(c);
            if along > 0.0 {
                d_h -= c * along.min(CutOff::MAX_SHIFT_M);
            }
        }
        d_h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Cut off by the image's top: an offset toward the top is forgiven up to 2 cm, one
    /// away from it or along the border counts in full; a target no border cuts off
    /// keeps every offset.
    #[test]
    fn an_offset_toward_the_border_that_cuts_the_target_off_is_forgiven() {
        let top = CutOff {
            toward_border: vec![-Vector3::y()],
        };
        let toward = Vector3::new(0.0, -0.015, 0.0);
        assert!(top.forgive(toward).norm() < 1e-12);
        let far = Vector3::new(0.0, -0.05, 0.0);
        assert!((top.forgive(far).norm() - 0.03).abs() < 1e-12);
        let away = Vector3::new(0.0, 0.015, 0.0);
        assert_eq!(top.forgive(away), away);
        let along = Vector3::new(0.02, 0.0, 0.0);
        assert_eq!(top.forgive(along), along);
        assert_eq!(CutOff::default().forgive(toward), toward);
    }
}
