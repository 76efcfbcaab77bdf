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
