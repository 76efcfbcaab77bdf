//! An order among the candidates by place or size: "the second from the left", "the
//! third largest", "the last one on the right".

use super::super::grammar::{Ordinal, Parsed};
use super::super::wording::ordinal_word;
use super::Ctx;
use crate::vlm::Verdict;

impl Ctx<'_> {
    /// The `p.ordinal`-th of `cand` ordered by `p`'s place word (or, without one, its
    /// superlative); `None` when `p` asks for no order.
    pub(super) fn by_order(
        &self,
        p: &Parsed,
        cand: &[usize],
        notes: &mut Vec<String>,
    ) -> Option<Verdict> {
        let o = p.ordinal?;
        if cand.len() < 2 || (p.dirs.is_empty() && p.superlatives.is_empty()) {
            return None;
        }
        let mut vals: Vec<(usize, f64)> = match p.superlatives.first() {
            Some(&s) if p.dirs.is_empty() => {
                cand.iter().map(|&i| (i, self.sup_value(i, s))).collect()
            }
            _ => self
                .single_place(cand, &p.dirs)
                .map(|(raw, _)| raw)
                .unwrap_or_else(|| self.place_values(cand, &p.dirs)),
        };
        vals.sort_by(|a, b| a.1.total_cmp(&b.1));
        let k = match o {
            Ordinal::Nth(k) => k,
            Ordinal::Last => vals.len() - 1,
        };
        Some(match vals.get(k) {
            Some(&(i, _)) => {
                notes.push(format!("by order: {}", ordinal_word(k + 1)));
                self.grasp(i, notes.clone())
            }
            None => self.erroneous(
                &format!("a {} one", ordinal_word(k + 1)),
                "fewer objects than the order asked for",
            ),
        })
    }
}
