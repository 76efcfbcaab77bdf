//! Instruction text -> tokens: lowercase, apostrophes dropped, aliases folded,
//! stemmed, numbered by clause; "can" as a verb and "light" / "dark" before a colour
//! are marked with a trailing `!` so no noun or lamp is read from them.

use super::lexicon::{alias, is_colour, stem, words};

#[derive(Debug, Clone)]
pub(super) struct Tok {
    /// Lowercase, aliased; "can" used as a verb becomes "can!".
    pub raw: String,
    pub stem: String,
    pub clause: usize,
}

pub(super) fn tokenize(text: &str) -> Vec<Tok> {
    let mut out: Vec<Tok> = Vec::new();
    let mut clause = 0usize;
    let mut word = String::new();
    let lower = text.to_lowercase().replace(['\u{2019}', '\''], "");
    let push = |w: &mut String, clause: usize, out: &mut Vec<Tok>| {
        if !w.is_empty() {
            let raw = alias(w).to_string();
            out.push(Tok {
                stem: stem(&raw),
                raw,
                clause,
            });
            w.clear();
        }
    };
    for ch in lower.chars() {
        if ch.is_alphanumeric() {
            word.push(ch);
        } else {
            push(&mut word, clause, &mut out);
            if matches!(ch, ',' | '.' | ';' | '!' | '?' | ':') {
                clause += 1;
            }
        }
    }
    push(&mut word, clause, &mut out);
    // "can" as a verb ("that can hold water", "can you ...").
    let w = words();
    for i in 0..out.len() {
        if out[i].raw != "can" {
            continue;
        }
        let prev = i.checked_sub(1).map(|j| out[j].raw.as_str());
        let next = out.get(i + 1).map(|t| t.raw.as_str());
        let modal = prev.is_none_or(|p| w.can_subjects.has(p))
            || next.is_some_and(|n| {
                w.can_subjects.has(n) || w.grasp_verbs.has(n) || w.can_verbs.has(n)
            });
        if modal {
            out[i].raw = "can!".into();
            out[i].stem = "can!".into();
        }
    }
    // "light blue": a shade, not a lamp.
    let n = out.len();
    for i in 0..n.saturating_sub(1) {
        if (out[i].raw == "light" || out[i].raw == "dark") && is_colour(&out[i + 1].raw) {
            let shade = out[i].raw.clone();
            out[i].raw = format!("{shade}!");
            out[i].stem = out[i].raw.clone();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn can_as_verb_is_not_a_can() {
        let t = tokenize("something that can hold water");
        assert!(t.iter().any(|t| t.raw == "can!"));
        let t = tokenize("grab the can");
        assert!(t.iter().any(|t| t.raw == "can"));
    }
}
