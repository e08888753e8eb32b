//! The [`Encoder`] trait (images to embeddings) and the goal filters that decide which frames
//! may serve as goals (sigma_spa > delta_ssd, as the paper defines a goal).

use ndarray::{Array2, Array3, ArrayView2};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::types::RgbImage;

/// What an encoder returns for a batch: one embedding per image and, where the model has them,
/// its patch tokens.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// `[B, d]` embeddings, one row per input image, in input order.
    pub embeddings: Array2<f32>,
    /// `[B, P, D]` patch tokens (for example DINOv3's normalised patch grid), if available.
    pub patches: Option<Array3<f32>>,
}

/// A frozen image encoder: phi(o) in R^d.
///
/// Implement [`dim`](Encoder::dim), [`identity`](Encoder::identity) and
/// [`encode`](Encoder::encode); override [`encode_with_patches`](Encoder::encode_with_patches)
/// when the model has patch tokens for the patch goal filter.
///
/// Contract (checked by `minav_core::testing::check_encoder`): `encode` returns `[B, dim()]`
/// finite values in input order for any batch size (including 0), the same image gives the same
/// embedding whatever batch it is in (to float tolerance), and `identity` names the model and its
/// weights so that two encoders with the same identity give the same features.
pub trait Encoder {
    /// The embedding dimension d.
    fn dim(&self) -> usize;

    /// A stable name for the model and its weights (model name plus a weight hash), recorded in
    /// every processed dataset's `meta.json`.
    fn identity(&self) -> String;

    /// Encodes a batch of RGB images into a `[B, d]` matrix, in input order.
    ///
    /// # Errors
    ///
    /// The implementation's own failures, typically as [`Error::Plugin`].
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>>;

    /// Encodes a batch and returns the patch tokens too, when the model has them.
    /// The default calls [`encode`](Encoder::encode) and returns no patches.
    ///
    /// # Errors
    ///
    /// As [`encode`](Encoder::encode).
    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        Ok(Encoded { embeddings: self.encode(images)?, patches: None })
    }

    /// The batch size this encoder runs best at; the processing stage chunks by it. Default 16.
    fn preferred_batch_size(&self) -> usize {
        16
    }

    /// How to build this encoder's base model again, as a value the crate that made it reads
    /// back (`minav_encoders::EncoderSpec` for minav's own). Processing records it in the
    /// dataset's `meta.json` (`encoder_spec`), so that the stages after it rebuild the encoder
    /// from the dataset alone. A wrapper that adds only what the dataset keeps in files of its
    /// own (a fitted mean or whitening, a codec round trip, a localizer) reports its inner
    /// encoder's. Default `None`: the encoder cannot say, and whoever reads the dataset passes
    /// it in again.
    fn spec(&self) -> Option<serde_json::Value> {
        None
    }
}

impl<E: Encoder + ?Sized> Encoder for &mut E {
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn identity(&self) -> String {
        (**self).identity()
    }
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        (**self).encode(images)
    }
    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        (**self).encode_with_patches(images)
    }
    fn preferred_batch_size(&self) -> usize {
        (**self).preferred_batch_size()
    }
    fn spec(&self) -> Option<serde_json::Value> {
        (**self).spec()
    }
}

impl<E: Encoder + ?Sized> Encoder for Box<E> {
    fn dim(&self) -> usize {
        (**self).dim()
    }
    fn identity(&self) -> String {
        (**self).identity()
    }
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        (**self).encode(images)
    }
    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        (**self).encode_with_patches(images)
    }
    fn preferred_batch_size(&self) -> usize {
        (**self).preferred_batch_size()
    }
    fn spec(&self) -> Option<serde_json::Value> {
        (**self).spec()
    }
}

/// `inner` on images that have been through a JPEG round trip at `quality` first: what it saw
/// of a recording whose frames were stored as JPEG. A live camera image or a goal photo
/// differs from a stored frame of the same view by the codec's loss, and features of frames
/// that all went through the codec are nearer to each other than to a view that did not (on
/// the simulator's 64x64 frames at quality 90, a view looked up among the recording's frames
/// lands about three times as far from where it was taken without the round trip).
/// The identity is `inner`'s: the features are the same function of the frames as stored.
#[derive(Debug, Clone)]
pub struct JpegRoundTrip<E> {
    inner: E,
    quality: u8,
}

impl<E: Encoder> JpegRoundTrip<E> {
    /// `inner` behind a round trip at `quality` (1 to 100).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a quality outside 1..=100.
    pub fn new(inner: E, quality: u8) -> Result<Self> {
        if !(1..=100).contains(&quality) {
            return Err(Error::config("jpeg_quality", quality, "must be in 1..=100"));
        }
        Ok(Self { inner, quality })
    }

    /// The quality of the round trip.
    pub fn quality(&self) -> u8 {
        self.quality
    }

    /// The wrapped encoder.
    pub fn into_inner(self) -> E {
        self.inner
    }

