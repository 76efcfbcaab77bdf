//! qwengrasp: language-driven robot grasping after QwenGrasp (Qwen-VL + REGNet).
//!
//! Data flow: [`scene`] (recorded RGB-D) -> [`vlm`] (the verdict and the target's box)
//! -> [`session`] (one proposal for `plan`, `ask` and the terminal: [`cloud`] points,
//! [`grasp`] Score -> box filter -> Grasp Region -> Refine, the base frame and the
//! arm's reach) -> (the operator's confirmation in [`tui`]) -> [`arm`]; [`viz`] logs
//! each step to Rerun; [`camera`] takes live frames from a ROS 2 camera as scenes.

pub mod arm;
pub mod camera;
pub mod cli;
pub mod cloud;
pub mod config;
pub mod grasp;
pub mod keys;
pub mod objects;
pub mod scene;
pub mod session;
pub mod setting;
pub mod shipped;
pub mod tui;
pub mod viz;
pub mod vlm;
