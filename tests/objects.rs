//! Issue 30, part 1 (in progress): objects found in a frame from depth and colour,
//! without labels. On the shared real scenes (`../shared/data/scenes`), with their
//! labels set aside, the marks are matched one to one with the labelled objects (greedy
//! by IoU, a match at IoU >= 0.5): 37 of the 65 objects (57 %) on this build, every
//! single object on a table but piles merged (gqcnn-clutter-1 and -2: 2 and 3 of 9);
//! the issue asks for 90 %. The test holds the figure as a floor so a change that loses
//! objects shows. On the fixture scenes every labelled object gets its own mark and
//! the label's colour word.

use std::path::Path;

use qwengrasp::objects::{FindSettings, find_objects};
use qwengrasp::scene::{Scene, scene_list};

#[path = "common/shared.rs"]
mod shared;

/// (labelled objects, matched at IoU >= 0.5, marks) for one scene.
fn coverage(dir: &Path) -> (usize, usize, usize, String) {
    let scene = Scene::load(dir).unwrap();
    let color = scene.load_color().unwrap();
    let found = find_objects(&scene, &color, &FindSettings::default()).unwrap();
    let labels: Vec<_> = scene.meta.objects.iter().collect();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, l) in labels.iter().enumerate() {
        for (j, o) in found.objects.iter().enumerate() {
            let iou = l.bbox.iou(&o.box_px);
            if iou > 0.0 {
                pairs.push((iou, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut used_l, mut used_m) = (vec![false; labels.len()], vec![false; found.objects.len()]);
    let mut matched = 0;
    let mut detail = Vec::new();
    for (iou, i, j) in pairs {
        if used_l[i] || used_m[j] {
            continue;
        }
        used_l[i] = true;
        used_m[j] = true;
        if iou >= 0.5 {
            matched += 1;
        }
        let o = &found.objects[j];
        detail.push(format!(
            "{} ~ mark {} {} {:?} ({iou:.2})",
            labels[i].label, o.mark, o.colour, o.shape
        ));
    }
    (
        labels.len(),
        matched,
        found.objects.len(),
        detail.join(", "),
    )
}

#[test]
fn marks_cover_the_labelled_objects_of_the_shared_scenes() {
    let Some(root) = shared::shared("data/scenes") else {
        return;
    };
    let (mut n, mut hit) = (0, 0);
    for dir in scene_list(&root).unwrap() {
        let (labels, matched, marks, detail) = coverage(&dir);
        println!(
            "{}: {matched}/{labels} labelled objects matched, {marks} marks: {detail}",
            dir.file_name().unwrap().to_string_lossy()
        );
        n += labels;
        hit += matched;
    }
    println!(
        "marks cover {hit}/{n} labelled objects ({:.0} %)",
        100.0 * hit as f64 / n as f64
    );
    assert_eq!(n, 65, "the shared scenes' labelled objects");
    assert!(
        hit >= 37,
        "marks cover {hit}/65 labelled objects, fewer than the 37 of this build"
    );
}

/// The fixture scenes (synthetic primitives on a table): every labelled object has a
/// mark of its own at IoU >= 0.5, and the mark's colour name is the label's colour word
/// ("purple block", "grey can", ...).
#[test]
fn every_fixture_object_gets_a_mark() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes");
    for dir in scene_list(&root).unwrap() {
        let (labels, matched, marks, detail) = coverage(&dir);
        println!(
            "{}: {matched}/{labels}, {marks} marks: {detail}",
            dir.display()
        );
        assert_eq!(matched, labels, "{}: {detail}", dir.display());
        for pair in detail.split(", ") {
            let (label, rest) = pair.split_once(" ~ mark ").unwrap();
            let colour = rest.split(' ').nth(1).unwrap();
            assert_eq!(label.split(' ').next(), Some(colour), "{pair}");
        }
    }
}
