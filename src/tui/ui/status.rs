//! The bars: the scene bar above (scene, labels) and the status bar below (model, phase,
//! arm, viewer, image, camera).

use ratatui::Frame;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

use super::*;
use crate::tui::app::{App, Phase};
use crate::tui::card::CardShown;

pub(super) fn render_scene_bar(app: &App, f: &mut Frame, area: Rect) {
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

pub(super) fn render_status(app: &App, f: &mut Frame, area: Rect, card: Option<&CardShown>) {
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
        Span::raw(format!("{} {}", app.status.arm, app.arm_link_label())),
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
pub(super) fn camera_state(app: &App, l: &crate::tui::app::LiveCamera) -> String {
    let waiting = app.is_live(app.wanted.scene_index) && app.scene.is_none();
    match (waiting, l.age(app.now)) {
        (true, _) if app.scene_error.is_some() => "capture failed (Ctrl+R retries)".into(),
        (true, _) => "capturing...".into(),
        (false, Some(age)) => format!("frame {:.1} s old", age.as_secs_f64()),
        (false, None) => "no frame yet (Ctrl+R)".into(),
    }
}
