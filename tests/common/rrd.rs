//! Reading an `.rrd` back in tests: rerun's query engine (the `dataframe` feature, a
//! dev-dependency) and the chunks it holds.

// Each test crate that includes this module uses only some of its helpers.
#![allow(dead_code)]

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;

use rerun::dataframe::QueryEngine;
use rerun::dataframe::external::re_chunk::Chunk;
use rerun::dataframe::external::re_query::StorageEngineLike as _;

/// Every chunk of the recording (one store), with its entity paths and timelines.
pub struct Rrd {
    pub chunks: Vec<Arc<Chunk>>,
    pub entities: BTreeSet<String>,
    pub timelines: BTreeSet<String>,
}

pub fn read(path: &Path) -> Rrd {
    try_read(path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()))
}

/// [`read`], or why the file does not decode (yet: one still being written).
pub fn try_read(path: &Path) -> anyhow::Result<Rrd> {
    let engines = QueryEngine::from_rrd_filepath(&rerun::ChunkStoreConfig::DEFAULT, path)?;
    let recordings: Vec<_> = engines
        .iter()
        .filter(|(id, _)| id.kind() == rerun::StoreKind::Recording)
        .collect();
    anyhow::ensure!(
        recordings.len() == 1,
        "{} recordings in {}",
        recordings.len(),
        path.display()
    );
    let engine = recordings[0].1;
    let chunks: Vec<Arc<Chunk>> = engine
        .engine
        .with(|store, _| store.iter_physical_chunks().cloned().collect());
    let mut entities = BTreeSet::new();
    let mut timelines = BTreeSet::new();
    for c in &chunks {
        entities.insert(path_of(c));
        for t in c.timelines().keys() {
            timelines.insert(t.to_string());
        }
    }
    Ok(Rrd {
        chunks,
        entities,
        timelines,
    })
}

/// The entities of a scene with a planned grasp, and the three timelines, are there.
pub fn assert_scene_and_grasp_logged(rrd: &Rrd) {
    for e in [
        "world/camera",
        "world/camera/image",
        "world/camera/image/rgb",
        "world/camera/image/depth",
        "world/camera/image/detections",
        "world/points",
        "world/grasp/candidates",
        "world/grasp/chosen",
        "chat",
    ] {
        assert!(rrd.entities.contains(e), "no {e} in {:?}", rrd.entities);
    }
    for tl in ["scene", "turn", "log_time"] {
        assert!(
            rrd.timelines.contains(tl),
            "no timeline {tl} in {:?}",
            rrd.timelines
        );
    }
}

/// One logged row of 2D boxes: (scene, turn) and each box as (x1, y1, x2, y2, label).
#[derive(Debug, Clone, PartialEq)]
pub struct BoxesRow {
    pub scene: i64,
    pub turn: i64,
    pub boxes: Vec<([f32; 4], String)>,
}

/// The chunk's entity path without the leading `/` (`world/points`).
fn path_of(c: &Chunk) -> String {
    c.entity_path()
        .to_string()
        .trim_start_matches('/')
        .to_string()
}

fn time_of(c: &Chunk, timeline: &'static str, row: usize) -> i64 {
    c.timelines()
        .get(&rerun::TimelineName::from(timeline))
        .map(|t| t.times_raw()[row])
        .unwrap_or(i64::MIN)
}

/// The `Boxes2D` rows logged at `entity`, in log order.
pub fn boxes(rrd: &Rrd, entity: &str) -> Vec<BoxesRow> {
    let centers = rerun::Boxes2D::descriptor_centers().component;
    let halves = rerun::Boxes2D::descriptor_half_sizes().component;
    let labels = rerun::Boxes2D::descriptor_labels().component;
    let mut out = Vec::new();
    for c in rrd.chunks.iter().filter(|c| path_of(c) == entity) {
        let cs: Vec<_> = c
            .iter_component::<rerun::components::Position2D>(centers)
            .collect();
        let hs: Vec<_> = c
            .iter_component::<rerun::components::HalfSize2D>(halves)
            .collect();
        let ls: Vec<_> = c
            .iter_component::<rerun::components::Text>(labels)
            .collect();
        for row in 0..cs.len().min(hs.len()) {
            let boxes = cs[row]
                .iter()
                .zip(hs[row].iter())
                .enumerate()
                .map(|(i, (p, h))| {
                    let label = ls
                        .get(row)
                        .and_then(|l| l.get(i))
                        .map(|t| t.to_string())
                        .unwrap_or_default();
                    (
                        [p.x() - h.x(), p.y() - h.y(), p.x() + h.x(), p.y() + h.y()],
                        label,
                    )
                })
                .collect();
            out.push(BoxesRow {
                scene: time_of(c, "scene", row),
                turn: time_of(c, "turn", row),
                boxes,
            });
        }
    }
    out.sort_by_key(|r| (r.turn, r.scene));
    out
}

/// The `TextLog` lines logged at `entity`, in (turn, log) order.
pub fn texts(rrd: &Rrd, entity: &str) -> Vec<(i64, String)> {
    texts_of(rrd, entity, rerun::TextLog::descriptor_text().component)
}

