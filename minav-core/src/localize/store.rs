//! A localized dataset on disk: a processed dataset whose embeddings are the pose features of
//! where each frame was looked up ([`localize_dataset`]), kept with everything that rebuilds its
//! encoder, so that a stage reading it needs nothing else.
//!
//! Beside the ordinary processed-dataset files, the directory holds
//! - [`LOCALIZER_MAP`]: the base dataset's embeddings, `[N, d]`, taken at its `poses.npy`;
//! - [`LOCALIZER_CONFIG`]: the [`LocalizeConfig`], the base encoder's identity and the
//!   lookup's [`LocalizationReport`] ([`LocalizerFile`]); written last, so that its presence
//!   says the rest is complete;
//! - the base encoder's fit, copied from the base dataset ([`ENCODER_MEAN`],
//!   [`ENCODER_PROJECTION`]) when it has one.
//!
//! [`localize_into`] writes it (or keeps the one there), [`open`] wraps a base encoder in its
//! map, and [`route_map`] reads its recorded poses into the routes waypoints follow.

use std::path::Path;

use ndarray::Array2;
use serde::{Deserialize, Serialize};

use super::{LocalizationReport, LocalizeConfig, LocalizedEncoder, Localizer, localize_dataset, localized_identity};
use crate::encoder::Encoder;
use crate::error::{Error, Result};
use crate::files::{read_json, write_json};
use crate::processed::{ENCODER_MEAN, ENCODER_PROJECTION, ProcessedDataset, read_npy, write_npy};
use crate::waypoints::{RouteMap, WaypointConfig};

/// The file a localized dataset keeps its map in.
pub const LOCALIZER_MAP: &str = "localizer_map.npy";

/// The file a localized dataset keeps its [`LocalizerFile`] in.
pub const LOCALIZER_CONFIG: &str = "localizer.json";

/// What [`LOCALIZER_CONFIG`] holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalizerFile {
    /// How every view is looked up.
    pub config: LocalizeConfig,
    /// The identity of the encoder whose embeddings the map holds.
    pub inner: String,
    /// How far each frame's estimate lies from its recorded pose.
    pub report: LocalizationReport,
}

impl LocalizerFile {
    /// The [`LOCALIZER_CONFIG`] of the localized dataset in `dir`. A file that leaves out the
    /// config's `fit` was written when every lookup averaged its neighbours, and is read as
    /// [`PoseFit::Mean`](super::PoseFit::Mean), so that such a dataset keeps its encoder.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] when the file cannot be read, [`Error::Json`] when it is not a localizer
    /// config.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(LOCALIZER_CONFIG);
        let mut value: serde_json::Value = read_json(&path)?;
        if let Some(config) = value.get_mut("config").and_then(serde_json::Value::as_object_mut) {
            config.entry("fit").or_insert_with(|| serde_json::json!("mean"));
        }
        serde_json::from_value(value).map_err(|reason| Error::Json { path, reason })
    }
}

/// True if `dir` holds a localized dataset (its [`LOCALIZER_CONFIG`] is there).
pub fn is_localized(dir: &Path) -> bool {
    dir.join(LOCALIZER_CONFIG).is_file()
}

/// What [`localize_into`] gives.
#[derive(Debug)]
pub struct Localized {
    /// The localized dataset.
    pub dataset: ProcessedDataset,
    /// How far its frames' estimates lie from their recorded poses.
    pub report: LocalizationReport,
    /// True if the dataset already in the output directory was kept.
    pub kept: bool,
}

/// `base` (the processed dataset in `base_dir`) localized in itself ([`localize_dataset`]),
/// written as a localized dataset in `out` (this module's layout), its `meta.json`'s `config`
/// recording the lookup, the base directory and the base's own config. A localized dataset
/// already in `out`, made from the same base and config, is kept and returned instead.
///
/// # Errors
///
/// [`localize_dataset`]'s (no poses, an invalid config), and [`Error::Io`] naming a file that
/// cannot be read, copied or written.
pub fn localize_into(
    base: &ProcessedDataset,
    base_dir: &Path,
    out: &Path,
    config: &LocalizeConfig,
) -> Result<Localized> {
    if let Some(kept) = kept(base, out, config)? {
        return Ok(kept);
    }
    let (mut dataset, localizer, report) = localize_dataset(base, config)?;
    dataset.meta.config = serde_json::json!({"localize": config, "base": base_dir, "base_config": base.meta.config});
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    for fit in [ENCODER_MEAN, ENCODER_PROJECTION] {
        let from = base_dir.join(fit);
        if from.exists() {
            std::fs::copy(&from, out.join(fit)).map_err(|e| Error::io(&from, e))?;
        }
    }
    write_npy(&out.join(LOCALIZER_MAP), &localizer.map().to_owned())?;
    dataset.save(out)?;
    let file = LocalizerFile { config: *config, inner: base.meta.encoder.clone(), report };
    write_json(&out.join(LOCALIZER_CONFIG), &file)?;
    Ok(Localized { dataset, report, kept: false })
}

