//! The offline grounder: a keyword baseline used when no model server is configured.
//!
//! It resolves an instruction against the scene's labelled objects (labels,
//! attributes, boxes, and 3D positions from depth); a scene without labels, against
//! the objects found in it ([`marks`]: colour, size, shape, place, a mark's number;
//! never a kind of object), with small tables of synonyms,
//! category words ("fruit", "tool") and function words ("light" -> flashlight). It is
//! the kind of baseline the QwenGrasp paper argues against; its value is that the app
//! works without a model server. Every reply starts with `[offline] `.
//!
//! How an instruction is read:
//! 1. Not a request (no grasp verb, and a greeting, thanks, a question, "who are
//!    you"...) -> `irrelevant`.
//! 2. The target phrase after the grasp verb gives a head noun ("the small black
//!    *thing*", "my *pills*") and modifiers; colours and materials filter hard;
//!    "with ..." words score. A head word that names nothing in the scene is taken for
//!    the nearest object word within one or two edits (`spelling`; the reply says so).
//!    A purpose phrase ("something *to drink from*", "*to hold these papers
//!    together*") must fit an object's functions or attributes; when none does, the
//!    grounder asks (`clarify`) instead of picking something unrelated.
//! 3. Spatial words pick among what is left: left/right/top/bottom/corners/middle from
//!    box centres, front/back/nearest/farthest from depth, "left of X", "between X
//!    and Y", superlatives from physical sizes (box size x depth / focal length;
//!    heights above the RANSAC support plane).
//! 4. One object -> `grasp`; several equally good -> `clarify`; none -> `erroneous`.
//! 5. Follow-ups read the previous verdict: after a clarify, its candidates are the
//!    pool ("the left one", "the red one", "the second one"); "the other one" after a
//!    grasp takes another object of the same kind; "it" is the previous target.
//!
//! Layout: the word tables are data ([`lexicon.toml`](lexicon.toml), read by
//! `lexicon`); `tokenize` -> `grammar` (the parse) -> `smalltalk` (step 1) ->
//! `locate` + `vocab` (what each object is and where) -> `resolve` (steps 2-5, with
//! `spelling`), with the reply wording in `wording`.

mod grammar;
mod lexicon;
mod locate;
mod marks;
mod resolve;
mod smalltalk;
mod spelling;
mod tokenize;
mod vocab;
mod wording;

pub use locate::LocatedObject;

use grammar::{Sup, parse};
use locate::locate_objects;
use resolve::Ctx;
use smalltalk::{Smalltalk, irrelevant_kind};
use tokenize::tokenize;
use vocab::ObjVocab;
use wording::join_or;

use std::sync::Arc;

use crate::objects::{FindError, FindSettings, FoundObjects, find_objects};
use crate::scene::Scene;
use crate::vlm::{Verdict, VerdictBody};

/// The objects of a frame without labels, from its depth and colour images.
pub fn find_marks(scene: &Scene) -> Result<FoundObjects, FindError> {
    let color = scene.load_color()?;
    find_objects(scene, &color, &FindSettings::default())
}

/// The keyword grounder. Stateless apart from what it says about itself.
#[derive(Debug, Clone)]
pub struct OfflineGrounder {
    self_description: String,
}

impl OfflineGrounder {
    pub fn new(self_description: impl Into<String>) -> Self {
        OfflineGrounder {
            self_description: self_description.into(),
        }
    }

    /// Positions and sizes of every labelled object (heights above the support plane
    /// included).
    pub fn locate(&self, scene: &Scene) -> Vec<LocatedObject> {
        locate_objects(scene, true)
    }

    /// `previous`: the verdict of the previous turn in this scene, for follow-ups like
    /// "no, the other one" / "the one left of it" / "the red one" after a clarify.
    pub fn ground(&self, scene: &Scene, instruction: &str, previous: Option<&Verdict>) -> Verdict {
        self.ground_seen(scene, None, instruction, previous).0
    }

    /// [`Self::ground`], with the marks of a frame without labels given (as the
    /// operator sees them numbered) or found here; returns the marks it grounded among.
    pub fn ground_seen(
        &self,
        scene: &Scene,
        marks: Option<Arc<FoundObjects>>,
        instruction: &str,
        previous: Option<&Verdict>,
    ) -> (Verdict, Option<Arc<FoundObjects>>) {
        if !scene.meta.objects.is_empty() {
            return (self.ground_labelled(scene, instruction, previous), None);
        }
        let found = match marks
            .map(Ok)
            .unwrap_or_else(|| find_marks(scene).map(Arc::new))
        {
            Ok(f) => f,
            Err(why) => {
                let v = Verdict {
                    body: VerdictBody::Erroneous { target: None },
                    reply: format!(
                        "[offline] This frame has no labels and I could not look for objects in it: {why}. Check the camera's depth image, or label the scene."
                    ),
                    note: Some(format!("offline grounder on marks: {why}")),
                };
                return (v, None);
            }
        };
        let v = self.ground_on_marks(scene, &found, instruction, previous);
        (v, Some(found))
    }

