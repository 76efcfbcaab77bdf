//! The transcript: each turn's badge and text, word-wrapped, and the welcome above it.

use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph};
use unicode_width::UnicodeWidthStr;

use super::*;
use crate::tui::app::{App, Who};
use crate::tui::theme::Theme;
use crate::vlm::verdict::VerdictKind;

pub(super) fn badge(kind: VerdictKind, t: &Theme) -> Span<'static> {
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
pub(super) fn chat_lines(app: &App, width: usize) -> Vec<Line<'static>> {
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

pub(super) fn render_chat(app: &App, f: &mut Frame, area: Rect) {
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

/// The welcome ([`super::super::welcome::welcome`]) wrapped to `width`, and a blank line
/// after it; nothing once the operator has sent an instruction.
pub(super) fn welcome_lines(app: &App, width: usize) -> Vec<Line<'static>> {
    let t = &app.theme;
    let text = super::super::welcome::welcome(app);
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
