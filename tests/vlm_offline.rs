//! The offline grounder: the keyword baseline used when no model server is configured.
//! Core tests run on the crate's own fixture scenes; the acceptance test runs 40
//! operator instructions (the six instruction kinds of the QwenGrasp paper) on the
//! recorded scenes in `../shared/data/scenes` and skips when those are absent.

use std::path::Path;

use qwengrasp::scene::{PixelBox, Scene};
use qwengrasp::vlm::offline::OfflineGrounder;
use qwengrasp::vlm::{Verdict, VerdictKind};

const SELF: &str = "I am QwenGrasp, a robot that picks up the objects you name.";

fn fixture(name: &str) -> Scene {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/scenes")
        .join(name);
    Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"))
}

fn grounder() -> OfflineGrounder {
    OfflineGrounder::new(SELF)
}

fn box_of(scene: &Scene, label: &str) -> PixelBox {
    scene
        .meta
        .objects
        .iter()
        .find(|o| o.label == label)
        .unwrap_or_else(|| panic!("no {label}"))
        .bbox
}

/// A grasp on `label` with its box, marked offline.
fn assert_grasp(scene: &Scene, v: &Verdict, label: &str) {
    assert_eq!(v.kind(), VerdictKind::Grasp, "{v:#?}");
    assert_eq!(v.target(), Some(label), "{v:#?}");
    assert_eq!(v.box_px(), Some(box_of(scene, label)), "{v:#?}");
    assert_eq!(v.candidates(), vec![box_of(scene, label)], "{v:#?}");
    assert!(v.reply.starts_with("[offline] "), "{}", v.reply);
}

fn grasp(scene: &Scene, instruction: &str, label: &str) {
    let v = grounder().ground(scene, instruction, None);
    assert_grasp(scene, &v, label);
}

#[test]
fn names_synonyms_and_plurals() {
    let s = fixture("synth-table-three");
    grasp(&s, "grasp the red box", "red box");
    grasp(&s, "pick up the carton", "red box");
    grasp(&s, "grab the tin", "blue can");
    grasp(&s, "give me the sphere", "green ball");
    grasp(&s, "Pick up the BALL, please.", "green ball");
    grasp(&s, "the cans", "blue can");
    let c = fixture("synth-clutter-five");
    grasp(&c, "hand me the bottle", "white bottle");
    grasp(&c, "the wooden block", "purple block");
    grasp(&c, "get the purple one", "purple block");
    grasp(&c, "the metal thing", "grey can");
    let v = grounder().ground(&s, "grab the package", None);
    assert!(v.note.as_deref().unwrap_or("").contains("package"), "{v:?}");
}

#[test]
fn spatial_terms_on_fixtures() {
    let s = fixture("synth-table-three");
    // Centres: box x 410, can x 320, ball x 219; can is highest in the image.
    grasp(&s, "pick the object on the far left", "green ball");
    grasp(&s, "the rightmost one", "red box");
    grasp(&s, "the thing at the top of the image", "blue can");
    grasp(&s, "the object in the middle", "blue can");
    grasp(&s, "the one left of the can", "green ball");
    grasp(&s, "the object to the right of the ball", "blue can");
    grasp(
        &s,
        "grab whatever is between the ball and the box",
        "blue can",
    );
    grasp(&s, "the bottom right object", "red box");
    let c = fixture("synth-clutter-five");
    // Centres: box (345,253), bottle (290,211), ball (436,193), block (285,129), can (166,256).
    grasp(&c, "the top left object", "purple block");
    grasp(&c, "the object next to the yellow box", "white bottle");
    grasp(&c, "the thing below the purple block", "white bottle");
}

#[test]
fn depth_and_size_terms_on_fixtures() {
    let c = fixture("synth-clutter-five");
    let g = grounder();
    let info = g.locate(&c);
    assert_eq!(info.len(), 5);
    assert!(info.iter().all(|o| o.frame == "base" && o.distance_m > 0.2));
    let nearest = info
        .iter()
        .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m))
        .unwrap();
    let farthest = info
        .iter()
        .max_by(|a, b| a.distance_m.total_cmp(&b.distance_m))
        .unwrap();
    grasp(&c, "the object closest to the camera", &nearest.label);
    grasp(&c, "pick the farthest object", &farthest.label);
    let tallest = info
        .iter()
        .filter(|o| o.height_m.is_some())
        .max_by(|a, b| a.height_m.unwrap().total_cmp(&b.height_m.unwrap()))
        .unwrap();
    // The bottle stands tallest in the synthetic clutter.
    assert_eq!(tallest.label, "white bottle");
    grasp(&c, "grab the tallest thing", "white bottle");
    grasp(&c, "the smallest object", "purple block");
    grasp(&c, "the biggest object", "grey can");
}

