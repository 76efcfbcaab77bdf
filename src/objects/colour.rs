//! Colours: sRGB to CIELAB, the distance that tells objects apart, and names.

/// The distance between two CIELAB colours with lightness weighted by a half (0.3
/// between greys): the shaded and lit sides of one object differ mostly in lightness,
/// two objects mostly in hue and chroma.
pub(super) fn lab_gap(a: [f64; 3], b: [f64; 3]) -> f64 {
    // Between two greys (white, grey, black) shading is all there is to tell them by:
    // lightness weighs less still.
    let grey = |c: [f64; 3]| c[1].hypot(c[2]) < 12.0;
    let w = if grey(a) && grey(b) { 0.3 } else { 0.5 };
    ((w * (a[0] - b[0])).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// How far colour `a` is from `b` in chromaticity alone: CIELAB's a* and b* over
/// L* + 16 (all three scale alike when the same surface is lit less), so a shadow on
/// the table is near the table's colour and a part of another colour far from it; in
/// CIELAB units at `b`'s lightness.
pub(super) fn chromaticity_gap(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (ka, kb) = ((a[0] + 16.0).max(1.0), (b[0] + 16.0).max(1.0));
    (a[1] / ka - b[1] / kb).hypot(a[2] / ka - b[2] / kb) * kb
}

/// The mean CIELAB (D65) of the lit half of `pixels` in `color` (those at or above
/// the median lightness: the shaded side of a round object reads darker than its
/// colour); `None` when none are in the image.
pub(super) fn mean_lab(color: &image::RgbImage, pixels: &[(u32, u32)]) -> Option<[f64; 3]> {
    let mut labs: Vec<[f64; 3]> = pixels
        .iter()
        .filter(|&&(u, v)| u < color.width() && v < color.height())
        .map(|&(u, v)| srgb_to_lab(color.get_pixel(u, v).0))
        .collect();
    if labs.is_empty() {
        return None;
    }
    labs.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let lit = &labs[labs.len() / 2..];
    let mut sum = [0.0; 3];
    for l in lit {
        for k in 0..3 {
            sum[k] += l[k];
        }
    }
    Some(sum.map(|s| s / lit.len() as f64))
}

/// sRGB (8 bit) to CIELAB, D65 white (the sRGB and CIE 15 formulas).
pub fn srgb_to_lab(rgb: [u8; 3]) -> [f64; 3] {
    let lin = |c: u8| {
        let c = c as f64 / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let (r, g, b) = (lin(rgb[0]), lin(rgb[1]), lin(rgb[2]));
    let x = 0.4124 * r + 0.3576 * g + 0.1805 * b;
    let y = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    let z = 0.0193 * r + 0.1192 * g + 0.9505 * b;
    let f = |t: f64| {
        if t > 216.0 / 24389.0 {
            t.cbrt()
        } else {
            (24389.0 / 27.0 * t + 16.0) / 116.0
        }
    };
    let (fx, fy, fz) = (f(x / 0.95047), f(y), f(z / 1.08883));
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// A colour's name from its CIELAB: black, grey or white by lightness when the chroma
/// is low (and white for a light, slightly warm one), else the hue's name (with brown
/// for dark oranges and yellows).
pub fn colour_name(lab: [f64; 3]) -> &'static str {
    let [l, a, b] = lab;
    let chroma = (a * a + b * b).sqrt();
    if chroma < 12.0 {
        return if l < 30.0 {
            "black"
        } else if l > 75.0 {
            "white"
        } else {
            "grey"
        };
    }
    // White under a warm light: indoor lamps are warmer than D65, and a white object
    // under them reads light and a little yellow (the gqcnn frames' white boxes and
    // tubes: lightness 87-93, chroma 13-31); a yellow object is far more saturated.
    let hue = b.atan2(a).to_degrees().rem_euclid(360.0);
    if l >= 80.0 && chroma < 32.0 && (60.0..115.0).contains(&hue) {
        return "white";
    }
    // Hue bands from the sRGB primaries' CIELAB hues: red 40, orange 74, yellow 102,
    // green 136, cyan 196, blue 306, magenta 328 degrees (the grey light of a
    // rendered or lit scene moves them by a few degrees).
    match hue {
        // Pink: a light red, or a red turned toward magenta (sRGB (255, 115, 180)
        // is L 66, hue 353).
        h if !(52.0..345.0).contains(&h) => {
            if (l > 70.0 && chroma < 45.0) || (l > 55.0 && !(15.0..345.0).contains(&h)) {
                "pink"
            } else {
                "red"
            }
        }
        h if h < 84.0 => {
            if l < 50.0 {
                "brown"
            } else {
                "orange"
            }
        }
        h if h < 110.0 => {
            if l < 45.0 {
                "brown"
            } else {
                "yellow"
            }
        }
        h if h < 185.0 => "green",
        // Cyan: sRGB (0, 204, 217) is hue 206.
        h if h < 250.0 => "cyan",
        h if h < 312.0 => "blue",
        _ => "purple",
    }
}

/// A colour's name on a table of colour `table_lab` that casts its light on what stands
/// on it: a dark colour of about the table's hue (within 25 degrees) with less than 3/4
/// of its chroma is a black (lightness under 50) or grey (under 65) object tinted by
/// the table, not a dark one of that hue. On the gqcnn frames' green board, black
/// plastic reads as olive (L 30-47, chroma 20-45 toward the board's hue), grey plastic
/// lighter (L 56-61); on a table of chroma under 25 (grey, white, wood) nothing
/// changes.
pub fn colour_name_on(lab: [f64; 3], table_lab: [f64; 3]) -> &'static str {
    let chroma = |c: [f64; 3]| c[1].hypot(c[2]);
    let hue = |c: [f64; 3]| c[2].atan2(c[1]).to_degrees();
    let (c, table_c) = (chroma(lab), chroma(table_lab));
    let hue_gap = (hue(lab) - hue(table_lab) + 180.0).rem_euclid(360.0) - 180.0;
    if table_c >= 25.0 && lab[0] < 65.0 && hue_gap.abs() < 25.0 && c < 0.75 * table_c {
        return if lab[0] < 50.0 { "black" } else { "grey" };
    }
    colour_name(lab)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The named colours of plain sRGB primaries and greys.
    #[test]
    fn colours_are_named_from_cielab() {
        for (rgb, name) in [
            ([220, 30, 30], "red"),
            ([30, 160, 40], "green"),
            ([30, 60, 200], "blue"),
            ([240, 220, 40], "yellow"),
            ([240, 140, 20], "orange"),
            ([130, 40, 170], "purple"),
            ([0, 204, 217], "cyan"),
            ([255, 115, 180], "pink"),
            ([110, 70, 30], "brown"),
            ([250, 250, 250], "white"),
            ([128, 128, 128], "grey"),
            ([15, 15, 15], "black"),
        ] {
            assert_eq!(colour_name(srgb_to_lab(rgb)), name, "{rgb:?}");
        }
        // A white box under a warm lamp is white; a light yellow box is yellow.
        assert_eq!(colour_name([88.0, 3.0, 20.0]), "white");
        assert_eq!(colour_name([90.0, -5.0, 70.0]), "yellow");
        assert_eq!(colour_name([70.0, 3.0, 20.0]), "orange");
        // On a green board: olive black plastic is black, a lighter olive grey, a
        // green object stays green, and on a grey table the olive is green.
        let board = [85.0, -42.0, 60.0];
        assert_eq!(colour_name_on([39.0, -20.0, 34.0], board), "black");
        assert_eq!(colour_name_on([45.0, -45.0, 55.0], board), "green");
        assert_eq!(colour_name_on([60.0, -20.0, 34.0], board), "grey");
        assert_eq!(colour_name_on([70.0, -20.0, 34.0], board), "green");
        assert_eq!(colour_name_on([39.0, 40.0, 30.0], board), "red");
        assert_eq!(
            colour_name_on([39.0, -20.0, 34.0], [70.0, 2.0, 6.0]),
            "green"
        );
        // A shadow on the green board (its sRGB halved) is near the
        // board in chromaticity and far in CIELAB; a white part is far in both.
        let lit = srgb_to_lab([190, 240, 20]);
        let shade = srgb_to_lab([95, 120, 10]);
        let white = srgb_to_lab([225, 225, 215]);
        assert!(chromaticity_gap(shade, lit) < 15.0, "{shade:?} {lit:?}");
        assert!(lab_gap(shade, lit) > 25.0);
        assert!(chromaticity_gap(white, lit) > 60.0);
        // D65 white is L 100, a = b = 0.
        let w = srgb_to_lab([255, 255, 255]);
        assert!(
            (w[0] - 100.0).abs() < 0.1 && w[1].abs() < 0.5 && w[2].abs() < 0.5,
            "{w:?}"
        );
    }
}
