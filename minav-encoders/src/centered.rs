//! [`CenteredEncoder`]: any encoder's embeddings minus a fitted mean, L2-normalised again.
//!
//! Why: cosine similarity between raw embeddings is dominated by what every view shares. With
//! the weight-free pixel encoder in the simulator, 35-45% of pairs of views taken far apart
//! (different rooms, opposite headings) have cosine >= 0.8, the arrival threshold delta_done,
//! because floor and ceiling fill most of every frame; the sparse reward then fires almost
//! anywhere. Subtracting the dataset's mean embedding removes the shared part (under 1% of such
//! pairs stay above 0.8). The mean is part of the encoder: fit it once on the collected frames,
//! keep it with the processed dataset, and use the same one to encode goals.

use minav_core::encoder::Encoded;
use minav_core::{Encoder, Error, Result, RgbImage};
use ndarray::{Array2, Axis};

/// An encoder whose embeddings are `(e - mean) / |e - mean|`.
#[derive(Debug, Clone)]
pub struct CenteredEncoder<E> {
    inner: E,
    mean: Vec<f32>,
    identity: String,
}

impl<E: Encoder> CenteredEncoder<E> {
    /// Wraps `inner` with a known `mean` (length `inner.dim()`, finite).
    pub fn new(inner: E, mean: Vec<f32>) -> Result<Self> {
        if mean.len() != inner.dim() {
            return Err(Error::shape("CenteredEncoder mean", inner.dim(), mean.len()));
        }
        minav_core::error::ensure_finite("CenteredEncoder mean", &mean)?;
        let bytes: Vec<u8> = mean.iter().flat_map(|v| v.to_le_bytes()).collect();
        let identity = format!("centered-{}-{}", &crate::sha256_hex(&bytes)[..12], inner.identity());
        Ok(Self { inner, mean, identity })
    }

    /// Wraps `inner` with the mean of its embeddings of `images` (encoded in its preferred
    /// batches).
    pub fn fit(mut inner: E, images: &[RgbImage]) -> Result<Self> {
        if images.is_empty() {
            return Err(Error::shape("CenteredEncoder::fit images", "at least 1", 0));
        }
        let mut sum = vec![0.0f64; inner.dim()];
        for chunk in images.chunks(inner.preferred_batch_size().max(1)) {
            let e = inner.encode(chunk)?;
            for row in e.rows() {
                for (s, &v) in sum.iter_mut().zip(row) {
                    *s += f64::from(v);
                }
            }
        }
        let mean = sum.iter().map(|s| (s / images.len() as f64) as f32).collect();
        Self::new(inner, mean)
    }

    /// The mean subtracted.
    pub fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// The wrapped encoder.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    fn center(&self, mut e: Array2<f32>) -> Array2<f32> {
        for mut row in e.axis_iter_mut(Axis(0)) {
            for (v, m) in row.iter_mut().zip(&self.mean) {
                *v -= m;
            }
        }
        crate::normalize_rows(&mut e);
        e
    }
}

impl<E: Encoder> Encoder for CenteredEncoder<E> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn identity(&self) -> String {
        self.identity.clone()
    }

    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        let e = self.inner.encode(images)?;
        Ok(self.center(e))
    }

    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        let out = self.inner.encode_with_patches(images)?;
        Ok(Encoded { embeddings: self.center(out.embeddings), patches: out.patches })
    }

    fn preferred_batch_size(&self) -> usize {
        self.inner.preferred_batch_size()
    }

    fn spec(&self) -> Option<serde_json::Value> {
        self.inner.spec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PixelEncoder, PixelEncoderConfig};

    /// A grey room with one coloured square at `x`: views that share nearly everything.
    fn view(x: u32, rgb: [u8; 3]) -> RgbImage {
        let mut data = vec![0u8; 64 * 64 * 3];
        for y in 0..64u32 {
            for c in 0..64u32 {
                let i = ((y * 64 + c) * 3) as usize;
                let floor = if y > 40 { 60 } else { 180 };
                let inside = (x..x + 12).contains(&c) && (20..32).contains(&y);
                data[i..i + 3].copy_from_slice(&if inside { rgb } else { [floor, floor, floor] });
            }
        }
        RgbImage::new(64, 64, data).unwrap()
    }

    fn cos(a: ndarray::ArrayView1<f32>, b: ndarray::ArrayView1<f32>) -> f32 {
        a.dot(&b) / (a.dot(&a).sqrt() * b.dot(&b).sqrt())
    }

    #[test]
    fn centring_separates_views_that_share_their_background() {
        let views: Vec<RgbImage> = (0..8).map(|i| view(i * 6, [(i * 30) as u8, 255 - (i * 30) as u8, 40])).collect();
        let mut raw = PixelEncoder::new(PixelEncoderConfig::default()).unwrap();
        let e = raw.encode(&views).unwrap();
        let mut centered =
            CenteredEncoder::fit(PixelEncoder::new(PixelEncoderConfig::default()).unwrap(), &views).unwrap();
        let c = centered.encode(&views).unwrap();
        let (raw_cos, centered_cos) = (cos(e.row(0), e.row(7)), cos(c.row(0), c.row(7)));
        assert!(raw_cos > 0.8, "raw views should look alike: {raw_cos}");
        assert!(centered_cos < 0.3, "centred: {centered_cos}");
        // Rows are unit length and the conformance kit passes.
        for r in c.rows() {
            assert!((r.dot(&r) - 1.0).abs() < 1e-4, "norm² {}", r.dot(&r));
        }
        minav_core::testing::check_encoder(&mut centered, &views).unwrap();
        assert!(centered.identity().starts_with("centered-") && centered.identity().ends_with(&raw.identity()));
    }

    #[test]
    fn a_mean_of_the_wrong_length_or_nan_is_an_error() {
        let enc = || PixelEncoder::new(PixelEncoderConfig::default()).unwrap();
        assert!(CenteredEncoder::new(enc(), vec![0.0; 3]).is_err());
        let mut m = vec![0.0; enc().dim()];
        m[5] = f32::NAN;
        assert!(CenteredEncoder::new(enc(), m).unwrap_err().to_string().contains("index 5"));
        assert!(CenteredEncoder::fit(enc(), &[]).is_err());
    }
}
