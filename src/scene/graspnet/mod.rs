//! Importer for one GraspNet-1Billion frame folder (`qwengrasp import graspnet SRC OUT`).
//!
//! A frame folder holds `color.png` (or `rgb.png`), a 16-bit `depth.png` and `meta.mat`
//! (camera intrinsics and the depth factor), optionally `workspace_mask.png`. The
//! workspace mask marks the table area, not object instances, so it is not a scene
//! `mask.png` and is ignored. GraspNet keeps camera poses in other files, so the
//! imported scene has no `camera_to_base`.
//!
//! `meta.mat` is a MATLAB v5 MAT-file, read by the small reader in `mat.rs`.

mod mat;

use std::path::Path;

use anyhow::{Context, bail, ensure};
use image::{DynamicImage, ImageReader};

pub use mat::{MatArray, parse_mat, read_mat};

use super::{CameraIntrinsics, SCENE_FORMAT, SceneMeta, write_scene};

/// Imports one GraspNet-1Billion frame folder (rgb + depth PNGs + meta.mat) as a scene.
pub fn import(src: &Path, out: &Path) -> anyhow::Result<()> {
    ensure!(
        src.is_dir(),
        "{}: not a GraspNet frame folder (no such directory)",
        src.display()
    );
    let color_path = ["color.png", "rgb.png"]
        .iter()
        .map(|n| src.join(n))
        .find(|p| p.is_file())
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: missing: a GraspNet frame needs color.png (or rgb.png)",
                src.join("color.png").display()
            )
        })?;
    let depth_path = src.join("depth.png");
    ensure!(
        depth_path.is_file(),
        "{}: missing: a GraspNet frame needs a 16-bit depth.png",
        depth_path.display()
    );
    let meta_path = src.join("meta.mat");
    let intr = read_intrinsics(&meta_path)?;

    let name = out
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| {
            anyhow::anyhow!(
                "{}: cannot name the scene after this output path (give a folder name)",
                out.display()
            )
        })?
        .to_string();

    // Sizes and bit depth are checked from the PNG headers first, so a wrong file fails
    // fast and names itself before megabytes are decoded.
    let (cw, ch) = image_dims(&color_path)?;
    let (dw, dh) = image_dims(&depth_path)?;
    ensure!(
        (dw, dh) == (cw, ch),
        "{}: depth is {dw}x{dh} but {} is {cw}x{ch}",
        depth_path.display(),
        color_path.display()
    );
    let color = decode(&color_path)?.to_rgb8();
    let depth_raw = match decode(&depth_path)? {
        DynamicImage::ImageLuma16(g) => g.into_raw(),
        other => bail!(
            "{}: depth must be a 16-bit single-channel PNG, found {:?}",
            depth_path.display(),
            other.color()
        ),
    };

    let meta = SceneMeta {
        format: SCENE_FORMAT.to_string(),
        name,
        camera: CameraIntrinsics {
            width: cw,
            height: ch,
            fx: intr.fx,
            fy: intr.fy,
            cx: intr.cx,
            cy: intr.cy,
        },
        depth_scale: 1.0 / intr.factor_depth,
        camera_to_base: None,
        base_frame: None,
        base_frame_via: None,
        objects: Vec::new(),
        source: Some(format!(
            "GraspNet-1Billion frame imported from {}",
            src.display()
        )),
    };
    write_scene(out, &meta, &color, &depth_raw, None)
        .with_context(|| format!("{}: writing the imported scene", out.display()))
}

/// What the importer needs from `meta.mat`.
#[derive(Debug, Clone, Copy)]
struct GraspNetIntrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    /// Raw depth units per metre.
    factor_depth: f64,
}

fn read_intrinsics(meta_path: &Path) -> anyhow::Result<GraspNetIntrinsics> {
    let arrays = read_mat(meta_path)?;
    let find = |var: &str| {
        arrays.iter().find(|a| a.name == var).ok_or_else(|| {
            anyhow::anyhow!(
                "{}: has no numeric variable '{var}' (GraspNet's meta.mat provides it)",
                meta_path.display()
            )
        })
    };
    let k = find("intrinsic_matrix")?;
    ensure!(
        k.dims == [3, 3],
        "{}: intrinsic_matrix must be 3x3, found {:?}",
        meta_path.display(),
        k.dims
    );
    // `get` indexes column-major, so these are K[row, col] as written on paper.
    let at = |r: usize, c: usize| k.get(&[r, c]).unwrap_or(f64::NAN);
    let (fx, fy, cx, cy) = (at(0, 0), at(1, 1), at(0, 2), at(1, 2));
    ensure!(
        fx.is_finite() && fx > 0.0 && fy.is_finite() && fy > 0.0,
        "{}: intrinsic_matrix focal lengths must be positive (fx = {fx}, fy = {fy})",
        meta_path.display()
    );
    ensure!(
        cx.is_finite() && cy.is_finite(),
        "{}: intrinsic_matrix principal point is not finite (cx = {cx}, cy = {cy})",
        meta_path.display()
    );
    let f = find("factor_depth")?;
    let factor_depth = match f.data.as_slice() {
        [x] => *x,
        _ => bail!(
            "{}: factor_depth must be a single number, found dims {:?}",
            meta_path.display(),
            f.dims
        ),
    };
    ensure!(
        factor_depth.is_finite() && factor_depth > 0.0,
        "{}: factor_depth must be positive, got {factor_depth}",
        meta_path.display()
    );
    Ok(GraspNetIntrinsics {
        fx,
        fy,
        cx,
        cy,
        factor_depth,
    })
}

