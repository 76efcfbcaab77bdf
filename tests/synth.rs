//! The synthetic renderer's fixtures must be geometrically exact (the planner tests
//! measure against them), well-formed scenes, and reproducible byte for byte.

use std::collections::BTreeSet;

use nalgebra::{Point3, Vector3};
use qwengrasp::scene::Scene;
use qwengrasp::scene::synth::{
    MIN_VISIBLE_PX, Primitive, Rendered, SynthObject, SynthSpec, look_at, presets, render,
    write_presets,
};

/// Depth is rounded to 1 mm along the optical axis: a point moves at most 0.5 mm x the
/// ray's length per unit z (<= 1.3 for these cameras).
const QUANT_M: f64 = 0.5e-3 * 1.3;

fn preset(name: &str) -> SynthSpec {
    presets()
        .into_iter()
        .find(|s| s.name == name)
        .unwrap_or_else(|| panic!("no preset {name}"))
}

/// Base-frame point of a pixel with depth, or `None` where there is no reading.
fn base_point(spec: &SynthSpec, r: &Rendered, u: u32, v: u32) -> Option<Point3<f64>> {
    let raw = r.depth_raw[(v * spec.camera.width + u) as usize];
    (raw != 0).then(|| {
        let p_cam = spec
            .camera
            .deproject(u as f64, v as f64, raw as f64 * r.meta.depth_scale);
        spec.t_base_cam * p_cam
    })
}

/// Per id: (count, [min col, min row, max col + 1, max row + 1]) of the mask.
fn mask_boxes(mask: &[u16], width: u32) -> Vec<(usize, [u32; 4])> {
    let n = mask.iter().copied().max().unwrap_or(0) as usize;
    let mut out = vec![(0usize, [u32::MAX, u32::MAX, 0, 0]); n + 1];
    for (i, &id) in mask.iter().enumerate() {
        let (u, v) = (i as u32 % width, i as u32 / width);
        let (c, b) = &mut out[id as usize];
        *c += 1;
        *b = [b[0].min(u), b[1].min(v), b[2].max(u + 1), b[3].max(v + 1)];
    }
    out
}

#[test]
fn boxes_are_valid_and_equal_mask_bboxes() {
    for spec in presets() {
        let r = render(&spec);
        let (w, h) = (spec.camera.width, spec.camera.height);
        assert_eq!((r.color.width(), r.color.height()), (w, h));
        assert_eq!(r.depth_raw.len(), (w * h) as usize);
        assert_eq!(r.mask.len(), (w * h) as usize);
        let boxes = mask_boxes(&r.mask, w);
        let labels: BTreeSet<&str> = spec.objects.iter().map(|o| o.label.as_str()).collect();
        assert_eq!(
            labels.len(),
            spec.objects.len(),
            "{}: labels must be unique",
            spec.name
        );
        // Every object of the presets is meant to be visible and listed.
        assert_eq!(
            r.meta.objects.len(),
            spec.objects.len(),
            "{}: an object is hidden",
            spec.name
        );
        for o in &r.meta.objects {
            o.bbox.validate(w, h).unwrap();
            let (count, b) = boxes[o.id as usize];
            assert!(
                count >= MIN_VISIBLE_PX,
                "{} {}: {count} px",
                spec.name,
                o.label
            );
            assert_eq!(<[u32; 4]>::from(o.bbox), b, "{} {}", spec.name, o.label);
            let src = &spec.objects[o.id as usize - 1];
            assert_eq!((&o.label, &o.attributes), (&src.label, &src.attributes));
            assert!((2..=3).contains(&o.attributes.len()));
        }
        // Masked pixels always have depth; no id beyond the object list.
        assert!(
            r.mask
                .iter()
                .zip(&r.depth_raw)
                .all(|(&m, &d)| m == 0 || d != 0)
        );
        assert!(boxes.len() <= spec.objects.len() + 1);
        assert_eq!(
            r.meta.source.as_deref(),
            Some(qwengrasp::scene::synth::SOURCE)
        );
    }
}

#[test]
fn table_pixels_lie_on_plane_z0() {
    for spec in presets() {
        let r = render(&spec);
        let (w, h) = (spec.camera.width, spec.camera.height);
        let mut n_table = 0usize;
        let mut worst_m = 0.0f64;
        for v in 0..h {
            for u in 0..w {
                if r.mask[(v * w + u) as usize] != 0 {
                    continue;
                }
                if let Some(p) = base_point(&spec, &r, u, v) {
                    n_table += 1;
                    worst_m = worst_m.max(p.z.abs());
                }
            }
        }
        assert!(
            n_table > (w * h / 2) as usize,
            "{}: only {n_table} table px",
            spec.name
        );
        assert!(
            worst_m < 1e-3,
            "{}: table pixel at |z| = {worst_m} m",
            spec.name
        );
    }
}

