//! The scene panel: the image in terminal graphics or half-blocks, with the target box, a
//! clarify's candidates, the marks and the gripper drawn over it.

use ratatui::Frame;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Style};
use ratatui::text::Span;
use ratatui::widgets::{Block, Borders, Widget};

use super::*;
use crate::scene::PixelBox;
use crate::tui::app::{App, FrameId, Overlay};
use crate::tui::theme::Theme;

/// Terminal graphics (kitty, sixel, iTerm2) when the terminal has them; half-blocks
/// otherwise. The encoded image is the one piece of render state: it is rebuilt only
/// when the scene or its overlay changes.
#[derive(Default)]
pub struct Graphics {
    pub picker: Option<ratatui_image::picker::Picker>,
    protocol: Option<(FrameId, Overlay, ratatui_image::protocol::StatefulProtocol)>,
}

impl Graphics {
    /// Asks the terminal which graphics protocol it speaks (call after entering the
    /// alternate screen, before reading events). Half-blocks need nothing from here.
    pub fn detect() -> Graphics {
        // A terminal that does not answer costs this long at start-up.
        let options = ratatui_image::picker::cap_parser::QueryStdioOptions {
            timeout_ms: 200,
            ..Default::default()
        };
        let picker = ratatui_image::picker::Picker::from_query_stdio_with_options(options)
            .ok()
            .filter(|p| p.protocol_type() != ratatui_image::picker::ProtocolType::Halfblocks);
        Graphics {
            picker,
            protocol: None,
        }
    }

    /// Graphics with a given protocol (tests, or a terminal known ahead).
    pub fn with_protocol(protocol: ratatui_image::picker::ProtocolType) -> Graphics {
        let mut p = ratatui_image::picker::Picker::halfblocks();
        p.set_protocol_type(protocol);
        Graphics {
            picker: Some(p),
            protocol: None,
        }
    }

    pub fn name(&self) -> &'static str {
        use ratatui_image::picker::ProtocolType::*;
        match self.picker.as_ref().map(|p| p.protocol_type()) {
            Some(Kitty) => "kitty",
            Some(Sixel) => "sixel",
            Some(Iterm2) => "iterm2",
            _ => "half-blocks",
        }
    }
}

/// The scene panel: its border and the image, above the card when the card is drawn
/// over the panel (`card`), so a terminal's graphics never cover the card.
pub(super) fn render_scene_panel(
    app: &App,
    f: &mut Frame,
    areas: &Areas,
    card: Option<Rect>,
    gfx: &mut Graphics,
) {
    let t = &app.theme;
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(t.border))
        .title(Span::styled(" scene ", Style::default().fg(t.muted)));
    let inner = areas.panel_inner;
    f.render_widget(block, areas.panel);
    let img_area = above(inner, card);
    if img_area.height == 0 {
        return;
    }
    if let (Some(s), Some(picker)) = (&app.scene, &gfx.picker) {
        let stale = !matches!(&gfx.protocol, Some((i, o, _)) if *i == s.frame && *o == app.overlay);
        if stale {
            let img = with_overlay(&s.color, &app.overlay, &mark_spots(s), t);
            let proto = picker.new_resize_protocol(image::DynamicImage::ImageRgb8(img));
            gfx.protocol = Some((s.frame, app.overlay.clone(), proto));
        }
        if let Some((_, _, proto)) = &mut gfx.protocol {
            f.render_stateful_widget(ratatui_image::StatefulImage::default(), img_area, proto);
        }
    } else if let Some(s) = &app.scene {
        SceneView {
            image: &s.color,
            overlay: &app.overlay,
            marks: &mark_spots(s),
            box_color: t.box_color,
            candidate_color: t.clarify,
            gripper_color: t.gripper,
            mark_color: t.mark,
        }
        .render(img_area, f.buffer_mut());
    }
}

/// The scene image in half-blocks (each cell two pixels tall), with the target box and
/// the gripper drawn over it.
pub struct SceneView<'a> {
    pub image: &'a image::RgbImage,
    pub overlay: &'a Overlay,
    /// A frame without labels: each object's number and where it goes, pixels.
    pub marks: &'a [(usize, (u32, u32))],
    pub box_color: Color,
    /// Boxes a clarify verdict lists.
    pub candidate_color: Color,
    pub gripper_color: Color,
    /// The marks' background.
    pub mark_color: Color,
}

/// The marks of a frame without labels: number and place on the image, pixels.
pub fn mark_spots(s: &crate::tui::card::LoadedScene) -> Vec<(usize, (u32, u32))> {
    s.marks
        .iter()
        .flat_map(|m| m.objects.iter().map(|o| (o.mark, o.mark_px)))
        .collect()
}

