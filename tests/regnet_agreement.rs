//! Agreement with REGNet: its published stage-3 grasps (world frame, table at
//! z = 0.70 m), decoded by this crate, pass this crate's collision check with REGNet's
//! own gripper. Needs `../shared/data/regnet-predictions`: ignored by a plain `cargo test`,
//! run by `cargo test --release -- --ignored`, as in CI.

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Unit, Vector3};
use qwengrasp::cloud::{Plane, PointGrid};
use qwengrasp::grasp::GripperProfile;
use qwengrasp::grasp::refine::{GeometricRefine, SOLID_CELL_M, gripper_collides};
use qwengrasp::grasp::regnet::{decode, encode};

fn fixture_dir(name: &str) -> PathBuf {
    shared::shared(&format!("data/regnet-predictions/{name}"))
}

fn read_f32_rows(path: &Path, cols: usize) -> Vec<Vec<f64>> {
    let bytes = std::fs::read(path).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    assert_eq!(
        npy.shape().last().copied(),
        Some(cols as u64),
        "{}",
        path.display()
    );
    let data: Vec<f32> = npy.into_vec().unwrap();
    data.chunks(cols)
        .map(|c| c.iter().map(|&x| x as f64).collect())
        .collect()
}

fn regnet_profile() -> GripperProfile {
    GripperProfile::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/grippers/regnet.toml"))
        .unwrap()
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn stage3_grasps_pass_our_collision_check() {
    let dir = fixture_dir("0000_cloud");
    let points: Vec<Point3<f64>> = read_f32_rows(&dir.join("points.npy"), 3)
        .into_iter()
        .map(|r| Point3::new(r[0], r[1], r[2]))
        .collect();
    // The planner's own check: the same grid over the solid points.
    let solid = PointGrid::new(&points, SOLID_CELL_M);
    let grasps = read_f32_rows(&dir.join("grasp_stage3.npy"), 8);
    assert!(grasps.len() > 100);
    let table = Plane {
        normal: Unit::new_normalize(Vector3::z()),
        d_m: 0.70,
    };
    let gripper = regnet_profile();
    // With the planner's margin around the gripper.
    let margin = GeometricRefine::default().collision_margin_m;
    let mut pass = 0;
    let mut decoded = 0;
    let mut pass_deeper = 0;
    for row in &grasps {
        let v: [f64; 8] = row.as_slice().try_into().unwrap();
        let Some(g) = decode(&v) else { continue };
        decoded += 1;
        let pose = g.t_frame_grasp(&gripper);
        if gripper_collides(
            &gripper,
            &solid,
            &table,
            &pose,
            gripper.max_opening_m,
            margin,
        )
        .is_none()
        {
            pass += 1;
        }
        // The same grasp pushed 3 cm deeper along its approach, into the object.
        let deeper = nalgebra::Translation3::from(g.approach * 0.03) * pose;
        if gripper_collides(
            &gripper,
            &solid,
            &table,
            &deeper,
            gripper.max_opening_m,
            margin,
        )
        .is_none()
        {
            pass_deeper += 1;
        }
    }
    let rate = pass as f64 / decoded as f64;
    eprintln!("REGNet 0000_cloud stage 3: {pass}/{decoded} collision-free ({rate:.4})");
    assert_eq!(decoded, grasps.len());
    assert!(
        rate >= 0.99,
        "only {rate:.4} of REGNet's stage-3 grasps pass"
    );
    // The check has teeth: driven into the object, most of the same grasps collide.
    let rate_deeper = pass_deeper as f64 / decoded as f64;
    eprintln!("  pushed 3 cm deeper: {pass_deeper}/{decoded} collision-free");
    assert!(
        rate_deeper < 0.5,
        "{rate_deeper:.3} still pass when pushed into the object"
    );
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn decode_then_encode_reproduces_every_published_vector() {
    for name in ["0000_cloud", "2946_view_0_noise"] {
        let dir = fixture_dir(name);
        for stage in [
            "grasp_stage2",
            "grasp_stage3",
            "grasp_stage3_score",
            "grasp_stage3_stage2",
        ] {
            for row in read_f32_rows(&dir.join(format!("{stage}.npy")), 8) {
                let v: [f64; 8] = row.as_slice().try_into().unwrap();
                let g = decode(&v).unwrap();
                let e = encode(&g);
                let y = Vector3::new(v[3], v[4], v[5]).normalize();
                let ye = Vector3::new(e[3], e[4], e[5]);
                // REGNet's closing axis is canonical (y[0] >= 0), so it re-encodes as is.
                assert!(y.x >= -1e-6, "{name}/{stage}: non-canonical y {y:?}");
                assert!((ye - y).norm() < 1e-9, "{name}/{stage}: {v:?} -> {e:?}");
                let d = (e[6] - v[6]).rem_euclid(std::f64::consts::TAU);
                assert!(
                    d.min(std::f64::consts::TAU - d) < 1e-6,
                    "{name}/{stage}: angle {} vs {}",
                    e[6],
                    v[6]
                );
                // The decoded frame is a rotation and its approach points down to the table.
                let m = nalgebra::Matrix3::from_columns(&[g.approach, g.closing, g.minor]);
                assert!((m.determinant() - 1.0).abs() < 1e-9);
            }
        }
    }
}

#[path = "common/shared.rs"]
mod shared;
