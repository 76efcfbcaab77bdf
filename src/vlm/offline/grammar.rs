//! The parse of an instruction: the target noun phrase and its modifiers, place words
//! (directions, relations to other objects), superlatives, ordinals, "other", and the
//! soft context words of other clauses and the purpose phrase ("something *to cut
//! with*").

use super::lexicon::{alias, is_colour, is_generic, is_material, is_stop, lexicon, related, words};
use super::tokenize::Tok;

/// A place word: a side or corner of the image, or a depth order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Dir {
    Left,
    Right,
    Top,
    Bottom,
    Center,
    Front,
    Back,
    Nearest,
    Farthest,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Sup {
    Largest,
    Smallest,
    Longest,
    Shortest,
    Tallest,
    Widest,
    Thinnest,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum RelKind {
    LeftOf,
    RightOf,
    Above,
    Below,
    Behind,
    InFrontOf,
    Near,
    Between,
}

/// A noun phrase: head noun (None = generic), modifiers, hard colour/material groups.
#[derive(Debug, Clone, Default)]
pub(super) struct Np {
    pub(super) head: Option<String>,
    pub(super) head_raw: Option<String>,
    pub(super) modifiers: Vec<String>,
    /// Each group is "any of" (from "red or blue"); all groups must hold.
    pub(super) colours: Vec<Vec<String>>,
    pub(super) materials: Vec<Vec<String>>,
    /// "it" / "that one": the previous target.
    pub(super) pronoun: bool,
    pub(super) words: Vec<String>,
}

impl Np {
    pub(super) fn is_empty(&self) -> bool {
        self.head.is_none()
            && self.modifiers.is_empty()
            && self.colours.is_empty()
            && self.materials.is_empty()
    }
    pub(super) fn describe(&self) -> String {
        let w: Vec<&str> = self
            .words
            .iter()
            .map(|s| s.as_str())
            .filter(|w| !words().describe_skip.has(w))
            .collect();
        if w.is_empty() {
            "that".into()
        } else {
            w.join(" ")
        }
    }
}

#[derive(Debug, Clone)]
pub(super) struct Relation {
    pub(super) kind: RelKind,
    pub(super) refs: Vec<Np>,
}

/// What the target is for: "something *to hold these papers together*", "a tool *to
/// cut with*", "something *for cutting*". The words after `to` / `for` in the main
/// clause, up to a preposition that ends the phrase.
#[derive(Debug, Clone, Default)]
pub(super) struct Purpose {
    /// As typed, for the reply ("to cut with").
    pub(super) raw: String,
    /// Stems of its content words, the verb first ("hold", "paper", "together").
    pub(super) words: Vec<String>,
}

/// Prepositions that end a purpose phrase: "to cut *with*", "to pour my cereal *into*",
/// "to make holes *in* the wall".
const PURPOSE_END: &[&str] = &["with", "from", "into", "in", "on", "onto", "at", "inside"];

impl Purpose {
    /// (function words, other nouns). A function word says what the object must do:
    /// the verb, with its particle when the lexicon knows the pair ("hold together"),
    /// and any word of the function table ("holes", "water", "cereal"). The other
    /// nouns are what is acted on ("a *can*" in "to open a can with"): they can add to
    /// an object that does the function, never choose one by themselves.
    pub(super) fn split(&self) -> (Vec<String>, Vec<String>) {
        let functions = &lexicon().functions;
        let is_function = |w: &str| !related(functions, w).is_empty();
        let mut words = self.words.clone();
        let mut keys = Vec::new();
        if words.len() >= 2 {
            let phrase = format!("{} {}", words[0], words[words.len() - 1]);
            if is_function(&phrase) {
                keys.push(phrase);
                words.pop();
                words.remove(0);
            }
        }
        if keys.is_empty() && !words.is_empty() {
            keys.push(words.remove(0));
        }
        let (more, nouns): (Vec<String>, Vec<String>) =
            words.into_iter().partition(|w| is_function(w));
        keys.extend(more);
        (keys, nouns)
    }
}

/// The purpose phrase starting at `toks[at]` (`to` or `for`), and the index after it;
/// `None` when nothing but stop words follows ("next *to* the box" is a relation).
fn read_purpose(toks: &[Tok], at: usize) -> Option<(Purpose, usize)> {
    let clause = toks[at].clause;
    let mut raw = vec![toks[at].raw.clone()];
    let mut words = Vec::new();
    let mut i = at + 1;
    while i < toks.len() && toks[i].clause == clause {
        let r = toks[i].raw.as_str();
        if PURPOSE_END.contains(&r) && !words.is_empty() {
            // "to cut with" ends the instruction: the preposition is part of it.
            if toks.get(i + 1).is_none_or(|t| t.clause != clause) {
                raw.push(r.to_string());
                i += 1;
            }
            break;
        }
        raw.push(r.to_string());
        if !is_stop(r) && !r.ends_with('!') && !is_generic(r) && !is_colour(r) && !is_material(r) {
            words.push(toks[i].stem.clone());
        }
        i += 1;
    }
    (!words.is_empty()).then(|| {
        (
            Purpose {
                raw: raw.join(" "),
                words,
            },
            i,
        )
    })
}

#[derive(Debug, Clone, Default)]
pub(super) struct Parsed {
    pub(super) has_verb: bool,
    pub(super) target: Np,
    /// Soft words: other clauses, and words of the main clause outside the target
    /// phrase and the purpose phrase.
    pub(super) context: Vec<String>,
    pub(super) purpose: Option<Purpose>,
    pub(super) dirs: Vec<Dir>,
    pub(super) superlatives: Vec<Sup>,
    /// Plain size adjectives ("small"), used only to break remaining ties.
    pub(super) size_hints: Vec<Sup>,
    pub(super) relations: Vec<Relation>,
    pub(super) other: bool,
    pub(super) ordinal: Option<Ordinal>,
    /// Content words anywhere (not stop words), for the irrelevance check.
    pub(super) content: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Ordinal {
    Nth(usize),
    Last,
}

fn sup_of(raw: &str) -> Option<(Sup, bool)> {
    Some(match raw {
        "largest" | "biggest" | "hugest" | "greatest" => (Sup::Largest, true),
        "big" | "large" | "huge" | "bigger" | "larger" => (Sup::Largest, false),
        "smallest" | "tiniest" | "littlest" => (Sup::Smallest, true),
        "small" | "tiny" | "little" | "smaller" | "mini" => (Sup::Smallest, false),
        "longest" => (Sup::Longest, true),
        "long" | "longer" => (Sup::Longest, false),
        "shortest" => (Sup::Shortest, true),
        "short" | "shorter" => (Sup::Shortest, false),
        "tallest" | "highest" => (Sup::Tallest, true),
        "tall" | "taller" | "high" => (Sup::Tallest, false),
        "widest" | "fattest" => (Sup::Widest, true),
        "wide" | "fat" => (Sup::Widest, false),
        "thinnest" | "narrowest" | "slimmest" => (Sup::Thinnest, true),
        "thin" | "narrow" | "slim" | "skinny" => (Sup::Thinnest, false),
        _ => return None,
    })
}

fn dir_of(raw: &str) -> Option<Dir> {
    Some(match raw {
        "left" => Dir::Left,
        "right" => Dir::Right,
        "top" => Dir::Top,
        "bottom" => Dir::Bottom,
        "center" => Dir::Center,
        "front" => Dir::Front,
        "back" | "behind" => Dir::Back,
        "nearest" => Dir::Nearest,
        "farthest" => Dir::Farthest,
        _ => return None,
    })
}

fn ordinal_of(raw: &str) -> Option<Ordinal> {
    Some(match raw {
        "first" | "1st" => Ordinal::Nth(0),
        "second" | "2nd" => Ordinal::Nth(1),
        "third" | "3rd" => Ordinal::Nth(2),
        "fourth" | "4th" => Ordinal::Nth(3),
        "fifth" | "5th" => Ordinal::Nth(4),
        "last" => Ordinal::Last,
        _ => return None,
    })
}

/// Reads a noun phrase from `i` up to an NP-ending word; returns it and the next index.
fn read_np(toks: &[Tok], mut i: usize, stop_at_and: bool) -> (Np, usize) {
    let mut np = Np::default();
    let mut seq: Vec<(String, String, bool)> = Vec::new(); // (raw, stem, generic)
    let clause = toks.get(i).map(|t| t.clause);
    let mut pending_or = false;
    while i < toks.len() && Some(toks[i].clause) == clause {
        let t = &toks[i];
        let r = t.raw.as_str();
        if r == "or" && (!np.colours.is_empty() || !np.materials.is_empty()) {
            pending_or = true;
            i += 1;
            continue;
        }
        if r == "and" && !stop_at_and {
            i += 1;
            continue;
        }
        if words().np_end.has(r) && !seq.is_empty() || (r == "and" && stop_at_and) {
            break;
        }
        if words().np_end.has(r) && !["that", "which", "who"].contains(&r) {
            // Nothing read yet: skip leading prepositions ("to the left of").
            if r == "of" || r == "to" || r == "the" {
                i += 1;
                continue;
            }
            break;
        }
        np.words.push(r.to_string());
        if r == "it" || r == "that" || r == "this" || r == "them" {
            np.pronoun = true;
        } else if is_colour(r) || is_material(r) {
            let group = if is_colour(r) {
                &mut np.colours
            } else {
                &mut np.materials
            };
            let v = alias(r).to_string();
            match (pending_or, group.last_mut()) {
                (true, Some(g)) => g.push(v),
                _ => group.push(vec![v]),
            }
            pending_or = false;
        } else if dir_of(r).is_some() || sup_of(r).is_some() || ordinal_of(r).is_some() {
            // handled by the caller's scan
        } else if words().other_words.has(r) {
        } else if is_generic(r) {
            seq.push((r.to_string(), t.stem.clone(), true));
        } else if !is_stop(r) && !r.ends_with('!') {
            seq.push((r.to_string(), t.stem.clone(), false));
        }
        i += 1;
    }
    if let Some((raw, st, false)) = seq.last().cloned() {
        np.head = Some(st);
        np.head_raw = Some(raw);
        seq.pop();
    }
    np.modifiers = seq
        .into_iter()
        .filter(|(_, _, g)| !g)
        .map(|(_, s, _)| s)
        .collect();
    (np, i)
}

pub(super) fn parse(toks: &[Tok]) -> Parsed {
    let mut p = Parsed::default();
    let raws: Vec<&str> = toks.iter().map(|t| t.raw.as_str()).collect();
    let is_verb = |i: usize| {
        let r = raws[i];
        if r == "like" {
            return i > 0 && (raws[i - 1] == "would" || raws[i - 1] == "id");
        }
        words().grasp_verbs.has(r)
    };
    let verb = (0..toks.len()).rev().find(|&i| is_verb(i));
    p.has_verb = verb.is_some();
    let main_clause = match verb {
        Some(v) => toks[v].clause,
        None => toks
            .iter()
            .rev()
            .find(|t| !is_stop(&t.raw))
            .map(|t| t.clause)
            .unwrap_or(0),
    };
    let mut start = match verb {
        Some(v) => v + 1,
        None => toks
            .iter()
            .position(|t| t.clause == main_clause)
            .unwrap_or(0),
    };
    // Particles after the verb.
    while start < toks.len()
        && toks[start].clause == main_clause
        && words().verb_particles.has(raws[start])
    {
        start += 1;
    }
    for t in toks {
        if !is_stop(&t.raw) && !t.raw.ends_with('!') {
            p.content.push(t.raw.clone());
        }
    }

    // Scan the whole instruction for place words, superlatives, follow-up words.
    let mut consumed = vec![false; toks.len()];
    let mut i = 0;
    while i < toks.len() {
        let r = raws[i];
        let next = raws.get(i + 1).copied();
        let rel = match r {
            "between" => Some((RelKind::Between, i + 1)),
            "left" if next == Some("of") => Some((RelKind::LeftOf, i + 2)),
            "right" if next == Some("of") => Some((RelKind::RightOf, i + 2)),
            "next" | "close" | "nearest" if next == Some("to") => Some((RelKind::Near, i + 2)),
            "beside" | "besides" | "near" | "nearby" => Some((RelKind::Near, i + 1)),
            "behind" => Some((RelKind::Behind, i + 1)),
            "front" if next == Some("of") => Some((RelKind::InFrontOf, i + 2)),
            "above" | "over" => Some((RelKind::Above, i + 1)),
            "below" | "under" | "underneath" | "beneath" => Some((RelKind::Below, i + 1)),
            "top" if next == Some("of") => Some((RelKind::Above, i + 2)),
            "bottom" if next == Some("of") => Some((RelKind::Below, i + 2)),
            _ => None,
        };
        if let Some((kind, from)) = rel {
            let (np1, mut j) = read_np(toks, from, kind == RelKind::Between);
            let mut refs = vec![np1];
            if kind == RelKind::Between && raws.get(j) == Some(&"and") {
                let (np2, k) = read_np(toks, j + 1, false);
                refs.push(np2);
                j = k;
            }
            let scene_ref = refs.iter().all(|n| {
                n.head_raw
                    .as_deref()
                    .is_some_and(|h| words().scene_words.has(h))
                    || (n.is_empty() && !n.pronoun)
            });
            for c in consumed.iter_mut().take(j).skip(i) {
                *c = true;
            }
            if scene_ref {
                // "top of the picture", "closest to me", "behind" alone: a place.
                let d = match kind {
                    RelKind::LeftOf => Some(Dir::Left),
                    RelKind::RightOf => Some(Dir::Right),
                    RelKind::Above => Some(Dir::Top),
                    RelKind::Below => Some(Dir::Bottom),
                    RelKind::Behind => Some(Dir::Back),
                    RelKind::InFrontOf => Some(Dir::Front),
                    RelKind::Near => Some(Dir::Nearest),
                    RelKind::Between => None,
                };
                p.dirs.extend(d);
                // "top of ..." / "bottom of ..." / "left of ..." scanned words.
            } else {
                p.relations.push(Relation { kind, refs });
            }
            i = j.max(i + 1);
            continue;
        }
        if let Some(d) = dir_of(r) {
            // "back" as in "bring it back" is no place.
            let is_place = !(r == "back" && i > 0 && is_verb(i - 1));
            if is_place {
                p.dirs.push(d);
            }
            consumed[i] = true;
        } else if let Some((s, strict)) = sup_of(r) {
            if strict {
                p.superlatives.push(s);
                consumed[i] = true;
            } else {
                p.size_hints.push(s);
            }
        } else if let Some(o) = ordinal_of(r) {
            p.ordinal = Some(o);
            consumed[i] = true;
        } else if words().other_words.has(r) {
            p.other = true;
            consumed[i] = true;
        }
        i += 1;
    }

    // The target phrase, then "with ..." words, then the rest as context.
    let kept: Vec<Tok> = toks
        .iter()
        .zip(&consumed)
        .filter(|(_, c)| !**c)
        .map(|(t, _)| t.clone())
        .collect();
    let kept_start = toks
        .iter()
        .zip(&consumed)
        .take(start)
        .filter(|(_, c)| !**c)
        .count();
    let (target, mut j) = read_np(&kept, kept_start, false);
    p.target = target;
    let mut in_with = false;
    while j < kept.len() {
        let t = &kept[j];
        let r = t.raw.as_str();
        if t.clause != main_clause {
            if !is_stop(r) && !r.ends_with('!') && !is_generic(r) {
                p.context.push(t.stem.clone());
            }
            j += 1;
            continue;
        }
        if (r == "to" || r == "for")
            && p.purpose.is_none()
            && let Some((purpose, next)) = read_purpose(&kept, j)
        {
            p.purpose = Some(purpose);
            in_with = false;
            j = next;
            continue;
        }
        if r == "with" {
            in_with = true;
        } else if words().np_end.has(r) && r != "and" && r != "or" {
            in_with = false;
        }
        if is_colour(r) || is_material(r) {
            let group = if is_colour(r) {
                &mut p.target.colours
            } else {
                &mut p.target.materials
            };
            let v = alias(r).to_string();
            let prev_or = j > 0 && kept[j - 1].raw == "or";
            match (prev_or, group.last_mut()) {
                (true, Some(g)) => g.push(v),
                _ => group.push(vec![v]),
            }
        } else if !is_stop(r) && !r.ends_with('!') && !is_generic(r) {
            if in_with {
                p.target.modifiers.push(t.stem.clone());
            } else {
                p.context.push(t.stem.clone());
            }
        }
        j += 1;
    }
    // Words of other clauses before the target phrase.
    for t in kept.iter().take(kept_start) {
        let r = t.raw.as_str();
        if !is_stop(r) && !r.ends_with('!') && !is_generic(r) && !words().grasp_verbs.has(r) {
            p.context.push(t.stem.clone());
        }
    }
    p
}
