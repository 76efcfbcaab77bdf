//! Spelling slips in object words: "bananna", "mustrad", "clmap". When the target's
//! word matches no object of the scene exactly, it is compared with every object's
//! name words and their synonyms as written, by optimal-string-alignment distance
//! (`strsim::osa_distance`: an insertion, deletion, substitution or swap of two
//! neighbouring letters is one edit), and taken as the nearest one within the edits
//! its length allows. The reply then says which word it took.

use super::lexicon::{known_noun, stem, synonym_words_of};
use super::vocab::ObjVocab;

/// Edits allowed for a typed word of `len` letters: none under 4 (one change turns
/// "cup" into "cap" and "bag" into "bar": too many real words lie one edit apart), 1 for
/// 4 to 6 letters, 2 from 7 letters on ("bananna" is 1 from banana, "elefant" 2 from
/// elephant).
pub(super) fn edits_allowed(len: usize) -> usize {
    match len {
        0..=3 => 0,
        4..=6 => 1,
        _ => 2,
    }
}

/// A word taken for what was typed.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Correction {
    /// As typed ("bananna").
    pub typed: String,
    /// The word taken, as written ("banana").
    pub taken: String,
}

impl Correction {
    /// The stem the rest of the grounder looks the taken word up by.
    pub(super) fn stem(&self) -> String {
        stem(&self.taken)
    }
}

/// The name word or synonym of the objects `vocab` nearest to `typed`, within the
/// edits its length allows; `None` when there is none, when two different words are
/// equally near, or when `typed` is itself an object word the lexicon knows (a real
/// word that is not in the scene is no slip: "cup" stays cup).
pub(super) fn correct<'a>(
    typed: &str,
    vocab: impl IntoIterator<Item = &'a ObjVocab>,
) -> Option<Correction> {
    let allowed = edits_allowed(typed.chars().count());
    if allowed == 0 || known_noun(&stem(typed)) {
        return None;
    }
    let mut best: Option<(usize, String)> = None;
    let mut tied = false;
    for v in vocab {
        for name in &v.name_words {
            let written = std::iter::once(name.as_str()).chain(synonym_words_of(&stem(name)));
            for w in written {
                let d = strsim::osa_distance(typed, w);
                if d == 0 || d > allowed {
                    continue;
                }
                match &best {
                    Some((bd, bw)) if d == *bd && bw != w => tied = true,
                    Some((bd, _)) if d >= *bd => {}
                    _ => {
                        best = Some((d, w.to_string()));
                        tied = false;
                    }
                }
            }
        }
    }
    match best {
        Some((_, taken)) if !tied => Some(Correction {
            typed: typed.to_string(),
            taken,
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allowed_edits_grow_with_the_word() {
        assert_eq!(edits_allowed(3), 0);
        assert_eq!(edits_allowed(4), 1);
        assert_eq!(edits_allowed(6), 1);
        assert_eq!(edits_allowed(7), 2);
        // A swap of two letters is one edit.
        assert_eq!(strsim::osa_distance("clmap", "clamp"), 1);
    }
}
