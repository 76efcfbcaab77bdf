//! Verdicts: what the model decided about one instruction, with boxes in pixels of the
//! original scene image.

use serde::{Serialize, Serializer};

use crate::objects::FoundObjects;
use crate::scene::PixelBox;

/// The four answers to an instruction, without what each carries (for badges,
/// colours and the JSON `kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VerdictKind {
    /// A grasp request whose target is visible: exactly one box.
    Grasp,
    /// A grasp request whose target is not in the scene: explain and ask to check.
    Erroneous,
    /// Not a grasp request ("who are you?"): answer, never move.
    Irrelevant,
    /// Several objects fit: ask which, listing them.
    Clarify,
}

impl VerdictKind {
    pub fn as_str(self) -> &'static str {
        match self {
            VerdictKind::Grasp => "grasp",
            VerdictKind::Erroneous => "erroneous",
            VerdictKind::Irrelevant => "irrelevant",
            VerdictKind::Clarify => "clarify",
        }
    }
}

/// What a verdict carries beyond its reply: only the fields its kind has, so a grasp
/// without a box or an irrelevant answer with a target cannot be built. Boxes are
/// pixels of the original scene image. `target` is what the operator asked for, as
/// the model (or grounder) named it, when it named it.
#[derive(Debug, Clone, PartialEq)]
pub enum VerdictBody {
    /// Grasp the object in `box_px`, the one box given.
    Grasp {
        target: Option<String>,
        box_px: PixelBox,
    },
    /// Ask which of `candidates` (in the order the reply lists them) is meant; empty
    /// when the model asked without boxing any.
    Clarify {
        target: Option<String>,
        candidates: Vec<PixelBox>,
    },
    /// `target` is not in the scene (or no usable box came): nothing moves.
    Erroneous { target: Option<String> },
    /// Not a grasp request.
    Irrelevant,
}

/// The verdict on one instruction.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub body: VerdictBody,
    /// What to show the operator.
    pub reply: String,
    /// Why this verdict differs from what the model literally said (a box dropped, an
    /// invalid box turned into `erroneous`, ...), for the transcript and the viewer.
    pub note: Option<String>,
}

impl Verdict {
    pub fn kind(&self) -> VerdictKind {
        match self.body {
            VerdictBody::Grasp { .. } => VerdictKind::Grasp,
            VerdictBody::Clarify { .. } => VerdictKind::Clarify,
            VerdictBody::Erroneous { .. } => VerdictKind::Erroneous,
            VerdictBody::Irrelevant => VerdictKind::Irrelevant,
        }
    }

    /// What the operator asked for, as named; never for `irrelevant`.
    pub fn target(&self) -> Option<&str> {
        match &self.body {
            VerdictBody::Grasp { target, .. }
            | VerdictBody::Clarify { target, .. }
            | VerdictBody::Erroneous { target } => target.as_deref(),
            VerdictBody::Irrelevant => None,
        }
    }

    /// The box to grasp: `Some` exactly for `grasp`.
    pub fn box_px(&self) -> Option<PixelBox> {
        match self.body {
            VerdictBody::Grasp { box_px, .. } => Some(box_px),
            _ => None,
        }
    }

    /// Every box the verdict keeps: a grasp's one box, a clarify's choices, else none.
    pub fn candidates(&self) -> &[PixelBox] {
        match &self.body {
            VerdictBody::Grasp { box_px, .. } => std::slice::from_ref(box_px),
            VerdictBody::Clarify { candidates, .. } => candidates,
            VerdictBody::Erroneous { .. } | VerdictBody::Irrelevant => &[],
        }
    }
}

/// The flat JSON of the transcript (`kind`, `target`, `box`, `candidates`, `reply`,
/// `note` when there is one), kept from when a verdict was one flat struct.
impl Serialize for Verdict {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Flat<'a> {
            kind: VerdictKind,
            target: Option<&'a str>,
            #[serde(rename = "box")]
            box_px: Option<PixelBox>,
            candidates: &'a [PixelBox],
            reply: &'a str,
            #[serde(skip_serializing_if = "Option::is_none")]
            note: Option<&'a str>,
        }
        Flat {
            kind: self.kind(),
            target: self.target(),
            box_px: self.box_px(),
            candidates: self.candidates(),
            reply: &self.reply,
            note: self.note.as_deref(),
        }
        .serialize(s)
    }
}

use super::FinishReason;
use super::generation::{CoordFrame, Generation};
use super::parse::{BoxSyntax, ModelReply, RawBox, StatedKind};

/// The frames a box can be in: the model's generation and the image sizes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameContext {
    pub generation: Generation,
    /// The image as sent (after the client-side resize), pixels.
    pub sent_w_px: u32,
    pub sent_h_px: u32,
    /// The original scene image, pixels.
    pub original_w_px: u32,
    pub original_h_px: u32,
}

