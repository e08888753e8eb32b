//! The processed dataset: frame embeddings and everything training needs, as NumPy `.npy` files.
//!
//! A processed directory holds (N frames, E episodes, d embedding dimension):
//!
//! | file | dtype | shape | meaning |
//! |---|---|---|---|
//! | `embeddings.npy` | f32 | `[N, d]` | phi(o_t) per frame |
//! | `actions.npy` | f32 | `[N, 3]` | the action after frame t, in [-1, 1]: executed (after the safety layer) or commanded, as `meta.json` `actions` says |
//! | `episode_starts.npy` | i64 | `[E]` | first frame of each episode, ascending from 0 |
//! | `terminals.npy` | bool | `[N]` | the episode truly terminated after frame t |
//! | `truncations.npy` | bool | `[N]` | the episode was cut by a time limit after frame t |
//! | `ssd.npy` | f32 | `[N]` | sigma_spa of the frame |
//! | `valid_goal.npy` | bool | `[N]` | `ssd > ssd_threshold`: the frame may be a goal |
//! | `timestamps.npy` | f64 | `[N]` | the robot's clock at the frame, seconds |
//! | `poses.npy` (optional) | f32 | `[N, 3]` | odometry or ground-truth (x, y, yaw) |
//! | `meta.json` | | | [`ProcessedMeta`] |
//!
//! The last frame of every episode is marked in exactly one of `terminals` and `truncations`,
//! and no other frame is. A Python user reads every array with `np.load`.

use std::fs;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, ArrayView, Dimension, Ix1, Ix2};
use ndarray_npy::{ViewNpyExt, WriteNpyExt};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::files::{read_json, write_json};
use crate::goal::DatasetIndex;

/// The `schema` string of a processed dataset's `meta.json`.
pub const PROCESSED_SCHEMA: &str = "minav.processed";
/// The processed format version this library writes and reads.
pub const PROCESSED_VERSION: u32 = 1;

/// `meta.json` of a processed dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessedMeta {
    /// Always [`PROCESSED_SCHEMA`].
    pub schema: String,
    /// The format version, [`PROCESSED_VERSION`].
    pub version: u32,
    /// The `minav-core` version that wrote the dataset.
    pub library_version: String,
    /// The encoder's identity (model name and weight hash).
    pub encoder: String,
    /// The embedding dimension d.
    pub dim: usize,
    /// Frames N.
    pub frames: usize,
    /// Episodes E.
    pub episodes: usize,
    /// The goal filter's name.
    pub goal_filter: String,
    /// delta_ssd: frames with `ssd > ssd_threshold` are valid goals.
    pub ssd_threshold: f32,
    /// Action steps per second of the source recording.
    pub action_rate_hz: f64,
    /// Which of the recording's two actions `actions.npy` holds. Datasets written before the
    /// field existed hold the executed ones.
    #[serde(default = "executed")]
    pub actions: ActionSource,
    /// How the recording stored the frames the embeddings were made of (as processing found
    /// its first record): what a live image must go through to be encoded as they were
    /// ([`FrameCodec::round_trip_quality`]). `None` for a dataset processed before the field
    /// existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub codec: Option<FrameCodec>,
    /// How to build the base encoder again ([`Encoder::spec`](crate::Encoder::spec) of the
    /// encoder that made the embeddings; `minav_encoders::EncoderSpec` reads minav's own).
    /// `None` for an encoder that cannot say, or a dataset processed before the field existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder_spec: Option<serde_json::Value>,
    /// Where the frames came from (the recording directory) and its fingerprint, free-form.
    #[serde(default)]
    pub source: serde_json::Value,
    /// The processing stage's configuration, free-form.
    #[serde(default)]
    pub config: serde_json::Value,
}

/// How a recording stored its frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum FrameCodec {
    /// Uncompressed.
    Raw,
    /// JPEG, at `quality` where its tables are a standard quality's
    /// ([`jpeg_quality`](crate::recording::jpeg_quality)), `None` where they are not.
    Jpeg {
        /// The quality, 1 to 100.
        quality: Option<u8>,
    },
}