/// The text values of `component` (a `Text` field: a log line, a label) logged at
/// `entity`, with their turn, in (turn, log) order.
pub fn texts_of(
    rrd: &Rrd,
    entity: &str,
    component: rerun::ComponentIdentifier,
) -> Vec<(i64, String)> {
    let mut out = Vec::new();
    for c in rrd.chunks.iter().filter(|c| path_of(c) == entity) {
        for (row, t) in c
            .iter_component::<rerun::components::Text>(component)
            .enumerate()
        {
            for s in t.iter() {
                out.push((time_of(c, "turn", row), s.to_string()));
            }
        }
    }
    out.sort_by_key(|(turn, _)| *turn);
    out
}

/// Whether any chunk of `entity` carries `component` (an archetype field's identifier).
pub fn has(rrd: &Rrd, entity: &str, component: rerun::ComponentIdentifier) -> bool {
    rrd.chunks
        .iter()
        .filter(|c| path_of(c) == entity)
        .any(|c| c.components_identifiers().any(|id| id == component))
}

/// The `Points3D` positions logged at `entity` on the last turn (a world frame that
/// changes with a plan logs the cloud again).
pub fn points(rrd: &Rrd, entity: &str) -> Vec<[f32; 3]> {
    let positions = rerun::Points3D::descriptor_positions().component;
    let mut best: Option<(i64, Vec<[f32; 3]>)> = None;
    for c in rrd.chunks.iter().filter(|c| path_of(c) == entity) {
        for (row, ps) in c
            .iter_component::<rerun::components::Position3D>(positions)
            .enumerate()
        {
            let turn = time_of(c, "turn", row);
            if best.as_ref().is_none_or(|(t, _)| turn >= *t) {
                best = Some((turn, ps.iter().map(|p| [p.x(), p.y(), p.z()]).collect()));
            }
        }
    }
    best.map(|(_, p)| p).unwrap_or_default()
}

/// Where the first `Arrows3D` arrow logged at `entity` ends (origin + vector).
pub fn arrow_tip(rrd: &Rrd, entity: &str) -> Option<[f32; 3]> {
    let origins = rerun::Arrows3D::descriptor_origins().component;
    let vectors = rerun::Arrows3D::descriptor_vectors().component;
    let c = rrd.chunks.iter().find(|c| path_of(c) == entity)?;
    let o = c
        .iter_component::<rerun::components::Position3D>(origins)
        .next()?;
    let v = c
        .iter_component::<rerun::components::Vector3D>(vectors)
        .next()?;
    let (o, v) = (o.first()?, v.first()?);
    Some([o.x() + v.x(), o.y() + v.y(), o.z() + v.z()])
}

/// The value of `component` logged at `entity` on the highest `turn` (the last logged
/// among rows of that turn), read by `read`.
fn last_by_turn<T: rerun::Component, V>(
    rrd: &Rrd,
    entity: &str,
    component: rerun::ComponentIdentifier,
    read: impl Fn(&T) -> V,
) -> Option<V> {
    let mut best: Option<(i64, V)> = None;
    for c in rrd.chunks.iter().filter(|c| path_of(c) == entity) {
        for (row, vals) in c.iter_component::<T>(component).enumerate() {
            let turn = time_of(c, "turn", row);
            if let Some(v) = vals.first()
                && best.as_ref().is_none_or(|(t, _)| turn >= *t)
            {
                best = Some((turn, read(v)));
            }
        }
    }
    best.map(|(_, v)| v)
}

/// The `Transform3D` at `entity` on the last turn: translation and quaternion (x, y, z,
/// w).
pub fn transform(rrd: &Rrd, entity: &str) -> Option<([f32; 3], [f32; 4])> {
    let t = last_by_turn(
        rrd,
        entity,
        rerun::Transform3D::descriptor_translation().component,
        |t: &rerun::components::Translation3D| [t.0.x(), t.0.y(), t.0.z()],
    )?;
    let q = last_by_turn(
        rrd,
        entity,
        rerun::Transform3D::descriptor_quaternion().component,
        |q: &rerun::components::RotationQuat| q.0.xyzw(),
    )?;
    Some((t, q))
}

/// The `ViewCoordinates` at `entity` on the last turn.
pub fn view_coordinates(rrd: &Rrd, entity: &str) -> Option<rerun::components::ViewCoordinates> {
    last_by_turn(
        rrd,
        entity,
        rerun::ViewCoordinates::descriptor_xyz().component,
        |v: &rerun::components::ViewCoordinates| *v,
    )
}

/// The point the 3D view's eye looks at in the recording's blueprint: the
/// `EyeControls3D` look target logged last on the blueprint's timeline, if any.
pub fn blueprint_look_target(path: &Path) -> Option<[f32; 3]> {
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    let engines = QueryEngine::from_rrd_filepath(&rerun::ChunkStoreConfig::DEFAULT, path).ok()?;
    let (_, engine) = engines
        .iter()
        .find(|(id, _)| id.kind() == rerun::StoreKind::Blueprint)?;
    let chunks: Vec<Arc<Chunk>> = engine
        .engine
        .with(|store, _| store.iter_physical_chunks().cloned().collect());
    let target = EyeControls3D::descriptor_look_target().component;
    let mut best: Option<(i64, [f32; 3])> = None;
    for c in chunks
        .iter()
        .filter(|c| path_of(c).ends_with("/EyeControls3D"))
    {
        for (row, v) in c
            .iter_component::<rerun::components::Position3D>(target)
            .enumerate()
        {
            let step = time_of(c, "blueprint", row);
            if let Some(p) = v.first()
                && best.is_none_or(|(s, _)| step >= s)
            {
                best = Some((step, [p.x(), p.y(), p.z()]));
            }
        }
    }
    best.map(|(_, p)| p)
}
