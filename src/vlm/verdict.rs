//! Verdicts: what the model decided about one instruction, with boxes in pixels of the
//! original scene image.

use serde::Serialize;

use crate::scene::PixelBox;

/// The four answers to an instruction.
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

/// The verdict on one instruction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    pub kind: VerdictKind,
    /// What the operator asked for, as the model (or grounder) named it.
    pub target: Option<String>,
    /// The target's box, pixels of the original scene image; `Some` only for `grasp`.
    #[serde(rename = "box")]
    pub box_px: Option<PixelBox>,
    /// Every box given (original pixels): for `clarify`, the objects to choose from.
    pub candidates: Vec<PixelBox>,
    /// What to show the operator.
    pub reply: String,
    /// Why this verdict differs from what the model literally said (a box dropped, an
    /// invalid box turned into `erroneous`, ...), for the transcript and the viewer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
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
    pub fn to_original(&self, b: &RawBox) -> Result<PixelBox, String> {
        let [a, c, x, y] = b.coords;
        if ![a, c, x, y].iter().all(|v| v.is_finite()) {
            return Err("the box has a non-finite number".into());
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
            return Err(format!("the box {:?} has zero area", b.coords));
        }
        if cx2 <= cx1 || cy2 <= cy1 || x2 <= 0.0 || y2 <= 0.0 || x1 >= w || y1 >= h {
            return Err(format!("the box {:?} lies outside the image", b.coords));
        }
        Ok(PixelBox {
            x1: cx1 as u32,
            y1: cy1 as u32,
            x2: cx2 as u32,
            y2: cy2 as u32,
        })
    }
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
                if !valid.iter().any(|(q, _)| iou(q, &px) > 0.9) {
                    valid.push((px, b.label.clone()));
                }
            }
            Err(e) => problems.push(e),
        }
    }
    if let Some(m) = &reply.malformed_box {
        problems.push(m.clone());
    }
    let cut_off = reply.truncated || *finish == FinishReason::Length;
    let text = reply
        .reply
        .clone()
        .filter(|s| !s.is_empty())
        .or_else(|| (!reply.prose.is_empty()).then(|| reply.prose.clone()));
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
            kind: VerdictKind::Irrelevant,
            target: None,
            box_px: None,
            candidates: Vec::new(),
            reply: text.unwrap_or_default(),
            note: (!reply.boxes.is_empty())
                .then(|| "an irrelevant verdict's box was dropped".into()),
        },
        Some(StatedKind::Erroneous) => Verdict {
            kind: VerdictKind::Erroneous,
            target,
            box_px: None,
            candidates: Vec::new(),
            reply: text.unwrap_or_else(|| {
                "The target is not in the scene. Please check the scene or the instruction.".into()
            }),
            note: (!reply.boxes.is_empty())
                .then(|| "the erroneous verdict carried a box; dropped".into()),
        },
        Some(StatedKind::Clarify) => Verdict {
            kind: VerdictKind::Clarify,
            target,
            box_px: None,
            reply: text.unwrap_or_else(|| which_one(&valid)),
            candidates,
            note: None,
        },
        // A cut-off reply may have lost digits of its last number: never grasp on it.
        Some(StatedKind::Grasp) => match if cut_off { 0 } else { valid.len() } {
            1 => Verdict {
                kind: VerdictKind::Grasp,
                target,
                box_px: Some(valid[0].0),
                candidates,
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
                    kind: VerdictKind::Erroneous,
                    target,
                    box_px: None,
                    candidates: Vec::new(),
                    reply: format!("No grasp: {why}. Nothing will move; please ask again."),
                    note: Some(why),
                }
            }
            _ => Verdict {
                kind: VerdictKind::Clarify,
                target,
                box_px: None,
                reply: which_one(&valid),
                candidates,
                note: Some(format!(
                    "the model gave {} boxes for one target",
                    valid.len()
                )),
            },
        },
        None => {
            if cut_off {
                Verdict {
                    kind: VerdictKind::Erroneous,
                    target,
                    box_px: None,
                    candidates: Vec::new(),
                    reply: "No grasp: the model's reply was cut off. Nothing will move; please ask again.".into(),
                    note: Some("truncated reply without a verdict".into()),
                }
            } else {
                Verdict {
                    kind: VerdictKind::Irrelevant,
                    target: None,
                    box_px: None,
                    candidates: Vec::new(),
                    reply: text.unwrap_or_default(),
                    note: Some("the model answered without a verdict or a box".into()),
                }
            }
        }
    }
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

fn iou(a: &PixelBox, b: &PixelBox) -> f64 {
    let ix = a.x2.min(b.x2).saturating_sub(a.x1.max(b.x1)) as f64;
    let iy = a.y2.min(b.y2).saturating_sub(a.y1.max(b.y1)) as f64;
    let inter = ix * iy;
    let area = |p: &PixelBox| p.width() as f64 * p.height() as f64;
    let union = area(a) + area(b) - inter;
    if union <= 0.0 { 0.0 } else { inter / union }
}
