//! The render pass: draws [`App`] and changes nothing.

use ratatui::Frame;
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Paragraph, Widget, Wrap};
use unicode_width::UnicodeWidthStr;

use super::app::{App, FrameId, Overlay, Phase, Who};
use super::card::{CardShown, Drawn};
use super::card_view;
use super::theme::Theme;
use crate::scene::PixelBox;
use crate::vlm::verdict::VerdictKind;

/// Smallest usable window, cells.
pub const MIN_COLS: u16 = 80;
pub const MIN_ROWS: u16 = 20;

const SPINNER: [&str; 10] = ["⠋", "⠙", "⠹", "⠸", "⠼", "⠴", "⠦", "⠧", "⠇", "⠏"];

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

pub fn render(app: &App, f: &mut Frame) -> Drawn {
    render_with(app, f, &mut Graphics::default())
}

/// The window's parts, cells. The render pass draws in them and the card's layout
/// ([`card_view::place`]) is computed from them: one function, so what is measured is
/// what is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Areas {
    pub scene_bar: Rect,
    /// Between the scene bar and the input box: the transcript and the scene panel.
    pub middle: Rect,
    pub chat: Rect,
    pub panel: Rect,
    /// The scene panel inside its border.
    pub panel_inner: Rect,
    pub input: Rect,
    pub status: Rect,
    /// Every row above the status bar.
    pub above_status: Rect,
}

impl Areas {
    /// The parts of a window of `area` (at least [`MIN_COLS`] x [`MIN_ROWS`]).
    pub fn of(app: &App, area: Rect) -> Areas {
        let input_rows = (app.input.lines().len() as u16).clamp(1, 5) + 2;
        let rows = Layout::default()
            .direction(Direction::Vertical)
            .constraints([
                Constraint::Length(1),
                Constraint::Min(5),
                Constraint::Length(input_rows),
                Constraint::Length(1),
            ])
            .split(area);
        let cols = Layout::default()
            .direction(Direction::Horizontal)
            .constraints([Constraint::Percentage(55), Constraint::Percentage(45)])
            .split(rows[1]);
        Areas {
            scene_bar: rows[0],
            middle: rows[1],
            chat: cols[0],
            panel: cols[1],
            panel_inner: Block::default().borders(Borders::ALL).inner(cols[1]),
            input: rows[2],
            status: rows[3],
            above_status: Rect {
                height: area.height.saturating_sub(rows[3].height),
                ..area
            },
        }
    }
}

/// Renders `app`; `gfx` only caches the encoded scene image. Returns what the frame
/// showed of the confirm card, for [`App::drawn`].
pub fn render_with(app: &App, f: &mut Frame, gfx: &mut Graphics) -> Drawn {
    let area = f.area();
    let t = &app.theme;
    let base = Style::default().fg(t.fg).bg(t.bg);
    f.buffer_mut().set_style(area, base);
    if area.width < MIN_COLS || area.height < MIN_ROWS {
        let msg = format!(
            "The window is too small: {}x{} cells. qwengrasp needs at least {MIN_COLS}x{MIN_ROWS}; enlarge it (Ctrl+C twice quits).",
            area.width, area.height
        );
        f.render_widget(
            Paragraph::new(msg)
                .style(Style::default().fg(t.warning))
                .wrap(Wrap { trim: true }),
            area,
        );
        return Drawn {
            card: app
                .card
                .as_ref()
                .map(|c| CardShown::not_drawn(c.id, (area.width, area.height))),
        };
    }
    let areas = Areas::of(app, area);
    let placed = app
        .card
        .as_ref()
        .map(|c| (c.id, card_view::place(app, c, &areas)));
    let help = app.help.then(|| help_rect(app, area));
    let shown = placed.as_ref().map(|(id, p)| p.shown(*id, area, help));
    render_scene_bar(app, f, areas.scene_bar);
    // A card drawn over the transcript keeps its newest lines visible above it.
    let card_rect = placed.as_ref().map(|(_, p)| p.rect);
    render_chat(app, f, above(areas.chat, card_rect));
    render_scene_panel(app, f, &areas, card_rect, gfx);
    let input_block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(t.border))
        .title(Span::styled(" instruction ", Style::default().fg(t.muted)));
    let inner = input_block.inner(areas.input);
    f.render_widget(input_block, areas.input);
    f.render_widget(&app.input, inner);
    render_status(app, f, areas.status, shown.as_ref());
    if let Some((_, p)) = placed {
        card_view::render_card(app, p, f);
    }
    if let Some(r) = help {
        render_help(app, f, r);
    }
    Drawn { card: shown }
}

