//! Two touching parts of one colour that are two objects: two black parts lying one
//! against the other read as one colour, and where they meet the surface sinks into a
//! valley towards the table. One object's own folds (a teddy's arm, a brick's studs)
//! are creases too, but shallow beside its height, and a mug's inside lies within the
//! mug's outline.

use super::{Border, FindSettings};

/// What the valley test reads of a set of joined segments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Extent {
    /// The highest cell above the plane, metres.
    pub top_m: f64,
    /// The grid box of its cells: least x, least y, greatest x, greatest y.
    pub box_cells: [u32; 4],
}

impl Extent {
    /// The extent of `cells` (grid indices, `gw` cells a row).
    pub fn of(cells: &[usize], gw: u32, height_m: impl Fn(usize) -> f64) -> Self {
        cells.iter().fold(
            Extent {
                top_m: 0.0,
                box_cells: [u32::MAX, u32::MAX, 0, 0],
            },
            |e, &i| {
                let (x, y) = (i as u32 % gw, i as u32 / gw);
                let b = e.box_cells;
                Extent {
                    top_m: e.top_m.max(height_m(i)),
                    box_cells: [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)],
                }
            },
        )
    }

    /// The extent of both sets joined.
    pub fn join(&mut self, other: &Extent) {
        let (b, o) = (&mut self.box_cells, other.box_cells);
        *b = [
            b[0].min(o[0]),
            b[1].min(o[1]),
            b[2].max(o[2]),
            b[3].max(o[3]),
        ];
        self.top_m = self.top_m.max(other.top_m);
    }

    fn holds(&self, other: &Extent) -> bool {
        let (b, o) = (self.box_cells, other.box_cells);
        o[0] >= b[0] && o[1] >= b[1] && o[2] <= b[2] && o[3] <= b[3]
    }
}

/// Whether sets `a` and `b`, of one colour and each of `valley_min_m2` or more, are
/// two objects: `shared` (their border, summed over their segments) runs along a
/// crease for `valley_creased` of it or more, over `valley_min_cells` or more, and
/// stands on average at most `1 - valley_depth` of the lower one's top above the
/// plane; and neither one's box holds the other's.
pub(super) fn parted_by_valley(shared: &Border, a: &Extent, b: &Extent, s: &FindSettings) -> bool {
    let cells = shared.joined;
    if cells == 0 || cells < s.valley_min_cells {
        return false;
    }
    if (shared.creased as f64) < s.valley_creased * cells as f64 {
        return false;
    }
    if a.holds(b) || b.holds(a) {
        return false;
    }
    let lower_m = a.top_m.min(b.top_m);
    let floor_m = shared.floor_um as f64 * 1e-6 / cells as f64;
    lower_m > 0.0 && floor_m <= (1.0 - s.valley_depth) * lower_m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn extent(top_m: f64, box_cells: [u32; 4]) -> Extent {
        Extent { top_m, box_cells }
    }

    fn border(joined: u32, creased: u32, floor_m: f64) -> Border {
        Border {
            joined,
            creased,
            near: joined,
            floor_um: (floor_m * 1e6) as u64 * joined as u64,
            ..Border::default()
        }
    }

    /// A bar 42 mm high beside a block 44 mm high, the border between them 26 mm up
    /// (the black bar and block of gqcnn-clutter-3): two objects. A flashlight's head
    /// and body, the border 31 mm up on a 34 mm body: one. A mug's inside, however
    /// deep, lies within the mug's box: one. A border without creases, or too short
    /// to say: one.
    #[test]
    fn a_border_deep_in_a_valley_parts_two_objects_of_one_colour() {
        let s = FindSettings::default();
        let bar = extent(0.042, [127, 98, 168, 134]);
        let block = extent(0.044, [127, 125, 158, 151]);
        assert!(parted_by_valley(&border(17, 15, 0.026), &bar, &block, &s));
        assert!(!parted_by_valley(
            &border(17, 15, 0.031),
            &bar,
            &extent(0.034, [127, 125, 158, 151]),
            &s
        ));
        let mug = extent(0.052, [145, 102, 230, 141]);
        let inside = extent(0.042, [152, 108, 192, 137]);
        assert!(!parted_by_valley(&border(40, 30, 0.005), &mug, &inside, &s));
        assert!(!parted_by_valley(&border(17, 0, 0.010), &bar, &block, &s));
        assert!(!parted_by_valley(&border(3, 3, 0.010), &bar, &block, &s));
    }
}
