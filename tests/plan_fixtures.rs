//! The planner on the project's own synthetic fixtures, checked against the exact
//! geometry the renderer used: the grasp lands on the requested object, its fingers
//! and palm are clear of every object and the table, and the output follows the
//! `plan` contract.

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Point3};
use qwengrasp::grasp::output::plan_json;
use qwengrasp::grasp::{Declined, GripperProfile, Pipeline};
use qwengrasp::scene::synth::{SynthSpec, presets};
use qwengrasp::scene::{PixelBox, Scene};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes")
}

fn spec(name: &str) -> SynthSpec {
    presets().into_iter().find(|s| s.name == name).unwrap()
}

/// Signed distance (metres) from a base-frame point to object `k` of the spec.
fn sdf(spec: &SynthSpec, k: usize, p_base: &Point3<f64>) -> f64 {
    let o = &spec.objects[k];
    o.shape.signed_distance_m(&(o.pose_base.inverse() * p_base))
}

/// The grasp for object `k` lands on it (pad centre within 5 mm), and the fingers and
/// palm are clear of every object and of the table, by the renderer's exact geometry.
fn assert_clear_grasp_on(
    spec: &SynthSpec,
    scene: &Scene,
    k: usize,
    out: &qwengrasp::grasp::PlanOutcome,
) {
    let gripper = GripperProfile::default_parallel();
    let name = &spec.name;
    let label = &spec.objects[k].label;
    let t_base_cam = scene.t_base_cam.unwrap();
    let g = out
        .grasp()
        .unwrap_or_else(|| panic!("{name} / {label}: no grasp: {:?}", out.reason()));
    let t_base_g = t_base_cam * g.t_cam_grasp;
    let origin = Point3::from(t_base_g.translation.vector);
    let d_target = sdf(spec, k, &origin);
    assert!(
        d_target < 0.005,
        "{name} / {label}: grasp centre {d_target:.4} m outside the target"
    );
    let opening = (g.width_m + gripper.preopen_margin_m).min(gripper.max_opening_m);
    for b in gripper.collision_boxes(opening, 0.0) {
        for i in 0..=4 {
            for j in 0..=4 {
                for l in 0..=8 {
                    let q = Point3::new(
                        b.min.x + (b.max.x - b.min.x) * i as f64 / 4.0,
                        b.min.y + (b.max.y - b.min.y) * j as f64 / 4.0,
                        b.min.z + (b.max.z - b.min.z) * l as f64 / 8.0,
                    );
                    let p = t_base_g * q;
                    assert!(
                        p.z > -0.001,
                        "{name} / {label}: {:?} below the table",
                        b.part
                    );
                    for other in 0..spec.objects.len() {
                        let d = sdf(spec, other, &p);
                        assert!(
                            d > -0.002,
                            "{name} / {label}: {:?} inside '{}' by {:.4} m",
                            b.part,
                            spec.objects[other].label,
                            -d
                        );
                    }
                }
            }
        }
    }
    assert!(g.width_m > 0.0 && g.width_m <= gripper.max_opening_m);
    assert!((0.0..=1.0).contains(&g.score));
}

#[test]
fn every_fixture_object_gets_a_clear_grasp_on_itself() {
    let pipeline = Pipeline::default();
    for name in ["synth-table-three", "synth-clutter-five", "synth-wide-720"] {
        let scene = Scene::load(&fixtures().join(name)).unwrap();
        let spec = spec(name);
        for obj in &scene.meta.objects {
            let k = obj.id as usize - 1;
            let out = pipeline.plan(&scene, obj.bbox);
            assert_clear_grasp_on(&spec, &scene, k, &out);
        }
    }
}

