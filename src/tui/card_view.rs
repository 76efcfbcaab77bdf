//! The confirm card on screen: its lines (read from the card's own plan, the value the
//! confirm key sends), where it goes in the window, and whether every line of it is
//! shown. The render pass draws it from [`place`] and reports the result
//! ([`CardShown`]); the confirm key sends only a card the last drawn frame showed whole.

use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Clear, Paragraph, Wrap};

use super::app::{App, ConfirmCard, PlannedGrasp};
use super::card::CardShown;
use super::ui::Areas;

/// Rows of the scene image kept above a card drawn in the panel.
pub const MIN_IMAGE_ROWS: u16 = 3;

/// The card laid out in a window.
#[derive(Debug, Clone)]
pub struct CardPlacement {
    pub rect: Rect,
    pub lines: Vec<Line<'static>>,
    /// The card's rows at `rect`'s width, borders included.
    pub rows_needed: usize,
    /// Rows of the card that `rect` cannot show.
    pub hidden_rows: usize,
}

/// Lays `card` out in the window whose areas are `areas`: in the scene panel when it
/// fits there, else over the middle rows, else over every row above the status bar, cut
/// (with a mark saying so) only when none of these is tall enough. Rows are counted
/// with the same word wrap the draw uses (`Paragraph::line_count`).
pub fn place(app: &App, card: &ConfirmCard, areas: &Areas) -> CardPlacement {
    let lines = card_lines(app, card);
    let para = Paragraph::new(lines.clone()).wrap(Wrap { trim: false });
    let rows_at = |width: u16| para.line_count(width.saturating_sub(2).max(1)) + 2;
    let bottom = |a: Rect, h: usize| Rect {
        y: a.y + a.height - h as u16,
        height: h as u16,
        ..a
    };
    // Where to try, in order, and the rows of each to leave free (the image's, in the
    // panel): the bottom of the scene panel; the bottom of the middle rows, over the
    // transcript and the panel; every row above the status bar, where a card too tall
    // even for that is cut.
    let tries = [
        (areas.panel_inner, MIN_IMAGE_ROWS),
        (areas.middle, 0),
        (areas.above_status, 0),
    ];
    let fit = |(area, keep): (Rect, u16)| {
        let n = rows_at(area.width);
        (area, n, area.height.saturating_sub(keep) as usize)
    };
    let mut chosen = fit(tries[0]);
    for t in &tries[1..] {
        if chosen.1 <= chosen.2 {
            break;
        }
        chosen = fit(*t);
    }
    let (area, n, room) = chosen;
    CardPlacement {
        rect: if n <= room { bottom(area, n) } else { area },
        lines,
        rows_needed: n,
        hidden_rows: n.saturating_sub(room),
    }
}

impl CardPlacement {
    /// What this placement shows of card `id`, with the help overlay (`help`, when
    /// open) drawn over it.
    pub fn shown(&self, id: u64, window: Rect, help: Option<Rect>) -> CardShown {
        CardShown {
            card: id,
            window: (window.width, window.height),
            drawn: true,
            rows_needed: self.rows_needed,
            hidden_rows: self.hidden_rows,
            covered_by_help: help.is_some_and(|h| h.intersects(self.rect)),
        }
    }
}

/// The card's depth-scale line, from the plan's value: muted when calibrated from the
/// support plane, a warning when uncalibrated although `support_plane_z_base` is set.
fn depth_scale_line(app: &App, c: &PlannedGrasp) -> Line<'static> {
    let color = if c.depth_scale.note.is_some() {
        app.theme.warning
    } else {
        app.theme.muted
    };
    Line::from(Span::styled(
        format!("depth scale: {}", c.depth_scale),
        Style::default().fg(color),
    ))
}

