//! The encoder a processed dataset was made with, built again from the dataset alone.
//!
//! A dataset's embeddings come from a stack of encoders, each recorded where the dataset keeps
//! it:
//!
//! | layer | what | where the dataset keeps it |
//! |---|---|---|
//! | base | pixel, histogram, DINOv3 or ONNX ([`EncoderSpec`]) | `meta.json` `encoder_spec` |
//! | codec | live images through the codec the frames were stored with ([`as_stored`]) | `meta.json` `codec` |
//! | fit | centred ([`CenteredEncoder`]) or PCA-whitened ([`WhitenedEncoder`]) | `encoder_mean.npy`, `encoder_projection.npy` |
//! | lookup | the view looked up in the exploration ([`minav_core::localize::store`]) | `localizer.json`, `localizer_map.npy` |
//!
//! [`DatasetEncoder`] reads them and builds the stack, checked against the identity and
//! dimension the dataset records, so a policy never sees embeddings of another encoder:
//!
//! ```no_run
//! # fn main() -> minav_core::Result<()> {
//! use minav_core::Encoder;
//! use minav_encoders::stack::DatasetEncoder;
//!
//! // A weight-free dataset: nothing to pass.
//! let encoder = DatasetEncoder::open("quickstart/localized".as_ref())?.build()?;
//! // A DINOv3 dataset whose weights have moved: where they are now.
//! let dinov3 = DatasetEncoder::open("robot/processed".as_ref())?
//!     .with_weights("models/dinov3-vits16".as_ref())?
//!     .build()?;
//! # let _ = (encoder.dim(), dinov3.dim());
//! # Ok(())
//! # }
//! ```
//!
//! Your own encoder reports its spec through [`Encoder::spec`] (or none); a dataset whose spec
//! this crate cannot read is opened with [`DatasetEncoder::with_base`], and every layer above
//! the base is rebuilt as for minav's own.

use std::path::{Path, PathBuf};

use minav_core::localize::{LocalizedEncoder, store};
use minav_core::processed::{ENCODER_MEAN, ENCODER_PROJECTION, FrameCodec, ProcessedMeta, read_npy, write_npy};
use minav_core::recording::RecordingReader;
use minav_core::{ComputeDevice, Encoder, Error, Result};
use ndarray::{Array1, Array2};
use serde::{Deserialize, Serialize};

use crate::{
    CenteredEncoder, Dinov3Encoder, Dinov3Options, HistogramEncoder, HistogramEncoderConfig, PixelEncoder,
    PixelEncoderConfig, WhitenedEncoder, WhiteningConfig,
};

/// How to build one of minav's base encoders: what a processed dataset records in its
/// `meta.json` (`encoder_spec`, from [`Encoder::spec`]) and what [`EncoderSpec::build`] turns
/// back into the encoder. Serialised with its `kind` beside the encoder's own config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
#[non_exhaustive]
pub enum EncoderSpec {
    /// [`PixelEncoder`].
    Pixel(PixelEncoderConfig),
    /// [`HistogramEncoder`].
    Histogram(HistogramEncoderConfig),
    /// [`Dinov3Encoder::from_files`].
    Dinov3 {
        /// The checkpoint's `config.json`.
        config: PathBuf,
        /// The checkpoint's `model.safetensors`.
        weights: PathBuf,
        /// Input size, batch and device.
        #[serde(default)]
        options: Dinov3Options,
    },
    /// [`OnnxEncoder`](crate::OnnxEncoder) (feature `onnx`).
    #[cfg(feature = "onnx")]
    Onnx(crate::OnnxConfig),
}

impl EncoderSpec {
    /// The spec as the JSON value [`Encoder::spec`] gives.
    pub fn to_json(&self) -> Option<serde_json::Value> {
        serde_json::to_value(self).ok()
    }