/// An object cut off by the image border still gets a grasp across its visible part,
/// with the fingers clear of the part the camera cannot see.
#[test]
fn object_cut_by_the_image_border_gets_a_clear_grasp() {
    let mut spec = spec("synth-table-three");
    spec.name = "table-three-cut".into();
    // Shift the principal point so the red box (v 202..294) leaves the top edge by a
    // third of its height.
    spec.camera.cy -= 232.0;
    let r = qwengrasp::scene::synth::render(&spec);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("cut");
    qwengrasp::scene::write_scene(&dir, &r.meta, &r.color, &r.depth_raw, Some(&r.mask)).unwrap();
    let scene = Scene::load(&dir).unwrap();
    let red = scene
        .meta
        .objects
        .iter()
        .find(|o| o.label == "red box")
        .unwrap();
    assert_eq!(
        red.bbox.y1, 0,
        "the box must touch the top border: {:?}",
        red.bbox
    );
    let out = Pipeline::default().plan(&scene, red.bbox);
    assert_clear_grasp_on(&spec, &scene, red.id as usize - 1, &out);
    // Near the box's axis, not pinching a corner of its visible part (half extents
    // 25 x 17.5 mm).
    let g = out.grasp().unwrap();
    let o = scene.t_base_cam.unwrap() * Point3::from(g.t_cam_grasp.translation.vector);
    let c = spec.objects[red.id as usize - 1]
        .pose_base
        .translation
        .vector;
    let off = ((o.x - c.x).powi(2) + (o.y - c.y).powi(2)).sqrt();
    assert!(off < 0.02, "grasp {off:.3} m off the box axis");
}

/// An object half inside a hole of the depth image (a patch where the sensor read
/// nothing, as a RealSense drops them) still gets a grasp whose fingers are clear of
/// the hidden half, by the renderer's exact geometry: the object may go on where the
/// camera saw nothing, so no finger comes down there.
#[test]
fn object_half_in_a_depth_hole_gets_a_clear_grasp() {
    let spec = spec(HOLE_SCENE);
    let mut r = qwengrasp::scene::synth::render(&spec);
    let k = r
        .meta
        .objects
        .iter()
        .position(|o| o.label == HOLE_OBJECT)
        .unwrap();
    let b = r.meta.objects[k].bbox;
    // No reading over the object's far half and 30 px of table beyond it.
    let w = r.meta.camera.width;
    let (u0, u1) = ((b.x1 + b.x2) / 2, (b.x2 + 30).min(w));
    let (v0, v1) = (b.y1.saturating_sub(10), b.y2 + 10);
    for v in v0..v1 {
        for u in u0..u1 {
            r.depth_raw[(v * w + u) as usize] = 0;
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("hole");
    qwengrasp::scene::write_scene(&dir, &r.meta, &r.color, &r.depth_raw, Some(&r.mask)).unwrap();
    let scene = Scene::load(&dir).unwrap();
    let out = Pipeline::default().plan(&scene, b);
    assert_clear_grasp_on(&spec, &scene, k, &out);
}

const HOLE_SCENE: &str = "synth-table-three";
const HOLE_OBJECT: &str = "red box";

#[test]
fn planner_ignores_mask_and_labels() {
    let src = fixtures().join("synth-clutter-five");
    let scene = Scene::load(&src).unwrap();
    let bbox = scene.meta.objects[0].bbox;
    let before = Pipeline::default().plan(&scene, bbox);

    let tmp = tempfile::tempdir().unwrap();
    let dst = tmp.path().join("bare");
    std::fs::create_dir(&dst).unwrap();
    for f in ["color.png", "depth.png"] {
        std::fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("scene.json")).unwrap()).unwrap();
    meta["objects"] = serde_json::json!([]);
    std::fs::write(dst.join("scene.json"), meta.to_string()).unwrap();
    let bare = Scene::load(&dst).unwrap();
    let after = Pipeline::default().plan(&bare, bbox);
    let (a, b) = (before.grasp().unwrap(), after.grasp().unwrap());
    assert_eq!(a.t_cam_grasp, b.t_cam_grasp);
    assert_eq!(a.width_m, b.width_m);
}

#[test]
fn box_on_the_bare_table_gives_a_reason_not_a_grasp() {
    let scene = Scene::load(&fixtures().join("synth-table-three")).unwrap();
    // The image's bottom-left corner: table only.
    let out = Pipeline::default().plan(&scene, PixelBox::from([5, 420, 60, 475]));
    assert!(out.grasp().is_none());
    assert!(
        matches!(out.declined(), Some(Declined::NoTargetPoints { points, needed }) if points < needed),
        "{:?}",
        out.reason()
    );
    assert!(out.reason().unwrap().contains("above the support plane"));
}

fn check_contract_grasp(g: &serde_json::Value) {
    let pos: Vec<f64> = serde_json::from_value(g["position"].clone()).unwrap();
    assert_eq!(pos.len(), 3);
    assert!(pos.iter().all(|x| x.is_finite()));
    let rot: [[f64; 3]; 3] = serde_json::from_value(g["rotation"].clone()).unwrap();
    let m = Matrix3::from_fn(|r, c| rot[r][c]);
    assert!((m.transpose() * m - Matrix3::identity()).abs().max() < 1e-9);
    assert!((m.determinant() - 1.0).abs() < 1e-9);
    let w = g["width"].as_f64().unwrap();
    assert!(w > 0.0 && w <= 0.08 + 1e-12);
    let s = g["score"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&s));
}

