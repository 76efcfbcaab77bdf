//! What each labelled object of the scene is called: its head noun, other label
//! words, attribute words, colours and materials, matched against instruction words.

use std::collections::HashSet;

use super::lexicon::{
    alias, is_colour, is_generic, is_material, is_stop, lexicon, related, stem, synonyms_of, words,
};

/// The words of one scene object, stemmed.
#[derive(Debug, Clone)]
pub(super) struct ObjVocab {
    pub(super) head: Option<String>,
    label_words: Vec<String>,
    /// The label's name words as written (aliased, not stemmed): what a misspelt word
    /// is compared with.
    pub(super) name_words: Vec<String>,
    attr_words: Vec<String>,
    /// (colour, darker): colours named in the label or attributes.
    colours: Vec<(String, Option<String>)>,
    materials: Vec<String>,
    all: HashSet<String>,
}

impl ObjVocab {
    pub(super) fn new(o: &crate::scene::SceneObject) -> ObjVocab {
        let split_words = |s: &str| -> Vec<String> {
            s.to_lowercase()
                .replace('\'', "")
                .split(|c: char| !c.is_alphanumeric())
                .filter(|w| !w.is_empty())
                .map(|w| alias(w).to_string())
                .collect()
        };
        let mut v = ObjVocab {
            head: None,
            label_words: Vec::new(),
            name_words: Vec::new(),
            attr_words: Vec::new(),
            colours: Vec::new(),
            materials: Vec::new(),
            all: HashSet::new(),
        };
        let note_colours = |ws: &[String], v: &mut ObjVocab| {
            for (k, w) in ws.iter().enumerate() {
                if is_colour(w) {
                    let shade = k
                        .checked_sub(1)
                        .map(|j| ws[j].as_str())
                        .filter(|p| *p == "dark" || *p == "light")
                        .map(str::to_string);
                    v.colours.push((w.clone(), shade));
                } else if is_material(w) {
                    v.materials.push(w.clone());
                }
            }
        };
        let label = split_words(&o.label);
        note_colours(&label, &mut v);
        let content: Vec<&String> = label
            .iter()
            .filter(|w| !is_stop(w) && !is_colour(w) && !is_material(w))
            .collect();
        v.name_words = content
            .iter()
            .filter(|w| !is_generic(w))
            .map(|w| w.to_string())
            .collect();
        if let Some((last, rest)) = content.split_last() {
            if !is_generic(last) {
                v.head = Some(stem(last));
            }
            v.label_words = rest
                .iter()
                .filter(|w| !is_generic(w))
                .map(|w| stem(w))
                .collect();
        }
        for a in &o.attributes {
            let ws = split_words(a);
            note_colours(&ws, &mut v);
            for w in &ws {
                if !is_stop(w) && !is_generic(w) && !words().attribute_skip.has(w) {
                    v.attr_words.push(stem(w));
                }
            }
        }
        v.all.extend(v.head.iter().cloned());
        v.all.extend(v.label_words.iter().cloned());
        v.all.extend(v.attr_words.iter().cloned());
        v.all.extend(label.iter().map(|w| stem(w)));
        // Category and function words cover objects by what they are, not by colour
        // ("fruit" covers an orange, not an orange drill).
        let plain: Vec<String> = words()
            .colours
            .iter()
            .chain(words().materials.iter())
            .map(stem)
            .collect();
        v.all.retain(|w| !plain.contains(w));
        v
    }

    /// How strongly the word `w` (a stem) names this object: 4 its head noun (or a
    /// synonym), 3 another label word, 2 an attribute, 1 a category or function word
    /// that covers it, 0 not at all.
    pub(super) fn tier(&self, w: &str) -> u8 {
        self.tier_why(w).0
    }

    pub(super) fn tier_why(&self, w: &str) -> (u8, &'static str) {
        let syn = synonyms_of(w);
        let same = |x: &String| x == w || syn.contains(&x.as_str());
        // The object's own head noun beats a synonym of it: "the cube" is the cube, not
        // the lego brick beside it (both blocks).
        if self.head.as_deref() == Some(w) {
            return (5, "name");
        }
        if self.head.as_ref().is_some_and(same) {
            return (4, "synonym");
        }
        if self.label_words.iter().any(same) {
            return (3, "name");
        }
        if self.attr_words.iter().any(same) {
            return (2, "attribute");
        }
        let lex = lexicon();
        let covers = |targets: Vec<&str>| {
            targets.iter().any(|t| {
                self.all.contains(*t) || synonyms_of(t).iter().any(|s| self.all.contains(*s))
            })
        };
        if covers(related(&lex.hypernyms, w)) {
            return (1, "category");
        }
        if covers(related(&lex.functions, w)) {
            return (1, "function");
        }
        (0, "")
    }

    /// As [`Self::tier_why`] for a word of a purpose clause ("something to *drink*
    /// from"): a function word means its function, not its category.
    pub(super) fn tier_why_purpose(&self, w: &str) -> (u8, &'static str) {
        let lex = lexicon();
        let fun = related(&lex.functions, w);
        if fun.is_empty() {
            return self.tier_why(w);
        }
        let (t, why) = self.tier_why(w);
        if t >= 2 {
            return (t, why);
        }
        let hit = fun
            .iter()
            .any(|t| self.all.contains(*t) || synonyms_of(t).iter().any(|s| self.all.contains(*s)));
        if hit { (1, "function") } else { (0, "") }
    }

    /// 2 exact colour, 1 near, 0 no colour known, None: a different colour.
    pub(super) fn colour_match(&self, group: &[String]) -> Option<u8> {
        if self.colours.is_empty() {
            return Some(0);
        }
        let mut best = None;
        for want in group {
            for (c, shade) in &self.colours {
                let s = if c == want {
                    2
                } else if words().near_colour(c, want)
                    || (shade.as_deref() == Some("dark") && want == "black")
                    || (shade.as_deref() == Some("light") && want == "white")
                {
                    1
                } else {
                    continue;
                };
                best = best.max(Some(s));
            }
        }
        best
    }

    pub(super) fn material_match(&self, group: &[String]) -> Option<u8> {
        if self.materials.is_empty() {
            return Some(0);
        }
        let near =
            |a: &str, b: &str| matches!((a, b), ("paper", "cardboard") | ("cardboard", "paper"));
        group
            .iter()
            .filter_map(|w| {
                self.materials
                    .iter()
                    .map(|m| {
                        if m == w {
                            2
                        } else if near(m, w) {
                            1
                        } else {
                            0
                        }
                    })
                    .max()
                    .filter(|s| *s > 0)
            })
            .max()
    }
}