    /// The spec an [`Encoder::spec`] value holds.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] (`encoder_spec`) when the value is not one of this crate's
    /// specs, naming the kind when this build lacks the feature it needs.
    pub fn from_json(value: &serde_json::Value) -> Result<Self> {
        let kind = value.get("kind").and_then(serde_json::Value::as_str).unwrap_or("");
        if kind == "onnx" && cfg!(not(feature = "onnx")) {
            return Err(Error::config("encoder_spec", kind, "an ONNX encoder needs minav-encoders' `onnx` feature"));
        }
        serde_json::from_value(value.clone()).map_err(|e| Error::config("encoder_spec", value, e.to_string()))
    }

    /// The spec that rebuilds a weight-free encoder from its identity alone (`pixel-8x8-rgb`,
    /// `hist-4x16x3`, `hist-4x16x3-b2-f16`, or either inside a fitted identity such as
    /// `centered-<hash>-hist-4x16x3`), for datasets that recorded no spec; `None` for any
    /// other identity, whose encoder needs its weights named.
    pub fn from_identity(identity: &str) -> Option<Self> {
        let base = identity
            .rsplit_once("-pixel-")
            .map(|(_, b)| format!("pixel-{b}"))
            .or_else(|| identity.rsplit_once("-hist-").map(|(_, b)| format!("hist-{b}")));
        let base = base.as_deref().unwrap_or(identity);
        // Only the digits an identity writes: no sign, no leading zeros.
        let int = |s: &str| s.parse::<u32>().ok().filter(|n| n.to_string() == s);
        if let Some(grid) = base.strip_prefix("pixel-") {
            let (grid, color) = match grid.rsplit_once('-')? {
                (g, "rgb") => (g, true),
                (g, "gray") => (g, false),
                _ => return None,
            };
            let (w, h) = grid.split_once('x')?;
            return Some(Self::Pixel(PixelEncoderConfig { width: int(w)?, height: int(h)?, color }));
        }
        let rest = base.strip_prefix("hist-")?;
        let (rest, floor_line) = match rest.split_once("-f") {
            Some((rest, f)) => (rest, int(f).filter(|&f| f > 0)?),
            None => (rest, 0),
        };
        let (bins, bands) = match rest.split_once("-b") {
            Some((bins, b)) => (bins, int(b).filter(|&b| b > 1)?),
            None => (rest, 1),
        };
        let bins: Vec<u32> = bins.split('x').map(int).collect::<Option<_>>()?;
        let [strips, hue_bins, value_bins] = bins[..] else { return None };
        Some(Self::Histogram(HistogramEncoderConfig { strips, bands, hue_bins, value_bins, floor_line }))
    }

    /// The spec a dataset records (`encoder_spec`), or for a dataset that recorded none, the
    /// one its identity names ([`from_identity`](Self::from_identity)); `None` when neither says.
    ///
    /// # Errors
    ///
    /// As [`from_json`](Self::from_json), for a recorded spec this crate cannot read.
    pub fn of_dataset(meta: &ProcessedMeta) -> Result<Option<Self>> {
        match &meta.encoder_spec {
            Some(value) => Self::from_json(value).map(Some),
            None => Ok(Self::from_identity(&meta.encoder)),
        }
    }

    /// True if the encoder needs weights ([`with_weights`](Self::with_weights) points it at them).
    pub fn needs_weights(&self) -> bool {
        !matches!(self, Self::Pixel(_) | Self::Histogram(_))
    }

    /// Where the encoder runs: the DINOv3 options' device; the weight-free encoders run on the
    /// CPU, an ONNX model where onnxruntime's CPU provider runs it.
    pub fn device(&self) -> ComputeDevice {
        match self {
            Self::Dinov3 { options, .. } => options.device,
            _ => ComputeDevice::Cpu,
        }
    }

