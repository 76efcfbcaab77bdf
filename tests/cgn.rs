//! The learned planner (Contact-GraspNet through ONNX Runtime): the exported graph
//! against the export script's numpy forward pass, the Rust geometry pass against the
//! script's numpy geometry pass, plausibility on the shared real scenes, and the
//! one-line error without the model.
//!
//! The model comes from `tools/setup_cgn.sh` (not committed). The tests that need it are
//! ignored under `cargo test --release` (counted as such) and run by
//! `cargo test --release -- --ignored` (`.ci/run` runs the setup, then that), where a
//! missing model fails them.

#[path = "common/mask.rs"]
mod mask;
#[path = "common/plan_cli.rs"]
mod plan_cli;
#[path = "common/shared.rs"]
mod shared;

use std::path::{Path, PathBuf};
use std::process::Command;

use qwengrasp::grasp::box_filter::{BoxFilterStage, ClusterBoxFilter};
use qwengrasp::grasp::cgn::network::default_dir;
use qwengrasp::grasp::cgn::{CgnNetwork, NetworkInput, NetworkRegion, Sampling, geometry};
use qwengrasp::grasp::{Pipeline, PlannerConfig, PlannerKind};
use qwengrasp::scene::Scene;

/// The exported model (`tools/setup_cgn.sh`); a panic saying how to make it when it is
/// absent.
fn model_dir() -> PathBuf {
    let dir = default_dir();
    assert!(
        dir.join(qwengrasp::grasp::cgn::MANIFEST_FILE).is_file() && dir.join("reference").is_dir(),
        "{} has no exported model: run tools/setup_cgn.sh",
        dir.display()
    );
    dir
}

fn npy<T: npyz::Deserialize>(path: &Path) -> (Vec<u64>, Vec<T>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let f = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = f.shape().to_vec();
    (shape, f.into_vec().unwrap())
}

/// The reference input the export script wrote (its own numpy geometry pass).
fn reference_input(dir: &Path) -> NetworkInput {
    let r = dir.join("reference");
    let (shape, xyz): (_, Vec<f32>) = npy(&r.join("xyz.npy"));
    assert_eq!(shape, vec![20000, 3]);
    let ints = |n: &str| npy::<i64>(&r.join(format!("{n}.npy"))).1;
    let floats = |n: &str| npy::<f32>(&r.join(format!("{n}.npy"))).1;
    let groups = |l: usize| [0, 1, 2].map(|k| ints(&format!("sa{l}_group_{k}")));
    NetworkInput {
        xyz: xyz.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        centres: [
            ints("sa1_centres"),
            ints("sa2_centres"),
            ints("sa3_centres"),
        ],
        groups: [groups(1), groups(2), groups(3)],
        knn: [ints("fp1_knn"), ints("fp2_knn"), ints("fp3_knn")],
        knn_w: [floats("fp1_w"), floats("fp2_w"), floats("fp3_w")],
        rows: [ints("sa1_rows"), ints("sa2_rows"), ints("sa3_rows")],
        heads: (0..2048).collect(),
    }
}

#[ignore = "needs the exported model (tools/setup_cgn.sh; .ci/run runs it)"]
#[test]
fn onnx_graph_matches_the_numpy_forward_pass() {
    let dir = model_dir();
    let input = reference_input(&dir);
    let net = CgnNetwork::shared(&dir).unwrap();
    let heads = net.run(&input).unwrap();
    let (shape, want): (_, Vec<f32>) = npy(&dir.join("reference/heads_numpy.npy"));
    assert_eq!(shape, vec![2048, 8]);
    // Per head column: max |diff| relative to the column's scale (at least 1).
    let mut worst = [0f64; 8];
    for (row, h) in heads.iter().enumerate() {
        for c in 0..8 {
            let scale = (0..2048)
                .map(|r| want[r * 8 + c].abs() as f64)
                .fold(1.0, f64::max);
            let d = (h[c] as f64 - want[row * 8 + c] as f64).abs() / scale;
            worst[c] = worst[c].max(d);
        }
    }
    eprintln!("ONNX vs numpy, max relative difference per head column: {worst:?}");
    assert!(worst.iter().all(|&d| d < 1e-3), "{worst:?}");
    // The same session again gives the same heads (it is reused, not rebuilt).
    let again = CgnNetwork::shared(&dir).unwrap();
    assert!(std::sync::Arc::ptr_eq(&net, &again));
    assert_eq!(again.run(&input).unwrap(), heads);
}

