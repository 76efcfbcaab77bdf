//! Words for the replies: relations, directions, superlatives, ordinals, lists.

use super::grammar::{Dir, RelKind, Sup};

pub(super) fn rel_words(k: RelKind) -> &'static str {
    match k {
        RelKind::LeftOf => "left of",
        RelKind::RightOf => "right of",
        RelKind::Above => "above",
        RelKind::Below => "below",
        RelKind::Behind => "behind",
        RelKind::InFrontOf => "in front of",
        RelKind::Near => "next to",
        RelKind::Between => "between",
    }
}

pub(super) fn dirs_words(d: &[Dir]) -> String {
    d.iter()
        .map(|d| match d {
            Dir::Left => "left",
            Dir::Right => "right",
            Dir::Top => "top",
            Dir::Bottom => "bottom",
            Dir::Center => "centre",
            Dir::Front => "front",
            Dir::Back => "back",
            Dir::Nearest => "nearest",
            Dir::Farthest => "farthest",
        })
        .collect::<Vec<_>>()
        .join(" ")
}

pub(super) fn sup_word(s: Sup) -> &'static str {
    match s {
        Sup::Largest => "largest",
        Sup::Smallest => "smallest",
        Sup::Longest => "longest",
        Sup::Shortest => "shortest",
        Sup::Tallest => "tallest",
        Sup::Widest => "widest",
        Sup::Thinnest => "thinnest",
    }
}

pub(super) fn ordinal_word(k: usize) -> String {
    match k {
        1 => "first".into(),
        2 => "second".into(),
        3 => "third".into(),
        4 => "fourth".into(),
        5 => "fifth".into(),
        k => format!("{k}th"),
    }
}

pub(super) fn join_with(items: &[String], word: &str) -> String {
    match items {
        [] => String::new(),
        [a] => a.clone(),
        [rest @ .., last] => format!("{} {word} {last}", rest.join(", ")),
    }
}

pub(super) fn join_and(items: &[String]) -> String {
    join_with(items, "and")
}

pub(super) fn join_or(items: &[String]) -> String {
    join_with(items, "or")
}

/// Where a point `(x, y)` lies in a `w` x `h` image, by thirds: "on the left", "at the
/// top right", "in the centre".
pub(super) fn place_in_image(x: f64, y: f64, w: u32, h: u32) -> String {
    let across = ["left", "centre", "right"][((3.0 * x / w as f64).max(0.0) as usize).min(2)];
    let down = ["top", "middle", "bottom"][((3.0 * y / h as f64).max(0.0) as usize).min(2)];
    match (down, across) {
        ("middle", "centre") => "in the centre".into(),
        ("middle", a) => format!("on the {a}"),
        (d, "centre") => format!("at the {d}"),
        (d, a) => format!("at the {d} {a}"),
    }
}