impl FrameContext {
    /// The frame of a box written in `syntax`: the tag formats fix their own frame;
    /// JSON and bare numbers follow the generation (Qwen2.5-VL absolute pixels of the
    /// sent image, the others 0..1000 as the prompt's coordinate hint asks).
    fn frame_of(&self, syntax: BoxSyntax) -> CoordFrame {
        match syntax {
            BoxSyntax::RefTag => CoordFrame::Relative { divisor: 999.0 },
            BoxSyntax::BoxTokens | BoxSyntax::StrippedTokens => {
                CoordFrame::Relative { divisor: 1000.0 }
            }
            BoxSyntax::Json | BoxSyntax::Plain => match self.generation {
                Generation::Qwen25Vl => CoordFrame::AbsoluteSent,
                _ => CoordFrame::Relative { divisor: 1000.0 },
            },
        }
    }

    /// Maps a model box to pixels of the original image: scaled, corners ordered,
    /// clamped to the image, rounded outward. `Err` says why it is not a usable box.
    pub fn to_original(&self, b: &RawBox) -> Result<PixelBox, RawBoxError> {
        let [a, c, x, y] = b.coords;
        if ![a, c, x, y].iter().all(|v| v.is_finite()) {
            return Err(RawBoxError::NotFinite);
        }
        let (w, h) = (self.original_w_px as f64, self.original_h_px as f64);
        // pixel = value * side / divisor, multiplied first so integer cases are exact.
        let (dx, dy) = match self.frame_of(b.syntax) {
            CoordFrame::Relative { divisor } => (divisor, divisor),
            CoordFrame::AbsoluteSent => {
                (self.sent_w_px.max(1) as f64, self.sent_h_px.max(1) as f64)
            }
        };
        let (x1, x2) = (a.min(x) * w / dx, a.max(x) * w / dx);
        let (y1, y2) = (c.min(y) * h / dy, c.max(y) * h / dy);
        let cx1 = x1.clamp(0.0, w).floor();
        let cx2 = x2.clamp(0.0, w).ceil();
        let cy1 = y1.clamp(0.0, h).floor();
        let cy2 = y2.clamp(0.0, h).ceil();
        if x2 <= x1 || y2 <= y1 {
            return Err(RawBoxError::ZeroArea { coords: b.coords });
        }
        if cx2 <= cx1 || cy2 <= cy1 || x2 <= 0.0 || y2 <= 0.0 || x1 >= w || y1 >= h {
            return Err(RawBoxError::OutsideImage { coords: b.coords });
        }
        Ok(PixelBox {
            x1: cx1 as u32,
            y1: cy1 as u32,
            x2: cx2 as u32,
            y2: cy2 as u32,
        })
    }
}

/// Why a box the model wrote is not a usable box on the image (model coordinates).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RawBoxError {
    #[error("the box has a non-finite number")]
    NotFinite,
    #[error("the box {coords:?} has zero area")]
    ZeroArea { coords: [f64; 4] },
    #[error("the box {coords:?} lies outside the image")]
    OutsideImage { coords: [f64; 4] },
}