    fn round_trip(&self, images: &[RgbImage]) -> Result<Vec<RgbImage>> {
        images.iter().map(|image| RgbImage::from_jpeg(&image.to_jpeg(self.quality)?)).collect()
    }
}

impl<E: Encoder> Encoder for JpegRoundTrip<E> {
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn identity(&self) -> String {
        self.inner.identity()
    }
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        let stored = self.round_trip(images)?;
        self.inner.encode(&stored)
    }
    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        let stored = self.round_trip(images)?;
        self.inner.encode_with_patches(&stored)
    }
    fn preferred_batch_size(&self) -> usize {
        self.inner.preferred_batch_size()
    }
    fn spec(&self) -> Option<serde_json::Value> {
        self.inner.spec()
    }
}

/// Decides whether a frame may be a goal: its spatial standard deviation sigma_spa must exceed
/// the threshold delta_ssd (default 0.02, given). Frames of a blank wall fail it.
pub trait GoalFilter {
    /// sigma_spa of one frame, given the image and, where the encoder has them, its `[P, D]`
    /// patch tokens.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if the filter needs patches and none (or misshapen ones) are given.
    fn spatial_std(&self, image: &RgbImage, patches: Option<ArrayView2<'_, f32>>) -> Result<f32>;

    /// delta_ssd.
    fn threshold(&self) -> f32;

    /// True if this filter reads patch tokens (so the encoder must produce them).
    fn needs_patches(&self) -> bool {
        false
    }

    /// A short name recorded in `meta.json`. With [`threshold`](Self::threshold) it stands for
    /// the filter: processing resumes, or reuses a finished dataset, only under the same name
    /// and threshold, so a filter whose sigma_spa depends on other settings names them.
    fn name(&self) -> String;
}

/// The goal filter's one parameter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GoalFilterConfig {
    /// delta_ssd: frames with sigma_spa at or below it are not goals. Default 0.02 (given).
    pub threshold: f32,
}

impl Default for GoalFilterConfig {
    fn default() -> Self {
        Self { threshold: 0.02 }
    }
}

