//! Mark numbers drawn into an image (the terminal's graphics and the model's image).

/// The background of a mark's number where no theme says otherwise (the model is told
/// "a black number on a yellow label").
pub const MARK_LABEL_BG: [u8; 3] = [255, 215, 0];

/// Draws each mark's number at its place on `img`: black digits of a 3x5 font on a
/// `bg` label, scaled with the image (so a model reading a resized image still can).
pub fn draw_mark_labels(img: &mut image::RgbImage, marks: &[(usize, (u32, u32))], bg: [u8; 3]) {
    let (w, h) = img.dimensions();
    let cell = (w.max(h) / 160).max(2);
    for (n, (u, v)) in marks {
        let digits: Vec<u32> = n
            .to_string()
            .chars()
            .filter_map(|c| c.to_digit(10))
            .collect();
        let (bw, bh) = ((4 * digits.len() as u32 + 1) * cell, 7 * cell);
        let (x0, y0) = (u.saturating_sub(bw / 2), v.saturating_sub(bh / 2));
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                let (gx, gy) = ((x - x0) / cell, (y - y0) / cell);
                let k = gx.saturating_sub(1) / 4;
                let ink = gx >= 1
                    && (1..=5).contains(&gy)
                    && (gx - 1) % 4 < 3
                    && digits.get(k as usize).is_some_and(|d| {
                        DIGITS[*d as usize][(gy - 1) as usize] >> (2 - (gx - 1) % 4) & 1 == 1
                    });
                img.put_pixel(x, y, image::Rgb(if ink { [0, 0, 0] } else { bg }));
            }
        }
    }
}

/// A 3x5 pixel font for the digits, a row's three bits left to right.
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];