    /// The spec run on `device`: DINOv3's options changed; the other encoders have no device
    /// to choose and are returned as they are. The identity does not depend on the device.
    #[must_use]
    pub fn on_device(self, device: ComputeDevice) -> Self {
        match self {
            Self::Dinov3 { config, weights, options } => {
                Self::Dinov3 { config, weights, options: Dinov3Options { device, ..options } }
            }
            other => other,
        }
    }

    /// True if the encoder gives patch tokens (for the patch goal filter).
    pub fn gives_patches(&self) -> bool {
        match self {
            Self::Pixel(_) | Self::Histogram(_) => false,
            Self::Dinov3 { .. } => true,
            #[cfg(feature = "onnx")]
            Self::Onnx(c) => c.patches_output.is_some(),
        }
    }

    /// The spec with its weights found at `path`: for DINOv3 a Hugging Face snapshot directory
    /// (its `config.json` and `model.safetensors`) or a `.safetensors` file with its
    /// `config.json` beside it; for ONNX the `.onnx` file.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] (`weights`) for a weight-free encoder.
    pub fn with_weights(self, path: &Path) -> Result<Self> {
        match self {
            Self::Pixel(_) | Self::Histogram(_) => {
                Err(Error::config("weights", path, "this dataset's encoder is weight-free and takes no weights"))
            }
            Self::Dinov3 { options, .. } => {
                let (config, weights) = if path.is_dir() {
                    (path.join("config.json"), path.join("model.safetensors"))
                } else {
                    (path.with_file_name("config.json"), path.to_owned())
                };
                Ok(Self::Dinov3 { config, weights, options })
            }
            #[cfg(feature = "onnx")]
            Self::Onnx(config) => Ok(Self::Onnx(crate::OnnxConfig { model: path.to_owned(), ..config })),
        }
    }

    /// Builds the encoder.
    ///
    /// # Errors
    ///
    /// The encoder's own: an invalid config, weights that cannot be read.
    pub fn build(&self) -> Result<Box<dyn Encoder>> {
        Ok(match self {
            Self::Pixel(c) => Box::new(PixelEncoder::new(*c)?),
            Self::Histogram(c) => Box::new(HistogramEncoder::new(*c)?),
            Self::Dinov3 { config, weights, options } => {
                Box::new(Dinov3Encoder::from_files(config, weights, *options)?)
            }
            #[cfg(feature = "onnx")]
            Self::Onnx(c) => Box::new(crate::OnnxEncoder::new(c.clone())?),
        })
    }
}

/// `inner` fitted to the recording in `recording`: centred on its mean embedding, and
/// PCA-whitened onto `whiten`'s components when given. A fit already saved in `processed`
/// ([`ENCODER_MEAN`], [`ENCODER_PROJECTION`]) is read back; otherwise the fit is made on up to
/// `frames` evenly spaced frames of the recording and saved there, so that processing (and
/// every stage after it, through [`load_fit`]) uses the same one.
///
/// # Errors
///
/// [`Error::Inconsistent`] when the saved fit was made with other settings (whitened or not,
/// another number of components) or the recording has no frames; the recording's, the fit's
/// and the files' errors.
pub fn fit_encoder(
    inner: Box<dyn Encoder>,
    recording: &Path,
    processed: &Path,
    frames: usize,
    whiten: Option<&WhiteningConfig>,
) -> Result<Box<dyn Encoder>> {
    if processed.join(ENCODER_MEAN).exists() {
        let encoder = load_fit(inner, processed)?;
        let whitened = processed.join(ENCODER_PROJECTION).exists();
        let asked = match whiten {
            None if !whitened => return Ok(encoder),
            None => "a fit without whitening".to_string(),
            Some(c) if whitened && encoder.dim() == c.components => return Ok(encoder),
            Some(c) => format!("one whitened onto {} components", c.components),
        };
        let kept = if whitened { format!("whitened onto {} components", encoder.dim()) } else { "centred".into() };
        return Err(Error::Inconsistent {
            path: processed.to_owned(),
            field: ENCODER_MEAN.into(),
            reason: format!(
                "holds an encoder fit {kept}, but this run asks for {asked}; use another output directory or the \
                 same settings"
            ),
        });
    }
    let reader = RecordingReader::open(recording)?;
    let total = reader.summary()?.records as usize;
    if total == 0 {
        return Err(Error::Inconsistent {
            path: recording.to_owned(),
            field: "records".into(),
            reason: "the recording has no frames to fit the encoder on".into(),
        });
    }
    let stride = total.div_ceil(frames.max(1)).max(1);
    let mut images = Vec::new();
    for (i, record) in reader.records().enumerate() {
        if i % stride == 0 {
            images.push(record?.frame.decode()?);
        }
    }
    std::fs::create_dir_all(processed).map_err(|e| Error::io(processed, e))?;
    Ok(match whiten {
        Some(config) => {
            let encoder = WhitenedEncoder::fit(inner, &images, config)?;
            write_npy(&processed.join(ENCODER_PROJECTION), encoder.projection())?;
            write_npy(&processed.join(ENCODER_MEAN), &Array1::from(encoder.mean().to_vec()))?;
            Box::new(encoder)
        }
        None => {
            let encoder = CenteredEncoder::fit(inner, &images)?;
            write_npy(&processed.join(ENCODER_MEAN), &Array1::from(encoder.mean().to_vec()))?;
            Box::new(encoder)
        }
    })
}

