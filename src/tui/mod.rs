//! The operator's terminal: a chat session over recorded scenes, grasp preview, and an
//! explicit confirm that sends the pose to the arm.

pub mod app;
pub mod card;
pub mod card_view;
pub mod run;
pub mod theme;
pub mod ui;
pub mod welcome;
