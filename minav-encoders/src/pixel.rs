//! [`PixelEncoder`]: a weight-free baseline: area-downsampled pixels, mean removed, L2-normalised.

use minav_core::{Encoder, Error, Result, RgbImage};
use ndarray::Array2;
use serde::{Deserialize, Serialize};

/// Configuration of [`PixelEncoder`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PixelEncoderConfig {
    /// Output grid width. Default 16.
    pub width: u32,
    /// Output grid height. Default 16.
    pub height: u32,
    /// Keep the three colour channels (d = 3 w h) rather than grey (d = w h). Default true.
    pub color: bool,
}

impl Default for PixelEncoderConfig {
    fn default() -> Self {
        Self { width: 16, height: 16, color: true }
    }
}

/// Downsamples each image to a `width x height` grid by area averaging, removes the mean and
/// scales to unit L2 norm (a flat image maps to zeros). Deterministic, batch-independent, and
/// needs no weights: the simulator's default encoder and a baseline for learned ones.
#[derive(Debug, Clone)]
pub struct PixelEncoder {
    config: PixelEncoderConfig,
}

impl PixelEncoder {
    /// An encoder with a validated config.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a zero or oversized grid.
    pub fn new(config: PixelEncoderConfig) -> Result<Self> {
        if config.width == 0 || config.height == 0 || config.width > 512 || config.height > 512 {
            return Err(Error::config("width/height", (config.width, config.height), "must be in 1..=512"));
        }
        Ok(Self { config })
    }

    /// The embedding of one image.
    pub fn embed(&self, image: &RgbImage, out: &mut [f32]) {
        let (gw, gh) = (self.config.width as usize, self.config.height as usize);
        let (w, h) = (image.width() as usize, image.height() as usize);
        let ch = if self.config.color { 3 } else { 1 };
        let px = image.as_bytes();
        let mut sums = vec![0.0f64; gw * gh * ch];
        let mut counts = vec![0u32; gw * gh];
        for y in 0..h {
            let gy = y * gh / h;
            for x in 0..w {
                let gx = x * gw / w;
                let cell = gy * gw + gx;
                let p = &px[(y * w + x) * 3..(y * w + x) * 3 + 3];
                counts[cell] += 1;
                if ch == 3 {
                    for c in 0..3 {
                        sums[cell * 3 + c] += f64::from(p[c]);
                    }
                } else {
                    sums[cell] += 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]);
                }
            }
        }
        for (k, v) in sums.iter_mut().enumerate() {
            let n = counts[k / ch].max(1);
            *v /= f64::from(n) * 255.0;
        }
        let mean = sums.iter().sum::<f64>() / sums.len() as f64;
        let norm = sums.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>().sqrt();
        for (o, v) in out.iter_mut().zip(&sums) {
            *o = if norm > 1e-12 { ((v - mean) / norm) as f32 } else { 0.0 };
        }
    }
}

impl Encoder for PixelEncoder {
    fn dim(&self) -> usize {
        (self.config.width * self.config.height) as usize * if self.config.color { 3 } else { 1 }
    }

    fn identity(&self) -> String {
        format!("pixel-{}x{}-{}", self.config.width, self.config.height, if self.config.color { "rgb" } else { "gray" })
    }

    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        Ok(crate::embed_each(images, self.dim(), |img, row| self.embed(img, row)))
    }

    fn preferred_batch_size(&self) -> usize {
        64
    }

    fn spec(&self) -> Option<serde_json::Value> {
        crate::stack::EncoderSpec::Pixel(self.config).to_json()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use minav_core::testing::check_encoder;

    fn gradient(w: u32, h: u32, shift: u8) -> RgbImage {
        let data = (0..w * h).flat_map(|i| [((i % w) * 3) as u8 ^ shift, ((i / w) * 2) as u8, 77]).collect();
        RgbImage::new(w, h, data).unwrap()
    }

    #[test]
    fn passes_the_conformance_kit_and_normalises() {
        let mut enc = PixelEncoder::new(PixelEncoderConfig::default()).unwrap();
        let imgs = vec![gradient(64, 48, 0), gradient(40, 40, 9), RgbImage::filled(20, 20, [5, 5, 5]).unwrap()];
        check_encoder(&mut enc, &imgs).unwrap();
        let e = enc.encode(&imgs).unwrap();
        assert_eq!(e.ncols(), 768);
        let norm: f32 = e.row(0).iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5);
        assert!(e.row(0).iter().sum::<f32>().abs() < 1e-4, "mean removed");
        assert!(e.row(2).iter().all(|&v| v == 0.0), "a flat image maps to zeros");
        let mut gray = PixelEncoder::new(PixelEncoderConfig { color: false, width: 8, height: 4 }).unwrap();
        assert_eq!(gray.encode(&imgs).unwrap().ncols(), 32);
        assert!(PixelEncoder::new(PixelEncoderConfig { width: 0, ..Default::default() }).is_err());
    }
}