#[ignore = "needs the exported model (tools/setup_cgn.sh; .ci/run runs it)"]
#[test]
fn rust_geometry_pass_matches_the_reference_rules() {
    let dir = model_dir();
    let want = reference_input(&dir);
    let got = geometry::geometry_pass(want.xyz.clone(), &Sampling::contact_graspnet());
    assert_eq!(got.centres, want.centres, "FPS centres");
    for l in 0..3 {
        for r in 0..3 {
            // Groups as sets per row (the order inside a group does not matter under max,
            // but the members do).
            let g = 65;
            for (i, (a, b)) in got.groups[l][r]
                .chunks(g)
                .zip(want.groups[l][r].chunks(g))
                .enumerate()
            {
                let mut a = a.to_vec();
                let mut b = b.to_vec();
                a.sort_unstable();
                a.dedup();
                b.sort_unstable();
                b.dedup();
                assert_eq!(a, b, "level {l} radius {r} centre {i}");
            }
        }
    }
    for fp in 0..3 {
        assert_eq!(got.knn[fp], want.knn[fp], "fp{} knn", fp + 1);
        for (a, b) in got.knn_w[fp].iter().zip(&want.knn_w[fp]) {
            assert!((a - b).abs() < 1e-6, "fp{} weights {a} vs {b}", fp + 1);
        }
    }
}

/// The network's contacts are those it calls grasps: confidence over 0.5, the
/// threshold of `cgn-pytorch`'s own `inference()` (below it the network says "no grasp
/// here", and those points are mostly table).
const CONTACT_CONFIDENCE: f64 = 0.5;

/// The resampling seeds the plausibility is measured on: the network sees a random
/// 20000 of the region's points in a random order, and the top contacts of a frame
/// move with that draw (the planner fixes seed 0), so one seed's figure alone says
/// little about a frame.
const SEEDS: [u64; 5] = [0, 1, 2, 3, 4];

/// One frame's count under one seed.
struct FrameCount {
    name: String,
    on: usize,
    on_mask: usize,
    either: usize,
    all: usize,
    objects: usize,
    empty: usize,
    has_mask: bool,
}

impl FrameCount {
    /// 90 % or more on the cluster (a frame without a contact over the threshold
    /// does not count as meeting it).
    fn meets(&self) -> bool {
        self.all > 0 && self.on as f64 >= 0.9 * self.all as f64
    }
}

/// The top 20 network contacts (by confidence) inside each labelled box: how many lie
/// on that object's cluster (the box filter's target for the box: the contact's nearest
/// planning point is a target point, within 6 mm). Where the scene has `mask.png`, the
/// ground-truth instance mask at the contact's pixel is counted too (a contact is one of
/// the depth points, so its pixel is exact; the gqcnn masks sit 1-4 px above the image,
/// so the 5 pixels at and below it are looked at). One count per seed of [`SEEDS`]:
/// the scene, each box's planning cloud and its target are built once, and only the
/// network pass is run per seed.
fn count_frame(pipeline: &mut Pipeline, path: &Path) -> Vec<FrameCount> {
    let scene = Scene::load(path).unwrap();
    let mask = scene.load_mask().unwrap();
    let cam = *scene.camera();
    let mut counts: Vec<FrameCount> = SEEDS
        .iter()
        .map(|_| FrameCount {
            name: scene.name().to_string(),
            on: 0,
            on_mask: 0,
            either: 0,
            all: 0,
            objects: 0,
            empty: 0,
            has_mask: mask.is_some(),
        })
        .collect();
    for obj in &scene.meta.objects {
        let bbox = obj.bbox;
        let mut cloud = pipeline.cloud_for(&scene, bbox).expect("a planning cloud");
        let index = qwengrasp::cloud::PointIndex::new(&cloud.p_cam_m).unwrap();
        let zeros = vec![0.0; cloud.p_cam_m.len()];
        let target = ClusterBoxFilter::default()
            .select(&cloud, &index, &zeros, bbox, None)
            .expect("a target cluster");
        for (c, seed) in counts.iter_mut().zip(SEEDS) {
            pipeline.learned.as_mut().expect("the cgn planner").1.seed = seed;
            let learned = pipeline.learn(&scene, &cloud, bbox).unwrap();
            let mut inside: Vec<usize> = (0..learned.contacts.len())
                .filter(|&i| {
                    learned.contacts[i].confidence > CONTACT_CONFIDENCE
                        && cam
                            .project(&learned.contacts[i].p_cam_m)
                            .is_some_and(|(u, v)| bbox.contains(u, v))
                })
                .collect();
            inside.sort_by(|&a, &b| {
                learned.contacts[b]
                    .confidence
                    .total_cmp(&learned.contacts[a].confidence)
            });
            inside.truncate(20);
            c.objects += 1;
            c.empty += usize::from(inside.is_empty());
            c.all += inside.len();
            let on_mask_of = |i: usize| {
                mask.as_ref().is_some_and(|m| {
                    let (u, v) = cam.project(&learned.contacts[i].p_cam_m).unwrap();
                    let (u, v) = (u.round() as u32, v.round() as u32);
                    mask::object_at(m, &cam, u, v, obj.id as u16) == obj.id as u16
                })
            };
            let by_mask: Vec<bool> = inside.iter().map(|&i| on_mask_of(i)).collect();
            c.on_mask += by_mask.iter().filter(|b| **b).count();
            cloud.learned = Some(learned);
            let on_target = NetworkRegion::default().on_target(&cloud, &target);
            c.on += inside.iter().filter(|i| on_target.contains(i)).count();
            c.either += inside
                .iter()
                .zip(&by_mask)
                .filter(|(i, m)| **m || on_target.contains(i))
                .count();
        }
    }
    counts
}

