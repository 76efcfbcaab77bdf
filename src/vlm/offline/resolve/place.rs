//! Places in the image: the tie tolerance, the objects that are alone at a place, each
//! candidate's value along the asked directions, superlatives.

use super::*;
use crate::vlm::offline::grammar::{Dir, Sup};

impl Ctx<'_> {
    pub(in crate::vlm::offline) fn tie_px(&self) -> f64 {
        let c = self.scene.camera();
        0.01 * c.width.max(c.height) as f64
    }

    /// One place word: its raw values (pixels or metres) and the tie tolerance.
    pub(in crate::vlm::offline) fn single_place(
        &self,
        cand: &[usize],
        dirs: &[Dir],
    ) -> Option<(Vec<(usize, f64)>, f64)> {
        let d = dirs[0];
        if dirs.iter().any(|x| *x != d) || d == Dir::Center {
            return None;
        }
        let vals = cand
            .iter()
            .map(|&i| {
                let o = &self.located[i];
                let z = o.depth_m.unwrap_or(f64::INFINITY);
                let v = match d {
                    Dir::Left => o.centre_px.0,
                    Dir::Right => -o.centre_px.0,
                    Dir::Top => o.centre_px.1,
                    Dir::Bottom => -o.centre_px.1,
                    Dir::Front => z,
                    Dir::Back => -z,
                    Dir::Nearest => o.distance_m,
                    Dir::Farthest => -o.distance_m,
                    Dir::Center => 0.0,
                };
                (i, v)
            })
            .collect();
        let tol = match d {
            Dir::Front | Dir::Back | Dir::Nearest | Dir::Farthest => 0.003,
            _ => self.tie_px(),
        };
        Some((vals, tol))
    }

    /// Lower is better for each place word; words combine ("top left") after scaling
    /// each to the candidates' spread.
    pub(in crate::vlm::offline) fn place_values(
        &self,
        cand: &[usize],
        dirs: &[Dir],
    ) -> Vec<(usize, f64)> {
        let mut total = vec![0.0; cand.len()];
        let mut seen = Vec::new();
        for &d in dirs {
            if seen.contains(&d) {
                continue;
            }
            seen.push(d);
            let raw: Vec<f64> = cand
                .iter()
                .map(|&i| {
                    let o = &self.located[i];
                    let (x, y) = o.centre_px;
                    let z = o.depth_m.unwrap_or(f64::INFINITY);
                    match d {
                        Dir::Left => x,
                        Dir::Right => -x,
                        Dir::Top => y,
                        Dir::Bottom => -y,
                        Dir::Front => z,
                        Dir::Back => -z,
                        Dir::Nearest => o.distance_m,
                        Dir::Farthest => -o.distance_m,
                        Dir::Center => 0.0,
                    }
                })
                .collect();
            let raw = if d == Dir::Center {
                let n = cand.len() as f64;
                let mx = cand
                    .iter()
                    .map(|&i| self.located[i].centre_px.0)
                    .sum::<f64>()
                    / n;
                let my = cand
                    .iter()
                    .map(|&i| self.located[i].centre_px.1)
                    .sum::<f64>()
                    / n;
                cand.iter()
                    .map(|&i| {
                        let (x, y) = self.located[i].centre_px;
                        ((x - mx).powi(2) + (y - my).powi(2)).sqrt()
                    })
                    .collect()
            } else {
                raw
            };
            let finite: Vec<f64> = raw.iter().copied().filter(|v| v.is_finite()).collect();
            let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let span = (hi - lo).max(1e-9);
            for (t, v) in total.iter_mut().zip(&raw) {
                *t += if v.is_finite() { (v - lo) / span } else { 1.0 };
            }
        }
        cand.iter().copied().zip(total).collect()
    }

    /// Lower is better.
    pub(in crate::vlm::offline) fn sup_value(&self, i: usize, s: Sup) -> f64 {
        let o = &self.located[i];
        let b = o.bbox;
        let (w, h) = o
            .size_m
            .unwrap_or((b.width() as f64 * 1e-3, b.height() as f64 * 1e-3));
        match s {
            Sup::Largest => -(w * h),
            Sup::Smallest => w * h,
            Sup::Longest => -w.max(h),
            Sup::Shortest => o.height_m.unwrap_or(w.max(h)),
            Sup::Tallest => -o.height_m.unwrap_or(h),
            Sup::Widest => -w.min(h),
            Sup::Thinnest => w.min(h),
        }
    }
}
