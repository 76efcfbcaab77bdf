//! qwengrasp: language-driven robot grasping after QwenGrasp (Qwen-VL + REGNet).
//!
//! Data flow: [`scene`] (recorded RGB-D) -> [`cloud`] (points in the camera frame)
//! -> [`grasp`] (Score -> box filter -> Grasp Region -> Refine) -> a plan.

pub mod arm;
pub mod ask;
pub mod cloud;
pub mod config;
pub mod grasp;
pub mod scene;
pub mod tui;
pub mod vlm;