/// `inner` with the fit the dataset in `processed` keeps: whitened when it has
/// [`ENCODER_PROJECTION`], centred when it has only [`ENCODER_MEAN`], unchanged when it has
/// neither.
///
/// # Errors
///
/// The files' errors, and the fit's for a mean or projection that does not match `inner`'s
/// dimension.
pub fn load_fit(inner: Box<dyn Encoder>, processed: &Path) -> Result<Box<dyn Encoder>> {
    let (mean_path, projection) = (processed.join(ENCODER_MEAN), processed.join(ENCODER_PROJECTION));
    if !mean_path.exists() {
        return Ok(inner);
    }
    let mean: Array1<f32> = read_npy(&mean_path)?;
    if !projection.exists() {
        if mean.len() != inner.dim() {
            return Err(Error::shape(mean_path.display().to_string(), inner.dim(), mean.len()));
        }
        return Ok(Box::new(CenteredEncoder::new(inner, mean.to_vec())?));
    }
    let w: Array2<f32> = read_npy(&projection)?;
    Ok(Box::new(WhitenedEncoder::new(inner, mean.to_vec(), w)?))
}

/// `inner` (a base encoder, before any fit) seeing live images as the recording stored its
/// frames: behind a [`JpegRoundTrip`](minav_core::JpegRoundTrip) at the recording's quality
/// for JPEG frames, unchanged for raw frames or an unknown codec. A live camera image or goal
/// photo then goes through the same loss as every frame the dataset was made of.
///
/// # Errors
///
/// None in practice (a quality read off a JPEG is always valid).
pub fn as_stored(inner: Box<dyn Encoder>, codec: Option<FrameCodec>) -> Result<Box<dyn Encoder>> {
    Ok(match codec.and_then(|c| c.round_trip_quality()) {
        Some(q) => Box::new(minav_core::JpegRoundTrip::new(inner, q)?),
        None => inner,
    })
}

/// How [`as_stored`] treats live images for `codec`, for reports: "through JPEG at quality
/// 90, as the recording stored its frames" or "as taken".
pub fn describe_live(codec: Option<FrameCodec>) -> String {
    match codec.and_then(|c| c.round_trip_quality()) {
        Some(q) => format!("through JPEG at quality {q}, as the recording stored its frames"),
        None => "as taken".into(),
    }
}

