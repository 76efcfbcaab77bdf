//! The real arm's session as the app sees it: connected, connecting, or waiting to try
//! again. A controller that is slow to start, or a link that drops, is retried on a
//! back-off instead of leaving the session unable to send until a restart. Opening a
//! session sends no motion: the backends only connect and identify.

use std::time::{Duration, Instant};

use serde_json::json;

use super::{App, Effect, Phase, Who};

/// Waits before the 1st, 2nd, ... retry; the last one repeats.
pub const RETRY_BACKOFF: [Duration; 5] = [
    Duration::from_secs(1),
    Duration::from_secs(2),
    Duration::from_secs(4),
    Duration::from_secs(8),
    Duration::from_secs(10),
];

/// The state of a real arm's session (the sim arm is always connected).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ArmLink {
    /// A connect attempt is running; its answer comes back as `Event::ArmConnected`.
    pub connecting: bool,
    /// Failed attempts since the last success.
    pub failures: u32,
    /// When the next attempt starts (while not connected and not connecting).
    pub retry_at: Option<Instant>,
    /// The last failure, said once in the chat; later identical ones are only logged.
    pub last_error: Option<String>,
}

impl App {
    /// Opens (or re-opens) the real arm's session: the runtime connects in the
    /// background. The first call comes from the runtime at start, later ones from the
    /// back-off and `/connect`.
    pub fn connect_arm(&mut self) -> Vec<Effect> {
        self.link.connecting = true;
        self.link.retry_at = None;
        vec![Effect::ConnectArm]
    }

    /// `Event::ArmConnected`: the session opened, failed to open, or was lost.
    pub(super) fn arm_connected(&mut self, r: Result<String, String>) -> Vec<Effect> {
        self.link.connecting = false;
        match r {
            Ok(who) => {
                let after = self.link.failures;
                self.link = ArmLink::default();
                self.status.arm_connected = true;
                let retried = if after > 0 {
                    format!(" (after {after} failed attempts)")
                } else {
                    String::new()
                };
                self.say(Who::Arm, format!("arm connected: {who}{retried}"));
                vec![self.log(
                    "arm_connected",
                    json!({ "who": who, "failed_before": after }),
                )]
            }
            Err(e) => {
                self.status.arm_connected = false;
                let wait =
                    RETRY_BACKOFF[(self.link.failures as usize).min(RETRY_BACKOFF.len() - 1)];
                self.link.failures += 1;
                self.link.retry_at = Some(self.now + wait);
                if self.link.last_error.as_deref() != Some(e.as_str()) {
                    self.say(
                        Who::Arm,
                        format!(
                            "arm not connected: {e}. Nothing can be sent; retrying every few seconds (/connect tries now)."
                        ),
                    );
                    self.link.last_error = Some(e.clone());
                }
                vec![self.log(
                    "arm_not_connected",
                    json!({ "error": e, "failures": self.link.failures, "retry_in_s": wait.as_secs_f64() }),
                )]
            }
        }
    }

    /// Each tick: start the next attempt when it is due. Not while a motion runs: that
    /// motion has already failed with the link, and its report comes first.
    pub(super) fn retry_arm_if_due(&mut self) -> Vec<Effect> {
        match self.link.retry_at {
            Some(at)
                if !self.status.arm_connected
                    && !self.link.connecting
                    && self.now >= at
                    && !matches!(self.phase, Phase::Moving { .. }) =>
            {
                self.connect_arm()
            }
            _ => Vec::new(),
        }
    }

    /// `/connect`: try now instead of waiting for the back-off.
    pub(super) fn connect_command(&mut self) -> Vec<Effect> {
        if self.status.arm_connected {
            self.say(Who::System, "The arm is connected.");
            return Vec::new();
        }
        self.say(Who::System, "Connecting to the arm...");
        if self.link.connecting {
            Vec::new()
        } else {
            self.connect_arm()
        }
    }

