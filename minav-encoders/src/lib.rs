//! # minav-encoders
//!
//! Image encoders for minav. Under construction: the DINOv3 ViT port, the ONNX encoder and the
//! pixel encoder land here (issue "minav-encoders"). Today this crate re-exports the goal
//! filters that `minav-core` defines, so downstream code can already name them from here.

pub use minav_core::encoder::{
    GoalFilterConfig, PatchGoalFilter, PixelGoalFilter, patch_spatial_std, pixel_spatial_std,
};