fn render_scene_bar(app: &App, f: &mut Frame, area: Rect) {
    let t = &app.theme;
    let n = app.entries();
    let entry = if app.is_live(app.index) {
        "live"
    } else {
        "scene"
    };
    let mut spans = vec![Span::styled(
        format!(" {entry} {}/{} ", if n == 0 { 0 } else { app.index + 1 }, n),
        Style::default()
            .fg(Color::Black)
            .bg(t.accent)
            .add_modifier(Modifier::BOLD),
    )];
    match &app.scene {
        Some(s) => {
            spans.push(Span::styled(
                format!(" {} ", s.scene.name()),
                Style::default().fg(t.fg).add_modifier(Modifier::BOLD),
            ));
            let labels: Vec<&str> = s
                .scene
                .meta
                .objects
                .iter()
                .map(|o| o.label.as_str())
                .collect();
            let objs = if labels.is_empty() {
                match &s.marks {
                    Some(m) => format!(
                        "no labels: {} object{} found, numbered on the image",
                        m.objects.len(),
                        if m.objects.len() == 1 { "" } else { "s" }
                    ),
                    None => "no labelled objects".to_string(),
                }
            } else {
                labels.join(", ")
            };
            spans.push(Span::styled(
                format!(" · {objs}"),
                Style::default().fg(t.muted),
            ));
            if s.scene.t_base_cam.is_none() {
                spans.push(Span::styled(
                    "  (no camera_to_base)",
                    Style::default().fg(t.muted),
                ));
            }
        }
        None => spans.push(Span::styled(
            match &app.scene_error {
                Some(e) => format!(" {e}"),
                None if app.is_live(app.index) => " capturing a camera frame...".into(),
                None => " loading...".into(),
            },
            Style::default().fg(t.muted),
        )),
    }
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

fn badge(kind: VerdictKind, t: &Theme) -> Span<'static> {
    let c = match kind {
        VerdictKind::Grasp => t.grasp,
        VerdictKind::Erroneous => t.erroneous,
        VerdictKind::Irrelevant => t.irrelevant,
        VerdictKind::Clarify => t.clarify,
    };
    Span::styled(
        format!(" {} ", kind.as_str().to_uppercase()),
        Style::default()
            .fg(Color::Black)
            .bg(c)
            .add_modifier(Modifier::BOLD),
    )
}

/// The transcript as wrapped lines of `width` cells.
fn chat_lines(app: &App, width: usize) -> Vec<Line<'static>> {
    let t = &app.theme;
    let mut out = Vec::new();
    for e in &app.chat {
        let (who, color) = match e.who {
            Who::Operator => ("you", t.operator),
            Who::Assistant => ("qwen", t.assistant),
            Who::System => ("sys", t.system),
            Who::Arm => ("arm", t.arm),
        };
        let mut head = vec![
            Span::styled(
                format!("{} ", e.at.format("%H:%M:%S")),
                Style::default().fg(t.muted),
            ),
            Span::styled(
                format!("{who:<4} "),
                Style::default().fg(color).add_modifier(Modifier::BOLD),
            ),
        ];
        if let Some(b) = e.badge {
            head.push(badge(b, t));
            head.push(Span::raw(" "));
        }
        let indent = 14usize;
        let head_w: usize = head.iter().map(|s| s.content.width()).sum();
        let mut text = e.text.clone();
        if e.streaming {
            text.push_str(&format!(" {}", SPINNER[app.spinner % SPINNER.len()]));
        }
        let style = Style::default().fg(if e.who == Who::System { t.system } else { t.fg });
        let first_w = width.saturating_sub(head_w).max(10);
        let rest_w = width.saturating_sub(indent).max(10);
        let wrapped = wrap(&text, first_w, rest_w);
        for (i, piece) in wrapped.into_iter().enumerate() {
            if i == 0 {
                let mut l = head.clone();
                l.push(Span::styled(piece, style));
                out.push(Line::from(l));
            } else {
                out.push(Line::from(vec![
                    Span::raw(" ".repeat(indent)),
                    Span::styled(piece, style),
                ]));
            }
        }
    }
    out
}

