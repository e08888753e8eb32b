//! [`WhitenedEncoder`]: any encoder's embeddings projected on their top principal components,
//! each scaled to unit variance (PCA whitening), then L2-normalised.
//!
//! Why: centring alone ([`crate::CenteredEncoder`]) leaves the dominant directions of the
//! collected frames in charge of the cosine. Exploration data over-represents some views (a
//! robot held at walls by the safety layer sees many wall-filled frames), so the few directions
//! that separate "open" from "wall" views dominate, and far-apart open views look alike. With the
//! 8x8 pixel encoder in the simulator, 1.1% of pairs of recorded frames over 1 m apart have
//! cosine >= 0.8 after centring; after whitening onto 16 components 0.23%, while the share of
//! near pairs (under 0.35 m and 0.15 rad apart) above 0.8 rises from 61% to 70%
//! (docs/results.md). PCA whitening is the standard remedy in image retrieval for the same
//! effect (Jégou and Chum, ECCV 2012). It also shrinks d, and with it the policy's input.
//!
//! The fit is part of the encoder: fit once on the collected frames, keep the mean and the
//! projection with the processed dataset, and encode goals with the same ones.

use faer::{Mat, Side};
use minav_core::encoder::Encoded;
use minav_core::{Encoder, Error, Result, RgbImage};
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};

/// How [`WhitenedEncoder::fit`] whitens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WhiteningConfig {
    /// Principal components kept: the output dimension. Default 32.
    pub components: usize,
    /// Added to every eigenvalue before scaling, as a fraction of the largest: damps the
    /// small-variance directions, which are mostly noise. Default 0.1.
    pub eps_rel: f64,
}

impl Default for WhiteningConfig {
    fn default() -> Self {
        Self { components: 32, eps_rel: 0.1 }
    }
}

