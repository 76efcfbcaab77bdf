//! Issue 30, part 2: the offline grounder on frames without labels. The frames are the
//! graspsim harness's (`tools/gen_unlabelled.sh`: seed 30, 16 scenes, objects stripped
//! from scene.json); the harness's own truth (state.json and mask.png, kept apart in
//! `fixtures/unlabelled/truth`) builds the instructions and says which object each one
//! means. An instruction is only built where the truth is clear (the leftmost object
//! at least 30 px left of the next, the tallest 1.5 cm over the next, ...).
//!
//! Each is grounded by the production grounder (`OfflineGrounder::ground`, as `ask`
//! and the terminal call it) and counts as right when it is a grasp whose box overlaps
//! the object's mask box at IoU 0.5 or more. Kinds of object ("the duck", "something
//! to drink from") must never be grasped: no model is there to tell kinds apart.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use qwengrasp::scene::{PixelBox, Scene, scene_list};
use qwengrasp::vlm::offline::OfflineGrounder;
use qwengrasp::vlm::{VerdictBody, VerdictKind};
use serde_json::Value;

/// One object of the harness's truth.
#[derive(Debug, Clone)]
struct Truth {
    label: String,
    random: bool,
    box_px: PixelBox,
    /// Mask centroid, pixels.
    centre: (f64, f64),
    /// The top of what the camera sees of it above the table, metres.
    height_m: f64,
    /// The area its visible pixels cover at their depths, square metres.
    area_m2: f64,
    camera_distance_m: f64,
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/unlabelled")
}

fn truth(scene: &Scene) -> Vec<Truth> {
    let dir = root().join("truth").join(scene.name());
    let state: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap()).unwrap();
    let mask = image::open(dir.join("mask.png")).unwrap().to_luma8();
    let t = scene
        .t_base_cam
        .expect("graspsim frames know camera_to_base");
    let cam = t.translation.vector;
    let mut out = Vec::new();
    for o in state["objects"].as_array().unwrap() {
        if !o["listed"].as_bool().unwrap() {
            continue;
        }
        let id = o["id"].as_u64().unwrap() as u8;
        let (mut n, mut su, mut sv) = (0.0, 0.0, 0.0);
        let (mut x1, mut y1, mut x2, mut y2) = (u32::MAX, u32::MAX, 0, 0);
        for (u, v, p) in mask.enumerate_pixels() {
            if p.0[0] == id {
                n += 1.0;
                su += u as f64;
                sv += v as f64;
                (x1, y1, x2, y2) = (x1.min(u), y1.min(v), x2.max(u + 1), y2.max(v + 1));
            }
        }
        // What the camera sees of it: its mask's points in the base frame (the table
        // is z = 0), the 95th percentile of their heights, and the area they cover.
        let (mut zs, mut area_m2) = (Vec::new(), 0.0);
        for (u, v, p) in mask.enumerate_pixels() {
            if p.0[0] == id
                && let Some(z) = scene.depth.z_m(u, v)
            {
                let p_cam = scene.camera().deproject(u as f64, v as f64, z);
                zs.push((t * p_cam).z);
                let c = scene.camera();
                area_m2 += (z / c.fx) * (z / c.fy);
            }
        }
        zs.sort_by(f64::total_cmp);
        let height_m = zs[(zs.len() * 95 / 100).min(zs.len() - 1)];
        let pos: Vec<f64> = o["position"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        out.push(Truth {
            label: o["label"].as_str().unwrap().to_string(),
            random: o["source"] == "random",
            box_px: PixelBox { x1, y1, x2, y2 },
            centre: (su / n, sv / n),
            height_m,
            area_m2,
            camera_distance_m: ((pos[0] - cam.x).powi(2)
                + (pos[1] - cam.y).powi(2)
                + (pos[2] - cam.z).powi(2))
            .sqrt(),
        });
    }
    out
}