/// The localized dataset in `out` if it was made from `base` with `config` and is complete.
fn kept(base: &ProcessedDataset, out: &Path, config: &LocalizeConfig) -> Result<Option<Localized>> {
    let Ok(file) = LocalizerFile::read(out) else { return Ok(None) };
    if file.config != *config || file.inner != base.meta.encoder {
        return Ok(None);
    }
    let Ok(mut dataset) = ProcessedDataset::load(out) else { return Ok(None) };
    let poses = base.poses.as_ref().ok_or_else(|| no_poses(base))?;
    let localizer = Localizer::of_config(base.embeddings.clone(), poses.view(), config)?;
    if dataset.meta.encoder != localized_identity(&localizer, &config.features, &base.meta.encoder)
        || dataset.len() != base.len()
    {
        return Ok(None);
    }
    if dataset.meta.codec != base.meta.codec || dataset.meta.encoder_spec != base.meta.encoder_spec {
        // Localized before the base recorded these: the base's, as it says now.
        dataset.meta.codec = base.meta.codec;
        dataset.meta.encoder_spec = base.meta.encoder_spec.clone();
        write_json(&out.join("meta.json"), &dataset.meta)?;
    }
    Ok(Some(Localized { dataset, report: file.report, kept: true }))
}

fn no_poses(base: &ProcessedDataset) -> Error {
    Error::Inconsistent {
        path: base.meta.recording().unwrap_or_default(),
        field: "poses.npy".into(),
        reason: "the base dataset has no recorded poses to localize against".into(),
    }
}

/// `inner` (the base encoder with its fit, as it made the map) looked up in the map of the
/// localized dataset in `dir`.
///
/// # Errors
///
/// [`Error::Inconsistent`] naming [`LOCALIZER_MAP`] when `inner` is not the encoder the map
/// holds the embeddings of; [`Error::Io`], [`Error::Json`] or [`Error::Corrupt`] naming a file
/// that is missing or unreadable; the [`Localizer`]'s errors for a map that does not fit its
/// poses.
pub fn open<E: Encoder>(inner: E, dir: &Path) -> Result<LocalizedEncoder<E>> {
    let file = LocalizerFile::read(dir)?;
    let map_path = dir.join(LOCALIZER_MAP);
    if inner.identity() != file.inner {
        return Err(Error::Inconsistent {
            path: map_path,
            field: "encoder".into(),
            reason: format!("the map holds embeddings of {}, but the encoder is {}", file.inner, inner.identity()),
        });
    }
    let map: Array2<f32> = read_npy(&map_path)?;
    let poses: Array2<f32> = read_npy(&dir.join("poses.npy"))?;
    let localizer = Localizer::of_config(map, poses.view(), &file.config)?;
    LocalizedEncoder::new(inner, localizer, &file.config.features)
}

/// The routes through the cells the localized dataset in `dir` visited, for waypoints: its
/// recorded poses binned as `config` says, with the pose features its localizer gives.
///
/// # Errors
///
/// [`Error::Inconsistent`] when `dir` is not a localized dataset (waypoints read places out of
/// pose features, which image features are not); the files' errors; [`RouteMap::new`]'s.
pub fn route_map(dir: &Path, config: &WaypointConfig) -> Result<RouteMap> {
    if !is_localized(dir) {
        return Err(Error::Inconsistent {
            path: dir.to_owned(),
            field: LOCALIZER_CONFIG.into(),
            reason: "waypoints need a localized dataset (its features say where a view was taken), and this one \
                     has no localizer.json"
                .into(),
        });
    }
    let file = LocalizerFile::read(dir)?;
    let poses: Array2<f32> = read_npy(&dir.join("poses.npy"))?;
    RouteMap::new(poses.view(), &file.config.features, config)
}