#[test]
fn attributes_reach_containers_and_functions() {
    let c = fixture("synth-clutter-five");
    grasp(&c, "something that can hold water", "white bottle");
    grasp(&c, "give me something to play catch with", "orange ball");
    grasp(&c, "something made of cardboard", "yellow box");
}

#[test]
fn erroneous_requests_name_what_is_visible() {
    let s = fixture("synth-table-three");
    for instr in [
        "grab the banana",
        "pick up the scissors",
        "hand me the yellow ball",
        "get the mug",
    ] {
        let v = grounder().ground(&s, instr, None);
        assert_eq!(v.kind(), VerdictKind::Erroneous, "{instr}: {v:#?}");
        assert!(v.box_px().is_none() && v.candidates().is_empty(), "{v:?}");
        assert!(v.reply.starts_with("[offline] "), "{}", v.reply);
        assert!(
            v.reply.contains("red box") && v.reply.contains("green ball"),
            "{}",
            v.reply
        );
        assert!(v.reply.contains("check"), "{}", v.reply);
    }
    let v = grounder().ground(&s, "grab the banana", None);
    assert!(v.reply.contains("banana"), "{}", v.reply);
    // A reference that is not there is an error too.
    let v = grounder().ground(&s, "the object left of the mug", None);
    assert_eq!(v.kind(), VerdictKind::Erroneous, "{v:#?}");
}

#[test]
fn irrelevant_never_gives_a_box() {
    let s = fixture("synth-table-three");
    for instr in ["who are you?", "What can you do", "introduce yourself"] {
        let v = grounder().ground(&s, instr, None);
        assert_eq!(v.kind(), VerdictKind::Irrelevant, "{instr}");
        assert_eq!(v.reply, format!("[offline] {SELF}"));
        assert!(v.box_px().is_none() && v.candidates().is_empty() && v.target().is_none());
    }
    for instr in [
        "hello",
        "thank you!",
        "what's the weather like?",
        "tell me a joke",
        "good job",
    ] {
        let v = grounder().ground(&s, instr, None);
        assert_eq!(v.kind(), VerdictKind::Irrelevant, "{instr}: {v:#?}");
        assert!(v.reply.starts_with("[offline] "));
        assert!(v.box_px().is_none() && v.candidates().is_empty() && v.target().is_none());
    }
}

#[test]
fn clarify_then_follow_ups() {
    let c = fixture("synth-clutter-five");
    let g = grounder();
    // Nothing to choose by: ask among all five.
    let v = g.ground(&c, "grab an object", None);
    assert_eq!(v.kind(), VerdictKind::Clarify, "{v:#?}");
    assert_eq!(v.candidates().len(), 5);
    assert!(v.box_px().is_none());
    assert!(v.reply.starts_with("[offline] ") && v.reply.contains('?'));

    // Two materials asked for at once: ball and box, told apart by position.
    let s = fixture("synth-table-three");
    let v = g.ground(&s, "pick up the rubber or cardboard thing", None);
    assert_eq!(v.kind(), VerdictKind::Clarify, "{v:#?}");
    assert_eq!(v.candidates().len(), 2);
    assert!(v.reply.contains("green ball") && v.reply.contains("red box"));
    assert!(
        v.reply.contains("left") && v.reply.contains("right"),
        "{}",
        v.reply
    );
    let left = g.ground(&s, "the left one", Some(&v));
    assert_grasp(&s, &left, "green ball");
    let red = g.ground(&s, "the red one", Some(&v));
    assert_grasp(&s, &red, "red box");
    let second = g.ground(&s, "the second one", Some(&v));
    assert_eq!(second.kind(), VerdictKind::Grasp);
    assert_eq!(second.box_px(), Some(v.candidates()[1]));
    // "No, the other one" after a grasp on the ball: no other ball, and a grasp
    // verdict does not remember the earlier choice, so ask among the rest.
    let other = g.ground(&s, "no, the other one", Some(&left));
    assert_eq!(other.kind(), VerdictKind::Clarify, "{other:#?}");
    assert_eq!(other.candidates().len(), 2);
    assert!(!other.candidates().contains(&box_of(&s, "green ball")));
    let right = g.ground(&s, "the one on the right", Some(&other));
    assert_grasp(&s, &right, "red box");
    // A new, unrelated request after a clarify is read against the whole scene.
    let can = g.ground(&s, "grab the can", Some(&v));
    assert_grasp(&s, &can, "blue can");
    // "the one left of it": relative to the previous target.
    let rel = g.ground(&s, "now the one left of it", Some(&red));
    assert_grasp(&s, &rel, "blue can");
}