/// Plausibility on the shared real frames, under each of [`SEEDS`]: every 6-DoF
/// GraspNet frame (what the network was trained on: a table top, the camera about 1 m
/// away, above and to the side) at 90 % or more on the cluster and by the mask, and
/// all frames together at 90 % or more on the cluster and by mask or cluster. The
/// report gives each frame under seed 0 (the planner's) and, per seed, how many
/// frames reach 90 % and which do not.
#[ignore = "measurement (about 2 min) on ../shared with the exported model: cargo test --release -- --ignored; .ci/run runs it"]
#[test]
fn top_contacts_lie_on_the_labelled_objects() {
    let dir = model_dir();
    let scenes = shared::shared("data/scenes");
    let mut pipeline =
        Pipeline::of_kind(PlannerKind::Cgn, PlannerConfig::default(), Some(dir)).unwrap();
    let mut names: Vec<PathBuf> = std::fs::read_dir(&scenes)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("scene.json").is_file())
        .collect();
    names.sort();
    assert!(names.len() >= 20, "{} scenes", names.len());
    let mut failures = Vec::new();
    let mut lines = Vec::new();
    let per_frame: Vec<Vec<FrameCount>> = names
        .iter()
        .map(|p| count_frame(&mut pipeline, p))
        .collect();
    let mut per_seed = Vec::new();
    for (k, seed) in SEEDS.into_iter().enumerate() {
        let counts: Vec<&FrameCount> = per_frame.iter().map(|f| &f[k]).collect();
        let sum = |f: fn(&FrameCount) -> usize| counts.iter().map(|c| f(c)).sum::<usize>();
        let (on, either, all) = (sum(|c| c.on), sum(|c| c.either), sum(|c| c.all));
        let tabletop: Vec<&FrameCount> = counts
            .iter()
            .copied()
            .filter(|c| c.name.starts_with("6dof-"))
            .collect();
        let tabletop_on: usize = tabletop.iter().map(|c| c.on).sum();
        let tabletop_all: usize = tabletop.iter().map(|c| c.all).sum();
        for c in &tabletop {
            if !c.meets() || (c.on_mask as f64) < 0.9 * c.all as f64 {
                failures.push(format!("seed {seed}: {} (6dof frame)", c.name));
            }
        }
        if (on as f64) < 0.9 * all as f64 {
            failures.push(format!("seed {seed}: all frames on the cluster {on}/{all}"));
        }
        if (either as f64) < 0.9 * all as f64 {
            failures.push(format!(
                "seed {seed}: all frames by mask or cluster {either}/{all}"
            ));
        }
        if seed == SEEDS[0] {
            for c in &counts {
                let by_mask = if c.has_mask {
                    format!(
                        ", mask {}/{}, either {}/{}",
                        c.on_mask, c.all, c.either, c.all
                    )
                } else {
                    String::new()
                };
                lines.push(format!(
                    "{}: cluster {}/{} = {:.0} %{by_mask} ({} objects, {} without a contact over {CONTACT_CONFIDENCE})",
                    c.name,
                    c.on,
                    c.all,
                    if c.all == 0 { 0.0 } else { 100.0 * c.on as f64 / c.all as f64 },
                    c.objects,
                    c.empty,
                ));
            }
        }
        let below: Vec<String> = counts
            .iter()
            .filter(|c| !c.meets())
            .map(|c| format!("{} {}/{}", c.name, c.on, c.all))
            .collect();
        per_seed.push(format!(
            "seed {seed}: {}/{} frames at 90 % or more on the cluster; cluster {on}/{all}, mask or cluster {either}/{all}, 6dof table tops {tabletop_on}/{tabletop_all}; below: {}",
            counts.len() - below.len(),
            counts.len(),
            below.join(", ")
        ));
    }
    let report = format!(
        "top-20 contacts over {CONTACT_CONFIDENCE} per labelled box on that object, seed {}:\n{}\n{}",
        SEEDS[0],
        lines.join("\n"),
        per_seed.join("\n")
    );
    eprintln!("{report}");
    assert!(failures.is_empty(), "{failures:?}\n{report}");
}