/// Decides the verdict from what the model wrote. The rules (beyond the model's own
/// `kind`): an `erroneous` verdict never keeps a box; a `grasp` needs exactly one valid
/// box (several distinct boxes become `clarify`, none becomes `erroneous` with the
/// reason); a cut-off reply never grasps; native grounding without the contract counts
/// as a grasp of what it boxed.
pub fn decide(reply: &ModelReply, finish: &FinishReason, ctx: &FrameContext) -> Verdict {
    let mut valid: Vec<(PixelBox, Option<String>)> = Vec::new();
    let mut problems: Vec<String> = Vec::new();
    for b in &reply.boxes {
        match ctx.to_original(b) {
            Ok(px) => {
                // The same object boxed twice is one candidate.
                if !valid.iter().any(|(q, _)| q.iou(&px) > 0.9) {
                    valid.push((px, b.label.clone()));
                }
            }
            Err(e) => problems.push(e.to_string()),
        }
    }
    if let Some(m) = &reply.malformed_box {
        problems.push(m.clone());
    }
    let cut_off = reply.truncated || *finish == FinishReason::Length;
    let text = said(reply);
    let target = reply
        .target
        .clone()
        .or_else(|| valid.iter().find_map(|(_, l)| l.clone()));
    let candidates: Vec<PixelBox> = valid.iter().map(|(b, _)| *b).collect();

    let stated = reply.kind.or_else(|| {
        if !reply.boxes.is_empty() || !reply.points.is_empty() || reply.malformed_box.is_some() {
            Some(StatedKind::Grasp)
        } else {
            None
        }
    });
    match stated {
        Some(StatedKind::Irrelevant) => Verdict {
            body: VerdictBody::Irrelevant,
            reply: text.unwrap_or_default(),
            note: (!reply.boxes.is_empty())
                .then(|| "an irrelevant verdict's box was dropped".into()),
        },
        Some(StatedKind::Erroneous) => Verdict {
            body: VerdictBody::Erroneous { target },
            reply: text.unwrap_or_else(|| {
                "The target is not in the scene. Please check the scene or the instruction.".into()
            }),
            note: (!reply.boxes.is_empty())
                .then(|| "the erroneous verdict carried a box; dropped".into()),
        },
        Some(StatedKind::Clarify) => Verdict {
            reply: text.unwrap_or_else(|| which_one(&valid)),
            body: VerdictBody::Clarify { target, candidates },
            note: None,
        },
        // A cut-off reply may have lost digits of its last number: never grasp on it.
        Some(StatedKind::Grasp) => match if cut_off { 0 } else { valid.len() } {
            1 => Verdict {
                body: VerdictBody::Grasp {
                    target,
                    box_px: valid[0].0,
                },
                reply: text.unwrap_or_else(|| "Grasping it.".into()),
                note: (!problems.is_empty()).then(|| problems.join("; ")),
            },
            0 => {
                let why = if cut_off {
                    "the model's reply was cut off, so its box cannot be trusted".to_string()
                } else if let Some(p) = reply.points.first() {
                    format!(
                        "the model gave a point ({}, {}), not a box",
                        p.xy[0], p.xy[1]
                    )
                } else if let Some(p) = problems.first() {
                    format!("the model's box is unusable: {p}")
                } else {
                    "the model named a target but gave no box".to_string()
                };
                Verdict {
                    body: VerdictBody::Erroneous { target },
                    reply: format!("No grasp: {why}. Nothing will move; please ask again."),
                    note: Some(why),
                }
            }
            _ => Verdict {
                reply: which_one(&valid),
                note: Some(format!(
                    "the model gave {} boxes for one target",
                    valid.len()
                )),
                body: VerdictBody::Clarify { target, candidates },
            },
        },
        None => {
            if cut_off {
                Verdict {
                    body: VerdictBody::Erroneous { target },
                    reply: "No grasp: the model's reply was cut off. Nothing will move; please ask again.".into(),
                    note: Some("truncated reply without a verdict".into()),
                }
            } else {
                Verdict {
                    body: VerdictBody::Irrelevant,
                    reply: text.unwrap_or_default(),
                    note: Some("the model answered without a verdict or a box".into()),
                }
            }
        }
    }
}

/// The verdict of a reply that was asked to point with marks (`[vlm] grounding =
/// "marks"`): the grasp's box is the named mark's box. A mark that is not on the image,
/// two marks for one target, a box instead of a mark, or a cut-off reply is no grasp,
/// said as plainly as a bad box is.
pub fn decide_marks(reply: &ModelReply, finish: &FinishReason, marks: &FoundObjects) -> Verdict {
    let n = marks.objects.len();
    let text = said(reply);
    let target = reply.target.clone();
    let mut named: Vec<usize> = Vec::new();
    let mut unknown: Vec<i64> = Vec::new();
    for &m in &reply.marks {
        match usize::try_from(m).ok().filter(|m| (1..=n).contains(m)) {
            Some(m) if !named.contains(&m) => named.push(m),
            Some(_) => {}
            None => unknown.push(m),
        }
    }
    let box_of = |m: usize| marks.objects[m - 1].box_px;
    let no_grasp = |why: String| Verdict {
        body: VerdictBody::Erroneous {
            target: target.clone(),
        },
        reply: format!("No grasp: {why}. Nothing will move; please ask again."),
        note: Some(why),
    };
    let cut_off = reply.truncated || *finish == FinishReason::Length;
    let stated = reply.kind.or_else(|| {
        (!reply.marks.is_empty() || !reply.boxes.is_empty() || reply.malformed_mark.is_some())
            .then_some(StatedKind::Grasp)
    });
    let range = format!("marks 1 to {n}");
    match stated {
        Some(StatedKind::Irrelevant) => Verdict {
            body: VerdictBody::Irrelevant,
            reply: text.unwrap_or_default(),
            note: (!reply.marks.is_empty()).then(|| "an irrelevant verdict's mark was dropped".into()),
        },
        Some(StatedKind::Erroneous) => Verdict {
            body: VerdictBody::Erroneous { target },
            reply: text.unwrap_or_else(|| {
                "The target is not in the scene. Please check the scene or the instruction.".into()
            }),
            note: (!reply.marks.is_empty()).then(|| "the erroneous verdict named a mark; dropped".into()),
        },
        Some(StatedKind::Clarify) if !named.is_empty() => Verdict {
            body: VerdictBody::Clarify {
                target,
                candidates: named.iter().map(|&m| box_of(m)).collect(),
            },
            reply: text.unwrap_or_else(|| which_mark(&named)),
            note: (!unknown.is_empty()).then(|| {
                format!("marks {unknown:?} are not on the image ({range}); dropped")
            }),
        },
        Some(StatedKind::Clarify) => no_grasp(format!(
            "the model asked which one but named no mark of the image ({range})"
        )),
        Some(StatedKind::Grasp) if cut_off => {
            no_grasp("the model's reply was cut off, so its mark cannot be trusted".into())
        }
        Some(StatedKind::Grasp) => match (named.as_slice(), unknown.as_slice()) {
            ([m], []) => Verdict {
                body: VerdictBody::Grasp {
                    target: target.clone().or_else(|| Some(format!("mark {m}"))),
                    box_px: box_of(*m),
                },
                reply: text.unwrap_or_else(|| format!("Grasping mark {m}.")),
                note: Some(format!("mark {m} of {n}")),
            },
            (_, [u, ..]) => no_grasp(format!(
                "the model named mark {u}, which is not on the image ({range})"
            )),
            ([], []) if !reply.boxes.is_empty() => no_grasp(
                "the model gave a box, not a mark number (grounding = \"marks\" asks for the number on the image)".into(),
            ),
            ([], []) => no_grasp(match &reply.malformed_mark {
                Some(m) => format!("the model's mark is unusable: {m}"),
                None => "the model named a target but gave no mark".into(),
            }),
            (many, []) => Verdict {
                body: VerdictBody::Clarify {
                    target,
                    candidates: many.iter().map(|&m| box_of(m)).collect(),
                },
                reply: which_mark(many),
                note: Some(format!("the model gave {} marks for one target", many.len())),
            },
        },
        None if cut_off => no_grasp("the model's reply was cut off".into()),
        None => Verdict {
            body: VerdictBody::Irrelevant,
            reply: text.unwrap_or_default(),
            note: Some("the model answered without a verdict or a mark".into()),
        },
    }
}

