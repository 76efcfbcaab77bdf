use qwengrasp::grasp::cgn::geometry::*;
use std::time::Instant;
fn main() {
    let bytes = std::fs::read("models/cgn/reference/xyz.npy").unwrap();
    let f = npyz::NpyFile::new(&bytes[..]).unwrap();
    let v: Vec<f32> = f.into_vec().unwrap();
    let xyz: Vec<[f32; 3]> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let t = Instant::now();
    let c = farthest_point_sample(&xyz, 2048, 0);
    println!("fps1 {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let pos: Vec<[f32; 3]> = c.iter().map(|&i| xyz[i]).collect();
    for r in [0.02, 0.04, 0.08] {
        let t = Instant::now();
        let _ = ball_groups(&xyz, &pos, r, 64, 65);
        println!("ball r={r} {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    }
    let t = Instant::now();
    let _ = geometry_pass(xyz.clone(), &Sampling::contact_graspnet());
    println!("all {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
}