/// How the frames of a dataset were stored: its meta's `codec`, or, for a dataset processed
/// before it recorded one, its recording's first frame (when the recording is still where the
/// meta names it); `None` when neither says.
pub fn stored_codec(meta: &ProcessedMeta) -> Option<FrameCodec> {
    meta.codec.or_else(|| {
        let first = RecordingReader::open(&meta.recording()?).ok()?.records().next()?.ok()?;
        Some(FrameCodec::of(&first.frame))
    })
}

/// The encoder of the processed dataset in a directory, built from what the dataset keeps
/// (this module's table), layer by layer: open it, change what has moved or what you build
/// yourself, then [`build`](Self::build).
pub struct DatasetEncoder {
    dir: PathBuf,
    meta: ProcessedMeta,
    spec: Option<EncoderSpec>,
    base: Option<Box<dyn Encoder>>,
    live: Option<FrameCodec>,
}

impl std::fmt::Debug for DatasetEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DatasetEncoder")
            .field("dir", &self.dir)
            .field("encoder", &self.meta.encoder)
            .field("spec", &self.spec)
            .field("base", &self.base.as_ref().map(|b| b.identity()))
            .field("live", &self.live)
            .finish()
    }
}

impl DatasetEncoder {
    /// Reads the dataset's meta and its encoder's spec ([`EncoderSpec::of_dataset`]); live
    /// images are to be seen as its recording stored its frames ([`stored_codec`]).
    ///
    /// # Errors
    ///
    /// [`ProcessedMeta::read`]'s, and [`EncoderSpec::from_json`]'s for a recorded spec this
    /// build cannot read (use [`with_base`](Self::with_base) then: open with
    /// [`open_meta`](Self::open_meta)).
    pub fn open(dir: &Path) -> Result<Self> {
        let meta = ProcessedMeta::read(dir)?;
        let spec = EncoderSpec::of_dataset(&meta)?;
        Ok(Self { dir: dir.to_owned(), live: stored_codec(&meta), meta, spec, base: None })
    }

    /// As [`open`](Self::open), without reading the spec: for a dataset of your own encoder,
    /// which you pass in with [`with_base`](Self::with_base).
    ///
    /// # Errors
    ///
    /// [`ProcessedMeta::read`]'s.
    pub fn open_meta(dir: &Path) -> Result<Self> {
        let meta = ProcessedMeta::read(dir)?;
        Ok(Self { dir: dir.to_owned(), live: stored_codec(&meta), meta, spec: None, base: None })
    }

    /// The dataset's meta.
    pub fn meta(&self) -> &ProcessedMeta {
        &self.meta
    }

    /// The base encoder's spec, as the dataset says or as changed since.
    pub fn spec(&self) -> Option<&EncoderSpec> {
        self.spec.as_ref()
    }

    /// How live images will be seen ([`as_stored`]).
    pub fn live_codec(&self) -> Option<FrameCodec> {
        self.live
    }

    /// True if the dataset is localized (its encoder ends in a lookup).
    pub fn is_localized(&self) -> bool {
        store::is_localized(&self.dir)
    }

    /// The base built from `spec` instead of the dataset's (its identity must still be the
    /// dataset's: another input size or model is refused by [`build`](Self::build)).
    #[must_use]
    pub fn with_spec(mut self, spec: EncoderSpec) -> Self {
        self.spec = Some(spec);
        self
    }

    /// The base run on `device` ([`EncoderSpec::on_device`]).
    #[must_use]
    pub fn on_device(mut self, device: ComputeDevice) -> Self {
        self.spec = self.spec.map(|s| s.on_device(device));
        self
    }

    /// The base's weights found at `path` ([`EncoderSpec::with_weights`]).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a weight-free encoder; [`Error::Inconsistent`] when the
    /// dataset names no encoder spec to point at the weights.
    pub fn with_weights(mut self, path: &Path) -> Result<Self> {
        let spec = self.spec.take().ok_or_else(|| self.no_spec())?;
        self.spec = Some(spec.with_weights(path)?);
        Ok(self)
    }

