//! The `plan` output contract (`../shared/spec/plan-output.md`) and the readable summary.

use std::fmt::Write as _;

use nalgebra::{Isometry3, Matrix3};
use serde::Serialize;
use serde_json::{Map, Value, json};

use super::pipeline::PlanOutcome;
use super::{Grasp, Quality};

/// One grasp as the contract writes it: `rotation` is row-major and its columns are
/// G's x (closing), y and z (approach) axes in the named frame.
#[derive(Debug, Clone, Serialize)]
pub struct GraspJson {
    pub position: [f64; 3],
    pub rotation: [[f64; 3]; 3],
    pub width: f64,
    pub score: f64,
}

impl GraspJson {
    pub fn new(t_frame_grasp: &Isometry3<f64>, width_m: f64, score: f64) -> GraspJson {
        let r: Matrix3<f64> = *t_frame_grasp.rotation.to_rotation_matrix().matrix();
        let t = t_frame_grasp.translation.vector;
        GraspJson {
            position: [t.x, t.y, t.z],
            rotation: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
            width: width_m,
            score,
        }
    }
}

fn grasp_value(g: &Grasp, t_base_cam: Option<&Isometry3<f64>>, with_quality: bool) -> Value {
    let mut v = serde_json::to_value(GraspJson::new(&g.t_cam_grasp, g.width_m, g.score))
        .unwrap_or(Value::Null);
    if let (Value::Object(m), true) = (&mut v, with_quality) {
        m.insert("quality".into(), quality_value(&g.quality));
        m.insert("contacts".into(), json!(g.contacts));
        m.insert(
            "features".into(),
            json!(super::rank::features(&g.quality, g.contacts)),
        );
        if let Some(t) = t_base_cam {
            let b = GraspJson::new(&(t * g.t_cam_grasp), g.width_m, g.score);
            m.insert(
                "base".into(),
                serde_json::to_value(b).unwrap_or(Value::Null),
            );
        }
    }
    v
}

fn quality_value(q: &Quality) -> Value {
    serde_json::to_value(q).unwrap_or(Value::Null)
}

/// The contract's JSON object. `top` lists up to `top_k` grasps, best first.
pub fn plan_json(
    outcome: &PlanOutcome,
    t_base_cam: Option<&Isometry3<f64>>,
    gripper: &str,
    top_k: usize,
    total_ms: f64,
) -> Value {
    let mut m = Map::new();
    m.insert("frame".into(), json!("camera"));
    m.insert(
        "grasp".into(),
        outcome
            .grasp()
            .map(|g| grasp_value(&g, None, false))
            .unwrap_or(Value::Null),
    );
    if let (Some(g), Some(t)) = (outcome.grasp(), t_base_cam) {
        m.insert(
            "grasp_base".into(),
            serde_json::to_value(GraspJson::new(&(t * g.t_cam_grasp), g.width_m, g.score))
                .unwrap_or(Value::Null),
        );
    }
    if let Some(d) = outcome.declined() {
        m.insert("reason".into(), json!(d.to_string()));
        m.insert("kind".into(), json!(d.kind()));
    }
    m.insert("candidates".into(), json!(outcome.proposals));
    m.insert("collision_free".into(), json!(outcome.collision_free));
    m.insert("target_points".into(), json!(outcome.target_points));
    m.insert("gripper".into(), json!(gripper));
    m.insert("planner".into(), json!(outcome.planner.as_str()));
    m.insert("ranker".into(), json!(outcome.ranker.as_str()));
    m.insert("depth_scale".into(), depth_scale_value(outcome));
    if let Some(g) = outcome.grasp() {
        m.insert("quality".into(), quality_value(&g.quality));
    }
    m.insert(
        "top".into(),
        Value::Array(
            outcome
                .candidates
                .iter()
                .take(top_k)
                .map(|g| grasp_value(g, t_base_cam, true))
                .collect(),
        ),
    );
    let mut timing = Map::new();
    for (stage, ms) in &outcome.timings_ms {
        timing.insert((*stage).into(), json!(round3(*ms)));
    }
    timing.insert("total".into(), json!(round3(total_ms)));
    m.insert("timing_ms".into(), Value::Object(timing));
    Value::Object(m)
}

/// `depth_scale`: the factor the depth was divided by and where it came from
/// (`support_plane` or `uncalibrated`), see [`super::depth_scale`].
fn depth_scale_value(outcome: &PlanOutcome) -> Value {
    serde_json::to_value(&outcome.depth_scale).unwrap_or(Value::Null)
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// A summary for a person at a terminal.
pub fn plan_summary(
    outcome: &PlanOutcome,
    t_base_cam: Option<&Isometry3<f64>>,
    top_k: usize,
    total_ms: f64,
) -> String {
    let mut s = String::new();
    match outcome.grasp() {
        Some(g) => {
            let p = g.t_cam_grasp.translation.vector;
            let a = g.t_cam_grasp.rotation * nalgebra::Vector3::z();
            let _ = writeln!(
                s,
                "grasp  score {:.2}  width {:.1} mm  at ({:.3}, {:.3}, {:.3}) m camera, approach ({:.2}, {:.2}, {:.2})",
                g.score,
                g.width_m * 1e3,
                p.x,
                p.y,
                p.z,
                a.x,
                a.y,
                a.z
            );
            if let Some(t) = t_base_cam {
                let b = (t * g.t_cam_grasp).translation.vector;
                let _ = writeln!(
                    s,
                    "       in base frame ({:.3}, {:.3}, {:.3}) m",
                    b.x, b.y, b.z
                );
            }
            let q = &g.quality;
            let _ = writeln!(
                s,
                "       antipodal {:.2}  vertical {:.2}  centred {:.2}  pad coverage {:.2}  narrow {:.2}  ({} contact points)",
                q.antipodal, q.verticality, q.centring, q.coverage, q.narrowness, g.contacts
            );
            for (i, c) in outcome
                .candidates
                .iter()
                .enumerate()
                .skip(1)
                .take(top_k.saturating_sub(1))
            {
                let p = c.t_cam_grasp.translation.vector;
                let _ = writeln!(
                    s,
                    "  #{:<2}  score {:.2}  width {:.1} mm  at ({:.3}, {:.3}, {:.3})",
                    i + 1,
                    c.score,
                    c.width_m * 1e3,
                    p.x,
                    p.y,
                    p.z
                );
            }
        }
        None => {
            let _ = writeln!(
                s,
                "no grasp: {}",
                outcome
                    .reason()
                    .unwrap_or_else(|| "no reason recorded".into())
            );
        }
    }
    let _ = writeln!(
        s,
        "{} proposals, {} collision-free, {} target points",
        outcome.proposals, outcome.collision_free, outcome.target_points
    );
    let _ = writeln!(s, "depth scale: {}", outcome.depth_scale);
    let stages: Vec<String> = outcome
        .timings_ms
        .iter()
        .map(|(k, v)| format!("{k} {v:.1}"))
        .collect();
    let _ = writeln!(
        s,
        "timing (ms): {}  | total {:.1}",
        stages.join(", "),
        total_ms
    );
    s
}