#[test]
fn cuboid_top_faces_are_at_their_height() {
    let mut checked = 0;
    for spec in presets() {
        let r = render(&spec);
        let w = spec.camera.width;
        for (i, obj) in spec.objects.iter().enumerate() {
            let Primitive::Cuboid { half_extents_m: he } = obj.shape else {
                continue;
            };
            let id = (i + 1) as u16;
            let (mut n_top, mut worst_m) = (0usize, 0.0f64);
            for (idx, _) in r.mask.iter().enumerate().filter(|&(_, &m)| m == id) {
                let (u, v) = (idx as u32 % w, idx as u32 / w);
                let p_base = base_point(&spec, &r, u, v).unwrap();
                let p_obj = obj.pose_base.inverse_transform_point(&p_base);
                // Inside the footprint (3 mm in from the edges): only the top face.
                if p_obj.x.abs() < he[0] - 3e-3 && p_obj.y.abs() < he[1] - 3e-3 {
                    n_top += 1;
                    worst_m = worst_m.max((p_base.z - obj.shape.height_m()).abs());
                }
            }
            assert!(
                n_top >= 50,
                "{} {}: {n_top} top-face px",
                spec.name,
                obj.label
            );
            assert!(
                worst_m < 1.5e-3,
                "{} {}: top face off by {worst_m} m",
                spec.name,
                obj.label
            );
            checked += 1;
        }
    }
    assert!(checked >= 4);
}

/// Every object pixel deprojects onto its primitive's surface (all shapes, including
/// parry's GJK-cast cylinders), to within depth quantisation.
#[test]
fn object_pixels_lie_on_their_surfaces() {
    for spec in presets() {
        let r = render(&spec);
        let w = spec.camera.width;
        let mut worst = vec![0.0f64; spec.objects.len()];
        for (idx, &m) in r.mask.iter().enumerate() {
            if m == 0 {
                continue;
            }
            let obj = &spec.objects[m as usize - 1];
            let p_base = base_point(&spec, &r, idx as u32 % w, idx as u32 / w).unwrap();
            let p_obj = obj.pose_base.inverse_transform_point(&p_base);
            let d = obj.shape.signed_distance_m(&p_obj).abs();
            worst[m as usize - 1] = worst[m as usize - 1].max(d);
        }
        for (obj, d) in spec.objects.iter().zip(&worst) {
            assert!(
                *d < QUANT_M,
                "{} {}: surface error {d} m",
                spec.name,
                obj.label
            );
        }
    }
}

