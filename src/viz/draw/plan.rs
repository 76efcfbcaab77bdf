//! A plan in the log: the target's points, the candidates and the chosen grasp, the
//! gripper, and what the learned network saw and proposed.

use nalgebra::{Isometry3, Point3};

use super::*;
use crate::viz::to_world;

/// What the network saw and proposed, camera frame.
#[derive(Debug, Clone)]
pub struct LearnedDrawing {
    /// The network's input cloud and the confidence at each point (nearest contact
    /// within 1 cm, else 0).
    pub points_cam_m: Vec<Point3<f64>>,
    pub confidence: Vec<f64>,
    /// Every decoded grasp (before the box filter): pose and confidence.
    pub proposals: Vec<(Isometry3<f64>, f64)>,
    /// Indices into `proposals` the box filter kept (the target's).
    pub on_target: Vec<usize>,
}

impl LearnedDrawing {
    pub(super) fn of(view: &crate::grasp::pipeline::LearnedView) -> LearnedDrawing {
        let g = &view.grasps;
        LearnedDrawing {
            confidence: g.confidence_at(&g.input_cam_m, 0.01),
            points_cam_m: g.input_cam_m.clone(),
            proposals: g
                .contacts
                .iter()
                .map(|c| (c.t_cam_grasp, c.confidence))
                .collect(),
            on_target: view.on_target.clone(),
        }
    }
}

impl Logger {
    pub(in crate::viz) fn plan(&mut self, turn: u64, p: &PlanDrawing) {
        if self.scene.as_ref().is_none_or(|s| s.name != p.scene) {
            return;
        }
        self.turn = turn as i64;
        self.set_time();
        // The plan's base frame becomes the world frame: a scene without camera_to_base
        // stands upright on its table from its first plan on.
        if let Some(b) = p.base {
            let changed = self.scene.as_mut().is_some_and(|s| {
                let changed = s.world != Some(b.source) || s.t_world_cam != b.t_base_cam;
                s.t_world_cam = b.t_base_cam;
                s.world = Some(b.source);
                changed
            });
            if changed {
                self.log_world();
                self.log(
                    "chat",
                    &rerun::TextLog::new(format!(
                        "turn {turn}: world frame: {}",
                        world_words(Some(b.source))
                    ))
                    .with_level(rerun::TextLogLevel::INFO),
                );
            }
        }
        let Some(t_world_cam) = self.scene.as_ref().map(|s| s.t_world_cam) else {
            return;
        };
        let wire = |g: &GraspWire| -> Vec<Vec<[f32; 3]>> {
            let t_world_grasp = t_world_cam * g.t_cam_grasp;
            p.gripper
                .wireframe_g(p.gripper.drawn_opening_m(g.width_m))
                .iter()
                .map(|[a, b]| vec![to_world(&t_world_grasp, a), to_world(&t_world_grasp, b)])
                .collect()
        };
        let mut strips = Vec::new();
        let mut colours = Vec::new();
        for g in &p.grasps {
            for s in wire(g) {
                strips.push(s);
                colours.push(score_colour(g.score));
            }
        }
        if strips.is_empty() {
            self.log("world/grasp/candidates", &rerun::Clear::flat());
        } else {
            self.log(
                "world/grasp/candidates",
                &rerun::LineStrips3D::new(strips)
                    .with_colors(colours)
                    .with_radii([rerun::Radius::new_ui_points(1.0)]),
            );
        }
        if let Some(l) = &p.learned {
            self.learned(&t_world_cam, l);
        }
        match p.grasps.first() {
            Some(best) => {
                let strips = wire(best);
                let label = format!(
                    "score {:.2} · width {:.1} mm",
                    best.score,
                    best.width_m * 1e3
                );
                let n = strips.len();
                let mut labels = vec![String::new(); n];
                if let Some(first) = labels.first_mut() {
                    *first = label.clone();
                }
                self.log(
                    "world/grasp/chosen",
                    &rerun::LineStrips3D::new(strips)
                        .with_colors(std::iter::repeat_n(rgb([60, 160, 255]), n))
                        .with_radii([rerun::Radius::new_ui_points(3.0)])
                        .with_labels(labels),
                );
                let c = t_world_cam * best.t_cam_grasp;
                let o = c.translation.vector;
                self.look_at_grasp(&t_world_cam, &o);
                let z = c.rotation * nalgebra::Vector3::z() * 0.08;
                self.log(
                    "world/grasp/chosen/approach",
                    &rerun::Arrows3D::from_vectors([[z.x as f32, z.y as f32, z.z as f32]])
                        .with_origins([[
                            (o.x - z.x) as f32,
                            (o.y - z.y) as f32,
                            (o.z - z.z) as f32,
                        ]])
                        .with_colors([rgb([60, 160, 255])])
                        .with_labels([label.clone()]),
                );
                self.log(
                    "chat",
                    &rerun::TextLog::new(format!(
                        "turn {turn}: plan: {label}, {} candidates",
                        p.grasps.len()
                    ))
                    .with_level(rerun::TextLogLevel::INFO),
                );
            }
            None => {
                self.log("world/grasp/chosen", &rerun::Clear::recursive());
                self.log(
                    "chat",
                    &rerun::TextLog::new(format!(
                        "turn {turn}: plan: no grasp: {}",
                        p.reason.as_deref().unwrap_or("no reason given")
                    ))
                    .with_level(rerun::TextLogLevel::WARN),
                );
            }
        }
        self.t_world_base = None;
        if let Some(arm) = &p.arm {
            let t_world_base = t_world_cam * arm.t_cam_base;
            self.t_world_base = Some(t_world_base);
            let strips: Vec<Vec<[f32; 3]>> = arm
                .links_base_m
                .iter()
                .map(|(_, pts)| in_world(&t_world_base, pts))
                .collect();
            let labels: Vec<String> = arm
                .links_base_m
                .iter()
                .map(|(n, _)| {
                    if arm.assumed_frame {
                        format!("{n} (ASSUMED base frame)")
                    } else {
                        n.clone()
                    }
                })
                .collect();
            let shades = [[200, 200, 200], [255, 170, 60], [160, 160, 220]];
            self.log(
                "world/arm/links",
                &rerun::LineStrips3D::new(strips)
                    .with_labels(labels)
                    .with_colors((0..arm.links_base_m.len()).map(|i| rgb(shades[i % shades.len()])))
                    .with_radii([rerun::Radius::new_scene_units(0.008)]),
            );
            self.log(
                "world/arm/path",
                &rerun::LineStrips3D::new([in_world(&t_world_base, &arm.tcp_path_base_m)])
                    .with_colors([rgb([255, 220, 60])])
                    .with_radii([rerun::Radius::new_ui_points(2.0)]),
            );
        }
    }