impl FrameCodec {
    /// How `frame` is stored.
    pub fn of(frame: &crate::recording::Frame) -> Self {
        match frame {
            crate::recording::Frame::Raw(_) => Self::Raw,
            crate::recording::Frame::Jpeg { .. } => Self::Jpeg { quality: frame.jpeg_quality() },
        }
    }

    /// The JPEG quality a live image should be compressed at before it is encoded, so that its
    /// features are those of a stored frame of the same view
    /// ([`JpegRoundTrip`](crate::encoder::JpegRoundTrip)): `Some` for JPEG frames of a known
    /// quality, `None` for raw frames (nothing to match) and for JPEG of unknown tables.
    pub fn round_trip_quality(&self) -> Option<u8> {
        match self {
            Self::Jpeg { quality } => *quality,
            Self::Raw => None,
        }
    }
}

impl std::fmt::Display for FrameCodec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Raw => write!(f, "raw"),
            Self::Jpeg { quality: Some(q) } => write!(f, "JPEG at quality {q}"),
            Self::Jpeg { quality: None } => write!(f, "JPEG of unknown quality"),
        }
    }
}

/// Which action of each record a processed dataset trains on.
///
/// A recording keeps both: the action the exploration policy commanded and the one the safety
/// layer let through. A policy's output passes through the same safety layer when it drives, so
/// the commanded action is the one whose consequences it must learn: where the layer stopped
/// translation towards a wall, the commanded action records that pushing on leads nowhere,
/// while the executed action (zero translation) says nothing about what pushing would do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionSource {
    /// The action commanded, before the safety layer.
    Commanded,
    /// The action executed, after the safety layer.
    #[default]
    Executed,
}

fn executed() -> ActionSource {
    ActionSource::Executed
}

/// A processed dataset in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessedDataset {
    /// `[N, d]` embeddings.
    pub embeddings: Array2<f32>,
    /// `[N, 3]` executed actions.
    pub actions: Array2<f32>,
    /// `[E]` episode starts.
    pub episode_starts: Vec<usize>,
    /// `[N]` true terminations.
    pub terminals: Vec<bool>,
    /// `[N]` time-limit truncations.
    pub truncations: Vec<bool>,
    /// `[N]` sigma_spa per frame.
    pub ssd: Array1<f32>,
    /// `[N]` valid-goal mask.
    pub valid_goal: Vec<bool>,
    /// `[N]` timestamps, seconds.
    pub timestamps: Array1<f64>,
    /// `[N, 3]` poses, if known.
    pub poses: Option<Array2<f32>>,
    /// The metadata.
    pub meta: ProcessedMeta,
}

fn inconsistent(path: &Path, field: &str, reason: impl Into<String>) -> Error {
    Error::Inconsistent { path: path.to_owned(), field: field.to_owned(), reason: reason.into() }
}

/// The file a dataset keeps its encoder's fitted mean in (`[d]` f32), when the embeddings were
/// centred (`minav_encoders::CenteredEncoder`) or whitened: what rebuilds the encoder's fit.
pub const ENCODER_MEAN: &str = "encoder_mean.npy";

/// The file a dataset keeps its encoder's whitening projection in (`[k, d]` f32), beside
/// [`ENCODER_MEAN`], when the embeddings were whitened (`minav_encoders::WhitenedEncoder`).
pub const ENCODER_PROJECTION: &str = "encoder_projection.npy";

/// Reads an `.npy` file into an owned array of dimension `D`, naming the file in every error.
/// The file is read once into an 8-byte-aligned buffer and parsed as a view, so a damaged
/// header can never make the reader allocate more than the file's size.
///
/// # Errors
///
/// [`Error::Io`] if the file cannot be read, [`Error::Corrupt`] if it is not an `.npy` of `T`
/// and `D`'s dimension.
pub fn read_npy<T, D>(path: &Path) -> Result<ndarray::Array<T, D>>
where
    T: ndarray_npy::ViewElement + Clone,
    D: Dimension,
{
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    let mut aligned = vec![0u64; bytes.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut aligned)[..bytes.len()].copy_from_slice(&bytes);
    let buf = &bytemuck::cast_slice::<u64, u8>(&aligned)[..bytes.len()];
    let view = ArrayView::<T, D>::view_npy(buf).map_err(|e| Error::Corrupt {
        path: path.to_owned(),
        offset: 0,
        reason: format!(
            "not a readable .npy of {} and {}-D shape: {e}",
            std::any::type_name::<T>(),
            D::NDIM.map_or("any".to_string(), |n| n.to_string())
        ),
    })?;
    Ok(view.to_owned())
}

