//! The verdicts a resolution ends in, worded: a grasp with where the object is, an
//! erroneous with what is visible, a question among candidates, no object for a purpose.

use super::*;
use crate::vlm::offline::wording::{join_and, join_or, ordinal_word, place_in_image};
use crate::vlm::{Verdict, VerdictBody};

impl Ctx<'_> {
    pub(in crate::vlm::offline) fn visible(&self) -> String {
        let labels: Vec<String> = self
            .scene
            .meta
            .objects
            .iter()
            .map(|o| format!("the {}", o.label))
            .collect();
        join_and(&labels)
    }

    pub(in crate::vlm::offline) fn erroneous(&self, what: &str, why: &str) -> Verdict {
        let what = what.trim();
        let article = if what.starts_with("anything")
            || what.starts_with("something")
            || what.starts_with("what ")
            || what.starts_with("the ")
        {
            ""
        } else if what.starts_with(['a', 'e', 'i', 'o', 'u']) {
            "an "
        } else {
            "a "
        };
        let seen = if self.scene.meta.objects.is_empty() {
            "no labelled objects".to_string()
        } else {
            self.visible()
        };
        let reply = format!(
            "[offline] I cannot find {article}{what} in this scene. I can see {seen}. Please check the request."
        );
        Verdict {
            body: VerdictBody::Erroneous {
                target: Some(what.to_string()),
            },
            reply,
            note: Some(if why.is_empty() {
                "offline keyword grounder: no labelled object matches".into()
            } else {
                format!("offline keyword grounder: {why}")
            }),
        }
    }

    pub(in crate::vlm::offline) fn grasp(&self, i: usize, notes: Vec<String>) -> Verdict {
        let b = self.bbox(i);
        let label = self.label(i).to_string();
        let mut reply = format!(
            "[offline] Grasping the {label} ({}).",
            self.where_in_image(i)
        );
        if let Some(pos) = &self.located[i].position_m {
            reply.push_str(&format!(
                " It is at ({:.2}, {:.2}, {:.2}) m in the {} frame.",
                pos.x, pos.y, pos.z, self.located[i].frame
            ));
        }
        let mut notes = notes;
        notes.dedup();
        Verdict {
            body: VerdictBody::Grasp {
                target: Some(label),
                box_px: b,
            },
            reply,
            note: Some(if notes.is_empty() {
                "offline keyword grounder".into()
            } else {
                format!("offline keyword grounder: {}", notes.join("; "))
            }),
        }
    }

    pub(in crate::vlm::offline) fn where_in_image(&self, i: usize) -> String {
        let c = self.scene.camera();
        let (x, y) = self.located[i].centre_px;
        format!("{} of the image", place_in_image(x, y, c.width, c.height))
    }

    /// No object is labelled as doing what it is for (`purpose`, "to cut with"): a
    /// question among `cand`, never a grasp on something unrelated.
    pub(in crate::vlm::offline) fn no_function(&self, cand: &[usize], purpose: &str) -> Verdict {
        let said = format!("Nothing here is labelled as something {purpose}.");
        let note = format!("no object's functions or attributes fit '{purpose}'");
        if let [only] = cand {
            return Verdict {
                body: VerdictBody::Clarify {
                    target: None,
                    candidates: vec![self.bbox(*only)],
                },
                reply: format!("[offline] {said} Do you mean the {}?", self.label(*only)),
                note: Some(format!("offline keyword grounder: {note}")),
            };
        }
        let mut v = self.clarify(cand, None, vec![note]);
        let rest = v.reply.strip_prefix("[offline] ").unwrap_or(&v.reply);
        v.reply = format!("[offline] {said} {rest}");
        v
    }

    pub(in crate::vlm::offline) fn clarify(
        &self,
        cand: &[usize],
        asked: Option<String>,
        notes: Vec<String>,
    ) -> Verdict {
        let xs: Vec<f64> = cand.iter().map(|&i| self.located[i].centre_px.0).collect();
        let ys: Vec<f64> = cand.iter().map(|&i| self.located[i].centre_px.1).collect();
        let spread = |v: &[f64]| {
            v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                - v.iter().cloned().fold(f64::INFINITY, f64::min)
        };
        let by_x = spread(&xs) >= spread(&ys);
        let mut order: Vec<usize> = cand.to_vec();
        order.sort_by(|&a, &b| {
            let (pa, pb) = (self.located[a].centre_px, self.located[b].centre_px);
            if by_x {
                pa.0.total_cmp(&pb.0)
            } else {
                pa.1.total_cmp(&pb.1)
            }
        });
        let n = order.len();
        let (first, last, axis) = if by_x {
            ("left", "right", "from the left")
        } else {
            ("top", "bottom", "from the top")
        };
        let place = |k: usize| -> String {
            let at = if by_x { "on the" } else { "at the" };
            match (n, k) {
                (2, 0) | (3, 0) => format!("{at} {first}"),
                (2, 1) | (3, 2) => format!("{at} {last}"),
                (3, 1) => "in the middle".into(),
                (_, 0) => format!("{at} far {first}"),
                (_, k) if k == n - 1 => format!("{at} far {last}"),
                (_, k) => format!("{} {axis}", ordinal_word(k + 1)),
            }
        };
        let items: Vec<String> = order
            .iter()
            .enumerate()
            .map(|(k, &i)| format!("the {} {}", self.label(i), place(k)))
            .collect();
        let reply = format!("[offline] Which one do you mean: {}?", join_or(&items));
        Verdict {
            body: VerdictBody::Clarify {
                target: asked,
                candidates: order.iter().map(|&i| self.bbox(i)).collect(),
            },
            reply,
            note: Some(if notes.is_empty() {
                format!("offline keyword grounder: {n} objects fit equally")
            } else {
                format!(
                    "offline keyword grounder: {n} objects fit equally; {}",
                    notes.join("; ")
                )
            }),
        }
    }
}