#[test]
fn other_one_among_same_kind() {
    // Two mugs: the fixture with two objects relabelled.
    let mut c = fixture("synth-clutter-five");
    c.meta.objects[0].label = "yellow mug".into();
    c.meta.objects[0].attributes = vec!["yellow".into(), "ceramic".into()];
    c.meta.objects[4].label = "grey mug".into();
    c.meta.objects[4].attributes = vec!["grey".into(), "ceramic".into()];
    let g = grounder();
    let v = g.ground(&c, "pick up the cup", None);
    assert_eq!(v.kind(), VerdictKind::Clarify, "{v:#?}");
    assert_eq!(v.candidates().len(), 2);
    // The grey mug is on the left (x 166), the yellow one on the right (x 345).
    assert!(
        v.reply.contains("grey mug on the left") && v.reply.contains("yellow mug on the right"),
        "{}",
        v.reply
    );
    let grey = g.ground(&c, "the grey mug", None);
    assert_grasp(&c, &grey, "grey mug");
    let other = g.ground(&c, "no, the other one", Some(&grey));
    assert_grasp(&c, &other, "yellow mug");
    let right = g.ground(&c, "the mug on the right", None);
    assert_grasp(&c, &right, "yellow mug");
}

// ---------------------------------------------------------------------------------
// Acceptance: 40 operator instructions on the recorded scenes.

