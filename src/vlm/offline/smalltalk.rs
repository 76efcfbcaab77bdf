//! Is the instruction a grasp request at all? Greetings, thanks, questions and "who
//! are you" are not, unless they name an object of the scene or a place.

use super::grammar::Parsed;
use super::lexicon::{is_colour, is_material, is_stop, known_noun, synonyms_of, words};
use super::tokenize::Tok;
use super::vocab::ObjVocab;
use crate::scene::Scene;

/// What kind of not-a-request an instruction is, for the reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Smalltalk {
    Identity,
    Greeting,
    Thanks,
    Other,
}

/// `Some` when the instruction is not a grasp request.
pub(super) fn irrelevant_kind(toks: &[Tok], p: &Parsed, scene: &Scene) -> Option<Smalltalk> {
    let raws: Vec<&str> = toks.iter().map(|t| t.raw.as_str()).collect();
    let text = format!(" {} ", raws.join(" ").replace('!', ""));
    let has = |s: &str| text.contains(&format!(" {s} "));
    let talk = &words().smalltalk;
    if raws.is_empty() {
        return Some(Smalltalk::Other);
    }
    if p.has_verb {
        return None;
    }
    if talk.identity_phrases.iter().any(|s| has(s)) || raws == ["help"] {
        return Some(Smalltalk::Identity);
    }
    // Does anything point at an object of this scene (or at a place)?
    let vocab: Vec<ObjVocab> = scene.meta.objects.iter().map(ObjVocab::new).collect();
    let names_object = toks.iter().any(|t| {
        let r = t.raw.as_str();
        !is_stop(r)
            && !r.ends_with('!')
            && (is_colour(r)
                || is_material(r)
                || vocab.iter().any(|v| v.tier(&t.stem) > 0)
                || synonyms_of(&t.stem).len() > 1
                || known_noun(&t.stem))
    }) || !p.dirs.is_empty()
        || !p.relations.is_empty()
        || !p.superlatives.is_empty()
        || p.other
        || p.ordinal.is_some();
    let greeting = talk.greetings.has(raws[0]) || talk.greeting_phrases.iter().any(|s| has(s));
    let thanks =
        raws.iter().any(|r| talk.thanks.has(r)) || talk.thanks_phrases.iter().any(|s| has(s));
    if (greeting || thanks) && !names_object {
        return Some(if greeting {
            Smalltalk::Greeting
        } else {
            Smalltalk::Thanks
        });
    }
    if (greeting || thanks) && names_object {
        return None;
    }
    let first = raws
        .iter()
        .find(|r| !talk.fillers.has(r))
        .copied()
        .unwrap_or("");
    if talk.question_starts.has(first) || words().non_grasp_verbs.has(first) {
        return Some(Smalltalk::Other);
    }
    if !names_object && p.target.is_empty() && !p.target.pronoun {
        // "something" alone is still a (vague) request.
        let vague_request = raws.iter().any(|r| talk.vague_words.has(r));
        if !vague_request {
            return Some(Smalltalk::Other);
        }
    }
    None
}