impl Widget for SceneView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let (iw, ih) = self.image.dimensions();
        if area.width == 0 || area.height == 0 || iw == 0 || ih == 0 {
            return;
        }
        // Canvas pixels: one per cell across, two per cell down.
        let scale = (area.width as f64 / iw as f64).min(2.0 * area.height as f64 / ih as f64);
        let cw = ((iw as f64 * scale).floor() as usize).max(1);
        let ch = ((ih as f64 * scale).floor() as usize).max(2);
        let mut canvas = vec![[0u8; 3]; cw * ch];
        for y in 0..ch {
            for x in 0..cw {
                // The mean of the source pixels this canvas pixel covers (sampled 2x2).
                let mut acc = [0u32; 3];
                for (dx, dy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                    let sx = (((x as f64 + dx) / scale) as u32).min(iw - 1);
                    let sy = (((y as f64 + dy) / scale) as u32).min(ih - 1);
                    let p = self.image.get_pixel(sx, sy).0;
                    for k in 0..3 {
                        acc[k] += p[k] as u32;
                    }
                }
                canvas[y * cw + x] = [(acc[0] / 4) as u8, (acc[1] / 4) as u8, (acc[2] / 4) as u8];
            }
        }
        let rgb = |c: Color| match c {
            Color::Rgb(r, g, b) => [r, g, b],
            Color::Yellow | Color::LightYellow => [255, 215, 0],
            Color::Green | Color::LightGreen => [0, 255, 0],
            Color::Red | Color::LightRed => [255, 60, 60],
            Color::Cyan | Color::LightCyan => [0, 255, 255],
            _ => [255, 255, 255],
        };
        let mut line = |a: (f64, f64), b: (f64, f64), color: [u8; 3]| {
            let (x0, y0) = (a.0 * scale, a.1 * scale);
            let (x1, y1) = (b.0 * scale, b.1 * scale);
            let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
            for i in 0..=n {
                let s = i as f64 / n as f64;
                let x = x0 + (x1 - x0) * s;
                let y = y0 + (y1 - y0) * s;
                if x >= 0.0 && y >= 0.0 && (x as usize) < cw && (y as usize) < ch {
                    canvas[y as usize * cw + x as usize] = color;
                }
            }
        };
        for (b, c) in overlay_boxes(self.overlay, self.candidate_color, self.box_color) {
            for [p, q] in box_edges(b, 1.0) {
                line(p, q, rgb(c));
            }
        }
        for seg in &self.overlay.gripper_segments_px {
            line(seg[0], seg[1], rgb(self.gripper_color));
        }
        let x_off = area.x + (area.width - cw as u16) / 2;
        for cy in 0..(ch / 2).min(area.height as usize) {
            for cx in 0..cw.min(area.width as usize) {
                let top = canvas[(2 * cy) * cw + cx];
                let bot = canvas[(2 * cy + 1) * cw + cx];
                if let Some(cell) = buf.cell_mut((x_off + cx as u16, area.y + cy as u16)) {
                    cell.set_symbol("▀")
                        .set_fg(Color::Rgb(top[0], top[1], top[2]))
                        .set_bg(Color::Rgb(bot[0], bot[1], bot[2]));
                }
            }
        }
        // The marks' numbers as text over the image, centred on their place.
        for (n, (u, v)) in self.marks {
            let text = n.to_string();
            let cx = (*u as f64 * scale) as i64 - text.len() as i64 / 2;
            let cy = (*v as f64 * scale / 2.0) as i64;
            let (w, h) = (cw.min(area.width as usize) as i64, (ch / 2) as i64);
            if cy < 0 || cy >= h.min(area.height as i64) {
                continue;
            }
            let x0 = cx.clamp(0, (w - text.len() as i64).max(0));
            for (k, ch) in text.chars().enumerate() {
                let x = x0 + k as i64;
                if x < w
                    && let Some(cell) = buf.cell_mut((x_off + x as u16, area.y + cy as u16))
                {
                    cell.set_char(ch)
                        .set_fg(Color::Black)
                        .set_bg(self.mark_color);
                }
            }
        }
    }
}

/// The scene image with the target box and the gripper drawn in (for graphics protocols).
pub(super) fn with_overlay(
    img: &image::RgbImage,
    o: &Overlay,
    marks: &[(usize, (u32, u32))],
    t: &Theme,
) -> image::RgbImage {
    let mut out = img.clone();
    let (w, h) = out.dimensions();
    let rgb = |c: Color| match c {
        Color::Rgb(r, g, b) => image::Rgb([r, g, b]),
        _ => image::Rgb([255, 215, 0]),
    };
    let mut line = |a: (f64, f64), b: (f64, f64), c: image::Rgb<u8>| {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for i in 0..=n {
            let s = i as f64 / n as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * s, a.1 + (b.1 - a.1) * s);
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                let (px, py) = (x + dx, y + dy);
                if px >= 0.0 && py >= 0.0 && (px as u32) < w && (py as u32) < h {
                    out.put_pixel(px as u32, py as u32, c);
                }
            }
        }
    };
    for (b, c) in overlay_boxes(o, t.clarify, t.box_color) {
        for [p, q] in box_edges(b, 2.0) {
            line(p, q, rgb(c));
        }
    }
    for seg in &o.gripper_segments_px {
        line(seg[0], seg[1], rgb(t.gripper));
    }
    // The marks' numbers: black digits on the mark colour.
    let bg = match t.mark {
        Color::Rgb(r, g, b) => [r, g, b],
        _ => crate::objects::MARK_LABEL_BG,
    };
    crate::objects::draw_mark_labels(&mut out, marks, bg);
    out
}

/// The boxes to draw: a clarify's candidates, then the target on top.
pub(super) fn overlay_boxes(
    o: &Overlay,
    candidate: Color,
    target: Color,
) -> Vec<(&PixelBox, Color)> {
    o.candidate_boxes
        .iter()
        .map(|b| (b, candidate))
        .chain(o.target_box.iter().map(|b| (b, target)))
        .collect()
}

/// The four edges of a pixel box, `inset` pixels in from its exclusive right and
/// bottom sides so a line of that width stays inside.
pub(super) fn box_edges(b: &PixelBox, inset: f64) -> [[(f64, f64); 2]; 4] {
    let (x1, y1, x2, y2) = (
        b.x1 as f64,
        b.y1 as f64,
        b.x2 as f64 - inset,
        b.y2 as f64 - inset,
    );
    [
        [(x1, y1), (x2, y1)],
        [(x2, y1), (x2, y2)],
        [(x2, y2), (x1, y2)],
        [(x1, y2), (x1, y1)],
    ]
}