/// Writes `array` to `path` as `.npy` and syncs it to disk.
///
/// # Errors
///
/// [`Error::Io`] naming the file.
pub fn write_npy<A: WriteNpyExt>(path: &Path, array: &A) -> Result<()> {
    let f = fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = std::io::BufWriter::new(f);
    array.write_npy(&mut w).map_err(|e| Error::Io { path: path.to_owned(), source: std::io::Error::other(e) })?;
    let f = w.into_inner().map_err(|e| Error::io(path, e.into_error()))?;
    f.sync_all().map_err(|e| Error::io(path, e))
}

impl ProcessedMeta {
    /// The `meta.json` of the processed dataset in `dir`, without loading its arrays.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] when there is no `dir/meta.json` (the message asks whether `dir` is a
    /// processed dataset), [`Error::Json`] when it is not a dataset's meta, [`Error::Schema`]
    /// for another schema or version.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join("meta.json");
        let bytes = fs::read(&path).map_err(|e| {
            let what = format!("{e} (is {} a processed dataset?)", dir.display());
            Error::io(&path, std::io::Error::new(e.kind(), what))
        })?;
        let meta: Self = serde_json::from_slice(&bytes).map_err(|reason| Error::Json { path: path.clone(), reason })?;
        if meta.schema != PROCESSED_SCHEMA || meta.version != PROCESSED_VERSION {
            return Err(Error::Schema {
                path,
                found: format!("{} v{}", meta.schema, meta.version),
                expected: format!("{PROCESSED_SCHEMA} v{PROCESSED_VERSION}"),
            });
        }
        Ok(meta)
    }

    /// The recording directory the dataset was processed from, as its `source` names it.
    pub fn recording(&self) -> Option<PathBuf> {
        self.source.get("recording")?.as_str().map(PathBuf::from)
    }

    /// The frame size of the recording the dataset was processed from, as (height, width):
    /// the size a live camera and a goal photo must have for this dataset's encoder.
    ///
    /// # Errors
    ///
    /// [`Error::Inconsistent`] when the meta names no recording, or it cannot be read or holds
    /// no frames (the message says to give the size).
    pub fn recorded_frame_size(&self) -> Result<(u32, u32)> {
        let rec = self.recording();
        let size =
            rec.as_deref().and_then(|r| crate::recording::RecordingReader::open(r).ok()?.summary().ok()?.frame_size);
        match size {
            Some((w, h)) => Ok((h, w)),
            None => Err(Error::Inconsistent {
                path: rec.unwrap_or_default(),
                field: "source.recording".into(),
                reason: "cannot read the dataset's recording for its frame size; give the camera's size".into(),
            }),
        }
    }
}

