//! Pixel boxes on an image: parsing, checks against the image, area, intersection over
//! union.

use serde::{Deserialize, Serialize};

/// Why a pixel box is not one on the image (`[x1, y1, x2, y2]`, pixels).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BoxError {
    #[error("box {bbox:?} is empty: it needs x2 > x1 and y2 > y1")]
    Empty { bbox: [u32; 4] },
    #[error("box {bbox:?} lies outside the {width}x{height} image")]
    OutsideImage {
        bbox: [u32; 4],
        width: u32,
        height: u32,
    },
    #[error("expected X1,Y1,X2,Y2 (four integers), got '{0}'")]
    NotFourNumbers(String),
    #[error("'{part}' in box '{text}' is not a non-negative pixel index")]
    NotAPixel { part: String, text: String },
}

/// A pixel box `[x1, y1, x2, y2]`: x right, y down, `x2`/`y2` exclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "[u32; 4]", into = "[u32; 4]")]
pub struct PixelBox {
    pub x1: u32,
    pub y1: u32,
    pub x2: u32,
    pub y2: u32,
}

impl From<[u32; 4]> for PixelBox {
    fn from(b: [u32; 4]) -> Self {
        PixelBox {
            x1: b[0],
            y1: b[1],
            x2: b[2],
            y2: b[3],
        }
    }
}

impl From<PixelBox> for [u32; 4] {
    fn from(b: PixelBox) -> Self {
        [b.x1, b.y1, b.x2, b.y2]
    }
}

impl PixelBox {
    /// Checks the spec's rules against an image of `width` x `height` pixels.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), BoxError> {
        let bbox = <[u32; 4]>::from(*self);
        if self.x2 <= self.x1 || self.y2 <= self.y1 {
            return Err(BoxError::Empty { bbox });
        }
        if self.x2 > width || self.y2 > height {
            return Err(BoxError::OutsideImage {
                bbox,
                width,
                height,
            });
        }
        Ok(())
    }

    /// Parses `X1,Y1,X2,Y2` (the `--box` argument).
    pub fn parse(s: &str) -> Result<PixelBox, BoxError> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 4 {
            return Err(BoxError::NotFourNumbers(s.to_string()));
        }
        let mut v = [0u32; 4];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && *x >= 0.0)
                .map(|x| x.round() as u32)
                .ok_or_else(|| BoxError::NotAPixel {
                    part: p.to_string(),
                    text: s.to_string(),
                })?;
        }
        Ok(PixelBox::from(v))
    }

    #[inline]
    pub fn contains(&self, u_px: f64, v_px: f64) -> bool {
        u_px >= self.x1 as f64 - 0.5
            && u_px < self.x2 as f64 - 0.5
            && v_px >= self.y1 as f64 - 0.5
            && v_px < self.y2 as f64 - 0.5
    }

    pub fn width(&self) -> u32 {
        self.x2 - self.x1
    }
    pub fn height(&self) -> u32 {
        self.y2 - self.y1
    }

    /// Intersection over union with `other` (0 when both are empty).
    pub fn iou(&self, other: &PixelBox) -> f64 {
        let ix = self.x2.min(other.x2).saturating_sub(self.x1.max(other.x1)) as f64;
        let iy = self.y2.min(other.y2).saturating_sub(self.y1.max(other.y1)) as f64;
        let inter = ix * iy;
        let area = |p: &PixelBox| p.width() as f64 * p.height() as f64;
        let union = area(self) + area(other) - inter;
        if union <= 0.0 { 0.0 } else { inter / union }
    }
}
