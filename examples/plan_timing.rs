//! The terminal's planning time: one pipeline made once (as the terminal makes it),
//! each labelled object of the scenes under a directory planned `runs` times after one
//! warm-up. Prints p50 / p90 / max over the objects of each object's median, and each
//! stage's median over the objects (`timing_ms`).
//!
//! `cargo run --release --example plan_timing -- both ../shared/data/scenes 5 [640x480]`
use qwengrasp::grasp::{Pipeline, PlannerConfig, PlannerKind};
use qwengrasp::scene::Scene;
use std::path::{Path, PathBuf};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: plan_timing PLANNER SCENES_DIR [RUNS] [WIDTHxHEIGHT]");
        std::process::exit(2);
    }
    let kind: PlannerKind = args[1].parse().unwrap_or_else(|e| panic!("{e}"));
    let runs: usize = args.get(3).map_or(5, |s| s.parse().expect("RUNS"));
    let size = args.get(4).cloned();
    let root = Path::new(&args[2]);
    let mut dirs: Vec<PathBuf> = if root.join("scene.json").is_file() {
        vec![root.to_path_buf()]
    } else {
        std::fs::read_dir(root)
            .expect("SCENES_DIR")
            .filter_map(|e| Some(e.ok()?.path()))
            .filter(|p| p.join("scene.json").is_file())
            .collect()
    };
    dirs.sort();
    let p =
        Pipeline::of_kind(kind, PlannerConfig::default(), None).unwrap_or_else(|e| panic!("{e}"));
    let mut per_object = Vec::new();
    let mut stages: Vec<(&'static str, Vec<f64>)> = Vec::new();
    for dir in &dirs {
        let Ok(scene) = Scene::load(dir) else {
            continue;
        };
        let cam = scene.camera();
        if size
            .as_ref()
            .is_some_and(|s| *s != format!("{}x{}", cam.width, cam.height))
        {
            continue;
        }
        for obj in &scene.meta.objects {
            let _ = p.plan(&scene, obj.bbox);
            let mut totals = Vec::new();
            let mut laps: Vec<(&'static str, Vec<f64>)> = Vec::new();
            for _ in 0..runs {
                let t = std::time::Instant::now();
                let o = p.plan(&scene, obj.bbox);
                totals.push(t.elapsed().as_secs_f64() * 1e3);
                for (s, ms) in o.timings_ms {
                    match laps.iter_mut().find(|(n, _)| *n == s) {
                        Some((_, v)) => v.push(ms),
                        None => laps.push((s, vec![ms])),
                    }
                }
            }
            per_object.push(median(&mut totals));
            for (s, mut v) in laps {
                let m = median(&mut v);
                match stages.iter_mut().find(|(n, _)| *n == s) {
                    Some((_, all)) => all.push(m),
                    None => stages.push((s, vec![m])),
                }
            }
        }
    }
    if per_object.is_empty() {
        eprintln!("no labelled object found");
        std::process::exit(1);
    }
    println!(
        "{} objects, {runs} runs each, planner {kind}",
        per_object.len()
    );
    for (s, v) in stages.iter_mut() {
        println!("{s:>16} {:8.1} ms (median over the objects)", median(v));
    }
    per_object.sort_by(f64::total_cmp);
    let at = |q: f64| {
        per_object[((q * per_object.len() as f64).ceil() as usize).clamp(1, per_object.len()) - 1]
    };
    println!(
        "plan per object: p50 {:.1} ms, p90 {:.1} ms, max {:.1} ms",
        at(0.5),
        at(0.9),
        at(1.0)
    );
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