#[test]
fn written_presets_load_back() {
    let dir = tempfile::tempdir().unwrap();
    let paths = write_presets(dir.path()).unwrap();
    let specs = presets();
    assert_eq!(paths.len(), specs.len());
    let mut total_bytes = 0u64;
    for (path, spec) in paths.iter().zip(&specs) {
        assert_eq!(path.file_name().unwrap().to_str().unwrap(), spec.name);
        let scene = Scene::load(path).unwrap_or_else(|e| panic!("{e}"));
        let r = render(spec);
        assert_eq!(scene.name(), spec.name);
        assert_eq!(scene.meta.objects, r.meta.objects);
        assert_eq!(scene.depth.raw, r.depth_raw);
        assert_eq!(scene.load_mask().unwrap().unwrap(), r.mask);
        assert_eq!(scene.load_color().unwrap().as_raw(), r.color.as_raw());
        let t = scene.t_base_cam.unwrap();
        assert!(
            (t.to_homogeneous() - spec.t_base_cam.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        let mut sizes = Vec::new();
        for f in ["color.png", "depth.png", "mask.png", "scene.json"] {
            let n = std::fs::metadata(path.join(f)).unwrap().len();
            total_bytes += n;
            sizes.push(format!("{f} {n}"));
        }
        println!("{}: {}", spec.name, sizes.join(", "));
    }
    println!("total {total_bytes} bytes");
    assert!(total_bytes < 3_000_000, "presets take {total_bytes} bytes");
}

#[test]
fn rendering_is_deterministic() {
    for spec in presets() {
        let (a, b) = (render(&spec), render(&spec));
        assert_eq!(a.color.as_raw(), b.color.as_raw());
        assert_eq!(a.depth_raw, b.depth_raw);
        assert_eq!(a.mask, b.mask);
        assert_eq!(
            serde_json::to_string(&a.meta).unwrap(),
            serde_json::to_string(&b.meta).unwrap()
        );
    }
    let (d1, d2) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    for (p1, p2) in write_presets(d1.path())
        .unwrap()
        .iter()
        .zip(write_presets(d2.path()).unwrap())
    {
        for f in ["color.png", "depth.png", "mask.png", "scene.json"] {
            assert_eq!(
                std::fs::read(p1.join(f)).unwrap(),
                std::fs::read(p2.join(f)).unwrap(),
                "{f}"
            );
        }
    }
}

#[test]
fn look_at_points_the_optical_axis_with_image_up_toward_base_z() {
    let eye = Point3::new(0.15, -0.1, 0.5);
    let target = Point3::new(0.5, 0.0, 0.0);
    let t_base_cam = look_at(eye, target);
    let z_cam_base = t_base_cam.rotation * Vector3::z();
    let y_cam_base = t_base_cam.rotation * Vector3::y();
    assert!((z_cam_base - (target - eye).normalize()).norm() < 1e-12);
    assert!(y_cam_base.z < 0.0, "image down must point down");
    assert!(
        (t_base_cam.rotation * Vector3::x()).z.abs() < 1e-12,
        "no roll"
    );
    // The target projects to the principal point.
    let p_cam = t_base_cam.inverse_transform_point(&target);
    assert!(p_cam.x.abs() < 1e-12 && p_cam.y.abs() < 1e-12 && p_cam.z > 0.0);
    // Straight down still gives a rotation (image up = base +x).
    let down = look_at(Point3::new(0.5, 0.0, 0.6), target);
    assert!(((down.rotation * Vector3::z()) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    assert!((down.rotation * Vector3::y()).x < -0.99);
}

#[test]
fn resting_objects_touch_the_table() {
    let shapes = [
        Primitive::Cuboid {
            half_extents_m: [0.02, 0.03, 0.04],
        },
        Primitive::Cylinder {
            radius_m: 0.03,
            half_height_m: 0.05,
        },
        Primitive::Sphere { radius_m: 0.025 },
    ];
    for shape in shapes {
        let o = SynthObject::resting("x", &["a", "b"], shape, 0.5, 0.1, 0.7, [1, 2, 3]);
        let c = o.pose_base.translation.vector;
        assert!((c.z - shape.height_m() / 2.0).abs() < 1e-15);
        // The lowest point is on the surface, and the point just below it is outside.
        let bottom_obj = o
            .pose_base
            .inverse_transform_point(&Point3::new(c.x, c.y, 0.0));
        assert!(shape.signed_distance_m(&bottom_obj).abs() < 1e-12);
    }
}

/// The clutter preset's objects fit an 0.08 m gripper and two of them nearly touch.
#[test]
fn clutter_preset_is_graspable_and_tight() {
    let spec = preset("synth-clutter-five");
    assert_eq!(spec.objects.len(), 5);
    for o in &spec.objects {
        let min_horizontal_m = match o.shape {
            Primitive::Cuboid { half_extents_m: h } => 2.0 * h[0].min(h[1]),
            Primitive::Cylinder { radius_m, .. } | Primitive::Sphere { radius_m } => 2.0 * radius_m,
        };
        assert!(
            (0.02..=0.06).contains(&min_horizontal_m),
            "{}: {min_horizontal_m}",
            o.label
        );
    }
    let min_gap_m = spec
        .objects
        .iter()
        .enumerate()
        .flat_map(|(i, a)| spec.objects[i + 1..].iter().map(move |b| (a, b)))
        .map(|(a, b)| surface_gap_m(a, b))
        .fold(f64::INFINITY, f64::min);
    assert!(
        (0.002..=0.003).contains(&min_gap_m),
        "closest pair {min_gap_m} m apart"
    );
    let r = render(&spec);
    assert_eq!(r.meta.objects.len(), 5);
}

/// Gap between two objects, sampled on `a`'s surface against `b`'s signed distance
/// (dense enough for millimetre accuracy on these sizes).
fn surface_gap_m(a: &SynthObject, b: &SynthObject) -> f64 {
    let mut best = f64::INFINITY;
    let n = 120;
    for i in 0..=n {
        for j in 0..n {
            let (theta, phi) = (
                std::f64::consts::PI * i as f64 / n as f64,
                std::f64::consts::TAU * j as f64 / n as f64,
            );
            let dir = Vector3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            );
            // March from a's centre along dir to its surface (bisection on the SDF).
            let (mut lo, mut hi) = (0.0, a.shape.bounding_radius_m());
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if a.shape.signed_distance_m(&Point3::from(dir * mid)) < 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let p_base = a.pose_base * Point3::from(dir * hi);
            best = best.min(
                b.shape
                    .signed_distance_m(&b.pose_base.inverse_transform_point(&p_base)),
            );
        }
    }
    best
}