/// The confirm card's lines: every line about the motion is read from the card's own
/// plan (`card.plan.motion`), the value the confirm key sends.
pub fn card_lines(app: &App, card: &ConfirmCard) -> Vec<Line<'static>> {
    let t = &app.theme;
    let c = &card.plan;
    let p = c.t_base_grasp.translation.vector;
    let (r, pi, y) = c.t_base_grasp.rotation.euler_angles();
    let left = card.expires.saturating_duration_since(app.now).as_secs();
    let frame_color = if c.frame.real_refusal().is_some() {
        t.warning
    } else {
        t.muted
    };
    let mut lines = vec![
        Line::from(vec![
            Span::styled(
                card.target.clone(),
                Style::default().add_modifier(Modifier::BOLD),
            ),
            Span::styled(
                format!(
                    " [{}, {}, {}, {}] on {}",
                    card.box_px.x1, card.box_px.y1, card.box_px.x2, card.box_px.y2, card.scene_name
                ),
                Style::default().fg(t.muted),
            ),
        ]),
        Line::from(format!(
            "grasp ({:.3}, {:.3}, {:.3}) m rpy ({:.0}, {:.0}, {:.0}) deg, width {:.1} mm, score {:.2} ({}, {} rank)",
            p.x,
            p.y,
            p.z,
            r.to_degrees(),
            pi.to_degrees(),
            y.to_degrees(),
            c.width_m * 1e3,
            c.score,
            c.planner.describe(),
            c.ranker,
        )),
        Line::from(Span::styled(
            format!("frame: {}", c.frame_name),
            Style::default().fg(frame_color),
        )),
        depth_scale_line(app, c),
    ];
    let notes = if c.notes.is_empty() {
        String::new()
    } else {
        format!(" ({})", c.notes.join("; "))
    };
    match &c.motion {
        Ok(m) => {
            let d = &m.delivery;
            lines.push(Line::from(Span::styled(
                format!("reach: reachable{notes}"),
                Style::default().fg(t.grasp),
            )));
            lines.push(Line::from(format!("speed: {}", d.speed)));
            let gripper_color = if d.gripper == crate::arm::GripperCommand::None {
                t.warning
            } else {
                t.fg
            };
            lines.push(Line::from(Span::styled(
                format!("gripper: {}", d.gripper.describe(m.open_width_m, m.width_m)),
                Style::default().fg(gripper_color),
            )));
            lines.push(Line::from(format!("tool: {}", d.tool.describe())));
            for (w, pose, q) in m.waypoints() {
                let mut spans = vec![
                    Span::styled(format!("{w}: "), Style::default().fg(t.muted)),
                    Span::raw(d.show(pose)),
                ];
                if w == crate::arm::Waypoint::PreGrasp
                    && d.pre_grasp == crate::arm::PreGraspMove::Joints
                {
                    let deg: Vec<String> =
                        q.iter().map(|v| format!("{:.1}", v.to_degrees())).collect();
                    spans.push(Span::styled(
                        format!(", joint move to [{}] deg", deg.join(", ")),
                        Style::default().fg(t.muted),
                    ));
                }
                lines.push(Line::from(spans));
            }
        }
        Err(e) => lines.push(Line::from(Span::styled(
            format!("NOT reachable: {e}{notes}"),
            Style::default().fg(t.error),
        ))),
    }
    lines.push(Line::from(vec![
        Span::styled(
            format!(" {} ", app.keymap.confirm),
            Style::default()
                .fg(Color::Black)
                .bg(t.grasp)
                .add_modifier(Modifier::BOLD),
        ),
        Span::raw(" send to arm  "),
        Span::styled(" Esc ", Style::default().fg(Color::Black).bg(t.muted)),
        Span::raw(format!(" drop   expires in {left} s")),
    ]));
    lines
}

/// Draws the card where [`place`] put it; a cut card says on its bottom border how
/// many rows are missing and that the confirm key is refused until it fits.
pub fn render_card(app: &App, p: CardPlacement, f: &mut Frame) {
    let t = &app.theme;
    let mut block = Block::default()
        .borders(Borders::ALL)
        .border_style(Style::default().fg(t.grasp))
        .title(Span::styled(
            " CONFIRM GRASP ",
            Style::default().fg(t.grasp).add_modifier(Modifier::BOLD),
        ))
        .style(Style::default().bg(t.card_bg));
    if p.hidden_rows > 0 {
        block = block.title_bottom(Span::styled(
            format!(
                " \u{25bc} {} more rows: enlarge the window; {} is refused until the card fits ",
                p.hidden_rows, app.keymap.confirm
            ),
            Style::default()
                .fg(Color::Black)
                .bg(t.warning)
                .add_modifier(Modifier::BOLD),
        ));
    }
    f.render_widget(Clear, p.rect);
    f.render_widget(
        Paragraph::new(p.lines)
            .block(block)
            .wrap(Wrap { trim: false }),
        p.rect,
    );
}
