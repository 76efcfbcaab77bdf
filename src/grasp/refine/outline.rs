//! What a pad facing no observed point can still tell: the outline of the columns
//! between the pads, the way the unseen face runs.

use nalgebra::Point3;

use crate::grasp::columns::{max_f, min_f};

/// Which pad of the jaw: at negative or positive x in G.
#[derive(Debug, Clone, Copy)]
pub(super) enum Side {
    Left,
    Right,
}

/// The outline the columns between the pads present to each pad: per strip across
/// the pad's width (y in G), the column nearest that pad (x in G). A single view sees
/// no face on the far side of an object; the top surface's edge still tells which way
/// that face runs (the volume under an observed surface is taken as solid).
pub(super) struct PadOutline {
    half_width_m: f64,
    /// Per strip: the least and the greatest x met, metres.
    strips: [(f64, f64); PadOutline::STRIPS],
}

impl PadOutline {
    const STRIPS: usize = 8;

    pub(super) fn new(finger_width_m: f64) -> Self {
        PadOutline {
            half_width_m: finger_width_m / 2.0,
            strips: [(f64::INFINITY, f64::NEG_INFINITY); PadOutline::STRIPS],
        }
    }

    /// A column's part between the pads, from `a` to `b` (G, metres).
    pub(super) fn add(&mut self, a: &Point3<f64>, b: &Point3<f64>) {
        let y = (a.y + b.y) / 2.0;
        let f = (y + self.half_width_m) / (2.0 * self.half_width_m);
        if !(0.0..1.0).contains(&f) {
            return;
        }
        let k = ((f * PadOutline::STRIPS as f64) as usize).min(PadOutline::STRIPS - 1);
        let e = &mut self.strips[k];
        e.0 = min_f(e.0, min_f(a.x, b.x));
        e.1 = max_f(e.1, max_f(a.x, b.x));
    }

    /// dx/dy of the least-squares line through the outline `side`'s pad meets, over
    /// at least half the pad's strips; `None` with fewer.
    pub(super) fn slope(&self, side: Side) -> Option<f64> {
        let w = 2.0 * self.half_width_m / PadOutline::STRIPS as f64;
        // Sums over the strips met: count, y, x, y*y, y*x.
        let (mut n, mut sy, mut sx, mut syy, mut syx) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (k, &(least, greatest)) in self.strips.iter().enumerate() {
            if !least.is_finite() {
                continue;
            }
            let y = -self.half_width_m + (k as f64 + 0.5) * w;
            let x = match side {
                Side::Left => least,
                Side::Right => greatest,
            };
            n += 1.0;
            sy += y;
            sx += x;
            syy += y * y;
            syx += y * x;
        }
        if n < (PadOutline::STRIPS / 2) as f64 {
            return None;
        }
        let var_y = syy - sy * sy / n;
        (var_y > 1e-12).then(|| (syx - sy * sx / n) / var_y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outline a pad meets, from the columns between the pads: square to the closing
    /// axis it runs along y (slope 0); at a box's corner turned 45 degrees it runs at 45
    /// degrees (slope 1 on the left pad, whose nearest columns are at the least x);
    /// met over less than half the pad's width it says nothing.
    #[test]
    fn the_pad_outline_runs_the_way_the_columns_edge_does() {
        let width = 0.02;
        let column = |x: f64, y: f64| (Point3::new(x, y, -0.01), Point3::new(x, y, 0.01));
        let strips = |f: &dyn Fn(f64) -> Vec<f64>| {
            let mut o = PadOutline::new(width);
            for k in 0..20 {
                let y = -0.0095 + k as f64 * 0.001;
                for x in f(y) {
                    let (a, b) = column(x, y);
                    o.add(&a, &b);
                }
            }
            o
        };
        // A face square to the closing axis on both sides: 30 mm across.
        let square = strips(&|_| vec![-0.015, 0.0, 0.015]);
        assert!(square.slope(Side::Left).unwrap().abs() < 1e-9);
        assert!(square.slope(Side::Right).unwrap().abs() < 1e-9);
        // A corner turned 45 degrees: the left pad meets a face along x = y - 0.015.
        let corner = strips(&|y| vec![y - 0.015, 0.015]);
        assert!((corner.slope(Side::Left).unwrap() - 1.0).abs() < 0.05);
        assert!(corner.slope(Side::Right).unwrap().abs() < 1e-9);
        // Columns over a quarter of the pad's width only.
        let mut narrow = PadOutline::new(width);
        for y in [0.006, 0.007, 0.008, 0.009] {
            let (a, b) = column(-0.01, y);
            narrow.add(&a, &b);
        }
        assert_eq!(narrow.slope(Side::Left), None);
    }
}