    /// The status bar's arm state: connected, connecting, or the seconds to the next try.
    pub fn arm_link_label(&self) -> String {
        if self.status.arm_connected {
            "connected".into()
        } else if self.link.connecting {
            "connecting".into()
        } else if let Some(at) = self.link.retry_at {
            let s = at.saturating_duration_since(self.now).as_secs_f64().ceil();
            format!("disconnected, retry in {s:.0} s")
        } else {
            "disconnected".into()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys::Keymap;
    use crate::tui::app::{Event, StatusInfo};

    fn app() -> App {
        let theme = crate::tui::theme::Themes::built_in().load("dark").unwrap();
        let status = StatusInfo {
            vlm: "offline".into(),
            arm: "REAL ur5e".into(),
            arm_connected: false,
            viewer: "off".into(),
            image: "half-blocks".into(),
        };
        App::new(Vec::new(), Keymap::default(), theme, status, Instant::now())
    }

    fn connects(fx: &[Effect]) -> usize {
        fx.iter()
            .filter(|e| matches!(e, Effect::ConnectArm))
            .count()
    }

    /// Failures are retried after 1, 2, 4, 8, then every 10 s; a repeated error is said
    /// once; nothing is tried while a motion runs; a success resets the back-off.
    #[test]
    fn failures_are_retried_on_a_back_off() {
        let mut app = app();
        let t0 = app.now;
        assert_eq!(connects(&app.connect_arm()), 1);
        let mut waits = Vec::new();
        let mut at = t0;
        for _ in 0..6 {
            app.handle(Event::ArmConnected(Err("connection refused".into())));
            let due = app.link.retry_at.expect("a retry is planned");
            waits.push(due.duration_since(at).as_secs());
            // Not before it is due, once when due, and not again while it runs.
            assert_eq!(
                connects(&app.handle(Event::Tick(due - Duration::from_millis(1)))),
                0
            );
            assert_eq!(connects(&app.handle(Event::Tick(due))), 1);
            assert_eq!(
                connects(&app.handle(Event::Tick(due + Duration::from_secs(30)))),
                0
            );
            at = app.now;
        }
        assert_eq!(waits, [1, 2, 4, 8, 10, 10]);
        let said = app
            .chat
            .iter()
            .filter(|e| e.text.contains("arm not connected"))
            .count();
        assert_eq!(said, 1, "{:?}", app.chat);
        assert!(app.arm_link_label().contains("connecting"));

        // A motion running: the retry waits for its report.
        app.handle(Event::ArmConnected(Err("connection lost: reset".into())));
        app.phase = Phase::Moving { since: app.now };
        let due = app.link.retry_at.unwrap();
        assert_eq!(connects(&app.handle(Event::Tick(due))), 0);
        app.phase = Phase::Idle;
        assert_eq!(connects(&app.handle(Event::Tick(due))), 1);

        app.handle(Event::ArmConnected(Ok("fake controller".into())));
        assert!(app.status.arm_connected);
        assert_eq!(app.link, ArmLink::default());
        assert!(
            app.chat
                .last()
                .unwrap()
                .text
                .contains("after 7 failed attempts")
        );
        assert_eq!(
            connects(&app.handle(Event::Tick(due + Duration::from_secs(60)))),
            0
        );
        assert_eq!(app.arm_link_label(), "connected");
    }

    /// `/connect` tries at once, unless connected or already trying.
    #[test]
    fn the_connect_command_tries_now() {
        let mut app = app();
        app.handle(Event::ArmConnected(Err("connection refused".into())));
        assert!(app.arm_link_label().starts_with("disconnected, retry in"));
        assert_eq!(connects(&app.connect_command()), 1);
        assert_eq!(connects(&app.connect_command()), 0);
        app.handle(Event::ArmConnected(Ok("fake".into())));
        assert_eq!(connects(&app.connect_command()), 0);
    }
}