impl GoalFilterConfig {
    fn validate(&self) -> Result<()> {
        if !self.threshold.is_finite() || self.threshold < 0.0 {
            return Err(Error::config("threshold", self.threshold, "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// sigma_spa over pixels: the standard deviation of the grayscale image in [0, 1]
/// (ITU-R BT.601 luma weights), for encoders without patch tokens.
pub fn pixel_spatial_std(image: &RgbImage) -> f32 {
    let (mut sum, mut sum_sq) = (0.0f64, 0.0f64);
    let n = f64::from(image.width()) * f64::from(image.height());
    for px in image.as_bytes().chunks_exact(3) {
        let g = (0.299 * f64::from(px[0]) + 0.587 * f64::from(px[1]) + 0.114 * f64::from(px[2])) / 255.0;
        sum += g;
        sum_sq += g * g;
    }
    let mean = sum / n;
    (sum_sq / n - mean * mean).max(0.0).sqrt() as f32
}

/// sigma_spa over patch tokens: the tokens `[P, D]` are L2-normalised, then the population
/// standard deviation of each channel across the P tokens is averaged over the D channels.
///
/// # Errors
///
/// [`Error::Shape`] if there are no tokens or no channels.
pub fn patch_spatial_std(patches: ArrayView2<'_, f32>) -> Result<f32> {
    let (p, d) = patches.dim();
    if p == 0 || d == 0 {
        return Err(Error::shape("patch tokens", "[P > 0, D > 0]", format!("[{p}, {d}]")));
    }
    let mut sum = vec![0.0f64; d];
    let mut sum_sq = vec![0.0f64; d];
    for token in patches.rows() {
        let norm = token.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>().sqrt();
        let inv = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        for (c, &v) in token.iter().enumerate() {
            let x = f64::from(v) * inv;
            sum[c] += x;
            sum_sq[c] += x * x;
        }
    }
    let n = p as f64;
    let mean_std = sum
        .iter()
        .zip(&sum_sq)
        .map(|(s, ss)| {
            let m = s / n;
            (ss / n - m * m).max(0.0).sqrt()
        })
        .sum::<f64>()
        / d as f64;
    Ok(mean_std as f32)
}

/// The pixel-variant goal filter: grayscale standard deviation ([`pixel_spatial_std`]).
#[derive(Debug, Clone)]
pub struct PixelGoalFilter {
    config: GoalFilterConfig,
}

impl PixelGoalFilter {
    /// A filter with a validated threshold.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if the threshold is negative or not finite.
    pub fn new(config: GoalFilterConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self { config })
    }
}

impl GoalFilter for PixelGoalFilter {
    fn spatial_std(&self, image: &RgbImage, _patches: Option<ArrayView2<'_, f32>>) -> Result<f32> {
        Ok(pixel_spatial_std(image))
    }
    fn threshold(&self) -> f32 {
        self.config.threshold
    }
    fn name(&self) -> String {
        "pixel-std".into()
    }
}

/// The patch-feature goal filter (the default with DINOv3): [`patch_spatial_std`].
#[derive(Debug, Clone)]
pub struct PatchGoalFilter {
    config: GoalFilterConfig,
}

impl PatchGoalFilter {
    /// A filter with a validated threshold.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if the threshold is negative or not finite.
    pub fn new(config: GoalFilterConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self { config })
    }
}

impl GoalFilter for PatchGoalFilter {
    fn spatial_std(&self, _image: &RgbImage, patches: Option<ArrayView2<'_, f32>>) -> Result<f32> {
        let patches = patches.ok_or_else(|| {
            Error::shape(
                "PatchGoalFilter input",
                "patch tokens from the encoder",
                "none (the encoder has no patch tokens)",
            )
        })?;
        patch_spatial_std(patches)
    }
    fn threshold(&self) -> f32 {
        self.config.threshold
    }
    fn needs_patches(&self) -> bool {
        true
    }
    fn name(&self) -> String {
        "patch-std".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    use crate::testing::MeanColourEncoder as MeanColour;

    fn textured(w: u32, h: u32, seed: u32) -> RgbImage {
        RgbImage::new(w, h, (0..w * h * 3).map(|i| ((i * 97 + seed * 31) % 253) as u8).collect()).unwrap()
    }

    #[test]
    fn a_round_trip_encodes_what_the_codec_stores() {
        let images = [textured(16, 8, 1), textured(16, 8, 2), textured(16, 8, 3)];
        let mut wrapped = JpegRoundTrip::new(MeanColour, 90).unwrap();
        crate::testing::check_encoder(&mut wrapped, &images).unwrap();
        assert_eq!((wrapped.dim(), wrapped.identity(), wrapped.quality()), (3, "mean-colour".to_string(), 90));
        // Each image is encoded as its JPEG decodes, not as it came.
        let stored: Vec<RgbImage> =
            images.iter().map(|i| RgbImage::from_jpeg(&i.to_jpeg(90).unwrap()).unwrap()).collect();
        let got = wrapped.encode(&images).unwrap();
        assert_eq!(got, MeanColour.encode(&stored).unwrap());
        assert_ne!(got, MeanColour.encode(&images).unwrap(), "the codec changes these images");
        assert_eq!(wrapped.encode_with_patches(&images).unwrap().embeddings, got);
        assert_eq!(wrapped.encode(&[]).unwrap().dim(), (0, 3));
        for q in [0, 101] {
            let e = JpegRoundTrip::new(MeanColour, q).unwrap_err().to_string();
            assert!(e.contains("jpeg_quality"), "{e}");
        }
    }

    #[test]
    fn pixel_std_of_flat_and_checkerboard_images() {
        let flat = RgbImage::filled(8, 8, [120, 30, 200]).unwrap();
        assert!(pixel_spatial_std(&flat) < 1e-6);
        // Half black, half white: grayscale 0 and 1, std exactly 0.5.
        let mut data = vec![0u8; 8 * 8 * 3];
        for (i, px) in data.chunks_exact_mut(3).enumerate() {
            if i % 2 == 0 {
                px.copy_from_slice(&[255, 255, 255]);
            }
        }
        let board = RgbImage::new(8, 8, data).unwrap();
        assert!((pixel_spatial_std(&board) - 0.5).abs() < 1e-5);
        let f = PixelGoalFilter::new(GoalFilterConfig::default()).unwrap();
        assert!(f.spatial_std(&flat, None).unwrap() <= f.threshold());
        assert!(f.spatial_std(&board, None).unwrap() > f.threshold());
    }

    #[test]
    fn patch_std_hand_computed() {
        // Two tokens, unit already: e0 and e1. Channel 0 values {1, 0}: std 0.5; channel 1 the same.
        let p = array![[2.0f32, 0.0], [0.0, 3.0]];
        assert!((patch_spatial_std(p.view()).unwrap() - 0.5).abs() < 1e-6);
        // Identical tokens (after normalisation) have zero spread.
        let q = array![[1.0f32, 1.0], [2.0, 2.0], [5.0, 5.0]];
        assert!(patch_spatial_std(q.view()).unwrap() < 1e-6);
        assert!(patch_spatial_std(ndarray::Array2::<f32>::zeros((0, 3)).view()).is_err());
    }

    #[test]
    fn patch_filter_requires_patches_and_bad_thresholds_fail() {
        let f = PatchGoalFilter::new(GoalFilterConfig::default()).unwrap();
        let img = RgbImage::filled(2, 2, [0, 0, 0]).unwrap();
        assert!(f.needs_patches());
        assert!(f.spatial_std(&img, None).is_err());
        assert!(PixelGoalFilter::new(GoalFilterConfig { threshold: -1.0 }).is_err());
        assert!(PatchGoalFilter::new(GoalFilterConfig { threshold: f32::NAN }).is_err());
    }
}
