//! Issue 30, part 1: objects found in a frame from depth and colour, without labels.
//! On the shared real scenes (`../shared/data/scenes`), with their labels set aside,
//! the marks are matched one to one with the labelled objects (greedy by IoU, a match
//! at IoU >= 0.5): 61 of the 65 objects (94 %) on this build. Every single object on a
//! table (the can opener's metal body reads as the table in depth; it joins its lower
//! handle as a flat part of another colour) and all nine of the GraspNet-1Billion
//! frame are found; the piles of the gqcnn frames are not all parted
//! (gqcnn-clutter-1 to -4: 8 of 9, 8 of 9, 6 of 7, 5 of 6: a small toy figure in a
//! pile, a tube under a clamp and a box, a black bar one segment with the grey bracket
//! on it, a dark grey object at IoU 0.49). Two large parts of one colour that meet in
//! a valley are two objects (`objects/segment/valley.rs`: the black bar and block, the
//! toy shark and the flashlight under it). The parts of one object seen either
//! side of something lying across it are one mark (the flashlight under the shark).
//! Whether a colour part is a label or an object of its own goes by the area it covers
//! (`split_min_m2`), so the gqcnn frames, taken from 0.73 m, are parted as the
//! 0.45-0.55 m ones are. On the graspsim frames of `fixtures/unlabelled` every object
//! has a mark but where two white objects touch (`tests/marks_grounding.rs`).
//! The issue asks for 90 %. The test holds the figure as a floor so a change
//! that loses objects shows. On the fixture scenes every labelled object gets its own
//! mark and the label's colour word.

use std::path::Path;

use qwengrasp::objects::{FindSettings, find_objects, match_boxes};
use qwengrasp::scene::{Scene, scene_list};

#[path = "common/shared.rs"]
mod shared;

/// A labelled object and the mark matched to it.
struct Match {
    label: String,
    mark: usize,
    colour: &'static str,
    shape: qwengrasp::objects::Shape,
    iou: f64,
}

impl Match {
    /// The label's first word when it is a colour word ("black flashlight").
    fn label_colour(&self) -> Option<&str> {
        const WORDS: [&str; 12] = [
            "black", "white", "grey", "red", "green", "blue", "yellow", "orange", "brown", "pink",
            "purple", "cyan",
        ];
        let word = self.label.split(' ').next()?;
        WORDS.contains(&word).then_some(word)
    }
}

/// One line per match, for the test's output.
fn detail(matches: &[Match]) -> String {
    matches
        .iter()
        .map(|m| {
            format!(
                "{} ~ mark {} {} {:?} ({:.2})",
                m.label, m.mark, m.colour, m.shape, m.iou
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// (labelled objects, matched at IoU >= 0.5, marks, the matches) for one scene.
fn coverage(dir: &Path) -> (usize, usize, usize, Vec<Match>) {
    let scene = Scene::load(dir).unwrap();
    let color = scene.load_color().unwrap();
    let found = find_objects(&scene, &color, &FindSettings::default()).unwrap();
    let boxes: Vec<_> = scene.meta.objects.iter().map(|o| o.bbox).collect();
    let matches = match_boxes(&found.objects, &boxes);
    let matched = matches
        .iter()
        .filter(|m| m.is_some_and(|(_, iou)| iou >= 0.5))
        .count();
    let pairs: Vec<Match> = scene
        .meta
        .objects
        .iter()
        .zip(&matches)
        .filter_map(|(l, m)| {
            let (j, iou) = (*m)?;
            let o = &found.objects[j];
            Some(Match {
                label: l.label.clone(),
                mark: o.mark,
                colour: o.colour,
                shape: o.shape,
                iou,
            })
        })
        .collect();
    (boxes.len(), matched, found.objects.len(), pairs)
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn marks_cover_the_labelled_objects_of_the_shared_scenes() {
    let root = shared::shared("data/scenes");
    let (mut n, mut hit, mut all_marks) = (0, 0, 0);
    // Labels that start with a colour word, against their mark's colour name.
    let (mut coloured, mut same) = (0, 0);
    for dir in scene_list(&root).unwrap() {
        let (labels, matched, marks, pairs) = coverage(&dir);
        all_marks += marks;
        for m in pairs.iter().filter(|m| m.iou >= 0.5) {
            if let Some(word) = m.label_colour() {
                coloured += 1;
                same += usize::from(word == m.colour);
            }
        }
        println!(
            "{}: {matched}/{labels} labelled objects matched, {marks} marks: {}",
            dir.file_name().unwrap().to_string_lossy(),
            detail(&pairs)
        );
        n += labels;
        hit += matched;
    }
    println!(
        "marks cover {hit}/{n} labelled objects ({:.0} %); {all_marks} marks in all",
        100.0 * hit as f64 / n as f64
    );
    println!(
        "{same}/{coloured} matched marks of labels that start with a colour word are named that colour"
    );
    assert_eq!(n, 65, "the shared scenes' labelled objects");
    // Black plastic on the gqcnn frames' green board reads olive: named black from the
    // board's cast (`objects::colour_name_on`), 8 of the 9 black ones, and grey plastic
    // grey (2 of 4); white ones under the warm lamps are white (`objects::colour_name`).
    assert!(
        same >= 22,
        "{same}/{coloured} marks named as their labels' colour word, fewer than the 22 of this build"
    );
    assert!(
        hit >= 61,
        "marks cover {hit}/65 labelled objects, fewer than the 61 of this build"
    );
    // A ceiling too: parting piles finer must not come from cutting objects into
    // more marks than this build does (the arm's parts and the room included). The
    // valley rule added 6 to the 122 before it: the shark and the black block, a piece
    // of the toy octopus and the dark grey object that the furry toy had held, and
    // the GraspNet frame's arm and rail in four marks instead of two.
    assert!(
        all_marks <= 128,
        "{all_marks} marks on the 31 frames, more than the 128 of this build"
    );
}

/// The fixture scenes (synthetic primitives on a table): every labelled object has a
/// mark of its own at IoU >= 0.5, and the mark's colour name is the label's colour word
/// ("purple block", "grey can", ...).
#[test]
fn every_fixture_object_gets_a_mark() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/scenes");
    for dir in scene_list(&root).unwrap() {
        let (labels, matched, marks, pairs) = coverage(&dir);
        let detail = detail(&pairs);
        println!(
            "{}: {matched}/{labels}, {marks} marks: {detail}",
            dir.display()
        );
        assert_eq!(matched, labels, "{}: {detail}", dir.display());
        for m in &pairs {
            assert_eq!(m.label.split(' ').next(), Some(m.colour), "{detail}");
        }
    }
}
