//! Resolution: the parse against the located, named objects of the scene -> one
//! target (`grasp`), several equally good (`clarify`) or none (`erroneous`).

mod order;
mod place;
mod reply;

use std::cell::RefCell;

use super::grammar::{Np, Ordinal, Parsed, Purpose, RelKind, Sup};
use super::locate::{LocatedObject, median};
use super::spelling::{Correction, correct};
use super::vocab::ObjVocab;
use super::wording::{dirs_words, join_and, rel_words, sup_word};
use crate::scene::{PixelBox, Scene};
use crate::vlm::{Verdict, VerdictBody, VerdictKind};

/// An instruction being resolved in one scene.
pub(super) struct Ctx<'a> {
    pub(super) scene: &'a Scene,
    pub(super) located: &'a [LocatedObject],
    pub(super) vocab: Vec<ObjVocab>,
    /// Misspelt object words taken for scene words while resolving, for the reply.
    pub(super) corrections: RefCell<Vec<Correction>>,
}

/// Outcome of filtering one noun phrase.
enum Filtered {
    Found(Vec<usize>, Vec<String>),
    Missing(String),
    /// A purpose ("to cut with") that no object's functions or attributes fit: the
    /// candidates to ask among, and the purpose as typed.
    NoFunction(Vec<usize>, String),
}

