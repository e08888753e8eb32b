//! The processing stage: a recording's frames through an [`Encoder`] and a [`GoalFilter`] into a
//! [`ProcessedDataset`], in bounded memory and resumable.
//!
//! Frames are decoded and encoded one chunk at a time (never all at once). Each finished chunk's
//! embeddings and sigma_spa go to `OUT/.partial/` as `.npy` files, so an interrupted run started
//! again with the same recording, encoder and chunk size skips the chunks already done. A
//! finished dataset in `OUT` made from the same recording (by content: its SHA-256 is kept in
//! `meta.json`), encoder, goal filter and action source is loaded instead of encoded again.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use ndarray::{Array1, Array2, Axis, s};
use serde::{Deserialize, Serialize};

use crate::encoder::{Encoder, GoalFilter};
use crate::error::{Error, Result};
use crate::loops::Progress;
use crate::processed::{ActionSource, PROCESSED_SCHEMA, PROCESSED_VERSION, ProcessedDataset, ProcessedMeta};
use crate::recording::{EpisodeEnd, Record, RecordingReader};

/// What the processing stage does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessConfig {
    /// Frames per resumable chunk (also the most frames decoded at once). Default 512.
    pub chunk_frames: usize,
    /// Which of each record's actions to keep ([`ActionSource`]). Default: executed.
    pub actions: ActionSource,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self { chunk_frames: 512, actions: ActionSource::default() }
    }
}

/// What [`process_recording`] returns: the dataset, and how this call came by its frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Processed {
    /// The processed dataset, as written to `out`.
    pub dataset: ProcessedDataset,
    /// `out` already held a finished dataset of the same inputs, returned as it was: nothing was
    /// encoded or read back (`encoded` and `resumed` are 0).
    pub kept: bool,
    /// Frames run through the encoder by this call.
    pub encoded: u64,
    /// Frames read back from the chunks an interrupted run had finished. Unless `kept`,
    /// `encoded + resumed` is the dataset's length.
    pub resumed: u64,
}