#[test]
fn planner_cgn_without_the_model_says_how_to_set_it_up() {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args([
            "plan",
            scene.to_str().unwrap(),
            "--box",
            "375,202,446,294",
            "--planner",
            "cgn",
            "--json",
        ])
        .env("QWENGRASP_CGN_DIR", "/nonexistent/cgn")
        .env_remove("QWENGRASP_CONFIG")
        .env("XDG_CONFIG_HOME", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("tools/setup_cgn.sh"), "{err}");
}

#[path = "common/rrd.rs"]
mod rrd;

/// `plan --planner cgn --rerun save=..`: the plan JSON names the planner, and the
/// recording holds the network's cloud on `world/points` (the last row: its 20000 points
/// coloured by confidence) and its proposals before and after the box filter.
#[ignore = "needs the exported model (tools/setup_cgn.sh; .ci/run runs it)"]
#[test]
fn cgn_plan_names_its_planner_and_logs_the_network() {
    let dir = model_dir();
    let state = tempfile::tempdir().unwrap();
    let rrd_path = state.path().join("cgn.rrd");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
        .args([
            "plan",
            scene.to_str().unwrap(),
            "--box",
            "375,202,446,294",
            "--json",
            "--planner",
            "cgn",
        ])
        .arg("--rerun")
        .arg(format!("save={}", rrd_path.display()))
        .env("QWENGRASP_CGN_DIR", &dir)
        .env_remove("QWENGRASP_CONFIG")
        .env("XDG_CONFIG_HOME", state.path())
        .env("XDG_STATE_HOME", state.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["planner"], "cgn");
    assert!(v["grasp"].is_object(), "{v}");
    let timing = v["timing_ms"].as_object().unwrap();
    for stage in ["cgn_cloud", "cgn_geometry", "cgn_session", "refine"] {
        assert!(timing.contains_key(stage), "{stage} missing in {timing:?}");
    }
    assert!(v["top"][0]["quality"]["network"].as_f64().is_some(), "{v}");
    let log = rrd::read(&rrd_path);
    assert_eq!(rrd::points(&log, "world/points").len(), 20000);
    assert!(log.entities.contains("world/grasp/proposals/network"));
    assert!(log.entities.contains("world/grasp/proposals/box_filter"));
    assert!(log.entities.contains("world/grasp/chosen"));
}

