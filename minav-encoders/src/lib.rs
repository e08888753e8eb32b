//! # minav-encoders
//!
//! Image encoders for minav. Today: [`PixelEncoder`], a weight-free encoder (downsampled,
//! mean-removed, L2-normalised pixels) that is the simulator's default and a baseline, and the
//! goal filters (re-exported from `minav-core`). The DINOv3 ViT port and the ONNX encoder are
//! still to come (issue "minav-encoders").
//!
//! ```
//! use minav_core::{Encoder, RgbImage};
//! use minav_encoders::{PixelEncoder, PixelEncoderConfig};
//! let mut enc = PixelEncoder::new(PixelEncoderConfig::default())?;
//! let e = enc.encode(&[RgbImage::filled(224, 224, [10, 20, 30])?])?;
//! assert_eq!(e.dim(), (1, 768));
//! # Ok::<(), minav_core::Error>(())
//! ```

mod pixel;

pub use minav_core::encoder::{
    GoalFilterConfig, PatchGoalFilter, PixelGoalFilter, patch_spatial_std, pixel_spatial_std,
};
pub use pixel::{PixelEncoder, PixelEncoderConfig};
