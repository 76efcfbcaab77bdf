//! The fixture scenes: the presets rendered into fixtures/scenes, and writing them.

use std::path::{Path, PathBuf};

use nalgebra::Point3;

use super::*;

const TABLE_RGB: [u8; 3] = [196, 184, 160];

/// The fixture scenes (deterministic). See the module docs for why they exist.
pub fn presets() -> Vec<SynthSpec> {
    let target = Point3::new(0.5, 0.0, 0.0);
    let deg = f64::to_radians;

    let three = SynthSpec {
        name: "synth-table-three".into(),
        camera: intrinsics(640, 480, 615.0),
        t_base_cam: look_at(eye_around(target, 0.60, 55.0, 180.0), target),
        table_rgb: TABLE_RGB,
        objects: vec![
            SynthObject::resting(
                "red box",
                &["red", "cardboard", "box"],
                Primitive::Cuboid {
                    half_extents_m: [0.025, 0.0175, 0.03],
                },
                0.47,
                -0.08,
                deg(30.0),
                [200, 40, 35],
            ),
            SynthObject::resting(
                "blue can",
                &["blue", "metal", "cylinder"],
                Primitive::Cylinder {
                    radius_m: 0.03,
                    half_height_m: 0.045,
                },
                0.56,
                0.0,
                0.0,
                [40, 70, 190],
            ),
            SynthObject::resting(
                "green ball",
                &["green", "rubber", "sphere"],
                Primitive::Sphere { radius_m: 0.03 },
                0.45,
                0.09,
                0.0,
                [40, 160, 60],
            ),
        ],
    };

    // Yellow box's +y face is at y = -0.03 + 0.02 = -0.01 (yaw 0); the bottle (r 0.025)
    // stands 2.5 mm beyond it, so the two nearly touch.
    let clutter = SynthSpec {
        name: "synth-clutter-five".into(),
        camera: intrinsics(640, 480, 615.0),
        t_base_cam: look_at(eye_around(target, 0.58, 58.0, 200.0), target),
        table_rgb: TABLE_RGB,
        objects: vec![
            SynthObject::resting(
                "yellow box",
                &["yellow", "cardboard", "box"],
                Primitive::Cuboid {
                    half_extents_m: [0.03, 0.02, 0.025],
                },
                0.48,
                -0.03,
                0.0,
                [225, 200, 40],
            ),
            SynthObject::resting(
                "white bottle",
                &["white", "plastic", "bottle"],
                Primitive::Cylinder {
                    radius_m: 0.025,
                    half_height_m: 0.06,
                },
                0.48,
                -0.01 + 0.0025 + 0.025,
                0.0,
                [235, 235, 235],
            ),
            SynthObject::resting(
                "orange ball",
                &["orange", "rubber", "ball"],
                Primitive::Sphere { radius_m: 0.028 },
                0.57,
                -0.09,
                0.0,
                [240, 130, 30],
            ),
            SynthObject::resting(
                "purple block",
                &["purple", "wooden", "block"],
                Primitive::Cuboid {
                    half_extents_m: [0.02, 0.015, 0.02],
                },
                0.59,
                0.07,
                deg(45.0),
                [130, 60, 170],
            ),
            SynthObject::resting(
                "grey can",
                &["grey", "metal", "can"],
                Primitive::Cylinder {
                    radius_m: 0.028,
                    half_height_m: 0.05,
                },
                0.41,
                0.1,
                0.0,
                [128, 128, 132],
            ),
        ],
    };

    let wide = SynthSpec {
        name: "synth-wide-720".into(),
        camera: intrinsics(1280, 720, 910.0),
        t_base_cam: look_at(eye_around(target, 0.62, 52.0, 160.0), target),
        table_rgb: TABLE_RGB,
        objects: vec![
            SynthObject::resting(
                "brown box",
                &["brown", "cardboard", "box"],
                Primitive::Cuboid {
                    half_extents_m: [0.035, 0.025, 0.04],
                },
                0.46,
                -0.09,
                deg(-20.0),
                [140, 95, 55],
            ),
            SynthObject::resting(
                "red can",
                &["red", "metal", "can"],
                Primitive::Cylinder {
                    radius_m: 0.028,
                    half_height_m: 0.055,
                },
                0.56,
                0.02,
                0.0,
                [190, 35, 40],
            ),
            SynthObject::resting(
                "blue ball",
                &["blue", "plastic", "ball"],
                Primitive::Sphere { radius_m: 0.025 },
                0.43,
                0.08,
                0.0,
                [50, 90, 210],
            ),
            SynthObject::resting(
                "black bar",
                &["black", "plastic", "bar"],
                Primitive::Cuboid {
                    half_extents_m: [0.015, 0.045, 0.012],
                },
                0.6,
                -0.11,
                deg(70.0),
                [45, 45, 50],
            ),
        ],
    };

    vec![three, clutter, wide]
}

/// Renders every preset into `out_dir/<spec.name>/`; returns the scene folders.
pub fn write_presets(out_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    presets()
        .iter()
        .map(|spec| {
            let r = render(spec);
            let dir = out_dir.join(&spec.name);
            crate::scene::write_scene(&dir, &r.meta, &r.color, &r.depth_raw, Some(&r.mask))?;
            Ok(dir)
        })
        .collect()
}