/// (scene, instruction, instruction kind (QwenGrasp paper), expected verdict, target).
const CASES: &[(&str, &str, &str, VerdictKind, Option<&str>)] = {
    use VerdictKind::*;
    &[
        // common: plain names
        (
            "gqcnn-clutter-0",
            "grasp the flashlight",
            "common",
            Grasp,
            Some("black flashlight"),
        ),
        (
            "graspnet-1billion-example",
            "pick up the banana",
            "common",
            Grasp,
            Some("banana"),
        ),
        (
            "6dof-blue-mug",
            "grab the mug",
            "common",
            Grasp,
            Some("blue mug"),
        ),
        (
            "gqcnn-clutter-1",
            "could you pick up the apple?",
            "common",
            Grasp,
            Some("apple"),
        ),
        (
            "graspnet-1billion-example",
            "hand me the drill",
            "common",
            Grasp,
            Some("power drill"),
        ),
        (
            "6dof-mustard",
            "get the mustard",
            "common",
            Grasp,
            Some("mustard bottle"),
        ),
        (
            "gqcnn-clutter-2",
            "grasp the toy shark",
            "common",
            Grasp,
            Some("toy shark"),
        ),
        // vague: descriptions, attributes, functions
        (
            "graspnet-1billion-example",
            "give me something to drink from",
            "vague",
            Grasp,
            Some("blue cup"),
        ),
        (
            "gqcnn-clutter-0",
            "I need some light",
            "vague",
            Grasp,
            Some("black flashlight"),
        ),
        (
            "gqcnn-clutter-1",
            "I'm hungry, give me some fruit",
            "vague",
            Grasp,
            Some("apple"),
        ),
        (
            "gqcnn-clutter-4",
            "something soft to wash myself with",
            "vague",
            Grasp,
            Some("blue bath puff"),
        ),
        (
            "graspnet-1billion-example",
            "I need a tool to make holes in the wall",
            "vague",
            Grasp,
            Some("power drill"),
        ),
        (
            "gqcnn-clutter-0",
            "I have a headache, bring me my pills",
            "vague",
            Grasp,
            Some("pill bottle"),
        ),
        (
            "6dof-white-bowl",
            "I want something to pour my cereal into",
            "vague",
            Grasp,
            Some("white bowl"),
        ),
        // direction: spatial terms
        (
            "gqcnn-clutter-4",
            "pick up the object on the far right",
            "direction",
            Grasp,
            Some("red and yellow ball"),
        ),
        (
            "gqcnn-clutter-4",
            "grab the leftmost item",
            "direction",
            Grasp,
            Some("packaged toy octopus"),
        ),
        (
            "gqcnn-clutter-0",
            "take the thing at the top",
            "direction",
            Grasp,
            Some("black flashlight"),
        ),
        (
            "graspnet-1billion-example",
            "pick up whatever is at the very top of the picture",
            "direction",
            Grasp,
            Some("toy elephant"),
        ),
        (
            "graspnet-1billion-example",
            "grab the object at the bottom",
            "direction",
            Grasp,
            Some("power drill"),
        ),
        (
            "gqcnn-clutter-3",
            "grab the item on the far right",
            "direction",
            Grasp,
            Some("black notched block"),
        ),
        (
            "gqcnn-clutter-3",
            "the bottom left piece please",
            "direction",
            Grasp,
            Some("black plastic block"),
        ),
        // complex: combinations
        (
            "gqcnn-clutter-2",
            "the yellow thing between the clamp and the flashlight",
            "complex",
            Grasp,
            Some("yellow box"),
        ),
        (
            "gqcnn-clutter-0",
            "the small black thing between the flashlight and the clamp",
            "complex",
            Grasp,
            Some("toy shark"),
        ),
        (
            "graspnet-1billion-example",
            "the bottle with the red cap",
            "complex",
            Grasp,
            Some("red-capped bottle"),
        ),
        (
            "gqcnn-clutter-3",
            "the largest black object",
            "complex",
            Grasp,
            Some("black plastic part"),
        ),
        (
            "gqcnn-clutter-1",
            "the bottle on the right",
            "complex",
            Grasp,
            Some("blue bottle"),
        ),
        (
            "graspnet-1billion-example",
            "the blue thing left of the soup can",
            "complex",
            Grasp,
            Some("blue plastic part"),
        ),
        (
            "gqcnn-clutter-4",
            "the toy on the far right",
            "complex",
            Grasp,
            Some("red and yellow ball"),
        ),
        (
            "gqcnn-clutter-0",
            "the bottle with the dark cap",
            "complex",
            Grasp,
            Some("small bottle"),
        ),
        // erroneous: target absent
        (
            "gqcnn-clutter-0",
            "grab the banana",
            "erroneous",
            Erroneous,
            None,
        ),
        (
            "graspnet-1billion-example",
            "pick up the scissors",
            "erroneous",
            Erroneous,
            None,
        ),
        (
            "6dof-red-mug",
            "hand me the blue mug",
            "erroneous",
            Erroneous,
            None,
        ),
        (
            "gqcnn-clutter-4",
            "get me the screwdriver",
            "erroneous",
            Erroneous,
            None,
        ),
        (
            "gqcnn-clutter-1",
            "pick up the orange",
            "erroneous",
            Erroneous,
            None,
        ),
        (
            "gqcnn-clutter-3",
            "pick up the tennis ball",
            "erroneous",
            Erroneous,
            None,
        ),
        // irrelevant: not a grasp request
        (
            "gqcnn-clutter-2",
            "who are you?",
            "irrelevant",
            Irrelevant,
            None,
        ),
        (
            "graspnet-1billion-example",
            "what can you do?",
            "irrelevant",
            Irrelevant,
            None,
        ),
        ("6dof-sugar", "hello there!", "irrelevant", Irrelevant, None),
        (
            "gqcnn-clutter-1",
            "thanks, that's all for now",
            "irrelevant",
            Irrelevant,
            None,
        ),
        (
            "6dof-cheezit",
            "tell me a joke",
            "irrelevant",
            Irrelevant,
            None,
        ),
    ]
};