/// Word wrap by display width: the first line `first` cells, the others `rest`.
pub fn wrap(text: &str, first: usize, rest: usize) -> Vec<String> {
    let mut lines = Vec::new();
    for para in text.split('\n') {
        let mut cur = String::new();
        let mut limit = if lines.is_empty() { first } else { rest };
        for word in para.split(' ') {
            let ww = word.width();
            let cw = cur.width();
            if cw > 0 && cw + 1 + ww > limit {
                lines.push(std::mem::take(&mut cur));
                limit = rest;
            }
            if !cur.is_empty() {
                cur.push(' ');
            }
            // A word longer than the line is cut.
            let mut w = word.to_string();
            while w.width() > limit {
                let mut head = String::new();
                for ch in w.chars() {
                    if (head.clone() + &ch.to_string()).width() > limit.saturating_sub(cur.width())
                    {
                        break;
                    }
                    head.push(ch);
                }
                if head.is_empty() {
                    break;
                }
                cur.push_str(&head);
                lines.push(std::mem::take(&mut cur));
                limit = rest;
                w = w[head.len()..].to_string();
            }
            cur.push_str(&w);
        }
        lines.push(cur);
    }
    lines
}

fn render_chat(app: &App, f: &mut Frame, area: Rect) {
    let t = &app.theme;
    let title = if app.scroll_up > 0 {
        format!(
            " transcript (scrolled up {}; PgDn to follow) ",
            app.scroll_up
        )
    } else {
        " transcript ".to_string()
    };
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(t.border))
        .title(Span::styled(title, Style::default().fg(t.muted)));
    let inner = block.inner(area);
    f.render_widget(block, area);
    let mut lines = welcome_lines(app, inner.width as usize);
    lines.extend(chat_lines(app, inner.width as usize));
    let h = inner.height as usize;
    let max_up = lines.len().saturating_sub(h);
    let up = (app.scroll_up as usize).min(max_up);
    let end = lines.len() - up;
    let start = end.saturating_sub(h);
    let shown: Vec<Line> = lines[start..end].to_vec();
    f.render_widget(Paragraph::new(shown), inner);
}

/// The welcome ([`super::welcome::welcome`]) wrapped to `width`, and a blank line
/// after it; nothing once the operator has sent an instruction.
fn welcome_lines(app: &App, width: usize) -> Vec<Line<'static>> {
    let t = &app.theme;
    let text = super::welcome::welcome(app);
    let mut out = Vec::new();
    for (i, para) in text.iter().enumerate() {
        let style = if i == 0 {
            Style::default().fg(t.fg).add_modifier(Modifier::BOLD)
        } else {
            Style::default().fg(t.muted)
        };
        for piece in wrap(para, width.max(10), width.max(10)) {
            out.push(Line::from(Span::styled(piece, style)));
        }
    }
    if !out.is_empty() {
        out.push(Line::from(""));
    }
    out
}

/// The rows of `area` above `card` when the card is drawn over it (all of `area`
/// otherwise).
fn above(area: Rect, card: Option<Rect>) -> Rect {
    match card {
        Some(c) if c.intersects(area) => Rect {
            height: c.y.saturating_sub(area.y).min(area.height),
            ..area
        },
        _ => area,
    }
}