/// `qwengrasp plan DIR --box B --json [extra]` with no user config; its stdout, after
/// asserting success.
fn plan_cli(dir: &Path, b: PixelBox, extra: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args(["plan", dir.to_str().unwrap(), "--box"])
        .arg(format!("{},{},{},{}", b.x1, b.y1, b.x2, b.y2))
        .arg("--json")
        .args(extra)
        .env_remove("QWENGRASP_CONFIG")
        .env("XDG_CONFIG_HOME", "/nonexistent")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn cli_plan_json_follows_the_contract() {
    let dir = fixtures().join("synth-table-three");
    let scene = Scene::load(&dir).unwrap();
    let stdout = plan_cli(&dir, scene.meta.objects[1].bbox, &["--top", "3"]);
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "one JSON object on one line"
    );
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["frame"], "camera");
    check_contract_grasp(&v["grasp"]);
    check_contract_grasp(&v["grasp_base"]);
    assert!(v["candidates"].as_u64().unwrap() > 0);
    assert!(v["timing_ms"]["total"].as_f64().unwrap() > 0.0);
    assert_eq!(v["top"].as_array().unwrap().len(), 3);
    // grasp_base = T_base_cam * grasp.
    let t = scene.t_base_cam.unwrap();
    let p: Vec<f64> = serde_json::from_value(v["grasp"]["position"].clone()).unwrap();
    let pb: Vec<f64> = serde_json::from_value(v["grasp_base"]["position"].clone()).unwrap();
    let q = t * Point3::new(p[0], p[1], p[2]);
    assert!((q - Point3::new(pb[0], pb[1], pb[2])).norm() < 1e-9);
}

/// `plan --json` on a box of bare table: exit 0, `grasp` null, the reason in words and
/// its cause as a `kind` (what a consumer matches on, issue 31).
#[test]
fn cli_plan_on_an_empty_box_names_the_kind() {
    let dir = fixtures().join("synth-table-three");
    let stdout = plan_cli(&dir, PixelBox::from([5, 420, 60, 475]), &[]);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(v["grasp"].is_null(), "{v}");
    assert_eq!(v["kind"], "no_target_points", "{v}");
    assert!(
        v["reason"]
            .as_str()
            .unwrap()
            .contains("points above the support plane inside the box"),
        "{v}"
    );
}

