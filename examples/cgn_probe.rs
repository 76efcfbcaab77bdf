//! Prints where the learned planner's top contacts in a box lie (development probe).
use qwengrasp::grasp::box_filter::{BoxFilterStage, ClusterBoxFilter};
use qwengrasp::grasp::cgn::NetworkRegion;
use qwengrasp::grasp::{Pipeline, PlannerConfig, PlannerKind};
use qwengrasp::scene::{PixelBox, Scene};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene = Scene::load(std::path::Path::new(&args[1])).unwrap();
    let bbox = PixelBox::parse(&args[2]).unwrap();
    let p = Pipeline::of_kind(PlannerKind::Cgn, PlannerConfig::default(), None).unwrap();
    let mut cloud = p.cloud_for(&scene, bbox).unwrap();
    let index = qwengrasp::cloud::PointIndex::new(&cloud.p_cam_m).unwrap();
    let zeros = vec![0.0; cloud.p_cam_m.len()];
    let target = ClusterBoxFilter::default()
        .select(&cloud, &index, &zeros, bbox)
        .unwrap();
    {
        // Heights of the in-box points not in the target cluster.
        let tset: std::collections::HashSet<usize> = target.indices.iter().copied().collect();
        let mut hs: Vec<(f64, (u32, u32))> = (0..cloud.p_cam_m.len())
            .filter(|i| {
                !tset.contains(i)
                    && bbox.contains(cloud.pixel[*i].0 as f64, cloud.pixel[*i].1 as f64)
                    && cloud.height_m[*i] > 0.006
            })
            .map(|i| (cloud.height_m[i], cloud.pixel[i]))
            .collect();
        hs.sort_by(|a, b| a.0.total_cmp(&b.0));
        println!(
            "in-box above-table points outside the target cluster: {} (of {} target); sample {:?}",
            hs.len(),
            target.indices.len(),
            hs.iter()
                .step_by((hs.len() / 10).max(1))
                .collect::<Vec<_>>()
        );
        println!(
            "plane normal {:?} d {}",
            cloud.plane.normal, cloud.plane.d_m
        );
    }
    let l = p.learn(&scene, &cloud, bbox).unwrap();
    println!(
        "region points {} timings {:?}",
        l.region_points, l.timings_ms
    );
    let n_conf = l.contacts.iter().filter(|c| c.confidence > 0.5).count();
    let above = l
        .contacts
        .iter()
        .filter(|c| c.confidence > 0.5 && cloud.plane.signed_distance_m(&c.p_cam_m) > 0.01)
        .count();
    println!(
        "contacts > 0.5: {n_conf}, of them > 1 cm above the plane: {above}; target pts {}",
        target.indices.len()
    );
    let cam = scene.camera();
    let mut inside: Vec<usize> = (0..l.contacts.len())
        .filter(|&i| {
            cam.project(&l.contacts[i].p_cam_m)
                .is_some_and(|(u, v)| bbox.contains(u, v))
        })
        .collect();
    inside.sort_by(|&a, &b| {
        l.contacts[b]
            .confidence
            .total_cmp(&l.contacts[a].confidence)
    });
    inside.truncate(20);
    let tp: Vec<_> = target.indices.iter().map(|&i| cloud.p_cam_m[i]).collect();
    let up = cloud.plane.normal.into_inner();
    cloud.learned = Some(l.clone());
    let on = NetworkRegion::default().on_target(&cloud, &target);
    for i in inside {
        let c = &l.contacts[i];
        let d = tp
            .iter()
            .map(|q| (q - c.p_cam_m).norm())
            .fold(f64::INFINITY, f64::min);
        let a = c.t_cam_grasp.rotation * nalgebra::Vector3::z();
        println!(
            "conf {:.3} h {:.3} d_target {:.4} on {} approach.down {:.2} w {:.3} px {:?}",
            c.confidence,
            cloud.plane.signed_distance_m(&c.p_cam_m),
            d,
            on.contains(&i),
            -a.dot(&up),
            c.width_m,
            cam.project(&c.p_cam_m).map(|(u, v)| (u as i32, v as i32))
        );
    }
}