/// What docs/figures.md claims: the offline grounder is right on kind and target for 40
/// of the 40 instructions.
const DOCS_RIGHT: usize = 40;

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn acceptance_forty_instructions_on_recorded_scenes() {
    let root = shared::shared("data/scenes");
    assert_eq!(CASES.len(), 40);
    // Through the command a user runs: `qwengrasp ask SCENE "..." --offline --json`.
    let mut hits = 0usize;
    let mut misses = Vec::new();
    for &(scene, instr, kind, want, target) in CASES {
        let dir = root.join(scene);
        let s = Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_qwengrasp"))
            .arg("ask")
            .arg(&dir)
            .args([instr, "--offline", "--json"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{scene} '{instr}': {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let got_kind = v["kind"].as_str().unwrap_or("?");
        let reply = v["reply"].as_str().unwrap_or("");
        assert!(reply.starts_with("[offline] "), "{reply}");
        assert_eq!(v["backend"], "offline");
        if got_kind != "grasp" {
            assert!(v["box"].is_null() && v["plan"].is_null(), "{v}");
        }
        if got_kind == "irrelevant" {
            assert!(v["target"].is_null(), "{v}");
        }
        let got_target = v["target"].as_str();
        let ok = got_kind == want.as_str()
            && (want != VerdictKind::Grasp
                || (got_target == target && {
                    let b = box_of(&s, target.unwrap());
                    v["box"] == serde_json::json!([b.x1, b.y1, b.x2, b.y2]) && v["plan"].is_object()
                }));
        if ok {
            hits += 1;
        } else {
            misses.push(format!(
                "  [{kind}] {scene}: '{instr}': want {} {:?}, got {got_kind} {got_target:?}: {reply}",
                want.as_str(),
                target,
            ));
        }
    }
    let rate = hits as f64 / CASES.len() as f64;
    println!(
        "offline grounder: {hits}/{} right ({:.0}%)",
        CASES.len(),
        rate * 100.0
    );
    for m in &misses {
        println!("{m}");
    }
    assert_eq!(
        hits,
        DOCS_RIGHT,
        "docs/figures.md says {DOCS_RIGHT}/{}; misses:\n{}",
        CASES.len(),
        misses.join("\n")
    );
}

// ---------------------------------------------------------------------------------
// Spelling slips and purpose phrases: cases written for these two rules, apart from
// the 40 above (whose count docs/figures.md quotes).

/// A recorded scene of ../shared.
fn shared_scene(name: &str) -> Scene {
    let dir = shared::shared(&format!("data/scenes/{name}"));
    Scene::load(&dir).unwrap_or_else(|e| panic!("{e}"))
}

/// A grasp on `label` whose reply says which word was taken for `typed`.
fn grasp_taking(scene: &Scene, instruction: &str, label: &str, typed: &str, taken: &str) {
    let v = grounder().ground(scene, instruction, None);
    assert_grasp(scene, &v, label);
    let said = format!("[offline] Taking '{typed}' as {taken}.");
    assert!(v.reply.starts_with(&said), "{instruction}: {}", v.reply);
}

#[test]
fn misspelt_object_words_are_taken_for_the_nearest_scene_word() {
    let c = fixture("synth-clutter-five");
    // One edit for words of 4 to 6 letters: a letter missing, a swap of two letters.
    grasp_taking(&c, "hand me the botle", "white bottle", "botle", "bottle");
    grasp_taking(
        &c,
        "pick up the purple blcok",
        "purple block",
        "blcok",
        "block",
    );
    let s = fixture("synth-table-three");
    // A synonym is a word of the object too ("sphere" for the ball).
    grasp_taking(&s, "give me the spere", "green ball", "spere", "sphere");
    // In a reference as well: the one left of the box is the can.
    grasp_taking(&s, "the one left of the boxx", "blue can", "boxx", "box");
    // Too short to correct, or too far: not found, and nothing is taken.
    for instr in ["grab the bal", "grab the bttl", "pick up the tube"] {
        let v = grounder().ground(&c, instr, None);
        assert_eq!(v.kind(), VerdictKind::Erroneous, "{instr}: {v:#?}");
        assert!(!v.reply.contains("Taking"), "{instr}: {}", v.reply);
    }
    // "tube" is a word of its own (the lexicon knows it), not a slip for "cube" (a
    // synonym of the block, one edit away).
    // An exact word wins over a near one: "can" names the can, no correction.
    let v = grounder().ground(&s, "grab the can", None);
    assert_grasp(&s, &v, "blue can");
    assert!(!v.reply.contains("Taking"), "{}", v.reply);
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn misspelt_words_on_recorded_scenes() {
    let c2 = shared_scene("gqcnn-clutter-2");
    let c0 = shared_scene("gqcnn-clutter-0");
    grasp_taking(&c2, "give me the bananna", "banana", "bananna", "banana");
    grasp_taking(&c2, "grab the clmap", "black clamp", "clmap", "clamp");
    // Two edits in a word of 7 letters or more.
    grasp_taking(
        &c0,
        "pick up the flshligt",
        "black flashlight",
        "flshligt",
        "flashlight",
    );
    // No banana in this scene: nothing near enough either.
    let v = grounder().ground(&c0, "give me the bananna", None);
    assert_eq!(v.kind(), VerdictKind::Erroneous, "{v:#?}");
}

/// The fixture with two objects relabelled as a pair of scissors and a pen, described
/// by what they do.
fn desk() -> Scene {
    let mut c = fixture("synth-clutter-five");
    c.meta.objects[0].label = "scissors".into();
    c.meta.objects[0].attributes = vec!["red".into(), "metal".into(), "cuts paper".into()];
    c.meta.objects[1].label = "felt pen".into();
    c.meta.objects[1].attributes = vec!["blue".into(), "plastic".into(), "writes".into()];
    c
}

#[test]
fn purpose_phrases_resolve_through_what_objects_do() {
    let d = desk();
    grasp(&d, "give me something to cut with", "scissors");
    grasp(&d, "I need something for cutting", "scissors");
    grasp(&d, "hand me something to write with", "felt pen");
    grasp(&d, "something to write my name with", "felt pen");
    // The plain fixture has neither: a question, not the nearest object.
    let c = fixture("synth-clutter-five");
    for instr in ["give me something to cut with", "something to write with"] {
        let v = grounder().ground(&c, instr, None);
        assert_eq!(v.kind(), VerdictKind::Clarify, "{instr}: {v:#?}");
        assert!(v.box_px().is_none(), "{v:?}");
        assert_eq!(v.candidates().len(), 5, "{v:?}");
        assert!(
            v.reply
                .starts_with("[offline] Nothing here is labelled as something "),
            "{}",
            v.reply
        );
    }
}

#[ignore = "needs ../shared (cargo test --release -- --ignored; .ci/run runs it)"]
#[test]
fn purpose_phrases_on_recorded_scenes() {
    let scenes = [
        "gqcnn-clutter-0",
        "gqcnn-clutter-2",
        "graspnet-1billion-example",
        "gqcnn-single-object-6",
        "gqcnn-single-object-3",
    ];
    let loaded: Vec<Scene> = scenes.iter().map(|n| shared_scene(n)).collect();
    let [c0, c2, gn, opener, mallet] = &loaded[..] else {
        unreachable!()
    };
    // "hold ... together" is the clamp's function, not the pill bottle's "holds pills".
    grasp(
        c0,
        "give me something to hold these papers together",
        "black clamp",
    );
    grasp(
        c2,
        "give me something to hold these papers together",
        "black clamp",
    );
    // The can opener opens cans; the soup can is what is opened, never the tool.
    grasp(opener, "hand me something to open a can with", "can opener");
    grasp(mallet, "something to hammer a nail with", "wooden mallet");
    grasp(gn, "I need something to drill holes", "power drill");
    let ask = |s: &Scene, instr: &str| {
        let v = grounder().ground(s, instr, None);
        assert_eq!(v.kind(), VerdictKind::Clarify, "{instr}: {v:#?}");
        assert!(v.box_px().is_none(), "{instr}: {v:?}");
        assert!(v.reply.contains("Nothing here is labelled"), "{}", v.reply);
        v
    };
    let v = ask(gn, "hand me something to open a can with");
    assert!(!v.reply.contains("Grasping"), "{}", v.reply);
    let v = ask(gn, "give me something to hold these papers together");
    assert_eq!(v.candidates().len(), gn.meta.objects.len());
    ask(c0, "something to cut with");
    ask(c0, "something to write with");
    // A category that fits but does not do it: asked about, not handed over.
    let v = ask(c0, "a tool to cut with");
    assert_eq!(v.candidates(), vec![box_of(c0, "black clamp")], "{v:?}");
}

#[path = "common/shared.rs"]
mod shared;

/// An object's own name beats a synonym of another's: beside a lego brick (a block,
/// like a cube), "the cube" is the cube and "the brick" the brick; "the block" names
/// neither and asks which (the simulated UR cell's scenes have both).
#[test]
fn an_own_name_beats_a_synonym() {
    let mut s = fixture("synth-table-three");
    s.meta.objects[0].label = "cube".into();
    s.meta.objects[1].label = "lego brick".into();
    grasp(&s, "give me the cube", "cube");
    grasp(&s, "give me the brick", "lego brick");
    let v = grounder().ground(&s, "give me the block", None);
    assert_eq!(v.kind(), VerdictKind::Clarify, "{v:#?}");
}