/// `--planner both`: the geometric planner's proposals and the network's go through the
/// one Refine stage together: the plan's proposals are both planners' on the same box,
/// it says so, and the chosen grasp heads its one list.
#[ignore = "needs the exported model (tools/setup_cgn.sh; .ci/run runs it)"]
#[test]
fn both_planners_proposals_go_through_one_refine() {
    let dir = model_dir();
    let state = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    let plan = |planner: &str| -> serde_json::Value {
        let out = Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
            .args(["plan", scene.to_str().unwrap(), "--box", "375,202,446,294"])
            .args(["--json", "--top", "10", "--planner", planner])
            .env("QWENGRASP_CGN_DIR", &dir)
            .env_remove("QWENGRASP_CONFIG")
            .env("XDG_CONFIG_HOME", state.path())
            .env("XDG_STATE_HOME", state.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{planner}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let (g, c, b) = (plan("geometric"), plan("cgn"), plan("both"));
    assert_eq!(b["planner"], "both");
    let n = |v: &serde_json::Value| v["candidates"].as_u64().unwrap();
    assert!(n(&g) > 0 && n(&c) > 0, "{g}\n{c}");
    assert_eq!(n(&b), n(&g) + n(&c), "{b}");
    assert!(b["grasp"].is_object(), "{b}");
    // The chosen grasp is the first of the one ranking.
    assert_eq!(b["top"][0]["score"], b["grasp"]["score"], "{b}");
    let timing = b["timing_ms"].as_object().unwrap();
    for stage in ["cgn_session", "region", "refine"] {
        assert!(timing.contains_key(stage), "{stage} missing in {timing:?}");
    }
}

/// No `--planner`, no config: `both` where the model is exported, `geometric` where
/// its folder holds no export (the source tree's `models/cgn` before setup), and a
/// config's planner wins over the default; the JSON says which ran.
#[ignore = "needs the exported model (tools/setup_cgn.sh; .ci/run runs it)"]
#[test]
fn the_default_planner_is_both_once_the_model_is_set_up() {
    let dir = model_dir();
    let state = tempfile::tempdir().unwrap();
    let empty = tempfile::tempdir().unwrap();
    std::fs::write(
        state.path().join("geometric.toml"),
        "[grasp]\nplanner = \"geometric\"\n",
    )
    .unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes/synth-table-three");
    let plan = |model: &Path, config: Option<&Path>| -> serde_json::Value {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_qwengrasp"));
        cmd.args(["plan", scene.to_str().unwrap(), "--box", "375,202,446,294"])
            .arg("--json")
            .env("QWENGRASP_CGN_DIR", model)
            .env_remove("QWENGRASP_CONFIG")
            .env("XDG_CONFIG_HOME", state.path())
            .env("XDG_STATE_HOME", state.path());
        if let Some(c) = config {
            cmd.arg("--config").arg(c);
        }
        plan_cli::plan_json(cmd)
    };
    let set_up = plan(&dir, None);
    assert_eq!(set_up["planner"], "both", "{set_up}");
    assert!(set_up["top"][0]["quality"].is_object(), "{set_up}");
    assert_eq!(plan(empty.path(), None)["planner"], "geometric");
    let configured = plan(&dir, Some(&state.path().join("geometric.toml")));
    assert_eq!(configured["planner"], "geometric");
}

/// The network computes only what the heads near the target depend on
/// (`RegionSettings::heads_margin_m`); the plans are those of the whole pass: same
/// proposals, same candidates, same grasp, on every labelled object of the shared
/// frames, with both planners' proposals ranked together. A wrong dependency rule (a
/// row left out that a target's head reads) moves a head, and with it a proposal.
#[ignore = "needs the exported model (tools/setup_cgn.sh) and ../shared"]
#[test]
fn plans_from_the_target_rows_are_those_of_the_whole_pass() {
    model_dir();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(shared::shared("data/scenes"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("scene.json").is_file())
        .collect();
    dirs.sort();
    let pruned = Pipeline::of_kind(PlannerKind::Both, PlannerConfig::default(), None).unwrap();
    assert!(pruned.learned.as_ref().unwrap().1.heads_margin_m.is_some());
    let mut whole = Pipeline::of_kind(PlannerKind::Both, PlannerConfig::default(), None).unwrap();
    whole.learned.as_mut().unwrap().1.heads_margin_m = None;
    let (mut objects, mut grasped) = (0, 0);
    for dir in &dirs {
        let scene = Scene::load(dir).unwrap();
        for obj in &scene.meta.objects {
            let (a, b) = (pruned.plan(&scene, obj.bbox), whole.plan(&scene, obj.bbox));
            let what = format!("{} object {}", scene.name(), obj.id);
            assert_eq!(a.proposals, b.proposals, "{what}: proposals");
            assert_eq!(a.candidates.len(), b.candidates.len(), "{what}: candidates");
            for (x, y) in a.candidates.iter().zip(&b.candidates) {
                let d =
                    (x.t_cam_grasp.translation.vector - y.t_cam_grasp.translation.vector).norm();
                let angle = x.t_cam_grasp.rotation.angle_to(&y.t_cam_grasp.rotation);
                assert!(
                    d < 1e-6 && angle < 1e-6 && (x.score - y.score).abs() < 1e-9,
                    "{what}: a candidate moved {d:.2e} m, {angle:.2e} rad, score {} vs {}",
                    x.score,
                    y.score
                );
            }
            objects += 1;
            grasped += usize::from(a.grasp().is_some());
        }
    }
    eprintln!("{objects} objects, {grasped} grasped: the same plans from the target's rows");
    assert!(objects >= 60, "only {objects} labelled objects");
}