impl ProcessedDataset {
    /// The number of frames N.
    pub fn len(&self) -> usize {
        self.embeddings.nrows()
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The embedding dimension d.
    pub fn dim(&self) -> usize {
        self.embeddings.ncols()
    }

    /// The episode and goal index for goal samplers.
    ///
    /// # Errors
    ///
    /// [`Error::Inconsistent`] if the episode starts are invalid.
    pub fn index(&self) -> Result<DatasetIndex> {
        DatasetIndex::new(self.len(), self.episode_starts.clone(), self.valid_goal.clone())
    }

    /// Checks every invariant of the format; the error names the first inconsistent field.
    /// `dir` only names the location in errors.
    ///
    /// # Errors
    ///
    /// [`Error::Inconsistent`] or [`Error::Schema`] naming the file and field.
    pub fn validate(&self, dir: &Path) -> Result<()> {
        let n = self.len();
        let d = self.dim();
        let meta_path = dir.join("meta.json");
        let m = &self.meta;
        if m.schema != PROCESSED_SCHEMA || m.version != PROCESSED_VERSION {
            return Err(Error::Schema {
                path: meta_path,
                found: format!("{} v{}", m.schema, m.version),
                expected: format!("{PROCESSED_SCHEMA} v{PROCESSED_VERSION}"),
            });
        }
        let file = |name: &str| dir.join(name);
        if m.dim != d {
            return Err(inconsistent(
                &file("embeddings.npy"),
                "embeddings",
                format!("{d} columns but meta.json dim is {}", m.dim),
            ));
        }
        if m.frames != n {
            return Err(inconsistent(
                &file("embeddings.npy"),
                "embeddings",
                format!("{n} rows but meta.json frames is {}", m.frames),
            ));
        }
        if d == 0 && n > 0 {
            return Err(inconsistent(&file("embeddings.npy"), "embeddings", "zero columns"));
        }
        if self.actions.dim() != (n, 3) {
            return Err(inconsistent(
                &file("actions.npy"),
                "actions",
                format!("shape {:?}, expected [{n}, 3]", self.actions.dim()),
            ));
        }
        let lens = [
            ("terminals.npy", "terminals", self.terminals.len()),
            ("truncations.npy", "truncations", self.truncations.len()),
            ("ssd.npy", "ssd", self.ssd.len()),
            ("valid_goal.npy", "valid_goal", self.valid_goal.len()),
            ("timestamps.npy", "timestamps", self.timestamps.len()),
        ];
        for (f, field, len) in lens {
            if len != n {
                return Err(inconsistent(&file(f), field, format!("length {len}, expected {n} (one per frame)")));
            }
        }
        if let Some(p) = &self.poses
            && p.dim() != (n, 3)
        {
            return Err(inconsistent(&file("poses.npy"), "poses", format!("shape {:?}, expected [{n}, 3]", p.dim())));
        }
        if let Some(i) = self.embeddings.iter().position(|v| !v.is_finite()) {
            return Err(inconsistent(
                &file("embeddings.npy"),
                "embeddings",
                format!("non-finite value at row {}, column {}", i / d.max(1), i % d.max(1)),
            ));
        }
        if let Some((i, v)) = self.actions.iter().enumerate().find(|(_, v)| !v.is_finite() || v.abs() > 1.0) {
            return Err(inconsistent(
                &file("actions.npy"),
                "actions",
                format!("value {v} at row {} is not finite or outside [-1, 1]", i / 3),
            ));
        }
        if m.episodes != self.episode_starts.len() {
            return Err(inconsistent(
                &file("episode_starts.npy"),
                "episode_starts",
                format!("{} entries but meta.json episodes is {}", self.episode_starts.len(), m.episodes),
            ));
        }
        let index = self.index().map_err(|e| match e {
            Error::Inconsistent { field, reason, .. } => inconsistent(&file("episode_starts.npy"), &field, reason),
            other => other,
        })?;
        for e in 0..index.episode_count() {
            let r = index.episode_range(e);
            for i in r.clone() {
                let last = i + 1 == r.end;
                let (term, trunc) = (self.terminals[i], self.truncations[i]);
                if last && term == trunc {
                    return Err(inconsistent(
                        &file("truncations.npy"),
                        "terminals/truncations",
                        format!(
                            "frame {i}, the last of episode {e}, must be marked in exactly one of terminals and truncations (terminal {term}, truncated {trunc})"
                        ),
                    ));
                }
                if !last && (term || trunc) {
                    let f = if term { "terminals.npy" } else { "truncations.npy" };
                    return Err(inconsistent(
                        &file(f),
                        if term { "terminals" } else { "truncations" },
                        format!(
                            "frame {i} is marked but is not the last frame of episode {e} (which ends at {})",
                            r.end - 1
                        ),
                    ));
                }
            }
        }
        for i in 0..n {
            let s = self.ssd[i];
            if !s.is_finite() || s < 0.0 {
                return Err(inconsistent(
                    &file("ssd.npy"),
                    "ssd",
                    format!("value {s} at frame {i} is not finite and >= 0"),
                ));
            }
            if self.valid_goal[i] != (s > m.ssd_threshold) {
                return Err(inconsistent(
                    &file("valid_goal.npy"),
                    "valid_goal",
                    format!(
                        "frame {i} is {} but ssd {s} vs threshold {} says otherwise",
                        self.valid_goal[i], m.ssd_threshold
                    ),
                ));
            }
        }
        if let Some(i) = self.timestamps.iter().position(|t| !t.is_finite()) {
            return Err(inconsistent(&file("timestamps.npy"), "timestamps", format!("non-finite value at frame {i}")));
        }
        if let Some(p) = &self.poses
            && let Some(i) = p.iter().position(|v| !v.is_finite())
        {
            return Err(inconsistent(&file("poses.npy"), "poses", format!("non-finite value at row {}", i / 3)));
        }
        Ok(())
    }

    /// Validates, then writes every file and finally `meta.json` (so a directory with a
    /// `meta.json` is complete).
    ///
    /// # Errors
    ///
    /// As [`validate`](Self::validate), and [`Error::Io`] naming the file.
    pub fn save(&self, dir: &Path) -> Result<()> {
        self.validate(dir)?;
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let meta_path = dir.join("meta.json");
        if meta_path.exists() {
            fs::remove_file(&meta_path).map_err(|e| Error::io(&meta_path, e))?;
        }
        let starts: Array1<i64> = self.episode_starts.iter().map(|&s| s as i64).collect();
        write_npy(&dir.join("embeddings.npy"), &self.embeddings)?;
        write_npy(&dir.join("actions.npy"), &self.actions)?;
        write_npy(&dir.join("episode_starts.npy"), &starts)?;
        write_npy(&dir.join("terminals.npy"), &Array1::from(self.terminals.clone()))?;
        write_npy(&dir.join("truncations.npy"), &Array1::from(self.truncations.clone()))?;
        write_npy(&dir.join("ssd.npy"), &self.ssd)?;
        write_npy(&dir.join("valid_goal.npy"), &Array1::from(self.valid_goal.clone()))?;
        write_npy(&dir.join("timestamps.npy"), &self.timestamps)?;
        let poses_path = dir.join("poses.npy");
        match &self.poses {
            Some(p) => write_npy(&poses_path, p)?,
            None if poses_path.exists() => fs::remove_file(&poses_path).map_err(|e| Error::io(&poses_path, e))?,
            None => {}
        }
        write_json(&meta_path, &self.meta)
    }

    /// Loads and validates a processed dataset.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] for a missing directory or file, [`Error::Schema`] for an unknown version,
    /// [`Error::Corrupt`] for an unreadable array (wrong dtype, damaged header, short data), and
    /// [`Error::Inconsistent`] naming the first inconsistent file and field.
    pub fn load(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "processed dataset directory not found"),
            ));
        }
        let meta: ProcessedMeta = read_json(&dir.join("meta.json"))?;
        if meta.schema != PROCESSED_SCHEMA || meta.version != PROCESSED_VERSION {
            return Err(Error::Schema {
                path: dir.join("meta.json"),
                found: format!("{} v{}", meta.schema, meta.version),
                expected: format!("{PROCESSED_SCHEMA} v{PROCESSED_VERSION}"),
            });
        }
        let p = |name: &str| -> PathBuf { dir.join(name) };
        let starts_path = p("episode_starts.npy");
        let starts: Array1<i64> = read_npy::<i64, Ix1>(&starts_path)?;
        let episode_starts = starts
            .iter()
            .map(|&s| {
                usize::try_from(s)
                    .map_err(|_| inconsistent(&starts_path, "episode_starts", format!("negative start {s}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let poses_path = p("poses.npy");
        let poses = if poses_path.exists() { Some(read_npy::<f32, Ix2>(&poses_path)?) } else { None };
        let ds = Self {
            embeddings: read_npy::<f32, Ix2>(&p("embeddings.npy"))?,
            actions: read_npy::<f32, Ix2>(&p("actions.npy"))?,
            episode_starts,
            terminals: read_npy::<bool, Ix1>(&p("terminals.npy"))?.to_vec(),
            truncations: read_npy::<bool, Ix1>(&p("truncations.npy"))?.to_vec(),
            ssd: read_npy::<f32, Ix1>(&p("ssd.npy"))?,
            valid_goal: read_npy::<bool, Ix1>(&p("valid_goal.npy"))?.to_vec(),
            timestamps: read_npy::<f64, Ix1>(&p("timestamps.npy"))?,
            poses,
            meta,
        };
        ds.validate(dir)?;
        Ok(ds)
    }
}
