//! Planes, normals, the index and the border on made-up clouds.

use nalgebra::Vector3;

use super::*;

#[test]
fn plane_fit_recovers_tilted_table() {
    let n = Vector3::new(0.0, -0.6, -0.8);
    let mut pts = Vec::new();
    for i in 0..40 {
        for j in 0..40 {
            let x = -0.2 + i as f64 * 0.01;
            let y = -0.2 + j as f64 * 0.01;
            // n . p = -0.6 (n toward the camera) => z = (-0.6 + 0.6 y) / -0.8
            let z = (-0.6 + 0.6 * y) / -0.8;
            pts.push(Point3::new(x, y, z));
        }
    }
    // An object on it.
    for i in 0..100 {
        pts.push(Point3::new(0.0, 0.0, 0.5 + i as f64 * 1e-3));
    }
    let (plane, inliers) = fit_support_plane(&pts, 100, 0.003).unwrap();
    assert!(inliers >= 1600);
    assert!(
        (plane.normal.into_inner() - n).norm() < 1e-6,
        "{:?}",
        plane.normal
    );
    assert!((plane.d_m + 0.6).abs() < 1e-6);
}

#[test]
fn normals_point_to_camera() {
    let pts: Vec<Point3<f64>> = (0..100)
        .map(|i| Point3::new((i % 10) as f64 * 0.002, (i / 10) as f64 * 0.002, 0.5))
        .collect();
    let idx = PointIndex::new(&pts).unwrap();
    let all: Vec<usize> = (0..pts.len()).collect();
    let (n, c) = estimate_normals(&pts, &idx, 8, &all);
    assert!(n.iter().all(|n| (n.z + 1.0).abs() < 1e-9));
    assert!(c.iter().all(|c| *c < 1e-9));
}

/// Read in any order from two threads, the lazy normals (grid neighbours) are bit
/// for bit the kd-tree's eager ones (a curved, noisy surface, so the neighbourhoods
/// and their ties matter).
#[test]
fn lazy_normals_equal_the_eager_ones() {
    let pts: Vec<Point3<f64>> = (0..3000)
        .map(|i| {
            let (x, y) = ((i % 60) as f64 * 0.003, (i / 60) as f64 * 0.003);
            let noise = ((i * 7919) % 101) as f64 * 1e-5;
            Point3::new(x, y, 0.5 + 0.4 * (x * x + y * y) + noise)
        })
        .collect();
    let idx = PointIndex::new(&pts).unwrap();
    let which: Vec<usize> = (0..pts.len()).filter(|i| i % 3 != 1).collect();
    let (eager, _) = estimate_normals(&pts, &idx, 12, &which);
    let lazy = LazyNormals::new(idx.clone(), 12, which.clone());
    assert_eq!(lazy.len(), which.len());
    std::thread::scope(|s| {
        s.spawn(|| {
            (0..which.len()).rev().for_each(|j| {
                lazy.get(j);
            })
        });
        for j in (0..which.len()).step_by(7) {
            assert_eq!(lazy.get(j), eager[j], "point {j}");
        }
    });
    for (j, n) in eager.iter().enumerate() {
        assert_eq!(lazy.get(j), *n, "point {j}");
    }
}

#[test]
fn border_reports_what_leaves_the_image() {
    // 8x6 image: the bottom row sees a surface 0.1 m nearer in columns 2..4.
    let (w, h) = (8u32, 6u32);
    let mut raw = vec![1000u16; (w * h) as usize];
    for u in 2..5 {
        raw[((h - 1) * w + u) as usize] = 900;
    }
    raw[0] = 0; // no reading at (0, 0), but (0, 1) has one
    let depth = DepthImage {
        width: w,
        height: h,
        raw,
        scale_m: 0.001,
    };
    let cam = CameraIntrinsics {
        width: w,
        height: h,
        fx: 10.0,
        fy: 10.0,
        cx: 3.5,
        cy: 2.5,
    };
    let b = ImageBorder::new(&depth, &cam, &DepthBand::default());
    assert!(b.beyond(3.0, 3.0, 1).is_none(), "inside the image");
    let below = b.beyond(3.0, 9.0, 1).unwrap();
    assert_eq!(below.len(), 3);
    assert!(below.iter().all(|p| (p.unwrap().z - 0.9).abs() < 1e-9));
    let below_left = b.beyond(0.0, 9.0, 0).unwrap();
    assert!((below_left[0].unwrap().z - 1.0).abs() < 1e-9);
    // Past the top-left corner: the top row and the left column are both read.
    let corner = b.beyond(-4.0, -4.0, 0).unwrap();
    assert_eq!(corner.len(), 2);
    assert!(corner.iter().all(|p| (p.unwrap().z - 1.0).abs() < 1e-9));
}