    /// `base` as the base encoder, in place of building one from a spec: your own encoder, or
    /// one of minav's built by hand.
    #[must_use]
    pub fn with_base(mut self, base: Box<dyn Encoder>) -> Self {
        self.base = Some(base);
        self
    }

    /// Live images seen as `codec` stores them (`None`: as they come), instead of as the
    /// dataset's recording stored its frames: for diagnostics that compare the two.
    #[must_use]
    pub fn seeing(mut self, codec: Option<FrameCodec>) -> Self {
        self.live = codec;
        self
    }

    fn no_spec(&self) -> Error {
        Error::Inconsistent {
            path: self.dir.join("meta.json"),
            field: "encoder_spec".into(),
            reason: format!(
                "the dataset does not say how to build its encoder {}; pass the encoder in (DatasetEncoder::with_base) \
                 or its spec",
                self.meta.encoder
            ),
        }
    }

    /// The base, the codec round trip, the fit and (for a localized dataset) the lookup, checked
    /// against the identity and dimension the dataset records.
    ///
    /// # Errors
    ///
    /// [`Error::Inconsistent`] naming the dataset's `meta.json` when no base can be built (no
    /// spec, none passed) or the stack built is not the dataset's encoder; the layers' errors.
    pub fn build(self) -> Result<Box<dyn Encoder>> {
        let localized = self.is_localized();
        let (dir, meta, encoder) = self.build_fitted()?;
        let encoder = if localized { Box::new(store::open(encoder, &dir)?) } else { encoder };
        check_identity(&dir, &meta, &*encoder)?;
        Ok(encoder)
    }

    /// [`build`](Self::build) for a localized dataset, as the lookup itself, which also tells
    /// the pose it reads off a view ([`LocalizedEncoder::locate`]).
    ///
    /// # Errors
    ///
    /// As [`build`](Self::build), and [`Error::Inconsistent`] for a dataset that is not localized.
    pub fn build_localized(self) -> Result<LocalizedEncoder<Box<dyn Encoder>>> {
        if !self.is_localized() {
            return Err(Error::Inconsistent {
                path: self.dir.clone(),
                field: store::LOCALIZER_CONFIG.into(),
                reason: "not a localized dataset".into(),
            });
        }
        let (dir, meta, encoder) = self.build_fitted()?;
        let encoder = store::open(encoder, &dir)?;
        check_identity(&dir, &meta, &encoder)?;
        Ok(encoder)
    }

    fn build_fitted(mut self) -> Result<(PathBuf, ProcessedMeta, Box<dyn Encoder>)> {
        let base = match self.base.take() {
            Some(base) => base,
            None => self.spec.as_ref().ok_or_else(|| self.no_spec())?.build()?,
        };
        let (identity, dim) = (base.identity(), base.dim());
        let encoder = load_fit(as_stored(base, self.live)?, &self.dir).map_err(|e| match e {
            Error::Shape { .. } => Error::Inconsistent {
                path: self.dir.join("meta.json"),
                field: "encoder".into(),
                reason: format!(
                    "the dataset was encoded by {} (d = {}), but the base encoder built is {identity} (d = {dim}), \
                     which its saved fit does not fit ({e}); build it with the settings the dataset was processed with",
                    self.meta.encoder, self.meta.dim
                ),
            },
            other => other,
        })?;
        Ok((self.dir, self.meta, encoder))
    }
}

fn check_identity(dir: &Path, meta: &ProcessedMeta, encoder: &dyn Encoder) -> Result<()> {
    if encoder.identity() == meta.encoder && encoder.dim() == meta.dim {
        return Ok(());
    }
    Err(Error::Inconsistent {
        path: dir.join("meta.json"),
        field: "encoder".into(),
        reason: format!(
            "the dataset was encoded by {} (d = {}), but the encoder built is {} (d = {}); build it with the settings \
             the dataset was processed with",
            meta.encoder,
            meta.dim,
            encoder.identity(),
            encoder.dim()
        ),
    })
}
