//! qwengrasp: language-driven robot grasping after QwenGrasp (Qwen-VL + REGNet).
//!
//! Data flow: [`scene`] (recorded RGB-D) -> [`cloud`] (points in the camera frame)
//! -> [`grasp`] (Score -> box filter -> Grasp Region -> Refine) -> a plan -> (the
//! operator's confirmation in [`tui`]) -> [`arm`]; [`viz`] logs each step to Rerun.

pub mod arm;
pub mod ask;
pub mod cloud;
pub mod config;
pub mod grasp;
pub mod models;
pub mod scene;
pub mod shipped;
pub mod tui;
pub mod viz;
pub mod vlm;
