//! # minav-encoders
//!
//! Image encoders for minav:
//!
//! - [`Dinov3Encoder`]: DINOv3 ViT that loads the official Hugging Face checkpoints
//!   (`facebook/dinov3-vits16-pretrain-lvd1689m`, `…-vitl16-…`: a `config.json` and a
//!   `model.safetensors` you download yourself) and matches the transformers reference. It runs
//!   a native CPU forward pass by default (faster than PyTorch on a laptop CPU, see the README)
//!   or burn's, on the CPU or on GPUs with the `wgpu` or `cuda` feature ([`ComputeDevice`]).
//! - [`Preprocessor`]: the transformers DINOv3 image processor (rescale, antialiased bilinear
//!   resize in f32, ImageNet normalisation).
//! - `OnnxEncoder` (feature `onnx`): any image model exported to ONNX, through onnxruntime.
//! - [`PixelEncoder`]: a weight-free encoder (downsampled, mean-removed, L2-normalised pixels),
//!   the simulator's default and a baseline.
//! - [`CenteredEncoder`]: any encoder minus a fitted mean embedding, so cosine similarity is
//!   not dominated by what every view shares (the pixel encoder needs it for the sparse reward).
//! - The goal filters (re-exported from `minav-core`).
//!
//! ```
//! use minav_core::{Encoder, RgbImage};
//! use minav_encoders::{PixelEncoder, PixelEncoderConfig};
//! let mut enc = PixelEncoder::new(PixelEncoderConfig::default())?;
//! let e = enc.encode(&[RgbImage::filled(224, 224, [10, 20, 30])?])?;
//! assert_eq!(e.dim(), (1, 768));
//! # Ok::<(), minav_core::Error>(())
//! ```
//!
//! Loading DINOv3 (the weights are not shipped; any Hub snapshot directory works):
//!
//! ```no_run
//! use minav_core::{Encoder, RgbImage};
//! use minav_encoders::{Dinov3Encoder, Dinov3Options};
//! let dir = std::path::Path::new("dinov3-vits16-pretrain-lvd1689m");
//! let mut enc = Dinov3Encoder::from_dir(dir, Dinov3Options::default())?;
//! let e = enc.encode(&[RgbImage::filled(640, 480, [10, 20, 30])?])?;
//! assert_eq!(e.dim(), (1, 384));
//! # Ok::<(), minav_core::Error>(())
//! ```

mod centered;
mod device;
pub mod dinov3;
mod histogram;
#[cfg(feature = "onnx")]
pub mod onnx;
mod pixel;
pub mod preprocess;
pub mod stack;
mod whitened;

pub use centered::CenteredEncoder;
pub use device::ComputeDevice;
pub use dinov3::{Dinov3Config, Dinov3Encoder, Dinov3Options};
pub use histogram::{FLOOR_EDGE, HistogramEncoder, HistogramEncoderConfig, floor_line};
pub use minav_core::encoder::{
    GoalFilterConfig, PatchGoalFilter, PixelGoalFilter, patch_spatial_std, pixel_spatial_std,
};
#[cfg(feature = "onnx")]
pub use onnx::{OnnxConfig, OnnxEncoder, find_onnxruntime};
pub use pixel::{PixelEncoder, PixelEncoderConfig};
pub use preprocess::{PreprocessConfig, Preprocessor};
pub use stack::{DatasetEncoder, EncoderSpec};
pub use whitened::{WhitenedEncoder, WhiteningConfig, whitening};

/// One row per image, each written by `embed` (the per-image encoders' batch loop).
fn embed_each(
    images: &[minav_core::RgbImage],
    dim: usize,
    embed: impl Fn(&minav_core::RgbImage, &mut [f32]),
) -> ndarray::Array2<f32> {
    let mut out = ndarray::Array2::zeros((images.len(), dim));
    for (img, mut row) in images.iter().zip(out.rows_mut()) {
        embed(img, row.as_slice_mut().expect("standard layout"));
    }
    out
}

/// SHA-256 of `bytes`, lowercase hex: how the encoders name their weights in `identity()`.
/// Scales every row of `e` to unit L2 norm in place (all-zero rows stay zero).
pub(crate) fn normalize_rows(e: &mut ndarray::Array2<f32>) {
    for mut row in e.rows_mut() {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm > 0.0 {
            row.mapv_inplace(|v| v / norm);
        }
    }
}

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
