//! The render pass: draws [`App`] and changes nothing.
//! One file per component: [`scene`], [`chat`], [`status`], [`help`]; the card is
//! [`super::card_view`].

mod chat;
mod help;
mod scene;
mod status;

use ratatui::Frame;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::Style;
use ratatui::text::Span;
use ratatui::widgets::{Block, Borders, Paragraph, Wrap};

use super::app::App;
use super::card::{CardShown, Drawn};
use super::card_view;

pub use chat::wrap;
use chat::*;
use help::*;
use scene::*;
pub use scene::{Graphics, SceneView, mark_spots};
use status::*;

/// Smallest usable window, cells.
pub const MIN_COLS: u16 = 80;
pub const MIN_ROWS: u16 = 20;

pub(super) const SPINNER: [&str; 10] = ["⠋", "⠙", "⠹", "⠸", "⠼", "⠴", "⠦", "⠧", "⠇", "⠏"];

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
