//! Prints the objects `find_objects` sees in scene directories, and how they match the
//! scenes' labelled boxes (a development aid for `src/objects.rs`):
//! `cargo run --release --example marks -- DIR...` (a directory of scenes or scenes);
//! with `MARKS_PNG=DIR` each frame is written there with its marks tinted and numbered.

use qwengrasp::objects::{FindSettings, find_objects, match_boxes};
use qwengrasp::scene::{Scene, scene_list};

fn main() {
    let (mut n, mut hit) = (0, 0);
    for arg in std::env::args().skip(1) {
        let dirs = scene_list(std::path::Path::new(&arg)).unwrap_or_default();
        for dir in dirs {
            let scene = match Scene::load(&dir) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("{}: {e}", dir.display());
                    continue;
                }
            };
            let color = scene.load_color().unwrap();
            let t0 = std::time::Instant::now();
            let found = find_objects(&scene, &color, &FindSettings::default()).unwrap();
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            if let Ok(out) = std::env::var("MARKS_PNG") {
                // The frame with each mark's cells tinted and its number drawn.
                let mut img = color.clone();
                for o in &found.objects {
                    let tint = [
                        (o.mark * 97 % 255) as u8,
                        (o.mark * 57 % 255) as u8,
                        (o.mark * 151 % 255) as u8,
                    ];
                    let (w, h) = img.dimensions();
                    let cells = qwengrasp::scene::PixelMask::from_cells(
                        w,
                        h,
                        &o.pixels,
                        found.stride_px,
                        0,
                    );
                    for (x, y, p) in img.enumerate_pixels_mut() {
                        if cells.contains(x, y) {
                            for (c, t) in p.0.iter_mut().zip(tint) {
                                *c = ((*c as u16 + t as u16 * 2) / 3) as u8;
                            }
                        }
                    }
                }
                // The labelled boxes, outlined in white.
                for b in scene.meta.objects.iter().map(|o| o.bbox) {
                    let (x2, y2) = (b.x2.min(img.width() - 1), b.y2.min(img.height() - 1));
                    for x in b.x1..=x2 {
                        img.put_pixel(x, b.y1, image::Rgb([255, 255, 255]));
                        img.put_pixel(x, y2, image::Rgb([255, 255, 255]));
                    }
                    for y in b.y1..=y2 {
                        img.put_pixel(b.x1, y, image::Rgb([255, 255, 255]));
                        img.put_pixel(x2, y, image::Rgb([255, 255, 255]));
                    }
                }
                let spots: Vec<_> = found.objects.iter().map(|o| (o.mark, o.mark_px)).collect();
                qwengrasp::objects::draw_mark_labels(
                    &mut img,
                    &spots,
                    qwengrasp::objects::MARK_LABEL_BG,
                );
                let _ = img.save(std::path::Path::new(&out).join(format!("{}.png", scene.name())));
            }
            let boxes: Vec<_> = scene.meta.objects.iter().map(|o| o.bbox).collect();
            let m = match_boxes(&found.objects, &boxes);
            let ok = m
                .iter()
                .filter(|x| x.is_some_and(|(_, iou)| iou >= 0.5))
                .count();
            n += boxes.len();
            hit += ok;
            println!(
                "{}: {ok}/{} matched, {} marks, {ms:.0} ms",
                scene.name(),
                boxes.len(),
                found.objects.len()
            );
            for (o, mm) in scene.meta.objects.iter().zip(&m) {
                match mm {
                    Some((j, iou)) => {
                        let f = &found.objects[*j];
                        println!(
                            "   {:<24} {:?} ~ mark {} {:?} {} {:?} ({iou:.2}) {:?}",
                            o.label, o.bbox, f.mark, f.box_px, f.colour, f.shape, f.ring
                        )
                    }
                    None => println!("   {:<24} {:?} ~ none", o.label, o.bbox),
                }
            }
            for f in &found.objects {
                if !m
                    .iter()
                    .flatten()
                    .any(|(j, _)| found.objects[*j].mark == f.mark)
                {
                    println!(
                        "   (extra) mark {} {:?} {} {:?} h {:.3} {:?}",
                        f.mark, f.box_px, f.colour, f.shape, f.height_m, f.ring
                    );
                }
            }
        }
    }
    println!("total {hit}/{n}");
}
