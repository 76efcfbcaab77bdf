//! The image as sent: resized client-side to sides that are multiples of 28 with a
//! pixel count inside every server's smart-resize range, so the server's own resize is
//! the identity and Qwen2.5-VL's absolute pixels are pixels of the image we sent.

use std::io::Cursor;

use image::{RgbImage, imageops::FilterType};
use serde::{Deserialize, Serialize};

use super::SentImage;

/// How the scene image is prepared for the model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImagePolicy {
    /// Pixel-count range of the sent image. The defaults are the intersection of the
    /// servers' ranges: HF/qwen-vl-utils [3136, 12,845,056], Ollama [3136, 2,097,152],
    /// DashScope cookbook [512*28^2, 2048*28^2].
    pub min_pixels: u64,
    pub max_pixels: u64,
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
}

impl Default for ImagePolicy {
    fn default() -> Self {
        ImagePolicy {
            min_pixels: 512 * 28 * 28,
            max_pixels: 2048 * 28 * 28,
            jpeg_quality: 90,
        }
    }
}

/// Patch side of Qwen2-VL and later: sent sides are multiples of it.
pub const FACTOR: u32 = 28;

/// Qwen's `smart_resize`: sides rounded to multiples of 28, then scaled (keeping the
/// aspect ratio) into [min_pixels, max_pixels]. Returns (width, height).
pub fn smart_resize(width: u32, height: u32, min_pixels: u64, max_pixels: u64) -> (u32, u32) {
    let f = FACTOR as f64;
    let (w, h) = (width.max(1) as f64, height.max(1) as f64);
    let round = |x: f64| ((x / f).round().max(1.0) * f) as u32;
    let (mut wb, mut hb) = (round(w), round(h));
    let pixels = wb as u64 * hb as u64;
    if pixels > max_pixels {
        let beta = (w * h / max_pixels as f64).sqrt();
        wb = (((w / beta / f).floor()).max(1.0) * f) as u32;
        hb = (((h / beta / f).floor()).max(1.0) * f) as u32;
    } else if pixels < min_pixels {
        let beta = (min_pixels as f64 / (w * h)).sqrt();
        wb = ((w * beta / f).ceil() * f) as u32;
        hb = ((h * beta / f).ceil() * f) as u32;
    }
    (wb, hb)
}

/// Resizes and JPEG-encodes the scene image for the model.
pub fn prepare(original: &RgbImage, policy: &ImagePolicy) -> Result<SentImage, image::ImageError> {
    let (w0, h0) = original.dimensions();
    let (w, h) = smart_resize(w0, h0, policy.min_pixels, policy.max_pixels);
    let resized;
    let img = if (w, h) == (w0, h0) {
        original
    } else {
        resized = image::imageops::resize(original, w, h, FilterType::CatmullRom);
        &resized
    };
    let mut jpeg = Vec::new();
    let mut sink = Cursor::new(&mut jpeg);
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(
        &mut sink,
        policy.jpeg_quality.clamp(1, 100),
    );
    img.write_with_encoder(enc)?;
    Ok(SentImage {
        jpeg,
        width_px: w,
        height_px: h,
        original_width_px: w0,
        original_height_px: h0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_matches_the_documented_frames() {
        // formats.md: 640x480 -> 644x476 under HF/Ollama defaults, 756x560 with
        // min_pixels = 512*28^2.
        assert_eq!(smart_resize(640, 480, 3136, 12_845_056), (644, 476));
        assert_eq!(smart_resize(640, 480, 3136, 2_097_152), (644, 476));
        let d = ImagePolicy::default();
        let (w, h) = smart_resize(640, 480, d.min_pixels, d.max_pixels);
        assert_eq!((w, h), (756, 560));
        // ...and that frame is a fixed point of every server's resize.
        for (lo, hi) in [
            (3136, 12_845_056),
            (3136, 2_097_152),
            (d.min_pixels, d.max_pixels),
        ] {
            assert_eq!(smart_resize(w, h, lo, hi), (w, h));
        }
        // Large frames shrink into range, still multiples of 28.
        let (w, h) = smart_resize(1920, 1080, d.min_pixels, d.max_pixels);
        assert!(w % 28 == 0 && h % 28 == 0 && (w as u64 * h as u64) <= d.max_pixels);
    }
}
