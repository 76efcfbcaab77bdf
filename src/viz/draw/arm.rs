//! The arm in the log: its links at each waypoint, and the lift check.

use nalgebra::Point3;

use super::*;

impl Logger {
    pub(in crate::viz) fn arm_step(&mut self, turn: u64, name: &str, links_base_m: &[Point3<f64>]) {
        let Some(t_world_base) = self.t_world_base else {
            return;
        };
        self.turn = turn as i64;
        self.set_time();
        self.log(
            "world/arm/current",
            &rerun::LineStrips3D::new([in_world(&t_world_base, links_base_m)])
                .with_labels([name.to_string()])
                .with_colors([rgb([60, 160, 255])])
                .with_radii([rerun::Radius::new_scene_units(0.012)]),
        );
    }

    /// The success check after a lift: both frames' depth (`lift_check/before`,
    /// `lift_check/after`), the target's box on each, and the verdict, in turn `turn`.
    pub(in crate::viz) fn lift_check(&mut self, turn: u64, check: &super::super::LiftCheckLog) {
        let super::super::LiftCheckLog {
            before,
            after,
            bbox,
            verdict,
            lifted,
        } = check;
        self.turn = turn as i64;
        self.set_time();
        for (name, s) in [("before", &**before), ("after", &**after)] {
            let d = &s.depth;
            let bytes: Vec<u8> = d.raw.iter().flat_map(|v| v.to_le_bytes()).collect();
            self.log(
                &format!("lift_check/{name}/depth"),
                &rerun::DepthImage::from_gray16(bytes, [d.width, d.height])
                    .with_meter((1.0 / d.scale_m) as f32),
            );
            self.log(
                &format!("lift_check/{name}/target"),
                &rerun::Boxes2D::from_mins_and_sizes(
                    [(bbox.x1 as f32, bbox.y1 as f32)],
                    [(bbox.width() as f32, bbox.height() as f32)],
                )
                .with_labels([format!("{name}: {}", s.name())]),
            );
        }
        let level = || match *lifted {
            Some(true) => rerun::TextLogLevel::INFO,
            _ => rerun::TextLogLevel::WARN,
        };
        self.log(
            "lift_check/verdict",
            &rerun::TextLog::new(verdict.to_string()).with_level(level()),
        );
        self.log(
            "chat",
            &rerun::TextLog::new(verdict.to_string()).with_level(level()),
        );
    }
}