/// What the model said to the operator: the contract's `reply`, else its prose.
fn said(reply: &ModelReply) -> Option<String> {
    reply
        .reply
        .clone()
        .filter(|s| !s.is_empty())
        .or_else(|| (!reply.prose.is_empty()).then(|| reply.prose.clone()))
}

/// "Which one do you mean: mark 2 or mark 5?"
fn which_mark(marks: &[usize]) -> String {
    let items: Vec<String> = marks.iter().map(|m| format!("mark {m}")).collect();
    format!("Which one do you mean: {}?", items.join(" or "))
}

/// "Which one: the watch at (x, y) or the watch at ...?"
fn which_one(valid: &[(PixelBox, Option<String>)]) -> String {
    let items: Vec<String> = valid
        .iter()
        .enumerate()
        .map(|(i, (b, l))| {
            format!(
                "{} {} at pixels ({}, {})-({}, {})",
                i + 1,
                l.as_deref().unwrap_or("object"),
                b.x1,
                b.y1,
                b.x2,
                b.y2
            )
        })
        .collect();
    format!(
        "Several objects fit: {}. Which one do you mean?",
        items.join("; ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x1: u32) -> PixelBox {
        PixelBox {
            x1,
            y1: 2,
            x2: x1 + 10,
            y2: 20,
        }
    }

    /// The transcript's JSON is the one the flat struct wrote: every key, in order, for
    /// every kind.
    #[test]
    fn serializes_as_the_flat_transcript_object() {
        let json = |body, note: Option<&str>| {
            serde_json::to_string(&Verdict {
                body,
                reply: "r".into(),
                note: note.map(Into::into),
            })
            .unwrap()
        };
        assert_eq!(
            json(
                VerdictBody::Grasp {
                    target: Some("cup".into()),
                    box_px: b(1),
                },
                Some("n"),
            ),
            r#"{"kind":"grasp","target":"cup","box":[1,2,11,20],"candidates":[[1,2,11,20]],"reply":"r","note":"n"}"#
        );
        assert_eq!(
            json(
                VerdictBody::Clarify {
                    target: None,
                    candidates: vec![b(1), b(30)],
                },
                None,
            ),
            r#"{"kind":"clarify","target":null,"box":null,"candidates":[[1,2,11,20],[30,2,40,20]],"reply":"r"}"#
        );
        assert_eq!(
            json(
                VerdictBody::Erroneous {
                    target: Some("banana".into()),
                },
                None,
            ),
            r#"{"kind":"erroneous","target":"banana","box":null,"candidates":[],"reply":"r"}"#
        );
        assert_eq!(
            json(VerdictBody::Irrelevant, Some("n")),
            r#"{"kind":"irrelevant","target":null,"box":null,"candidates":[],"reply":"r","note":"n"}"#
        );
    }
}
