//! Which pixels of an image belong to one object: the mask the box filter keeps to
//! when the target comes with one (a mark found in a frame without labels).

/// A set of pixels of a `width` x `height` image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelMask {
    pub width: u32,
    pub height: u32,
    bits: Vec<bool>,
}

impl PixelMask {
    /// The mask of cells on a grid `stride` pixels apart (each cell the square of
    /// `stride` pixels from its corner), grown by `grow_px` pixels on every side: a
    /// grid's cells miss the pixels between them, and depth and colour may sit a pixel
    /// or two apart.
    pub fn from_cells(
        width: u32,
        height: u32,
        cells: &[(u32, u32)],
        stride: u32,
        grow_px: u32,
    ) -> PixelMask {
        let mut bits = vec![false; (width * height) as usize];
        for &(u, v) in cells {
            let (x0, y0) = (u.saturating_sub(grow_px), v.saturating_sub(grow_px));
            let (x1, y1) = (
                (u + stride + grow_px).min(width),
                (v + stride + grow_px).min(height),
            );
            for y in y0..y1 {
                for x in x0..x1 {
                    bits[(y * width + x) as usize] = true;
                }
            }
        }
        PixelMask {
            width,
            height,
            bits,
        }
    }

    /// Whether pixel `(u, v)` is in the mask (outside the image: no).
    pub fn contains(&self, u: u32, v: u32) -> bool {
        u < self.width && v < self.height && self.bits[(v * self.width + u) as usize]
    }

    /// How many pixels the mask holds.
    pub fn count(&self) -> usize {
        self.bits.iter().filter(|b| **b).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_fill_their_squares_and_grow() {
        let m = PixelMask::from_cells(10, 8, &[(2, 2)], 2, 1);
        assert!(m.contains(1, 1) && m.contains(4, 4));
        assert!(!m.contains(5, 5) && !m.contains(0, 0) && !m.contains(20, 2));
        assert_eq!(m.count(), 16);
    }
}
