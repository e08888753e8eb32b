//! Image preprocessing identical to the Hugging Face DINOv3 image processor: rescale to [0, 1],
//! resize in f32 with an antialiased bilinear (triangle) filter, normalise per channel, NCHW.
//!
//! The resize follows torchvision's `resize(antialias=True)` (ATen's `_upsample_bilinear2d_aa`,
//! the same separable filter PIL uses): output pixel `i` is centred at `scale * (i + 0.5)` in
//! input coordinates, with `scale = in / out`; the triangle filter is stretched by `scale` when
//! downscaling (so every input pixel contributes) and has unit support when upscaling; the
//! weights of each output pixel are normalised to sum to one, so edges renormalise instead of
//! clamping coordinates.

use minav_core::{Error, Result, RgbImage};
use serde::{Deserialize, Serialize};

/// ImageNet channel means, the DINOv3 (LVD-1689M) processor's `image_mean`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations, the DINOv3 (LVD-1689M) processor's `image_std`.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The settings of [`Preprocessor`]; the defaults are the Hub `preprocessor_config.json` of
/// `facebook/dinov3-*-pretrain-lvd1689m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PreprocessConfig {
    /// Output height in pixels (the model needs a multiple of the patch size to use every pixel).
    pub height: u32,
    /// Output width in pixels.
    pub width: u32,
    /// Per-channel mean subtracted after rescaling to [0, 1].
    pub mean: [f32; 3],
    /// Per-channel standard deviation divided by after subtracting the mean.
    pub std: [f32; 3],
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self { height: 224, width: 224, mean: IMAGENET_MEAN, std: IMAGENET_STD }
    }
}

impl PreprocessConfig {
    /// Checks sizes and statistics.
    pub fn validate(&self) -> Result<()> {
        if self.height == 0 || self.width == 0 || self.height > 8192 || self.width > 8192 {
            return Err(Error::config(
                "size",
                format!("{}x{}", self.height, self.width),
                "height and width must be in 1..=8192",
            ));
        }
        if self.mean.iter().any(|m| !m.is_finite()) {
            return Err(Error::config("mean", self.mean, "must be finite"));
        }
        if self.std.iter().any(|s| !s.is_finite() || *s <= 0.0) {
            return Err(Error::config("std", self.std, "must be finite and > 0"));
        }
        Ok(())
    }
}

/// The taps of one output pixel along one axis: the first input index and the weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Taps {
    /// Index of the first input pixel the weights apply to.
    pub start: usize,
    /// Normalised weights (sum to one) of inputs `start..start + weights.len()`.
    pub weights: Vec<f32>,
}

/// The antialiased bilinear taps for resizing an axis of `input` pixels to `output` pixels,
/// as torchvision computes them (`antialias=True`, `align_corners=False`).
///
/// # Panics
/// If `input` or `output` is zero.
pub fn bilinear_aa_taps(input: usize, output: usize) -> Vec<Taps> {
    assert!(input > 0 && output > 0, "resize from {input} to {output} pixels");
    // ATen computes these in the input's precision (f32 here); doing the same keeps the
    // result within about 1e-6 of torchvision rather than 2e-5 (an f64 computation is
    // further from torchvision's output, not closer).
    let scale = input as f32 / output as f32;
    let support = if scale >= 1.0 { scale } else { 1.0 };
    let inv_scale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..output)
        .map(|i| {
            let center = scale * (i as f32 + 0.5);
            // ATen truncates toward zero, then clamps to the input.
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).clamp(0, input as i64) as usize;
            let raw: Vec<f32> = (xmin..xmax)
                .map(|j| {
                    // `(j + xmin - center + 0.5) * invscale`: the 0.5 literal is a double in ATen.
                    let x = ((f64::from((j as f32) - center) + 0.5) * f64::from(inv_scale)) as f32;
                    let x = x.abs();
                    if x < 1.0 { 1.0 - x } else { 0.0 }
                })
                .collect();
            let total: f32 = raw.iter().sum();
            let weights = raw.iter().map(|w| if total != 0.0 { w / total } else { 0.0 }).collect();
            Taps { start: xmin, weights }
        })
        .collect()
}

type TapCache = ((u32, u32), Vec<Taps>, Vec<Taps>);

/// Turns RGB images into the model's normalised NCHW input.
///
/// Resize taps are cached per input size, so a stream of same-sized camera frames computes
/// them once.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    config: PreprocessConfig,
    /// Input (width, height) and its horizontal and vertical taps.
    cache: Option<TapCache>,
}