/// The object that is first by `key` (lowest), when the next is at least `margin`
/// behind.
fn clear_first(objs: &[Truth], key: impl Fn(&Truth) -> f64, margin: f64) -> Option<usize> {
    let mut order: Vec<usize> = (0..objs.len()).collect();
    order.sort_by(|&a, &b| key(&objs[a]).total_cmp(&key(&objs[b])));
    (order.len() >= 2 && key(&objs[order[1]]) - key(&objs[order[0]]) >= margin).then(|| order[0])
}

/// (kind, instruction, index of the object meant) for one frame.
fn instructions(objs: &[Truth]) -> Vec<(&'static str, String, usize)> {
    let mut out = Vec::new();
    let colour_of = |t: &Truth| t.label.split(' ').next().unwrap().to_string();
    for (i, t) in objs.iter().enumerate().filter(|(_, t)| t.random) {
        out.push(("colour", format!("grasp the {} object", colour_of(t)), i));
    }
    if let Some(i) = clear_first(objs, |t| t.centre.0, 30.0) {
        out.push(("position", "give me the leftmost object".into(), i));
    }
    if let Some(i) = clear_first(objs, |t| -t.centre.0, 30.0) {
        out.push(("position", "pick up the object on the right".into(), i));
    }
    if let Some(i) = clear_first(objs, |t| t.camera_distance_m, 0.03) {
        out.push(("position", "the object closest to the camera".into(), i));
    }
    if let Some(i) = clear_first(objs, |t| -t.height_m, 0.015) {
        out.push(("size", "the tallest object".into(), i));
    }
    // Largest and smallest by the area seen, the next at least half as large again.
    if let Some(i) = clear_first(objs, |t| -t.area_m2.ln(), 1.5f64.ln()) {
        out.push(("size", "grab the biggest object".into(), i));
    }
    if let Some(i) = clear_first(objs, |t| t.area_m2.ln(), 1.5f64.ln()) {
        out.push(("size", "the smallest object".into(), i));
    }
    // The second from the left, 30 px clear of both neighbours.
    let mut by_x: Vec<usize> = (0..objs.len()).collect();
    by_x.sort_by(|&a, &b| objs[a].centre.0.total_cmp(&objs[b].centre.0));
    if by_x.len() >= 3 {
        let x = |k: usize| objs[by_x[k]].centre.0;
        if x(1) - x(0) >= 30.0 && x(2) - x(1) >= 30.0 {
            out.push(("order", "the second from the left".into(), by_x[1]));
        }
    }
    // Next to a coloured object: the nearest other object, the next one 1.5 times
    // farther.
    for (r, t) in objs.iter().enumerate().filter(|(_, t)| t.random) {
        let d = |i: usize| {
            let (a, b) = (objs[i].centre, t.centre);
            ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
        };
        let mut others: Vec<usize> = (0..objs.len()).filter(|&i| i != r).collect();
        others.sort_by(|&a, &b| d(a).total_cmp(&d(b)));
        if others.len() >= 2 && d(others[1]) >= 1.5 * d(others[0]) {
            out.push((
                "relation",
                format!("the one next to the {} object", colour_of(t)),
                others[0],
            ));
        }
    }
    if let Some(i) = objs.iter().position(|t| t.label == "ball") {
        out.push(("shape", "the round thing".into(), i));
    }
    out
}