impl Processed {
    /// One line for a person: `"kept from an earlier run of the same recording, encoder and
    /// filter"`, `"encoded 18000 frames"` or `"encoded 6000 frames, 12000 resumed from an
    /// interrupted run"`.
    pub fn summary(&self) -> String {
        match (self.kept, self.resumed) {
            (true, _) => "kept from an earlier run of the same recording, encoder and filter".into(),
            (false, 0) => format!("encoded {} frames", self.encoded),
            (false, r) => format!("encoded {} frames, {r} resumed from an interrupted run", self.encoded),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PartialMeta {
    encoder: String,
    goal_filter: String,
    records: u64,
    chunk_frames: usize,
}

/// The per-frame bookkeeping kept in memory (small next to the frames).
#[derive(Default)]
struct Columns {
    actions: Vec<[f32; 3]>,
    starts: Vec<usize>,
    ends: Vec<EpisodeEnd>,
    timestamps: Vec<f64>,
    poses: Vec<Option<[f32; 3]>>,
    last_episode: Option<u32>,
}

impl Columns {
    fn push(&mut self, r: &Record, source: ActionSource) {
        let i = self.actions.len();
        if self.last_episode != Some(r.episode) {
            self.starts.push(i);
            self.last_episode = Some(r.episode);
        }
        let action = match source {
            ActionSource::Commanded => r.commanded,
            ActionSource::Executed => r.executed,
        };
        self.actions.push(action.to_array());
        self.ends.push(r.end);
        self.timestamps.push(r.timestamp_s);
        self.poses.push(r.pose.map(|p| [p.x as f32, p.y as f32, p.yaw as f32]));
    }
}

fn chunk_paths(partial: &Path, k: usize) -> (PathBuf, PathBuf) {
    (partial.join(format!("embeddings-{k:06}.npy")), partial.join(format!("ssd-{k:06}.npy")))
}

fn encode_chunk(
    records: &[Record],
    encoder: &mut dyn Encoder,
    filter: &dyn GoalFilter,
) -> Result<(Array2<f32>, Array1<f32>)> {
    let d = encoder.dim();
    let mut emb = Array2::zeros((records.len(), d));
    let mut ssd = Array1::zeros(records.len());
    let bs = encoder.preferred_batch_size().max(1);
    for (b, group) in records.chunks(bs).enumerate() {
        let images = group.iter().map(|r| r.frame.decode()).collect::<Result<Vec<_>>>()?;
        let encoded = if filter.needs_patches() {
            encoder.encode_with_patches(&images)?
        } else {
            crate::encoder::Encoded { embeddings: encoder.encode(&images)?, patches: None }
        };
        if encoded.embeddings.dim() != (images.len(), d) {
            return Err(Error::shape(
                "encoder output",
                format!("[{}, {d}]", images.len()),
                format!("{:?}", encoded.embeddings.dim()),
            ));
        }
        if filter.needs_patches() && encoded.patches.is_none() {
            return Err(Error::shape("encoder patches", "patch tokens (the goal filter needs them)", "none"));
        }
        for (j, img) in images.iter().enumerate() {
            let patches = encoded.patches.as_ref().map(|p| p.index_axis(Axis(0), j));
            ssd[b * bs + j] = filter.spatial_std(img, patches)?;
        }
        emb.slice_mut(s![b * bs..b * bs + images.len(), ..]).assign(&encoded.embeddings);
    }
    if let Some(i) = emb.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite { what: "encoder output".into(), index: i });
    }
    Ok((emb, ssd))
}

/// Writes `a` as `.npy` to `path` atomically (serialised in memory, then [`write_atomic`](crate::files::write_atomic)).
fn write_npy_atomic<A: ndarray_npy::WriteNpyExt>(path: &Path, a: &A) -> Result<()> {
    let mut bytes = Vec::new();
    a.write_npy(&mut bytes).map_err(|e| Error::Io { path: path.to_owned(), source: std::io::Error::other(e) })?;
    crate::files::write_atomic(path, &bytes)
}

fn read_chunk(partial: &Path, k: usize, rows: usize, d: usize) -> Option<(Array2<f32>, Array1<f32>)> {
    let (pe, ps) = chunk_paths(partial, k);
    let e: Array2<f32> = ndarray_npy::read_npy(&pe).ok()?;
    let s: Array1<f32> = ndarray_npy::read_npy(&ps).ok()?;
    (e.dim() == (rows, d) && s.len() == rows).then_some((e, s))
}

/// What a processed dataset must have been made of to stand for this call's.
struct MadeOf<'a> {
    recording_sha256: &'a str,
    records: u64,
    encoder: String,
    dim: usize,
    goal_filter: String,
    threshold: f32,
    actions: ActionSource,
}

impl MadeOf<'_> {
    fn matches(&self, meta: &ProcessedMeta) -> bool {
        meta.source.get("recording_sha256").and_then(serde_json::Value::as_str) == Some(self.recording_sha256)
            && meta.frames as u64 == self.records
            && meta.encoder == self.encoder
            && meta.dim == self.dim
            && meta.goal_filter == self.goal_filter
            && meta.ssd_threshold == self.threshold
            && meta.actions == self.actions
    }
}

/// The finished dataset in `out`, if there is one that loads and was made of `made_of`. The
/// meta is read first, so a dataset of other inputs is not loaded whole.
fn finished(out: &Path, made_of: &MadeOf) -> Option<ProcessedDataset> {
    let meta: ProcessedMeta = crate::files::read_json(&out.join("meta.json")).ok()?;
    if !made_of.matches(&meta) {
        return None;
    }
    ProcessedDataset::load(out).ok()
}