/// The scene panel: its border and the image, above the card when the card is drawn
/// over the panel (`card`), so a terminal's graphics never cover the card.
fn render_scene_panel(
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

fn render_status(app: &App, f: &mut Frame, area: Rect, card: Option<&CardShown>) {
    let t = &app.theme;
    let spin = SPINNER[app.spinner % SPINNER.len()];
    let state = match &app.phase {
        Phase::Idle => match card {
            Some(c) if !c.whole() => {
                format!("card not shown whole: {} refused ", app.keymap.confirm)
            }
            Some(_) => format!("awaiting {} ", app.keymap.confirm),
            None => "ready".into(),
        },
        Phase::Asking { since, .. } => {
            format!(
                "{spin} asking {:.1}s",
                app.now.saturating_duration_since(*since).as_secs_f64()
            )
        }
        Phase::Planning { since, .. } => {
            format!(
                "{spin} planning {:.1}s",
                app.now.saturating_duration_since(*since).as_secs_f64()
            )
        }
        Phase::Moving { since } => format!(
            "{spin} MOVING {:.1}s ({} halts)",
            app.now.saturating_duration_since(*since).as_secs_f64(),
            app.keymap.halt
        ),
    };
    let sep = Span::styled(" │ ", Style::default().fg(t.border));
    let mut spans = vec![
        Span::styled(" VLM ", Style::default().fg(t.muted)),
        Span::raw(app.status.vlm.clone()),
        sep.clone(),
        Span::styled(state, Style::default().fg(t.accent)),
        sep.clone(),
        Span::styled("arm ", Style::default().fg(t.muted)),
        Span::raw(format!(
            "{} {}",
            app.status.arm,
            if app.status.arm_connected {
                "connected"
            } else {
                "disconnected"
            }
        )),
        sep.clone(),
        Span::styled("viewer ", Style::default().fg(t.muted)),
        Span::raw(app.status.viewer.clone()),
        sep.clone(),
        Span::styled("image ", Style::default().fg(t.muted)),
        Span::raw(app.status.image.clone()),
    ];
    if let Some(l) = &app.live {
        spans.push(sep.clone());
        spans.push(Span::styled("camera ", Style::default().fg(t.muted)));
        spans.push(Span::raw(format!("{} {}", l.label, camera_state(app, l))));
    }
    spans.push(sep);
    spans.push(Span::styled("? help", Style::default().fg(t.muted)));
    f.render_widget(Paragraph::new(Line::from(spans)), area);
}

/// The camera's part of the status bar: capturing, or the newest frame's age.
fn camera_state(app: &App, l: &crate::tui::app::LiveCamera) -> String {
    let waiting = app.is_live(app.wanted.scene_index) && app.scene.is_none();
    match (waiting, l.age(app.now)) {
        (true, _) if app.scene_error.is_some() => "capture failed (Ctrl+R retries)".into(),
        (true, _) => "capturing...".into(),
        (false, Some(age)) => format!("frame {:.1} s old", age.as_secs_f64()),
        (false, None) => "no frame yet (Ctrl+R)".into(),
    }
}

/// Where the help overlay goes in a window of `area`.
fn help_rect(app: &App, area: Rect) -> Rect {
    let rows = app.keymap.help().len() as u16;
    let w = 72.min(area.width.saturating_sub(4));
    let h = (rows + 4).min(area.height.saturating_sub(2));
    Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    }
}

fn render_help(app: &App, f: &mut Frame, r: Rect) {
    let t = &app.theme;
    let items = app.keymap.help();
    let lines: Vec<Line> = items
        .into_iter()
        .map(|(k, what)| {
            Line::from(vec![
                Span::styled(
                    format!(" {k:<22}"),
                    Style::default().fg(t.accent).add_modifier(Modifier::BOLD),
                ),
                Span::raw(what),
            ])
        })
        .collect();
    let block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(t.accent))
        .title(" keys (Esc closes) ")
        .style(Style::default().bg(t.card_bg).fg(t.fg));
    f.render_widget(Clear, r);
    f.render_widget(Paragraph::new(lines).block(block), r);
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
fn with_overlay(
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
fn overlay_boxes(o: &Overlay, candidate: Color, target: Color) -> Vec<(&PixelBox, Color)> {
    o.candidate_boxes
        .iter()
        .map(|b| (b, candidate))
        .chain(o.target_box.iter().map(|b| (b, target)))
        .collect()
}

/// The four edges of a pixel box, `inset` pixels in from its exclusive right and
/// bottom sides so a line of that width stays inside.
fn box_edges(b: &PixelBox, inset: f64) -> [[(f64, f64); 2]; 4] {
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
