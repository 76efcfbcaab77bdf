//! The word tables ([`lexicon.toml`](lexicon.toml), embedded in the binary) and the
//! lookups on them: aliases, stemming, colour / material / generic words, synonyms,
//! and the category and function words that cover object nouns.

use std::collections::HashMap;
use std::sync::LazyLock;

use serde::Deserialize;

/// The lexicon as written; `include_str!` so an installed binary needs no source tree.
const LEXICON_TOML: &str = include_str!("lexicon.toml");

/// A list of words, looked up by membership only.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(transparent)]
pub(super) struct WordList(Vec<String>);

impl WordList {
    pub(super) fn has(&self, word: &str) -> bool {
        self.0.iter().any(|w| w == word)
    }
    pub(super) fn iter(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(String::as_str)
    }
}

/// A row of a table that relates words to the object words they cover.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct HypernymRow {
    words: Vec<String>,
    covers: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct FunctionRow {
    words: Vec<String>,
    call_for: Vec<String>,
}

/// Words that tell an instruction that is no grasp request.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SmalltalkWords {
    pub identity_phrases: Vec<String>,
    pub greetings: WordList,
    pub greeting_phrases: Vec<String>,
    pub thanks: WordList,
    pub thanks_phrases: Vec<String>,
    pub question_starts: WordList,
    pub fillers: WordList,
    pub vague_words: WordList,
}

/// The tables of `lexicon.toml` as written (not stemmed); comments there say what
/// each is for.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Words {
    pub stop: WordList,
    pub grasp_verbs: WordList,
    pub non_grasp_verbs: WordList,
    pub generic: WordList,
    pub scene_words: WordList,
    pub colours: WordList,
    pub materials: WordList,
    keep_form: WordList,
    pub np_end: WordList,
    pub other_words: WordList,
    pub verb_particles: WordList,
    pub describe_skip: WordList,
    pub attribute_skip: WordList,
    pub can_subjects: WordList,
    pub can_verbs: WordList,
    extra_nouns: Vec<String>,
    synonyms: Vec<Vec<String>>,
    aliases: HashMap<String, String>,
    near_colours: HashMap<String, WordList>,
    pub smalltalk: SmalltalkWords,
    hypernyms: Vec<HypernymRow>,
    functions: Vec<FunctionRow>,
}

impl Words {
    fn parse(text: &str) -> Result<Words, toml::de::Error> {
        toml::from_str(text)
    }

    /// Whether an object of colour `object` matches an instruction's `wanted` colour
    /// closely enough ("teal" for "green").
    pub(super) fn near_colour(&self, object: &str, wanted: &str) -> bool {
        self.near_colours
            .get(object)
            .is_some_and(|near| near.has(wanted))
    }
}

/// The raw word tables, parsed on first use.
pub(super) fn words() -> &'static Words {
    static WORDS: LazyLock<Words> = LazyLock::new(|| {
        // `lexicon_parses` below guarantees this for the embedded file.
        Words::parse(LEXICON_TOML).expect("src/vlm/offline/lexicon.toml parses")
    });
    &WORDS
}

/// The noun-relating tables with every word stemmed, so lookups by stem match.
pub(super) struct Lexicon {
    pub synonyms: Vec<Vec<String>>,
    pub hypernyms: Vec<(Vec<String>, Vec<String>)>,
    pub functions: Vec<(Vec<String>, Vec<String>)>,
    /// Stems of `extra_nouns`.
    pub extra_nouns: Vec<String>,
}

pub(super) fn lexicon() -> &'static Lexicon {
    static LEX: LazyLock<Lexicon> = LazyLock::new(|| {
        let w = words();
        let st = |ws: &[String]| ws.iter().map(|w| stem(w)).collect::<Vec<_>>();
        Lexicon {
            synonyms: w.synonyms.iter().map(|g| st(g)).collect(),
            hypernyms: w
                .hypernyms
                .iter()
                .map(|r| (st(&r.words), st(&r.covers)))
                .collect(),
            functions: w
                .functions
                .iter()
                .map(|r| (st(&r.words), st(&r.call_for)))
                .collect(),
            extra_nouns: st(&w.extra_nouns),
        }
    });
    &LEX
}

pub(super) fn alias(w: &str) -> &str {
    words().aliases.get(w).map(String::as_str).unwrap_or(w)
}