impl Preprocessor {
    /// A preprocessor for `config`.
    pub fn new(config: PreprocessConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self { config, cache: None })
    }

    /// The settings.
    pub fn config(&self) -> &PreprocessConfig {
        &self.config
    }

    /// Number of f32 values one image becomes (3 x height x width).
    pub fn len(&self) -> usize {
        3 * self.config.height as usize * self.config.width as usize
    }

    /// Always false: an output has three channels of at least one pixel.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes `image` as [3, height, width] normalised values into `out`.
    pub fn process_into(&mut self, image: &RgbImage, out: &mut [f32]) -> Result<()> {
        if out.len() != self.len() {
            return Err(Error::shape("preprocess output buffer", self.len(), out.len()));
        }
        let (iw, ih) = (image.width(), image.height());
        let (ow, oh) = (self.config.width as usize, self.config.height as usize);
        if self.cache.as_ref().is_none_or(|(size, _, _)| *size != (iw, ih)) {
            let tx = bilinear_aa_taps(iw as usize, ow);
            let ty = bilinear_aa_taps(ih as usize, oh);
            self.cache = Some(((iw, ih), tx, ty));
        }
        let (_, tx, ty) = self.cache.as_ref().expect("cached above");
        let (iw, ih) = (iw as usize, ih as usize);
        let bytes = image.as_bytes();
        // Horizontal pass over every input row, per channel: [3, ih, ow].
        let rescale = 1.0f32 / 255.0;
        let mut rows = vec![0.0f32; 3 * ih * ow];
        for y in 0..ih {
            let src = &bytes[y * iw * 3..(y + 1) * iw * 3];
            for (x, taps) in tx.iter().enumerate() {
                let mut acc = [0.0f32; 3];
                for (k, &w) in taps.weights.iter().enumerate() {
                    let px = &src[(taps.start + k) * 3..(taps.start + k) * 3 + 3];
                    for c in 0..3 {
                        acc[c] += w * (f32::from(px[c]) * rescale);
                    }
                }
                for c in 0..3 {
                    rows[(c * ih + y) * ow + x] = acc[c];
                }
            }
        }
        // Vertical pass, then normalise.
        for c in 0..3 {
            let (mean, std) = (self.config.mean[c], self.config.std[c]);
            let plane = &rows[c * ih * ow..(c + 1) * ih * ow];
            let dst = &mut out[c * oh * ow..(c + 1) * oh * ow];
            for (y, taps) in ty.iter().enumerate() {
                let line = &mut dst[y * ow..(y + 1) * ow];
                line.fill(0.0);
                for (k, &w) in taps.weights.iter().enumerate() {
                    let src = &plane[(taps.start + k) * ow..(taps.start + k + 1) * ow];
                    for (d, &s) in line.iter_mut().zip(src) {
                        *d += w * s;
                    }
                }
                for d in line.iter_mut() {
                    *d = (*d - mean) / std;
                }
            }
        }
        Ok(())
    }

    /// `images` as one [N, 3, height, width] buffer.
    pub fn process_batch(&mut self, images: &[RgbImage]) -> Result<Vec<f32>> {
        let n = self.len();
        let mut out = vec![0.0f32; images.len() * n];
        for (image, chunk) in images.iter().zip(out.chunks_exact_mut(n)) {
            self.process_into(image, chunk)?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_sum_to_one_and_cover_the_input_when_downscaling() {
        for (input, output) in [(200, 112), (224, 224), (40, 64), (7, 3), (3, 7), (1, 5), (5, 1)] {
            let taps = bilinear_aa_taps(input, output);
            assert_eq!(taps.len(), output);
            for t in &taps {
                let s: f32 = t.weights.iter().sum();
                assert!((s - 1.0).abs() < 1e-6, "{input}->{output}: sum {s}");
                assert!(t.start + t.weights.len() <= input);
                assert!(t.weights.iter().all(|w| *w >= 0.0));
            }
        }
        // Same size is the identity.
        for (i, t) in bilinear_aa_taps(9, 9).iter().enumerate() {
            let nz: Vec<_> = t.weights.iter().enumerate().filter(|(_, w)| **w > 0.0).collect();
            assert_eq!(nz.len(), 1);
            assert_eq!(t.start + nz[0].0, i);
        }
    }

    #[test]
    fn a_flat_image_stays_flat_after_normalising() {
        let mut p = Preprocessor::new(PreprocessConfig { height: 32, width: 48, ..Default::default() }).unwrap();
        let img = RgbImage::filled(70, 50, [255, 128, 0]).unwrap();
        let mut out = vec![0.0; p.len()];
        p.process_into(&img, &mut out).unwrap();
        for (c, v) in [1.0f32, 128.0 / 255.0, 0.0].iter().enumerate() {
            let expect = (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            let plane = &out[c * 32 * 48..(c + 1) * 32 * 48];
            assert!(plane.iter().all(|x| (x - expect).abs() < 1e-5), "channel {c}");
        }
    }

    #[test]
    fn bad_config_and_buffers_are_rejected() {
        assert!(Preprocessor::new(PreprocessConfig { height: 0, ..Default::default() }).is_err());
        assert!(Preprocessor::new(PreprocessConfig { std: [1.0, 0.0, 1.0], ..Default::default() }).is_err());
        let mut p = Preprocessor::new(PreprocessConfig::default()).unwrap();
        let img = RgbImage::filled(8, 8, [0, 0, 0]).unwrap();
        assert!(p.process_into(&img, &mut [0.0; 5]).is_err());
    }
}