/// A grasp the arm cannot reach names the cause too: `arm.reach.kind` beside `reason`.
#[test]
fn cli_plan_out_of_the_workspace_names_the_reach_kind() {
    let dir = fixtures().join("synth-table-three");
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("config.toml");
    // A workspace box 1 cm wide, far from the table: every waypoint is outside it.
    std::fs::write(&cfg, "[arm]\nworkspace = \"2,2.01,2,2.01,2,2.01\"\n").unwrap();
    let red = Scene::load(&dir)
        .unwrap()
        .meta
        .objects
        .into_iter()
        .find(|o| o.label == "red box")
        .unwrap()
        .bbox;
    let stdout = plan_cli(&dir, red, &["--config", cfg.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(!v["grasp"].is_null(), "{v}");
    let reach = &v["arm"]["reach"];
    assert_eq!(reach["reachable"], false, "{v}");
    assert_eq!(reach["kind"], "outside_workspace", "{v}");
}

#[test]
fn cli_errors_are_one_clear_line_and_non_zero() {
    let dir = fixtures().join("synth-table-three");
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
            .args(args)
            .output()
            .unwrap()
    };
    let out = run(&[
        "plan",
        dir.to_str().unwrap(),
        "--box",
        "10,10,5,20",
        "--json",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("empty"));
    let out = run(&[
        "plan",
        dir.to_str().unwrap(),
        "--box",
        "600,400,700,470",
        "--json",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("outside"));
    let out = run(&["plan", "/nonexistent/scene", "--box", "1,1,5,5", "--json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/scene"));
    assert!(out.stdout.is_empty());
}

#[test]
fn no_grasp_json_has_null_and_reason() {
    let scene = Scene::load(&fixtures().join("synth-table-three")).unwrap();
    let out = Pipeline::default().plan(&scene, PixelBox::from([5, 420, 60, 475]));
    let v = plan_json(&out, scene.t_base_cam.as_ref(), "parallel-jaw-80", 1, 1.0);
    assert!(v["grasp"].is_null());
    assert_eq!(v["kind"], "no_target_points", "{v}");
    assert_eq!(v["reason"].as_str(), out.reason().as_deref());
    assert!(v.get("grasp_base").is_none());
}

/// Every labelled object of every shared real scene: a grasp or a reason, never a
/// crash, and contract-valid JSON (skipped where ../shared is absent).
#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn shared_scenes_plan_or_explain() {
    let root = shared::shared("data/scenes");
    let pipeline = Pipeline::default();
    let (mut grasps, mut reasons) = (0, 0);
    for dir in qwengrasp::scene::scene_list(&root).unwrap() {
        let scene = Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        for obj in &scene.meta.objects {
            let out = pipeline.plan(&scene, obj.bbox);
            let v = plan_json(&out, scene.t_base_cam.as_ref(), "parallel-jaw-80", 1, 1.0);
            if v["grasp"].is_null() {
                assert!(v["reason"].is_string());
                assert_eq!(v["kind"].as_str(), out.declined().map(Declined::kind));
                reasons += 1;
            } else {
                check_contract_grasp(&v["grasp"]);
                grasps += 1;
            }
        }
    }
    eprintln!("shared scenes: {grasps} grasps, {reasons} reasons");
    assert!(grasps > 0);
}

/// Does the plan grasp the object the box names? On every labelled object of the shared
/// real scenes with an instance mask (the 6-DoF GraspNet table tops and the gqcnn
/// single objects and clutter), the planning cloud's points in the grasp's closing
/// region (between the pads, over the pad length) are counted by the mask's object at
/// their pixel (the gqcnn masks sit 1-4 px above the image, so the 5 pixels at and
/// above the pixel are looked at: `common/mask.rs`, as in `tests/cgn.rs`). A grasp is on the wrong object
/// when another object has more of those points than the target. In the gqcnn clutter
/// the objects touch and the best cluster is often the whole pile, which the box filter
/// parts at valleys: before it did, 48 of the 56 grasps were on their object and 5 had
/// more of a neighbour between the pads; then 52 and 2 (both in gqcnn-clutter-2). Refine
/// now also declines a grasp that its lift off the table moved off the target: the
/// yellow box's grasp there (no target column between the pads) and gqcnn-clutter-4's
/// dark grey object's (2 points of it) are "no grasp"; then 51 and 1, 2 without a grasp,
/// and 2 where the mask shows neither (it misses thin or dark parts). Refine now also
/// declines a grasp with more points of a neighbour (the box filter's other clusters)
/// between the pads than target columns (and at least 10): the narrow white box's grasp,
/// which closed across it and the clamp, moved onto the box, the teal pipe fitting's
/// onto the fitting (the mask saw neither before); now 53 on their object,
/// none on another, 2 without a grasp, 1 where the mask shows neither. Three grasps
/// still hold some of a neighbour beside more of their target (gqcnn-clutter-3's white
/// plastic part 17 points against 100, gqcnn-clutter-4's blue bath puff 40 against 98
/// and toy figures 24 against 66): printed, not failed. Every grasp holds at least
/// Refine's `min_contacts` target columns between the pads. The test fails if it gets
/// worse.
#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn shared_grasps_close_on_the_labelled_object() {
    let root = shared::shared("data/scenes");
    let pipeline = Pipeline::default();
    let gripper = &pipeline.config.gripper;
    let refine = qwengrasp::grasp::refine::GeometricRefine::default();
    let min_contacts = refine.min_contacts;
    let (mut holding_nothing, mut squeezing) = (Vec::new(), Vec::new());
    let (mut objects, mut right, mut wrong, mut lines) = (0, 0, Vec::new(), Vec::new());
    for dir in qwengrasp::scene::scene_list(&root).unwrap() {
        let scene = Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        let Some(mask) = scene.load_mask().unwrap() else {
            continue;
        };
        let cam = *scene.camera();
        for obj in &scene.meta.objects {
            objects += 1;
            let what = format!("{} / {}", scene.meta.name, obj.label);
            let out = pipeline.plan(&scene, obj.bbox);
            let Ok(g) = &out.result else {
                lines.push(format!("{what}: no grasp"));
                continue;
            };
            if g.contacts < min_contacts {
                holding_nothing.push(format!("{what}: {} target columns", g.contacts));
            }
            let cloud = pipeline.cloud_for(&scene, obj.bbox).unwrap();
            let t_grasp_cam = g.t_cam_grasp.inverse();
            let mut by_id = std::collections::BTreeMap::<u16, usize>::new();
            for (p, &(u, v)) in cloud.p_cam_m.iter().zip(&cloud.pixel) {
                let p_g = t_grasp_cam * p;
                if !qwengrasp::grasp::gripper::in_closing_region(gripper, g.width_m, &p_g) {
                    continue;
                }
                let id = mask::object_at(&mask, &cam, u, v, obj.id as u16);
                *by_id.entry(id).or_default() += 1;
            }
            let own = by_id.get(&(obj.id as u16)).copied().unwrap_or(0);
            let (other_id, other) = by_id
                .iter()
                .filter(|(id, _)| **id != 0 && **id != obj.id as u16)
                .max_by_key(|(_, n)| **n)
                .map_or((0, 0), |(id, n)| (*id, *n));
            if other >= refine.neighbour_points {
                squeezing.push(format!(
                    "{what} (object {other_id}: {other} points, own {own})"
                ));
            }
            if other > own {
                wrong.push(format!(
                    "{what} (object {other_id}: {other} points, own {own})"
                ));
            } else if own > 0 {
                right += 1;
            }
            lines.push(format!("{what}: {by_id:?}"));
        }
    }
    eprintln!(
        "{}\n{objects} objects: {right} grasps on their object, {} on another: {wrong:?}; \
         with {} or more points of another object between the pads: {squeezing:?}",
        lines.join("\n"),
        wrong.len(),
        refine.neighbour_points
    );
    assert!(objects >= 50, "{objects} masked objects");
    assert!(wrong.is_empty(), "grasps on another object: {wrong:?}");
    assert!(right >= 54, "{right} of {objects} grasps on their object");
    assert!(
        holding_nothing.is_empty(),
        "grasps with fewer than {min_contacts} target columns between the pads: {holding_nothing:?}"
    );
}

/// A small box resting on a bigger one, seen from the side at 0.6 m: the two are one
/// 3D cluster (the small box's side walls meet the big box's top), most of it outside
/// the small box's pixel box. The box filter parts the pile where the surfaces meet in a
/// valley: the target for the small box's box is the small box, the big box an
/// obstacle. Without the parting (`pile_inside_max = 0`) the target is every point of
/// both inside the box.
#[test]
fn a_box_resting_on_a_box_is_parted_from_it() {
    use nalgebra::Vector3;
    use qwengrasp::grasp::box_filter::{BoxFilterStage, ClusterBoxFilter};
    use qwengrasp::scene::synth::{Primitive, SynthObject, look_at, render};
    let boxes = [
        ("big box", [0.08, 0.08, 0.02], 0.0, [120, 120, 120]),
        ("small box", [0.025, 0.02, 0.025], 0.4, [200, 40, 40]),
    ];
    let mut objects: Vec<SynthObject> = boxes
        .iter()
        .map(|&(label, half_extents_m, yaw_rad, rgb)| {
            let shape = Primitive::Cuboid { half_extents_m };
            SynthObject::resting(label, &[], shape, 0.5, 0.0, yaw_rad, rgb)
        })
        .collect();
    // The small box stands on the big one's top.
    objects[1].pose_base.translation.z += 0.04;
    let mut spec = presets().remove(0);
    let target = Point3::new(0.5, 0.0, 0.04);
    spec.t_base_cam = look_at(target + Vector3::new(-0.35, -0.2, 0.45), target);
    spec.objects = objects;
    let r = render(&spec);
    let dir = tempfile::tempdir().unwrap();
    qwengrasp::scene::write_scene(dir.path(), &r.meta, &r.color, &r.depth_raw, Some(&r.mask))
        .unwrap();
    let scene = Scene::load(dir.path()).unwrap();
    let obj = scene
        .meta
        .objects
        .iter()
        .find(|o| o.label == "small box")
        .unwrap();
    let pipeline = Pipeline::default();
    let cloud = pipeline.cloud_for(&scene, obj.bbox).unwrap();
    let index = qwengrasp::cloud::PointIndex::new(&cloud.p_cam_m).unwrap();
    let scores = vec![0.0; cloud.p_cam_m.len()];
    let w = scene.camera().width;
    let on_small = |t: &qwengrasp::grasp::Target| {
        let on = t
            .indices
            .iter()
            .filter(|&&i| {
                let (u, v) = cloud.pixel[i];
                r.mask[(v * w + u) as usize] as u32 == obj.id
            })
            .count();
        (on, t.indices.len())
    };
    let parted = ClusterBoxFilter::default();
    let target = parted
        .select(&cloud, &index, &scores, obj.bbox, None)
        .unwrap();
    let (on, all) = on_small(&target);
    // The neighbours a grasp must not close on are the big box's points, none of the
    // small box's (those of its own outside the box included).
    let big = boxes.iter().position(|b| b.0 == "big box").unwrap() as u32 + 1;
    let mask_of = |i: usize| {
        let (u, v) = cloud.pixel[i];
        r.mask[(v * w + u) as usize] as u32
    };
    let on_big = target
        .neighbours
        .iter()
        .filter(|&&i| mask_of(i) == big)
        .count();
    let on_small_too = target
        .neighbours
        .iter()
        .filter(|&&i| mask_of(i) == obj.id)
        .count();
    eprintln!(
        "neighbours: {} points, {on_big} on the big box, {on_small_too} on the small box",
        target.neighbours.len()
    );
    assert!(on_big >= 100 && on_big as f64 >= 0.95 * target.neighbours.len() as f64);
    assert!(on_small_too as f64 <= 0.02 * target.neighbours.len() as f64);
    let whole = ClusterBoxFilter {
        pile_inside_max: 0.0,
        ..parted
    };
    let (on_whole, all_whole) = on_small(
        &whole
            .select(&cloud, &index, &scores, obj.bbox, None)
            .unwrap(),
    );
    eprintln!("parted: {on}/{all} on the small box; not parted: {on_whole}/{all_whole}");
    assert!(on as f64 >= 0.97 * all as f64, "parted: {on}/{all}");
    assert!(
        on as f64 >= 0.9 * on_whole as f64,
        "parted {on} of {on_whole}"
    );
    assert!(
        (on_whole as f64) < 0.9 * all_whole as f64,
        "not parted: {on_whole}/{all_whole}"
    );
}

/// The tilted approaches only fill the list after the straight-down grasps: asked for
/// one grasp, the planner skips them whenever straight down gives one, and the grasps
/// it returns are the first of those it returns when asked for five, bit for bit (every
/// labelled object of the shared real scenes; skipped where ../shared is absent).
#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn tilted_fallback_only_fills_the_list() {
    let root = shared::shared("data/scenes");
    let with_wanted = |wanted_k| {
        Pipeline::geometric(qwengrasp::grasp::PlannerConfig {
            wanted_k,
            ..Default::default()
        })
    };
    let (one, five) = (with_wanted(1), with_wanted(5));
    let mut shorter = 0;
    for dir in qwengrasp::scene::scene_list(&root).unwrap() {
        let scene = Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        for obj in &scene.meta.objects {
            let (a, b) = (one.plan(&scene, obj.bbox), five.plan(&scene, obj.bbox));
            let what = format!("{} / {}", scene.meta.name, obj.label);
            assert!(a.candidates.len() <= b.candidates.len(), "{what}");
            assert_eq!(a.candidates.is_empty(), b.candidates.is_empty(), "{what}");
            for (x, y) in a.candidates.iter().zip(&b.candidates) {
                assert_eq!(x.t_cam_grasp, y.t_cam_grasp, "{what}");
                assert_eq!(x.width_m, y.width_m, "{what}");
                assert_eq!(x.score, y.score, "{what}");
            }
            shorter += usize::from(a.candidates.len() < b.candidates.len());
        }
    }
    eprintln!("tilted tier skipped on {shorter} objects");
    assert!(shorter > 0, "no object where straight down alone sufficed");
}