fn open_reader(p: &Path) -> anyhow::Result<ImageReader<std::io::BufReader<std::fs::File>>> {
    ImageReader::open(p)
        .with_context(|| format!("{}: cannot open", p.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", p.display()))
}

fn image_dims(p: &Path) -> anyhow::Result<(u32, u32)> {
    open_reader(p)?
        .into_dimensions()
        .with_context(|| format!("{}: not a readable image", p.display()))
}

fn decode(p: &Path) -> anyhow::Result<DynamicImage> {
    open_reader(p)?
        .decode()
        .with_context(|| format!("{}: cannot decode", p.display()))
}

#[cfg(test)]
mod tests {
    use super::mat::bytes::*;
    use super::*;

    fn write_frame(dir: &Path, mat: &[u8], color_name: &str, depth16: bool, (w, h): (u32, u32)) {
        image::RgbImage::from_pixel(w, h, image::Rgb([10, 20, 30]))
            .save(dir.join(color_name))
            .unwrap();
        if depth16 {
            image::ImageBuffer::<image::Luma<u16>, _>::from_fn(4, 3, |x, y| {
                image::Luma([(500 + 10 * x + y) as u16])
            })
            .save(dir.join("depth.png"))
            .unwrap();
        } else {
            image::GrayImage::from_pixel(4, 3, image::Luma([9]))
                .save(dir.join("depth.png"))
                .unwrap();
        }
        std::fs::write(dir.join("meta.mat"), mat).unwrap();
    }

    #[test]
    fn imports_a_synthetic_frame() {
        let tmp = tempfile::tempdir().unwrap();
        let src = tmp.path().join("frame");
        std::fs::create_dir(&src).unwrap();
        write_frame(&src, &graspnet_like_mat(), "rgb.png", true, (4, 3));
        let out = tmp.path().join("my_scene");
        import(&src, &out).unwrap();
        let s = crate::scene::Scene::load(&out).unwrap();
        assert_eq!(s.meta.name, "my_scene");
        let c = s.camera();
        assert_eq!((c.width, c.height), (4, 3));
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (631.5, 631.2, 638.4, 366.5));
        assert!((s.meta.depth_scale - 0.001).abs() < 1e-15);
        assert!(s.meta.camera_to_base.is_none() && s.meta.objects.is_empty());
        assert!(
            s.meta
                .source
                .as_deref()
                .unwrap()
                .contains("GraspNet-1Billion")
        );
        // Pixel (x 2, y 1) of the 4-wide depth image: 500 + 10 * 2 + 1.
        assert_eq!(s.depth.raw[4 + 2], 521);
    }

    #[test]
    fn import_errors_name_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");

        // factor_depth missing from meta.mat.
        let src = tmp.path().join("a");
        std::fs::create_dir(&src).unwrap();
        let mut mat = v5_header();
        mat.extend(compressed(&k_matrix()));
        write_frame(&src, &mat, "color.png", true, (4, 3));
        let e = format!("{:#}", import(&src, &out).unwrap_err());
        assert!(e.contains("meta.mat") && e.contains("factor_depth"), "{e}");

        // 8-bit depth.
        let src = tmp.path().join("b");
        std::fs::create_dir(&src).unwrap();
        write_frame(&src, &graspnet_like_mat(), "color.png", false, (4, 3));
        let e = format!("{:#}", import(&src, &out).unwrap_err());
        assert!(e.contains("depth.png") && e.contains("16-bit"), "{e}");

        // Colour and depth sizes disagree.
        let src = tmp.path().join("c");
        std::fs::create_dir(&src).unwrap();
        write_frame(&src, &graspnet_like_mat(), "color.png", true, (5, 3));
        let e = format!("{:#}", import(&src, &out).unwrap_err());
        assert!(e.contains("depth.png") && e.contains("5x3"), "{e}");

        // No colour image at all; and a corrupt meta.mat.
        let src = tmp.path().join("d");
        std::fs::create_dir(&src).unwrap();
        write_frame(&src, b"garbage", "other.png", true, (4, 3));
        let e = format!("{:#}", import(&src, &out).unwrap_err());
        assert!(e.contains("color.png"), "{e}");
        std::fs::rename(src.join("other.png"), src.join("color.png")).unwrap();
        let e = format!("{:#}", import(&src, &out).unwrap_err());
        assert!(e.contains("meta.mat"), "{e}");

        assert!(!out.exists(), "failed imports must not write a scene");
    }
}