/// Encodes every frame of the recording in `recording` into a processed dataset in `out`.
/// `source` and `config_json` are recorded in `meta.json`. `progress` is called after each chunk;
/// [`ControlFlow::Break`] stops (the finished chunks are kept for the next run) and returns
/// [`Error::Cancelled`].
///
/// If `out` already holds a dataset that loads and was made from a recording with the same
/// content ([`RecordingReader::content_sha256`]), the same encoder identity, goal filter,
/// threshold and [`ActionSource`], it is returned without encoding anything (`progress` is
/// called once, with every frame done, and [`Processed::kept`] is set); its `meta.json` takes
/// this call's `config_json`, recording path, codec and [`Encoder::spec`] if they differ. One that does not match, or does
/// not load, is replaced. [`Processed::encoded`] and [`Processed::resumed`] say how many frames
/// this call encoded and how many it read back from an interrupted run.
///
/// # Errors
///
/// The reader's errors (a corrupt recording), the encoder's and the filter's, [`Error::Shape`]
/// for an encoder that returns the wrong shape, [`Error::Io`] naming the file that could not be
/// written, and [`Error::Cancelled`] when stopped.
pub fn process_recording(
    recording: &Path,
    encoder: &mut dyn Encoder,
    filter: &dyn GoalFilter,
    out: &Path,
    config: &ProcessConfig,
    config_json: serde_json::Value,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Processed> {
    if config.chunk_frames == 0 {
        return Err(Error::config("chunk_frames", config.chunk_frames, "must be >= 1"));
    }
    let reader = RecordingReader::open(recording)?;
    let summary = reader.summary()?;
    if summary.records == 0 {
        return Err(Error::Inconsistent {
            path: recording.to_owned(),
            field: "records".into(),
            reason: "the recording holds no record".into(),
        });
    }
    let d = encoder.dim();
    let recording_sha256 = reader.content_sha256()?;
    let source = serde_json::json!({
        "recording": recording.display().to_string(), "records": summary.records,
        "recording_sha256": recording_sha256,
        "robot": reader.meta().robot, "noise": reader.meta().noise, "seed": reader.meta().seed,
        "torn_tail_bytes": summary.torn_tail.map(|t| t.bytes),
    });
    let codec = match reader.records().next() {
        Some(first) => Some(crate::processed::FrameCodec::of(&first?.frame)),
        None => None,
    };
    let made_of = MadeOf {
        recording_sha256: &recording_sha256,
        records: summary.records,
        encoder: encoder.identity(),
        dim: d,
        goal_filter: filter.name(),
        threshold: filter.threshold(),
        actions: config.actions,
    };
    let encoder_spec = encoder.spec();
    if let Some(mut ds) = finished(out, &made_of) {
        if ds.meta.config != config_json
            || ds.meta.source != source
            || ds.meta.codec != codec
            || ds.meta.encoder_spec != encoder_spec
        {
            ds.meta.config = config_json;
            ds.meta.source = source;
            ds.meta.codec = codec;
            ds.meta.encoder_spec = encoder_spec;
            crate::files::write_json(&out.join("meta.json"), &ds.meta)?;
        }
        let total = summary.records;
        let _ = progress(&Progress { done: total, total, episode: 0 }); // nothing left to stop
        return Ok(Processed { dataset: ds, kept: true, encoded: 0, resumed: 0 });
    }
    let partial = out.join(".partial");
    let want = PartialMeta {
        encoder: made_of.encoder.clone(),
        goal_filter: made_of.goal_filter.clone(),
        records: summary.records,
        chunk_frames: config.chunk_frames,
    };
    let partial_meta = partial.join("partial.json");
    let reusable = std::fs::read(&partial_meta)
        .ok()
        .and_then(|b| serde_json::from_slice::<PartialMeta>(&b).ok())
        .is_some_and(|m| m == want);
    if !reusable && partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| Error::io(&partial, e))?;
    }
    std::fs::create_dir_all(&partial).map_err(|e| Error::io(&partial, e))?;
    std::fs::write(&partial_meta, serde_json::to_vec(&want).expect("serialisable"))
        .map_err(|e| Error::io(&partial_meta, e))?;

    let total = summary.records as usize;
    let mut cols = Columns::default();
    let mut embeddings = Array2::<f32>::zeros((total, d));
    let mut ssd = Array1::<f32>::zeros(total);
    let mut chunk: Vec<Record> = Vec::with_capacity(config.chunk_frames);
    let mut k = 0usize;
    let mut done = 0usize;
    let (mut encoded, mut resumed) = (0u64, 0u64);
    let mut flush = |chunk: &mut Vec<Record>, k: usize, done: &mut usize| -> Result<ControlFlow<()>> {
        let rows = chunk.len();
        let (e, s) = match read_chunk(&partial, k, rows, d) {
            Some(found) => {
                resumed += rows as u64;
                found
            }
            None => {
                encoded += rows as u64;
                let (e, s) = encode_chunk(chunk, encoder, filter)?;
                let (pe, ps) = chunk_paths(&partial, k);
                write_npy_atomic(&pe, &e)?;
                write_npy_atomic(&ps, &s)?;
                (e, s)
            }
        };
        embeddings.slice_mut(s![*done..*done + rows, ..]).assign(&e);
        ssd.slice_mut(s![*done..*done + rows]).assign(&s);
        *done += rows;
        chunk.clear();
        Ok(progress(&Progress { done: *done as u64, total: total as u64, episode: 0 }))
    };
    for r in reader.records() {
        let r = r?;
        if cols.actions.len() >= total {
            break;
        }
        cols.push(&r, config.actions);
        chunk.push(r);
        if chunk.len() == config.chunk_frames {
            if flush(&mut chunk, k, &mut done)?.is_break() {
                return Err(Error::Cancelled(format!(
                    "processing stopped after {done} of {total} frames; run again to continue"
                )));
            }
            k += 1;
        }
    }
    if !chunk.is_empty() && flush(&mut chunk, k, &mut done)?.is_break() && done < total {
        return Err(Error::Cancelled(format!(
            "processing stopped after {done} of {total} frames; run again to continue"
        )));
    }
    let n = cols.actions.len();
    let mut terminals = vec![false; n];
    let mut truncations = vec![false; n];
    for e in 0..cols.starts.len() {
        let last = cols.starts.get(e + 1).map_or(n, |&s| s) - 1;
        match cols.ends[last] {
            EpisodeEnd::Terminated => terminals[last] = true,
            // An episode without an end mark (a crash) ended by a time limit, as far as anyone knows.
            EpisodeEnd::Truncated | EpisodeEnd::Continues => truncations[last] = true,
        }
    }
    let threshold = made_of.threshold;
    let poses = cols
        .poses
        .iter()
        .all(Option::is_some)
        .then(|| Array2::from_shape_fn((n, 3), |(i, j)| cols.poses[i].expect("all present")[j]));
    let ds = ProcessedDataset {
        embeddings,
        actions: Array2::from_shape_fn((n, 3), |(i, j)| cols.actions[i][j]),
        episode_starts: cols.starts.clone(),
        terminals,
        truncations,
        valid_goal: ssd.iter().map(|&v| v > threshold).collect(),
        ssd,
        timestamps: Array1::from(cols.timestamps.clone()),
        poses,
        meta: ProcessedMeta {
            schema: PROCESSED_SCHEMA.into(),
            version: PROCESSED_VERSION,
            library_version: crate::VERSION.into(),
            encoder: made_of.encoder,
            dim: d,
            frames: n,
            episodes: cols.starts.len(),
            goal_filter: made_of.goal_filter,
            ssd_threshold: threshold,
            action_rate_hz: reader.meta().action_rate_hz,
            actions: config.actions,
            codec,
            encoder_spec,
            source,
            config: config_json,
        },
    };
    ds.save(out)?;
    std::fs::remove_dir_all(&partial).map_err(|e| Error::io(&partial, e))?;
    Ok(Processed { dataset: ds, kept: false, encoded, resumed })
}