#[path = "common/mask.rs"]
mod mask;
#[path = "common/shared.rs"]
mod shared;

/// In a scene without a calibration the default arm (the UR5e) stands its
/// `assumed_base_distance_m` (0.40 m) from the target: every labelled object of the
/// shared real scenes that gets a grasp is reachable there (at 0.25 m the wrist fell
/// inside the arm's inner cylinder for 8 of them). Through the CLI, as `plan` reports it.
#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn shared_grasps_are_reachable_in_the_assumed_base_frame() {
    let root = shared::shared("data/scenes");
    let mut unreachable = Vec::new();
    let mut checked = 0;
    for dir in qwengrasp::scene::scene_list(&root).unwrap() {
        let scene = Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        if scene.t_base_cam.is_some() {
            continue;
        }
        for obj in &scene.meta.objects {
            let v: serde_json::Value =
                serde_json::from_str(&plan_cli(&dir, obj.bbox, &[])).unwrap();
            if v["grasp"].is_null() {
                continue;
            }
            assert_eq!(v["base_frame"], "assumed", "{}", scene.name());
            assert_eq!(v["arm"]["model"], "ur5e");
            checked += 1;
            if v["arm"]["reach"]["reachable"] != true {
                unreachable.push(format!(
                    "{} / {}: {}",
                    scene.name(),
                    obj.label,
                    v["arm"]["reach"]["reason"]
                ));
            }
        }
    }
    assert!(checked >= 60, "{checked} grasps checked");
    assert!(unreachable.is_empty(), "{unreachable:#?}");
}

