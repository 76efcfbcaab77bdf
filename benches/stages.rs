//! Per-stage timings of the grasp pipeline on a 640x480 and a 1280x720 fixture scene,
//! and on the shared real scenes (`../shared/data/scenes`) when they are there: the
//! stages on `gqcnn-clutter-0`'s black clamp, and one plan of every labelled object.
//! `cargo bench --bench stages`; docs/figures.md lists the figures.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use qwengrasp::cloud::PointIndex;
use qwengrasp::grasp::Pipeline;
use qwengrasp::grasp::occlusion::UnseenHoles;
use qwengrasp::grasp::refine::Keep;
use qwengrasp::scene::{PixelBox, Scene};

/// One benchmark per stage (each on the previous stage's output) and the whole plan.
fn bench_stages(c: &mut Criterion, label: &str, dir: &Path, bbox: PixelBox) {
    let scene = Scene::load(dir).expect("scene");
    let p = Pipeline::default();
    let mut g = c.benchmark_group(label);
    g.sample_size(30);
    g.bench_function("load_scene", |b| {
        b.iter(|| Scene::load(black_box(dir)).unwrap())
    });
    g.bench_function("cloud+plane", |b| {
        b.iter(|| p.cloud_for(&scene, bbox).unwrap())
    });
    let cloud = p.cloud_for(&scene, bbox).unwrap();
    g.bench_function("index", |b| {
        b.iter(|| PointIndex::new(&cloud.p_cam_m).unwrap())
    });
    let index = PointIndex::new(&cloud.p_cam_m).unwrap();
    g.bench_function("score", |b| b.iter(|| p.score.score(&cloud)));
    let scores = p.score.score(&cloud);
    g.bench_function("box_filter", |b| {
        b.iter(|| {
            p.box_filter
                .select(&cloud, &index, &scores, bbox, None)
                .unwrap()
        })
    });
    let target = p
        .box_filter
        .select(&cloud, &index, &scores, bbox, None)
        .unwrap();
    g.bench_function("region", |b| {
        b.iter(|| p.region.propose(&cloud, &target, &p.config.gripper))
    });
    let proposals = p.region.propose(&cloud, &target, &p.config.gripper);
    // Part of refine: the depth image's holes near the target.
    let window = UnseenHoles::window_around(&cloud, &target.indices, &p.config.gripper);
    g.bench_function("hole_mask", |b| {
        b.iter(|| UnseenHoles::default().mask(&cloud.depth, window))
    });
    g.bench_function("refine", |b| {
        b.iter(|| {
            p.refine.refine(
                &cloud,
                &target,
                &p.config.gripper,
                &proposals,
                Keep::new(p.config.top_k, p.config.wanted_k),
                p.config.ranker,
            )
        })
    });
    g.bench_function("plan_total", |b| b.iter(|| p.plan(&scene, bbox)));
    g.finish();
}

fn stages(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes");
    for (name, label) in [
        ("synth-table-three", "640x480"),
        ("synth-wide-720", "1280x720"),
    ] {
        let dir = root.join(name);
        let bbox = Scene::load(&dir).expect("fixture scene").meta.objects[0].bbox;
        bench_stages(c, label, &dir, bbox);
    }
}

/// The shared real frames: the stages on the frame (the black clamp of
/// `gqcnn-clutter-0`, the slowest object before the grid indexes), and the plan of
/// every labelled object of every scene in one iteration (what
/// `tools/bench_plan.py` times per process).
fn real_scenes(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/scenes");
    let Ok(dirs) = qwengrasp::scene::scene_list(&root) else {
        eprintln!("skipped: {} is missing", root.display());
        return;
    };
    let clutter = root.join("gqcnn-clutter-0");
    if let Some(clamp) = Scene::load(&clutter).ok().and_then(|s| {
        s.meta
            .objects
            .iter()
            .find(|o| o.label == "black clamp")
            .map(|o| o.bbox)
    }) {
        bench_stages(c, "real-gqcnn-clutter-0-clamp", &clutter, clamp);
    }
    let scenes: Vec<Scene> = dirs.iter().filter_map(|d| Scene::load(d).ok()).collect();
    let p = Pipeline::default();
    let mut g = c.benchmark_group("real-640x480");
    g.sample_size(10);
    let objects: usize = scenes.iter().map(|s| s.meta.objects.len()).sum();
    g.bench_function(format!("plan_every_object_x{objects}"), |b| {
        b.iter(|| {
            for s in &scenes {
                for o in &s.meta.objects {
                    black_box(p.plan(s, o.bbox));
                }
            }
        })
    });
    g.finish();
}

/// The learned planner on a real 640x480 frame (`../shared/data/scenes/6dof-mustard`),
/// when `tools/setup_cgn.sh` has exported the model: the network's cloud, the geometry
/// pass, one session run, and the whole plan.
fn learned(c: &mut Criterion) {
    use qwengrasp::grasp::cgn::{self, geometry};
    use qwengrasp::grasp::{PlannerConfig, PlannerKind};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/scenes/6dof-mustard");
    let Ok(p) = Pipeline::of_kind(PlannerKind::Cgn, PlannerConfig::default(), None) else {
        eprintln!("skipped: the learned model is not set up (tools/setup_cgn.sh)");
        return;
    };
    let Ok(scene) = Scene::load(&dir) else {
        eprintln!("skipped: {} is missing", dir.display());
        return;
    };
    let bbox = scene.meta.objects[0].bbox;
    let cloud = p.cloud_for(&scene, bbox).unwrap();
    let (net, region) = p.learned.clone().unwrap();
    let centre = qwengrasp::grasp::pipeline::target_centre(&cloud, bbox);
    let mut g = c.benchmark_group("cgn-640x480");
    g.sample_size(10);
    let nc = || {
        cgn::network_cloud(
            &scene,
            &cloud.plane,
            &centre,
            &p.config.workspace,
            &region,
            20000,
        )
        .unwrap()
    };
    g.bench_function("network_cloud", |b| b.iter(nc));
    let xyz = nc().xyz;
    let sampling = net.model.manifest.sampling();
    g.bench_function("geometry_pass", |b| {
        b.iter(|| geometry::geometry_pass(black_box(xyz.clone()), &sampling))
    });
    // Its two largest parts: level 0's farthest-point sampling and ball queries.
    g.bench_function("fps_level0", |b| {
        b.iter(|| geometry::farthest_point_sample(black_box(&xyz), sampling.centres[0], 0))
    });
    let level0: Vec<[f32; 3]> = geometry::farthest_point_sample(&xyz, sampling.centres[0], 0)
        .into_iter()
        .map(|i| xyz[i])
        .collect();
    g.bench_function("ball_groups_level0", |b| {
        b.iter(|| {
            geometry::ball_groups_multi(
                black_box(&xyz),
                &level0,
                &sampling.radii_m[0],
                sampling.max_neighbours,
                sampling.group_size,
            )
        })
    });
    let input = geometry::geometry_pass(xyz, &sampling);
    g.bench_function("session_run", |b| b.iter(|| net.run(&input).unwrap()));
    g.bench_function("plan_total", |b| b.iter(|| p.plan(&scene, bbox)));
    // Both planners' proposals through one Refine, the session made once (the terminal).
    if let Ok(both) = Pipeline::of_kind(PlannerKind::Both, PlannerConfig::default(), None) {
        g.bench_function("plan_total_both", |b| b.iter(|| both.plan(&scene, bbox)));
    }
    g.finish();
}

criterion_group!(benches, stages, real_scenes, learned);
criterion_main!(benches);