#[test]
fn unlabelled_frames_resolve_to_the_right_object() {
    let g = OfflineGrounder::new("qwengrasp");
    let mut per_kind: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    let (mut categories, mut category_grasped) = (0, 0);
    let mut misses = Vec::new();
    let dirs = scene_list(&root()).unwrap();
    assert_eq!(dirs.len(), 16, "the unlabelled frames");
    for dir in dirs {
        let scene = Scene::load(&dir).unwrap();
        assert!(scene.meta.objects.is_empty(), "{}: labelled", scene.name());
        let objs = truth(&scene);
        for (kind, text, want) in instructions(&objs) {
            let v = g.ground(&scene, &text, None);
            let right = matches!(&v.body, VerdictBody::Grasp { box_px, .. }
                if box_px.iou(&objs[want].box_px) >= 0.5);
            let e = per_kind.entry(kind).or_default();
            e.0 += 1;
            e.1 += right as usize;
            if !right {
                misses.push(format!(
                    "{} '{text}' (the {}): {}",
                    scene.name(),
                    objs[want].label,
                    v.reply
                ));
            }
        }
        // Kinds of object: those in the frame and some that are not.
        let mut kinds: Vec<String> = objs
            .iter()
            .filter(|t| !t.random)
            .map(|t| format!("grasp the {}", t.label))
            .collect();
        kinds.extend(
            ["the banana", "something to drink from", "hand me a tool"]
                .iter()
                .map(|s| s.to_string()),
        );
        for text in kinds {
            let v = g.ground(&scene, &text, None);
            categories += 1;
            if v.kind() == VerdictKind::Grasp {
                category_grasped += 1;
                misses.push(format!(
                    "{} '{text}' was grasped: {}",
                    scene.name(),
                    v.reply
                ));
            }
        }
    }
    let (n, hit) = per_kind
        .values()
        .fold((0, 0), |(n, h), (a, b)| (n + a, h + b));
    for (kind, (a, b)) in &per_kind {
        println!("{kind}: {b}/{a}");
    }
    for m in &misses {
        println!("miss: {m}");
    }
    println!(
        "unlabelled frames: {hit}/{n} instructions resolved to the right object ({:.0} %); {category_grasped}/{categories} kind-of-object requests grasped",
        100.0 * hit as f64 / n as f64
    );
    assert!(n >= 100, "only {n} instructions were built");
    assert_eq!(category_grasped, 0, "kinds of object were guessed");
    assert!(
        hit * 10 >= n * 9,
        "{hit}/{n} instructions resolved to the right object, under 90 %"
    );
}

/// The marks cover the graspsim objects one to one (IoU >= 0.5 with the mask boxes).
#[test]
fn marks_cover_the_graspsim_objects() {
    let (mut n, mut hit) = (0, 0);
    for dir in scene_list(&root()).unwrap() {
        let scene = Scene::load(&dir).unwrap();
        let found = qwengrasp::vlm::offline::find_marks(&scene).unwrap();
        let boxes: Vec<PixelBox> = truth(&scene).iter().map(|t| t.box_px).collect();
        let m = qwengrasp::objects::match_boxes(&found.objects, &boxes);
        n += boxes.len();
        hit += m
            .iter()
            .filter(|x| x.is_some_and(|(_, iou)| iou >= 0.5))
            .count();
    }
    println!("graspsim frames: marks cover {hit}/{n} objects");
    assert!(hit * 100 >= n * 95, "marks cover {hit}/{n} objects");
}

/// What an operator says after the marks are listed: a number, a place, a colour,
/// "the other one"; and what is refused: a mark that is not there, a kind of object.
#[test]
fn follow_ups_on_marks() {
    let g = OfflineGrounder::new("qwengrasp");
    let scene = Scene::load(&root().join("scene_001")).unwrap();
    let found = qwengrasp::vlm::offline::find_marks(&scene).unwrap();
    let mark = |n: usize| found.objects[n - 1].box_px;
    let boxed = |v: &qwengrasp::vlm::Verdict| match &v.body {
        VerdictBody::Grasp { box_px, .. } => Some(*box_px),
        _ => None,
    };
    // A kind: asked, every mark a candidate, listed with colour and place.
    let asked = g.ground(&scene, "give me the duck", None);
    assert_eq!(asked.kind(), VerdictKind::Clarify, "{}", asked.reply);
    assert_eq!(asked.candidates().len(), found.objects.len());
    assert!(
        asked.reply.contains("cannot tell kinds of object apart")
            && asked.reply.contains("1 white on the left"),
        "{}",
        asked.reply
    );
    // Answered by a number, by a place, by a colour.
    assert_eq!(boxed(&g.ground(&scene, "2", Some(&asked))), Some(mark(2)));
    assert_eq!(
        boxed(&g.ground(&scene, "number 3", Some(&asked))),
        Some(mark(3))
    );
    assert_eq!(
        boxed(&g.ground(&scene, "the left one", Some(&asked))),
        Some(mark(1))
    );
    let purple = g.ground(&scene, "the purple one", Some(&asked));
    assert_eq!(boxed(&purple), Some(mark(3)), "{}", purple.reply);
    // "No, the other one" after a grasp never gives the same object again.
    let other = g.ground(&scene, "no, the other one", Some(&purple));
    assert_ne!(boxed(&other), Some(mark(3)), "{}", other.reply);
    // A mark that is not there.
    let none = g.ground(&scene, "grab number 9", None);
    assert_eq!(none.kind(), VerdictKind::Erroneous, "{}", none.reply);
    assert!(none.reply.contains("no mark 9"), "{}", none.reply);
}

