//! Grounding on a frame without labels (issue 30, part 2): the objects found from its
//! depth and colour ([`crate::objects`]) stand in for labelled ones, named by what can
//! be seen of them: "red object (mark 3)" with the attributes red, its shape words and
//! its mark. The usual resolution then reads colour, size, height, place, order,
//! relations and follow-ups; this module adds what only marks have:
//!
//! - a mark number ("3", "number 3", "grab mark 3") picks that mark;
//! - a kind of object ("the banana", "something to drink from") is never guessed: no
//!   model can tell kinds apart here, so the reply says so and asks, listing the marks
//!   with their colour and place;
//! - in a relation ("next to the blue box") the kind is dropped and the colour, size
//!   and shape words kept.

use super::grammar::{Np, Parsed};
use super::lexicon::{is_colour, is_generic, is_stop, words};
use super::tokenize::Tok;
use super::wording::place_in_image;
use crate::objects::{FoundObject, Shape};
use crate::scene::SceneObject;
use crate::vlm::{Verdict, VerdictBody};

/// The words a shape answers to (adjectives only: a noun such as "ball" names a kind).
pub(super) fn shape_words(shape: Shape) -> &'static [&'static str] {
    match shape {
        Shape::Round => &["round", "spherical", "circular", "rounded"],
        Shape::Cylindrical => &["cylindrical", "tubular", "upright"],
        Shape::Elongated => &["elongated", "oblong", "stretched"],
        Shape::Flat => &["flat", "low"],
        Shape::BoxLike => &[
            "boxy",
            "square",
            "rectangular",
            "cuboid",
            "angular",
            "cubic",
        ],
    }
}

/// Every shape adjective, of any shape.
fn is_shape_word(w: &str) -> bool {
    [
        Shape::Round,
        Shape::Cylindrical,
        Shape::Elongated,
        Shape::Flat,
        Shape::BoxLike,
    ]
    .iter()
    .any(|s| shape_words(*s).contains(&w))
        || w.ends_with("shaped")
}

/// The label a mark is resolved under: "red object (mark 3)".
pub(super) fn mark_label(o: &FoundObject) -> String {
    format!("{} object (mark {})", o.colour, o.mark)
}

/// The marks as scene objects: label, attributes (colour, shape words, "mark N"), box.
pub(super) fn mark_objects(found: &[FoundObject]) -> Vec<SceneObject> {
    found
        .iter()
        .map(|o| {
            let mut attributes = vec![o.colour.to_string()];
            attributes.extend(shape_words(o.shape).iter().map(|w| w.to_string()));
            SceneObject {
                id: o.mark as u32,
                label: mark_label(o),
                attributes,
                bbox: o.box_px,
            }
        })
        .collect()
}

/// A mark number said alone or with a grasp verb and a mark word: "3", "number 3",
/// "grab mark 3", "the 2nd object"... is not one (an ordinal). `None` when the words
/// say anything else too.
pub(super) fn said_mark_number(toks: &[Tok]) -> Option<usize> {
    const MARK_WORDS: &[&str] = &[
        "number", "no", "mark", "marker", "nr", "num", "please", "up",
    ];
    let mut number = None;
    for t in toks {
        let r = t.raw.as_str();
        if let Ok(n) = r.parse::<usize>() {
            if number.is_some() {
                return None;
            }
            number = Some(n);
        } else if !(MARK_WORDS.contains(&r)
            || is_stop(r)
            || is_generic(r)
            || words().grasp_verbs.has(r))
        {
            return None;
        }
    }
    number
}

/// The kind of object `np` names, when it names one: a head noun that is neither a
/// number, a mark word, a colour nor a shape word.
pub(super) fn named_kind(np: &Np) -> Option<String> {
    let head = np.head_raw.as_deref()?;
    let plain = head.parse::<usize>().is_ok()
        || ["mark", "number", "marker"].contains(&head)
        || is_colour(head)
        || is_shape_word(head)
        || is_generic(head);
    (!plain).then(|| np.describe())
}

/// Relations name their reference objects by colour, size and shape only.
pub(super) fn drop_kinds_in_relations(p: &mut Parsed) -> Vec<String> {
    let mut notes = Vec::new();
    for rel in &mut p.relations {
        for np in &mut rel.refs {
            if let Some(kind) = named_kind(np) {
                notes.push(format!(
                    "'{kind}' read by what can be seen of it (no model to tell kinds apart)"
                ));
                np.head = None;
                np.head_raw = None;
            }
        }
    }
    notes
}

/// Where a mark is: "on the left", "at the top right", from its box centre.
pub(super) fn mark_place(o: &FoundObject, width: u32, height: u32) -> String {
    let (x, y) = (
        (o.box_px.x1 + o.box_px.x2) as f64 / 2.0,
        (o.box_px.y1 + o.box_px.y2) as f64 / 2.0,
    );
    place_in_image(x, y, width, height)
}

/// The marks as a list for a reply: "1 red at the top left, 2 white in the centre".
pub(super) fn list_marks(found: &[FoundObject], width: u32, height: u32) -> String {
    found
        .iter()
        .map(|o| format!("{} {} {}", o.mark, o.colour, mark_place(o, width, height)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A kind of object asked for where nothing can tell kinds apart: a question listing
/// the marks, every one a candidate (so a number, a colour or a place answers it).
pub(super) fn cannot_tell_kinds(
    found: &[FoundObject],
    what: &str,
    width: u32,
    height: u32,
) -> Verdict {
    Verdict {
        body: VerdictBody::Clarify {
            target: Some(what.to_string()),
            candidates: found.iter().map(|o| o.box_px).collect(),
        },
        reply: format!(
            "[offline] This frame has no labels, and without a model server I cannot tell kinds of object apart, so I will not guess which is {}. I see {} object{}: {}. Which number do you mean? You can also say a colour, a size, a shape or a place.",
            with_article(what),
            found.len(),
            if found.len() == 1 { "" } else { "s" },
            list_marks(found, width, height)
        ),
        note: Some(format!(
            "offline grounder on marks: '{what}' names a kind of object, which cannot be seen without a model"
        )),
    }
}

fn with_article(what: &str) -> String {
    if what.starts_with("the ")
        || what.starts_with("something")
        || what.starts_with("anything")
        || what.starts_with("a ")
        || what.starts_with("an ")
    {
        what.to_string()
    } else {
        format!("the {what}")
    }
}