impl Ctx<'_> {
    fn label(&self, i: usize) -> &str {
        &self.scene.meta.objects[i].label
    }
    fn bbox(&self, i: usize) -> PixelBox {
        self.scene.meta.objects[i].bbox
    }
    fn index_of_box(&self, b: &PixelBox) -> Option<usize> {
        self.scene.meta.objects.iter().position(|o| o.bbox == *b)
    }
    fn previous_target(&self, prev: Option<&Verdict>) -> Option<usize> {
        let VerdictBody::Grasp { target, box_px } = &prev?.body else {
            return None;
        };
        self.index_of_box(box_px).or_else(|| {
            let t = target.as_deref()?;
            self.scene.meta.objects.iter().position(|o| o.label == t)
        })
    }

    /// The objects of `pool` that `np` (plus soft `context` words and what the object
    /// is for, `purpose`) describes best.
    fn filter(
        &self,
        pool: &[usize],
        np: &Np,
        context: &[String],
        purpose: Option<&Purpose>,
        picking: bool,
    ) -> Filtered {
        let mut notes = Vec::new();
        let mut cand: Vec<usize> = pool.to_vec();
        // How strongly the head noun names the candidates (0: no head).
        let mut head_tier = 0u8;
        if let Some(h) = &np.head {
            let tiers_of = |h: &str| -> Vec<(usize, u8, &'static str)> {
                cand.iter()
                    .map(|&i| {
                        let (t, why) = self.vocab[i].tier_why(h);
                        (i, t, why)
                    })
                    .filter(|(_, t, _)| *t > 0)
                    .collect()
            };
            let mut tiers = tiers_of(h);
            let mut raw = np.head_raw.clone().unwrap_or_else(|| h.clone());
            if tiers.is_empty()
                && let Some(c) = correct(&raw, cand.iter().map(|&i| &self.vocab[i]))
            {
                // Nothing is called that: a slip for a word of the scene?
                let t = tiers_of(&c.stem());
                if !t.is_empty() {
                    tiers = t;
                    raw = c.taken.clone();
                    self.corrections.borrow_mut().push(c);
                }
            }
            if tiers.is_empty() {
                return Filtered::Missing(np.describe());
            }
            let strong = tiers.iter().any(|(_, t, _)| *t >= 2);
            let keep: Vec<(usize, u8, &str)> = tiers
                .into_iter()
                .filter(|(_, t, _)| !strong || *t >= 2)
                .collect();
            let best = keep.iter().map(|(_, t, _)| *t).max().unwrap_or(0);
            head_tier = best;
            // Without a place word to choose by, the plainest name wins.
            let keep: Vec<(usize, u8, &str)> = if picking {
                keep
            } else {
                keep.into_iter().filter(|(_, t, _)| *t == best).collect()
            };
            for (i, _, why) in &keep {
                if *why != "name" {
                    notes.push(format!("matched '{}' by {why} '{raw}'", self.label(*i)));
                }
            }
            cand = keep.into_iter().map(|(i, _, _)| i).collect();
        }
        let mut score: Vec<f64> = vec![0.0; cand.len()];
        // Colours and materials rule objects out; each match adds to the score.
        let colour = |i: usize, g: &[String]| self.vocab[i].colour_match(g);
        let material = |i: usize, g: &[String]| self.vocab[i].material_match(g);
        (cand, score) = keep_matching(cand, score, &np.colours, colour);
        (cand, score) = keep_matching(cand, score, &np.materials, material);
        if cand.is_empty() {
            return Filtered::Missing(np.describe());
        }
        let mut mod_hit = false;
        for w in &np.modifiers {
            for (k, &i) in cand.iter().enumerate() {
                let t = self.vocab[i].tier(w);
                if t > 0 {
                    mod_hit = true;
                    score[k] += t as f64;
                }
            }
        }
        let mut ctx_hit = false;
        for w in context {
            for (k, &i) in cand.iter().enumerate() {
                let (t, why) = self.vocab[i].tier_why_purpose(w);
                if t > 0 {
                    ctx_hit = true;
                    score[k] += t as f64;
                    if why != "name" {
                        notes.push(format!("'{}' fits '{w}' ({why})", self.label(i)));
                    }
                }
            }
        }
        if let Some(pp) = purpose {
            // The object must do what it is for: its functions or attributes fit the
            // purpose's function words; the nouns acted on only add to those that do.
            let (functions, nouns) = pp.split();
            let mut fits_any = false;
            for (k, &i) in cand.iter().enumerate() {
                let mut fit = 0u8;
                for w in &functions {
                    let (t, why) = self.vocab[i].tier_why_purpose(w);
                    if t > 0 {
                        fit += t;
                        if why != "name" {
                            notes.push(format!("'{}' fits '{w}' ({why})", self.label(i)));
                        }
                    }
                }
                if fit > 0 {
                    fits_any = true;
                    score[k] += fit as f64;
                    score[k] += nouns
                        .iter()
                        .map(|w| self.vocab[i].tier(w) as f64)
                        .sum::<f64>();
                }
            }
            // Nothing does it, and no name or description chose the object: ask rather
            // than hand over something unrelated.
            if !fits_any && !picking && head_tier <= 1 && !mod_hit {
                return Filtered::NoFunction(cand, pp.raw.clone());
            }
            ctx_hit |= fits_any;
        }
        if np.head.is_none() && !np.modifiers.is_empty() && !mod_hit && !ctx_hit {
            return Filtered::Missing(np.describe());
        }
        if np.head.is_none()
            && np.modifiers.is_empty()
            && !context.is_empty()
            && !ctx_hit
            && !picking
            && np.colours.is_empty()
            && np.materials.is_empty()
        {
            return Filtered::Missing(format!("something for '{}'", context.join(" ")));
        }
        let best = score.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let cand: Vec<usize> = cand
            .into_iter()
            .zip(&score)
            .filter(|(_, s)| **s >= best - 1e-9)
            .map(|(i, _)| i)
            .collect();
        notes.dedup();
        Filtered::Found(cand, notes)
    }

    /// The verdict for the parse; its reply says first which misspelt words were taken
    /// for which ("Taking 'bananna' as banana.").
    pub(super) fn resolve(&self, p: &Parsed, previous: Option<&Verdict>) -> Verdict {
        let mut v = self.resolve_parsed(p, previous);
        let mut taken: Vec<String> = Vec::new();
        for c in self.corrections.borrow().iter() {
            let s = format!("'{}' as {}", c.typed, c.taken);
            if !taken.contains(&s) {
                taken.push(s);
            }
        }
        if !taken.is_empty() {
            let said = format!("Taking {}.", join_and(&taken));
            let rest = v.reply.strip_prefix("[offline] ").unwrap_or(&v.reply);
            v.reply = format!("[offline] {said} {rest}");
            v.note = Some(match v.note.take() {
                Some(n) => format!("{n}; spelling: {}", taken.join(", ")),
                None => format!("offline keyword grounder; spelling: {}", taken.join(", ")),
            });
        }
        v
    }

    fn resolve_parsed(&self, p: &Parsed, previous: Option<&Verdict>) -> Verdict {
        let all: Vec<usize> = (0..self.scene.meta.objects.len()).collect();
        if all.is_empty() {
            return self.erroneous("anything", "the scene has no labelled objects");
        }
        let prev_target = self.previous_target(previous);
        let clarify_pool: Option<Vec<usize>> = previous
            .filter(|v| v.kind() == VerdictKind::Clarify && !v.candidates().is_empty())
            .map(|v| {
                v.candidates()
                    .iter()
                    .filter_map(|b| self.index_of_box(b))
                    .collect()
            });
        let mut notes = Vec::new();

        // Follow-ups narrow the pool.
        let mut pool = all.clone();
        let mut from_clarify = false;
        if let (true, Some(t)) = (p.other, prev_target) {
            let prev = previous.unwrap();
            let listed: Vec<usize> = prev
                .candidates()
                .iter()
                .filter_map(|b| self.index_of_box(b))
                .filter(|i| *i != t)
                .collect();
            let same_kind: Vec<usize> = match &self.vocab[t].head {
                Some(h) => all
                    .iter()
                    .copied()
                    .filter(|&i| i != t && self.vocab[i].tier(h) >= 4)
                    .collect(),
                None => Vec::new(),
            };
            pool = if !listed.is_empty() {
                listed
            } else if !same_kind.is_empty() {
                same_kind
            } else {
                all.iter().copied().filter(|&i| i != t).collect()
            };
            notes.push(format!("'other': not the {}", self.label(t)));
        } else if let Some(cp) = clarify_pool.as_ref().filter(|cp| !cp.is_empty()) {
            pool = cp.clone();
            from_clarify = true;
        }

        // Ordinals after a clarify: the order it listed.
        if let (true, Some(o)) = (from_clarify, p.ordinal) {
            let k = match o {
                Ordinal::Nth(k) => k,
                Ordinal::Last => pool.len() - 1,
            };
            if let Some(&i) = pool.get(k) {
                return self.grasp(i, vec!["chosen by its place in the question".into()]);
            }
        }

        // "grab it" / "that one": the previous target.
        if p.target.pronoun
            && p.target.head.is_none()
            && p.target.modifiers.is_empty()
            && p.relations.is_empty()
            && p.dirs.is_empty()
            && !p.other
            && let Some(t) = prev_target
        {
            return self.grasp(t, vec!["'it': the previous target".into()]);
        }

        let picking = !p.dirs.is_empty()
            || !p.superlatives.is_empty()
            || !p.relations.is_empty()
            || p.ordinal.is_some();
        let mut result = self.select(p, &pool, prev_target, picking, notes.clone());
        if from_clarify && result.kind() == VerdictKind::Erroneous {
            // Not about the objects asked about: a new request for the whole scene.
            result = self.select(p, &all, prev_target, picking, notes);
        }
        result
    }

    fn select(
        &self,
        p: &Parsed,
        pool: &[usize],
        prev_target: Option<usize>,
        picking: bool,
        mut notes: Vec<String>,
    ) -> Verdict {
        // Reference objects first: they are never the target.
        let all: Vec<usize> = (0..self.scene.meta.objects.len()).collect();
        let mut resolved: Vec<Vec<usize>> = Vec::new();
        for rel in &p.relations {
            let mut refs = Vec::new();
            for np in &rel.refs {
                if np.pronoun && np.is_empty() {
                    match prev_target {
                        Some(t) => refs.push(t),
                        None => return self.erroneous("what 'it' refers to", ""),
                    }
                    continue;
                }
                match self.filter(&all, np, &[], None, false) {
                    Filtered::Found(c, _) => refs.push(c[0]),
                    Filtered::Missing(what) | Filtered::NoFunction(_, what) => {
                        return self.erroneous(&what, "");
                    }
                }
            }
            resolved.push(refs);
        }
        let pool: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|i| !resolved.iter().flatten().any(|r| r == i))
            .collect();
        if pool.is_empty() {
            return self.erroneous("anything else", "");
        }
        let (mut cand, n) =
            match self.filter(&pool, &p.target, &p.context, p.purpose.as_ref(), picking) {
                Filtered::Found(c, n) => (c, n),
                Filtered::Missing(what) => return self.erroneous(&what, ""),
                Filtered::NoFunction(c, what) => return self.no_function(&c, &what),
            };
        notes.extend(n);

        // Relations to reference objects.
        for (rel, refs) in p.relations.iter().zip(&resolved) {
            let c0 = |i: usize| self.located[i].centre_px;
            let z = |i: usize| self.located[i].depth_m;
            let r = refs[0];
            let (rx, ry) = c0(r);
            let keep = |i: usize| -> Option<f64> {
                let (x, y) = c0(i);
                let d = ((x - rx).powi(2) + (y - ry).powi(2)).sqrt();
                match rel.kind {
                    RelKind::LeftOf => (x < rx).then_some(d),
                    RelKind::RightOf => (x > rx).then_some(d),
                    RelKind::Above => (y < ry).then_some(d),
                    RelKind::Below => (y > ry).then_some(d),
                    RelKind::Behind => match (z(i), z(r)) {
                        (Some(a), Some(b)) => (a > b + 0.005).then_some(d),
                        _ => (y < ry).then_some(d),
                    },
                    RelKind::InFrontOf => match (z(i), z(r)) {
                        (Some(a), Some(b)) => (a + 0.005 < b).then_some(d),
                        _ => (y > ry).then_some(d),
                    },
                    RelKind::Near => Some(d),
                    RelKind::Between => {
                        let (bx, by) = c0(*refs.get(1).unwrap_or(&r));
                        let (dx, dy) = (bx - rx, by - ry);
                        let len2 = dx * dx + dy * dy;
                        if len2 < 1.0 {
                            return Some(d);
                        }
                        let t = ((x - rx) * dx + (y - ry) * dy) / len2;
                        let perp = ((x - rx) * dy - (y - ry) * dx).abs() / len2.sqrt();
                        (t > -0.15 && t < 1.15 && perp < 1.5 * len2.sqrt()).then_some(perp)
                    }
                }
            };
            let scored: Vec<(usize, f64)> = cand
                .iter()
                .filter_map(|&i| keep(i).map(|d| (i, d)))
                .collect();
            if scored.is_empty() {
                let names: Vec<String> = refs
                    .iter()
                    .map(|&i| format!("the {}", self.label(i)))
                    .collect();
                return self.erroneous(
                    &format!("anything {} {}", rel_words(rel.kind), join_and(&names)),
                    "",
                );
            }
            notes.push(format!(
                "{} {}",
                rel_words(rel.kind),
                refs.iter()
                    .map(|&i| self.label(i))
                    .collect::<Vec<_>>()
                    .join(" and ")
            ));
            let only_relation = p.dirs.is_empty() && p.superlatives.is_empty();
            if only_relation {
                cand = pick_min(&scored, self.tie_px());
            } else {
                cand = scored.into_iter().map(|(i, _)| i).collect();
            }
        }

        // An order by place or size: "the second from the left", "the third largest".
        if let Some(v) = self.by_order(p, &cand, &mut notes) {
            return v;
        }

        // Absolute place words, then superlatives.
        if !p.dirs.is_empty() && cand.len() > 1 {
            let values = self.place_values(&cand, &p.dirs);
            if p.superlatives.is_empty() {
                cand = match self.single_place(&cand, &p.dirs) {
                    Some((raw, tol)) => pick_min(&raw, tol),
                    None => pick_min(&values, 0.05),
                };
                notes.push(format!("by place: {}", dirs_words(&p.dirs)));
            } else {
                // A place and a superlative: the half on that side, then the superlative.
                let mut v: Vec<f64> = values.iter().map(|(_, x)| *x).collect();
                let m = median(&mut v).unwrap_or(0.5);
                cand = values
                    .into_iter()
                    .filter(|(_, x)| *x <= m)
                    .map(|(i, _)| i)
                    .collect();
            }
        }
        let sups: Vec<Sup> = if p.superlatives.is_empty() && cand.len() > 1 {
            p.size_hints.clone()
        } else {
            p.superlatives.clone()
        };
        if let (Some(s), true) = (sups.first().copied(), cand.len() > 1) {
            let vals: Vec<(usize, f64)> = cand.iter().map(|&i| (i, self.sup_value(i, s))).collect();
            let lo = vals.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
            let tol = lo.abs() * 0.05 + 1e-9;
            cand = vals
                .iter()
                .filter(|(_, v)| *v <= lo + tol)
                .map(|(i, _)| *i)
                .collect();
            notes.push(format!("by size: {}", sup_word(s)));
        }

        match cand.len() {
            0 => self.erroneous("anything like that", ""),
            1 => self.grasp(cand[0], notes),
            _ => self.clarify(&cand, p.target.head_raw.clone(), notes),
        }
    }
}

/// The candidates whose value is within `tol` of the lowest.
fn pick_min(values: &[(usize, f64)], tol: f64) -> Vec<usize> {
    let lo = values.iter().map(|x| x.1).fold(f64::INFINITY, f64::min);
    values
        .iter()
        .filter(|(_, v)| *v <= lo + tol)
        .map(|(i, _)| *i)
        .collect()
}
/// Keeps the candidates that match every group (in order), adding 2 x the match
/// strength to their scores.
fn keep_matching(
    mut cand: Vec<usize>,
    mut score: Vec<f64>,
    groups: &[Vec<String>],
    matches: impl Fn(usize, &[String]) -> Option<u8>,
) -> (Vec<usize>, Vec<f64>) {
    for group in groups {
        let mut next = Vec::new();
        let mut next_score = Vec::new();
        for (k, &i) in cand.iter().enumerate() {
            if let Some(s) = matches(i, group) {
                next.push(i);
                next_score.push(score[k] + 2.0 * s as f64);
            }
        }
        cand = next;
        score = next_score;
    }
    (cand, score)
}
