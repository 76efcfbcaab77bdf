//! The help overlay, generated from the key table.

use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Paragraph};

use crate::tui::app::App;

/// Where the help overlay goes in a window of `area`.
pub(super) fn help_rect(app: &App, area: Rect) -> Rect {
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

pub(super) fn render_help(app: &App, f: &mut Frame, r: Rect) {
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