/// Folds spelling variants, plurals and -ing / -ed endings, so both sides of a
/// comparison reduce the same way ("pills" = "pill", "bathing" = "bath").
pub(super) fn stem(word: &str) -> String {
    let w = alias(word);
    if words().keep_form.has(w) || w.len() <= 3 {
        return w.to_string();
    }
    let mut s = w.to_string();
    if s.ends_with("ies") && s.len() > 4 {
        s.truncate(s.len() - 3);
        s.push('y');
    } else if ["ches", "shes", "xes", "sses", "zes", "oes"]
        .iter()
        .any(|e| s.ends_with(e))
    {
        s.truncate(s.len() - 2);
    } else if s.ends_with('s') && !s.ends_with("ss") && !s.ends_with("us") && !s.ends_with("is") {
        s.truncate(s.len() - 1);
    }
    let undouble = |s: &mut String| {
        let b = s.as_bytes();
        let n = b.len();
        if n >= 2 && b[n - 1] == b[n - 2] && !matches!(b[n - 1], b'l' | b's' | b'e' | b'o') {
            s.truncate(n - 1);
        }
    };
    if s.ends_with("ing") && s.len() > 5 {
        s.truncate(s.len() - 3);
        undouble(&mut s);
    } else if s.ends_with("ed") && s.len() > 4 {
        s.truncate(s.len() - 2);
        undouble(&mut s);
    }
    if s.ends_with('e') && s.len() > 4 {
        s.truncate(s.len() - 1);
    }
    s
}

pub(super) fn is_colour(raw: &str) -> bool {
    words().colours.has(alias(raw))
}

pub(super) fn is_material(raw: &str) -> bool {
    words().materials.has(alias(raw))
}

pub(super) fn is_generic(raw: &str) -> bool {
    words().generic.has(raw)
}

pub(super) fn is_stop(raw: &str) -> bool {
    words().stop.has(raw)
}

/// The words as written of every synonym group that holds the stem `w` (for spelling
/// correction, which compares what was typed with written words).
pub(super) fn synonym_words_of(w: &str) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for (stems, written) in lexicon().synonyms.iter().zip(&words().synonyms) {
        if stems.iter().any(|x| x == w) {
            out.extend(written.iter().map(String::as_str));
        }
    }
    out
}

/// Every stem the lexicon relates to `w` by synonymy (including `w`).
pub(super) fn synonyms_of(w: &str) -> Vec<&'static str> {
    let mut out: Vec<&'static str> = Vec::new();
    for g in &lexicon().synonyms {
        if g.iter().any(|x| x == w) {
            out.extend(g.iter().map(|s| s.as_str()));
        }
    }
    out
}

pub(super) fn related(table: &'static [(Vec<String>, Vec<String>)], w: &str) -> Vec<&'static str> {
    let mut out = Vec::new();
    for (keys, targets) in table {
        if keys.iter().any(|k| k == w) {
            out.extend(targets.iter().map(|s| s.as_str()));
        }
    }
    out
}

/// A noun the lexicon knows as an object (so "the banana" is a request even without
/// a verb, and an erroneous one where there is no banana).
pub(super) fn known_noun(word: &str) -> bool {
    let lex = lexicon();
    lex.synonyms.iter().any(|g| g.iter().any(|w| w == word))
        || lex
            .hypernyms
            .iter()
            .any(|(k, t)| k.iter().chain(t).any(|w| w == word))
        || lex.extra_nouns.iter().any(|w| w == word)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lexicon_parses() {
        let w = Words::parse(LEXICON_TOML).unwrap_or_else(|e| panic!("lexicon.toml: {e}"));
        assert!(w.stop.has("the") && w.grasp_verbs.has("grasp"));
        assert_eq!(alias("gray"), "grey");
        assert!(w.near_colour("teal", "green"));
        assert!(!lexicon().synonyms.is_empty());
    }

    #[test]
    fn stems_fold_both_sides_alike() {
        assert_eq!(stem("pills"), stem("pill"));
        assert_eq!(stem("bathing"), stem("bath"));
        assert_eq!(stem("boxes"), stem("box"));
        assert_eq!(stem("capped"), "cap");
        assert_eq!(stem("scissors"), "scissors");
        assert_eq!(stem("batteries"), "battery");
        assert_eq!(stem("red"), "red");
    }
}