impl WhiteningConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.components == 0 {
            return Err(Error::config("components", self.components, "must be >= 1"));
        }
        if !(self.eps_rel.is_finite() && self.eps_rel >= 0.0) {
            return Err(Error::config("eps_rel", self.eps_rel, "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// An encoder whose embeddings are `normalize(W (e - mean))`, `W` a `[k, d]` whitening projection.
#[derive(Debug, Clone)]
pub struct WhitenedEncoder<E> {
    inner: E,
    mean: Vec<f32>,
    /// `[k, d]`, row-major.
    projection: Array2<f32>,
    identity: String,
}

impl<E: Encoder> WhitenedEncoder<E> {
    /// Wraps `inner` with a known `mean` (length d) and `projection` (`[k, d]`), both finite.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a wrong length or shape, [`Error::NonFinite`] for NaN or infinity.
    pub fn new(inner: E, mean: Vec<f32>, projection: Array2<f32>) -> Result<Self> {
        let d = inner.dim();
        if mean.len() != d {
            return Err(Error::shape("WhitenedEncoder mean", d, mean.len()));
        }
        if projection.ncols() != d || projection.nrows() == 0 {
            return Err(Error::shape(
                "WhitenedEncoder projection",
                format!("[k >= 1, {d}]"),
                format!("{:?}", projection.dim()),
            ));
        }
        minav_core::error::ensure_finite("WhitenedEncoder mean", &mean)?;
        let projection = projection.as_standard_layout().into_owned();
        minav_core::error::ensure_finite("WhitenedEncoder projection", projection.as_slice().expect("standard"))?;
        let bytes: Vec<u8> = mean.iter().chain(projection.iter()).flat_map(|v| v.to_le_bytes()).collect();
        let identity =
            format!("whitened{}-{}-{}", projection.nrows(), &crate::sha256_hex(&bytes)[..12], inner.identity());
        Ok(Self { inner, mean, projection, identity })
    }

    /// Fits the mean and whitening of `inner`'s embeddings of `images` (encoded in its
    /// preferred batches).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a bad config or more components than d or than images - 1,
    /// and any error of the encoder.
    pub fn fit(mut inner: E, images: &[RgbImage], config: &WhiteningConfig) -> Result<Self> {
        config.validate()?;
        let d = inner.dim();
        if config.components > d || config.components >= images.len() {
            return Err(Error::config(
                "components",
                config.components,
                format!("must be at most d = {d} and below the number of images ({})", images.len()),
            ));
        }
        let mut rows = Array2::<f32>::zeros((images.len(), d));
        let mut at = 0;
        for chunk in images.chunks(inner.preferred_batch_size().max(1)) {
            let e = inner.encode(chunk)?;
            if e.dim() != (chunk.len(), d) {
                return Err(Error::shape(
                    "encoder output",
                    format!("[{}, {d}]", chunk.len()),
                    format!("{:?}", e.dim()),
                ));
            }
            rows.slice_mut(ndarray::s![at..at + chunk.len(), ..]).assign(&e);
            at += chunk.len();
        }
        let (mean, projection) = whitening(rows.view(), config)?;
        Self::new(inner, mean, projection)
    }

    /// The mean subtracted.
    pub fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// The `[k, d]` projection.
    pub fn projection(&self) -> &Array2<f32> {
        &self.projection
    }

    fn whiten(&self, e: &Array2<f32>) -> Array2<f32> {
        let centred = e - &ndarray::ArrayView1::from(&self.mean[..]);
        let mut out = centred.dot(&self.projection.t());
        crate::normalize_rows(&mut out);
        out
    }
}

/// The mean and `[k, d]` PCA-whitening projection of `rows` (`[n, d]`): the top k eigenvectors
/// of the covariance, each divided by sqrt(eigenvalue + eps_rel * largest eigenvalue), each with
/// its largest-magnitude entry made positive (so the result does not depend on the solver's
/// signs).
///
/// # Errors
///
/// [`Error::InvalidConfig`] if `k` exceeds d or n - 1, or the eigensolver fails;
/// [`Error::NonFinite`] for NaN input.
pub fn whitening(rows: ArrayView2<'_, f32>, config: &WhiteningConfig) -> Result<(Vec<f32>, Array2<f32>)> {
    config.validate()?;
    let (n, d) = rows.dim();
    let k = config.components;
    if k > d || k + 1 > n {
        return Err(Error::config(
            "components",
            k,
            format!("must be at most d = {d} and n - 1 = {}", n.saturating_sub(1)),
        ));
    }
    if let Some(i) = rows.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite { what: "whitening input".into(), index: i });
    }
    let mut mean = vec![0.0f64; d];
    for row in rows.rows() {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += f64::from(v);
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let x = Mat::<f64>::from_fn(n, d, |i, j| f64::from(rows[[i, j]]) - mean[j]);
    let cov = x.transpose() * &x * faer::Scale(1.0 / (n as f64 - 1.0));
    let evd = cov
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| Error::config("components", k, format!("the covariance's eigendecomposition failed: {e:?}")))?;
    let (values, vectors) = (evd.S().column_vector(), evd.U());
    // Eigenvalues ascend: the top k are the last k columns.
    let largest = values[d - 1].max(0.0);
    let eps = config.eps_rel * largest;
    let mut projection = Array2::<f32>::zeros((k, d));
    for r in 0..k {
        let c = d - 1 - r;
        let scale = 1.0 / (values[c].max(0.0) + eps).max(f64::MIN_POSITIVE).sqrt();
        let col = vectors.col(c);
        let pivot = (0..d).max_by(|&a, &b| col[a].abs().total_cmp(&col[b].abs())).unwrap_or(0);
        let sign = if col[pivot] < 0.0 { -1.0 } else { 1.0 };
        for j in 0..d {
            projection[[r, j]] = (sign * col[j] * scale) as f32;
        }
    }
    Ok((mean.iter().map(|&m| m as f32).collect(), projection))
}

impl<E: Encoder> Encoder for WhitenedEncoder<E> {
    fn dim(&self) -> usize {
        self.projection.nrows()
    }

    fn identity(&self) -> String {
        self.identity.clone()
    }

    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        let e = self.inner.encode(images)?;
        Ok(self.whiten(&e))
    }

    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        let out = self.inner.encode_with_patches(images)?;
        Ok(Encoded { embeddings: self.whiten(&out.embeddings), patches: out.patches })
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
    use rand::{RngExt, SeedableRng};

    #[test]
    fn whitened_data_has_identity_covariance_in_the_kept_components() {
        // Correlated 2-D Gaussian data with very unequal variances, in 4 dimensions.
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        let n = 4000;
        let rows = Array2::from_shape_fn((n, 4), |_| 0.0f32);
        let mut rows = rows;
        for mut r in rows.rows_mut() {
            let (a, b): (f32, f32) = (rng.random_range(-1.0..1.0) * 10.0, rng.random_range(-1.0..1.0));
            r.assign(&ndarray::arr1(&[a + b, a - b, 0.5 * b, 3.0 + 0.01 * a]));
        }
        let (mean, w) = whitening(rows.view(), &WhiteningConfig { components: 2, eps_rel: 0.0 }).unwrap();
        assert!((mean[3] - 3.0).abs() < 0.05, "{mean:?}");
        let z = (&rows - &ndarray::ArrayView1::from(&mean[..])).dot(&w.t());
        let cov = z.t().dot(&z) / (n as f32 - 1.0);
        for i in 0..2 {
            for j in 0..2 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((cov[[i, j]] - want).abs() < 1e-3, "cov {cov:?}");
            }
        }
        // The same data gives the same bytes (signs fixed).
        assert_eq!(whitening(rows.view(), &WhiteningConfig { components: 2, eps_rel: 0.0 }).unwrap().1, w);
    }

    #[test]
    fn the_encoder_is_normalised_passes_the_kit_and_checks_its_inputs() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(2);
        let images: Vec<RgbImage> = (0..40)
            .map(|_| RgbImage::new(16, 16, (0..16 * 16 * 3).map(|_| rng.random_range(0..=255u8)).collect()).unwrap())
            .collect();
        let pixels = || PixelEncoder::new(PixelEncoderConfig { width: 4, height: 4, color: true }).unwrap();
        let cfg = WhiteningConfig { components: 8, eps_rel: 0.1 };
        let mut enc = WhitenedEncoder::fit(pixels(), &images, &cfg).unwrap();
        assert_eq!(enc.dim(), 8);
        let e = enc.encode(&images).unwrap();
        for r in e.rows() {
            assert!((r.dot(&r) - 1.0).abs() < 1e-4);
        }
        minav_core::testing::check_encoder(&mut enc, &images[..4]).unwrap();
        assert!(enc.identity().starts_with("whitened8-") && enc.identity().ends_with(&pixels().identity()));
        // Rebuilt from its parts, it is the same encoder.
        let mut again = WhitenedEncoder::new(pixels(), enc.mean().to_vec(), enc.projection().clone()).unwrap();
        assert_eq!(again.identity(), enc.identity());
        assert_eq!(again.encode(&images).unwrap(), e);
        // Bad parts and configs.
        assert!(WhitenedEncoder::new(pixels(), vec![0.0; 3], enc.projection().clone()).is_err());
        assert!(WhitenedEncoder::new(pixels(), enc.mean().to_vec(), Array2::zeros((2, 5))).is_err());
        let mut nan = enc.projection().clone();
        nan[[1, 2]] = f32::NAN;
        assert!(WhitenedEncoder::new(pixels(), enc.mean().to_vec(), nan).is_err());
        let too_many = WhiteningConfig { components: 49, eps_rel: 0.1 };
        assert!(WhitenedEncoder::fit(pixels(), &images, &too_many).unwrap_err().to_string().contains("components"));
        assert!(WhiteningConfig { components: 0, eps_rel: 0.1 }.validate().is_err());
        assert!(WhiteningConfig { components: 4, eps_rel: f64::NAN }.validate().is_err());
    }
}