/// A small object touching a larger one (`fixtures/graspsim/small-touching-large`,
/// a graspsim frame: a purple cross against a white block) is one component with it,
/// and a speck of the cross's own surface fitted the box better than that pile: the
/// target was 37 points and no grasp was clear of the rest of the cross. The pile is
/// parted when the best fit is poor, so the cross is the target and its grasp's pad
/// centre projects onto the cross's pixels (mask id 3).
#[test]
fn a_small_object_touching_a_large_one_is_its_own_target() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/graspsim/small-touching-large");
    let scene = Scene::load(&dir).unwrap();
    let mask = image::open(dir.join("mask.png")).unwrap().to_luma8();
    let bbox = PixelBox {
        x1: 309,
        y1: 150,
        x2: 355,
        y2: 198,
    };
    let out = Pipeline::geometric(Default::default()).plan(&scene, bbox);
    assert!(
        out.target_points >= 150,
        "{} target points",
        out.target_points
    );
    let g = out
        .grasp()
        .unwrap_or_else(|| panic!("no grasp: {:?}", out.reason()));
    let centre = Point3::from(g.t_cam_grasp.translation.vector);
    let (u, v) = scene.camera().project(&centre).unwrap();
    let on_cross = (-3i32..=3).any(|du| {
        (-3i32..=3).any(|dv| {
            let (x, y) = (u.round() as i32 + du, v.round() as i32 + dv);
            u32::try_from(x)
                .ok()
                .zip(u32::try_from(y).ok())
                .and_then(|(x, y)| mask.get_pixel_checked(x, y))
                .is_some_and(|p| p.0[0] == 3)
        })
    });
    assert!(
        on_cross,
        "pad centre at ({u:.0}, {v:.0}) is not on the cross"
    );
}