    /// The network's confidence on `world/points` (red 0 .. green 1, grey where no
    /// contact is near) and its proposals before and after the box filter, each drawn
    /// as its approach (4 cm back from the pads) and closing line.
    pub(in crate::viz) fn learned(&self, t_world_cam: &Isometry3<f64>, l: &LearnedDrawing) {
        let positions: Vec<[f32; 3]> = l
            .points_cam_m
            .iter()
            .map(|p| to_world(t_world_cam, p))
            .collect();
        let colours: Vec<rerun::Color> = l
            .confidence
            .iter()
            .map(|&c| {
                if c > 0.0 {
                    score_colour(c)
                } else {
                    rgb([110, 110, 110])
                }
            })
            .collect();
        self.log_points(positions, colours);
        let strips_of = |which: &mut dyn Iterator<Item = &(Isometry3<f64>, f64)>| {
            let mut strips = Vec::new();
            let mut colours = Vec::new();
            for (t_cam_grasp, c) in which {
                let t = t_world_cam * t_cam_grasp;
                let o = Point3::from(t.translation.vector);
                let z = t.rotation * nalgebra::Vector3::z();
                let x = t.rotation * nalgebra::Vector3::x();
                let f = |p: Point3<f64>| [p.x as f32, p.y as f32, p.z as f32];
                strips.push(vec![f(o - z * 0.04), f(o)]);
                strips.push(vec![f(o - x * 0.02), f(o + x * 0.02)]);
                colours.extend([score_colour(*c), score_colour(*c)]);
            }
            (strips, colours)
        };
        let (all, all_c) = strips_of(&mut l.proposals.iter());
        self.log(
            "world/grasp/proposals/network",
            &rerun::LineStrips3D::new(all)
                .with_colors(all_c)
                .with_radii([rerun::Radius::new_ui_points(0.5)]),
        );
        let (kept, kept_c) = strips_of(&mut l.on_target.iter().filter_map(|&i| l.proposals.get(i)));
        self.log(
            "world/grasp/proposals/box_filter",
            &rerun::LineStrips3D::new(kept)
                .with_colors(kept_c)
                .with_radii([rerun::Radius::new_ui_points(1.5)]),
        );
    }
}