    fn ground_labelled(
        &self,
        scene: &Scene,
        instruction: &str,
        previous: Option<&Verdict>,
    ) -> Verdict {
        let toks = tokenize(instruction);
        let parsed = parse(&toks);
        if let Some(kind) = irrelevant_kind(&toks, &parsed, scene) {
            return self.irrelevant(kind, scene);
        }
        let needs_height = parsed
            .superlatives
            .iter()
            .chain(parsed.size_hints.iter())
            .any(|s| matches!(s, Sup::Tallest | Sup::Shortest));
        let located = locate_objects(scene, needs_height);
        let ctx = Ctx {
            scene,
            located: &located,
            vocab: scene.meta.objects.iter().map(ObjVocab::new).collect(),
            corrections: Default::default(),
        };
        ctx.resolve(&parsed, previous)
    }

    /// A frame without labels: the objects found in it, by mark, colour, size, shape
    /// and place ([`marks`]).
    fn ground_on_marks(
        &self,
        scene: &Scene,
        found: &FoundObjects,
        instruction: &str,
        previous: Option<&Verdict>,
    ) -> Verdict {
        let (w, h) = (scene.meta.camera.width, scene.meta.camera.height);
        let toks = tokenize(instruction);
        if found.objects.is_empty() {
            let mut parsed = parse(&toks);
            parsed.target = Default::default();
            if let Some(kind) = irrelevant_kind(&toks, &parsed, scene) {
                return self.irrelevant(kind, scene);
            }
            return Verdict {
                body: VerdictBody::Erroneous { target: None },
                reply: "[offline] I see no object standing on the table in this frame (it has no labels, and nothing rises above the table's plane). Please check the scene.".into(),
                note: Some(format!(
                    "offline grounder on marks: no object above the support plane ({} of {} points on it)",
                    found.plane_inliers, found.points
                )),
            };
        }
        if let Some(n) = marks::said_mark_number(&toks) {
            return match found.objects.iter().find(|o| o.mark == n) {
                Some(o) => Verdict {
                    body: VerdictBody::Grasp {
                        target: Some(marks::mark_label(o)),
                        box_px: o.box_px,
                    },
                    reply: format!(
                        "[offline] Grasping mark {n}, the {} object {}.",
                        o.colour,
                        marks::mark_place(o, w, h)
                    ),
                    note: Some(format!("offline grounder on marks: mark {n} by its number")),
                },
                None => Verdict {
                    body: VerdictBody::Erroneous {
                        target: Some(format!("mark {n}")),
                    },
                    reply: format!(
                        "[offline] There is no mark {n}: the marks are {}. Please check the number.",
                        marks::list_marks(&found.objects, w, h)
                    ),
                    note: Some(format!(
                        "offline grounder on marks: mark {n} of {}",
                        found.objects.len()
                    )),
                },
            };
        }
        let mut marked = scene.clone();
        marked.meta.objects = marks::mark_objects(&found.objects);
        let mut parsed = parse(&toks);
        if let Some(kind) = irrelevant_kind(&toks, &parsed, &marked) {
            return self.irrelevant(kind, &marked);
        }
        if let Some(pp) = &parsed.purpose {
            return marks::cannot_tell_kinds(
                &found.objects,
                &format!("something {}", pp.raw),
                w,
                h,
            );
        }
        if let Some(kind) = marks::named_kind(&parsed.target) {
            return marks::cannot_tell_kinds(&found.objects, &kind, w, h);
        }
        let dropped = marks::drop_kinds_in_relations(&mut parsed);
        // Heights come from the marks (their own cells, above the plane they were
        // found on), so no second plane is fitted here.
        let mut located = locate_objects(&marked, false);
        // An object's height is its own cells', not its box's (which may hold a
        // taller neighbour),
        // and its size on the table its points' extent.
        for (l, o) in located.iter_mut().zip(&found.objects) {
            l.height_m = Some(o.height_m);
            l.size_m = Some((o.size_m[0], o.size_m[1]));
        }
        let ctx = Ctx {
            scene: &marked,
            located: &located,
            vocab: marked.meta.objects.iter().map(ObjVocab::new).collect(),
            corrections: Default::default(),
        };
        let mut v = ctx.resolve(&parsed, previous);
        let on_marks = "offline grounder on marks";
        v.note = Some(match v.note.take() {
            Some(n) => n.replacen("offline keyword grounder", on_marks, 1),
            None => on_marks.to_string(),
        });
        if !dropped.is_empty()
            && let Some(n) = &mut v.note
        {
            n.push_str(&format!("; {}", dropped.join("; ")));
        }
        v
    }

    fn irrelevant(&self, kind: Smalltalk, scene: &Scene) -> Verdict {
        let labels: Vec<String> = scene.meta.objects.iter().map(|o| o.label.clone()).collect();
        let reply = match kind {
            Smalltalk::Identity => {
                let d = self.self_description.trim();
                d.strip_prefix("[offline] ").unwrap_or(d).to_string()
            }
            Smalltalk::Greeting => match labels.first() {
                Some(l) => format!("Hello! Tell me what to grasp, for example \"grasp the {l}\"."),
                None => "Hello! Tell me what to grasp.".into(),
            },
            Smalltalk::Thanks => "You're welcome.".into(),
            Smalltalk::Other => {
                if labels.is_empty() {
                    "That is not a grasp request, so I will not move.".into()
                } else {
                    format!(
                        "That is not a grasp request, so I will not move. I can grasp {}.",
                        join_or(
                            &labels
                                .iter()
                                .map(|l| format!("the {l}"))
                                .collect::<Vec<_>>()
                        )
                    )
                }
            }
        };
        Verdict {
            body: VerdictBody::Irrelevant,
            reply: format!("[offline] {reply}"),
            note: Some("offline keyword grounder: not a grasp request".into()),
        }
    }
}
