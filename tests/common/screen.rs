//! The terminal as the operator sees it: a frame drawn as the event loop draws it (the
//! app told what was shown), the screen as text, and the confirm card read off the
//! screen's cells, so a test checks what was on screen, not what the app thinks it drew.

// Each test crate that includes this module uses only some of its helpers.
#![allow(dead_code)]

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;

use qwengrasp::tui::app::{App, ConfirmCard};
use qwengrasp::tui::ui;

/// Draws `app` in a `w` x `h` window and tells it what was shown ([`App::drawn`]), as
/// the event loop does after every draw.
pub fn draw(app: &mut App, w: u16, h: u16) -> Terminal<TestBackend> {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    let mut drawn = Default::default();
    t.draw(|f| drawn = ui::render(app, f)).unwrap();
    app.drawn(drawn);
    t
}

/// The buffer as text, a line per row.
pub fn text(buf: &Buffer) -> String {
    let mut s = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            s.push_str(buf[(x, y)].symbol());
        }
        s.push('\n');
    }
    s
}

/// The text inside the confirm card's border (its rows joined, no whitespace), found
/// from the " CONFIRM GRASP " title on the screen; `None` when no card is drawn.
pub fn card_text(buf: &Buffer) -> Option<String> {
    let rows: Vec<Vec<String>> = (0..buf.area.height)
        .map(|y| {
            (0..buf.area.width)
                .map(|x| buf[(x, y)].symbol().to_string())
                .collect()
        })
        .collect();
    let (y0, at) = rows.iter().enumerate().find_map(|(y, r)| {
        let line: String = r.concat();
        line.find("CONFIRM GRASP")
            .map(|i| (y, line[..i].chars().count()))
    })?;
    let x0 = (0..at).rev().find(|&x| rows[y0][x] == "┌")?;
    let x1 = (at..rows[y0].len()).find(|&x| rows[y0][x] == "┐")?;
    let y1 = (y0 + 1..rows.len()).find(|&y| rows[y][x0] == "└")?;
    let mut s = String::new();
    for r in &rows[y0 + 1..y1] {
        s.push_str(&r[x0 + 1..x1].concat());
    }
    Some(s.split_whitespace().collect())
}

/// The lines of a card that must be readable before it is sent, as the test knows
/// them from the card's own plan (not from the render pass): reach, speed, gripper,
/// tool, frame, each waypoint's pose as the backend sends it, and the key line.
pub fn required_lines(card: &ConfirmCard, confirm_key: &str) -> Vec<String> {
    let c = &card.plan;
    let mut v = vec![format!("frame: {}", c.frame_name)];
    match &c.motion {
        Ok(m) => {
            let d = &m.delivery;
            v.push("reach: reachable".into());
            v.push(format!("speed: {}", d.speed));
            v.push(format!(
                "gripper: {}",
                d.gripper.describe(m.open_width_m, m.width_m)
            ));
            v.push(format!("tool: {}", d.tool.describe()));
            for (w, pose, _) in m.waypoints() {
                v.push(format!("{w}: {}", d.show(pose)));
            }
        }
        Err(e) => v.push(format!("NOT reachable: {e}")),
    }
    v.push(format!("{confirm_key} send to arm"));
    v
}

/// Every required line of `card` is inside the card's border on the screen.
pub fn card_whole_on(buf: &Buffer, card: &ConfirmCard, confirm_key: &str) -> bool {
    let Some(shown) = card_text(buf) else {
        return false;
    };
    required_lines(card, confirm_key).iter().all(|l| {
        let l: String = l.split_whitespace().collect();
        shown.contains(&l)
    })
}