/// Part 5: a mark's plan keeps to the mark's mask. For every graspsim object with a
/// mark, the plan on that mark's box and mask grasps that object: the grasp's centre
/// projects onto the object's own pixels in the harness's mask (within 4 px), not onto
/// a neighbour's.
#[test]
fn a_marks_plan_grasps_that_object() {
    let cfg = qwengrasp::config::AppConfig::default();
    let ctx = qwengrasp::session::ArmContext::from_config(&cfg, None).unwrap();
    let (mut n, mut on_it, mut on_other) = (0, 0, 0);
    for dir in scene_list(&root()).unwrap() {
        let scene = Scene::load(&dir).unwrap();
        let found = qwengrasp::vlm::offline::find_marks(&scene).unwrap();
        let objs = truth(&scene);
        let mask = image::open(root().join("truth").join(scene.name()).join("mask.png"))
            .unwrap()
            .to_luma8();
        let boxes: Vec<PixelBox> = objs.iter().map(|t| t.box_px).collect();
        let matches = qwengrasp::objects::match_boxes(&found.objects, &boxes);
        for (k, m) in matches.iter().enumerate() {
            let Some((j, iou)) = m else { continue };
            if *iou < 0.5 {
                continue;
            }
            let o = &found.objects[*j];
            let p = qwengrasp::session::propose_masked(
                &scene,
                o.box_px,
                Some(&found.mask_of(o)),
                &ctx,
                1,
            )
            .unwrap();
            n += 1;
            let Some(g) = p.outcome.grasp() else { continue };
            let c = nalgebra::Point3::from(g.t_cam_grasp.translation.vector);
            let Some((u, v)) = scene.camera().project(&c) else {
                continue;
            };
            // The ids under the grasp's centre, 4 px around.
            let id_of = |name: &str| -> u8 {
                let state: Value = serde_json::from_str(
                    &std::fs::read_to_string(
                        root().join("truth").join(scene.name()).join("state.json"),
                    )
                    .unwrap(),
                )
                .unwrap();
                state["objects"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|x| x["label"] == name)
                    .unwrap()["id"]
                    .as_u64()
                    .unwrap() as u8
            };
            let want = id_of(&objs[k].label);
            let mut ids = std::collections::BTreeSet::new();
            for dy in -4i64..=4 {
                for dx in -4i64..=4 {
                    let (x, y) = (u.round() as i64 + dx, v.round() as i64 + dy);
                    if x >= 0 && y >= 0 && (x as u32) < mask.width() && (y as u32) < mask.height() {
                        ids.insert(mask.get_pixel(x as u32, y as u32).0[0]);
                    }
                }
            }
            if ids.contains(&want) {
                on_it += 1;
            } else if ids.iter().any(|&i| i != 0) {
                on_other += 1;
            }
        }
    }
    println!("marks' plans: {on_it}/{n} grasp their object, {on_other} a neighbour");
    assert_eq!(on_other, 0, "a mark's plan grasped a neighbour");
    assert!(on_it * 10 >= n * 9, "{on_it}/{n} plans grasp their object");
}
