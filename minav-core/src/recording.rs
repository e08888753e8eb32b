//! The recording format: what the collect loop writes, one record per control step.
//!
//! A recording is a directory holding `meta.json` ([`RecordingMeta`]) and append-only segment
//! files `segment-000000.mrec`, `segment-000001.mrec`, .... Each segment starts with a 16-byte
//! header (`MINAVREC`, format version u32 LE, reserved u32) followed by records, each framed as
//!
//! ```text
//! marker  [0x52 0x45 0x43 0xA5]   "REC" + 0xA5
//! length  u32 LE                  payload bytes
//! crc     u32 LE                  CRC-32 (IEEE) of the length bytes followed by the payload
//! payload length bytes            see `Record` (little-endian fields)
//! ```
//!
//! The writer hands every record to the operating system as it is appended (one `write`), so a
//! killed process loses nothing it appended; it `fsync`s at least once per second, so a power
//! loss loses at most the last second. The reader stops cleanly at a torn tail (an incomplete or
//! damaged record after which nothing valid follows in the last segment) and reports it.
//! Damage with valid records after it is corruption: an [`Error::Corrupt`] naming the file and
//! byte offset, or, with [`ReadOptions::skip_corrupt`], a reported skip.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::files::{read_json, write_json};
use crate::types::{Action, Pose2, RgbImage, VelocityLimits};

/// The `schema` string of a recording's `meta.json`.
pub const RECORDING_SCHEMA: &str = "minav.recording";
/// The recording format version this library writes and reads.
pub const RECORDING_VERSION: u32 = 1;

const SEGMENT_MAGIC: &[u8; 8] = b"MINAVREC";
const SEGMENT_HEADER_LEN: usize = 16;
const RECORD_MARKER: [u8; 4] = [0x52, 0x45, 0x43, 0xA5];
const FRAME_HEADER_LEN: usize = 12;
/// The largest payload a reader accepts (a sanity bound, far above any camera frame).
pub const MAX_PAYLOAD_BYTES: u32 = 64 << 20;

/// `meta.json` of a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingMeta {
    /// Always [`RECORDING_SCHEMA`].
    pub schema: String,
    /// The format version, [`RECORDING_VERSION`].
    pub version: u32,
    /// The `minav-core` version that created the recording.
    pub library_version: String,
    /// The robot's name.
    pub robot: String,
    /// The exploration noise's name.
    pub noise: String,
    /// Action steps per second.
    pub action_rate_hz: f64,
    /// The robot's velocity limits (what an action of 1 meant).
    pub limits: VelocityLimits,
    /// The seed the collection ran with, if any.
    pub seed: Option<u64>,
    /// The collecting stage's full configuration, free-form.
    #[serde(default)]
    pub config: serde_json::Value,
}

impl RecordingMeta {
    /// Metadata for a new recording with this library's schema and version.
    pub fn new(
        robot: impl Into<String>,
        noise: impl Into<String>,
        action_rate_hz: f64,
        limits: VelocityLimits,
    ) -> Self {
        Self {
            schema: RECORDING_SCHEMA.into(),
            version: RECORDING_VERSION,
            library_version: env!("CARGO_PKG_VERSION").into(),
            robot: robot.into(),
            noise: noise.into(),
            action_rate_hz,
            limits,
            seed: None,
            config: serde_json::Value::Null,
        }
    }

    /// Reads and checks `dir/meta.json`.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] if missing, [`Error::Json`] if malformed, [`Error::Schema`] for another
    /// schema or version.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("meta.json");
        let meta: Self = read_json(&path)?;
        if meta.schema != RECORDING_SCHEMA || meta.version != RECORDING_VERSION {
            return Err(Error::Schema {
                path,
                found: format!("{} v{}", meta.schema, meta.version),
                expected: format!("{RECORDING_SCHEMA} v{RECORDING_VERSION}"),
            });
        }
        Ok(meta)
    }
}

/// How an episode ended at a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpisodeEnd {
    /// The episode goes on after this record.
    #[default]
    Continues,
    /// The episode was cut by a time limit after this record (the usual end of exploration).
    Truncated,
    /// The episode truly terminated after this record (no bootstrap past it).
    Terminated,
}

/// A stored camera frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Frame {
    /// A JPEG image.
    Jpeg {
        /// Width in pixels.
        width: u16,
        /// Height in pixels.
        height: u16,
        /// The JPEG bytes.
        bytes: Vec<u8>,
    },
    /// Uncompressed RGB.
    Raw(RgbImage),
}

impl Frame {
    /// Compresses `image` as JPEG at `quality`.
    ///
    /// # Errors
    ///
    /// [`Error::Image`] if the image cannot be encoded.
    pub fn jpeg(image: &RgbImage, quality: u8) -> Result<Self> {
        let bytes = image.to_jpeg(quality)?;
        Ok(Self::Jpeg { width: image.width() as u16, height: image.height() as u16, bytes })
    }

    /// `(width, height)` in pixels.
    pub fn size(&self) -> (u32, u32) {
        match self {
            Frame::Jpeg { width, height, .. } => (u32::from(*width), u32::from(*height)),
            Frame::Raw(img) => (img.width(), img.height()),
        }
    }

    /// The quality a JPEG frame was compressed at ([`jpeg_quality`]); `None` for a raw frame or
    /// a JPEG whose quantization tables are not a quality's standard ones.
    pub fn jpeg_quality(&self) -> Option<u8> {
        match self {
            Frame::Jpeg { bytes, .. } => jpeg_quality(bytes),
            Frame::Raw(_) => None,
        }
    }

    /// The decoded RGB image.
    ///
    /// # Errors
    ///
    /// [`Error::Image`] if the JPEG does not decode or decodes to another size than stored.
    pub fn decode(&self) -> Result<RgbImage> {
        match self {
            Frame::Raw(img) => Ok(img.clone()),
            Frame::Jpeg { width, height, bytes } => {
                let img = RgbImage::from_jpeg(bytes)?;
                if (img.width(), img.height()) != (u32::from(*width), u32::from(*height)) {
                    return Err(Error::Image(format!(
                        "JPEG decodes to {}x{} but the record says {width}x{height}",
                        img.width(),
                        img.height()
                    )));
                }
                Ok(img)
            }
        }
    }
}

/// The quality (1 to 100) a JPEG was compressed at: the one whose quantization tables, the
/// standard tables of the JPEG specification's Annex K scaled as libjpeg scales them (which
/// [`RgbImage::to_jpeg`] and most cameras' encoders use), are the file's, byte for byte.
/// `None` if the bytes are not a JPEG with quantization tables, or its tables are no quality's
/// (an encoder with tables of its own).
///
/// What it is for: features of frames that all went through the codec differ from those of a
/// live image of the same view by the codec's loss; a navigate loop that compresses its live
/// images at the recording's quality first ([`JpegRoundTrip`](crate::encoder::JpegRoundTrip))
/// sees what the training saw.
pub fn jpeg_quality(bytes: &[u8]) -> Option<u8> {
    let tables = quantization_tables(bytes)?;
    let blank = RgbImage::filled(8, 8, [0, 0, 0]).ok()?;
    (1..=100u8).rev().find(|&q| {
        blank.to_jpeg(q).ok().and_then(|reference| quantization_tables(&reference)).as_deref() == Some(&tables[..])
    })
}

/// The payloads of a JPEG's DQT segments before its first scan, concatenated (so one segment
/// with two tables reads as two segments with one each); `None` if the bytes are not a JPEG,
/// end early, or hold no table.
fn quantization_tables(bytes: &[u8]) -> Option<Vec<u8>> {
    const SOI: u8 = 0xD8;
    const DQT: u8 = 0xDB;
    const SOS: u8 = 0xDA;
    if bytes.get(..2)? != [0xFF, SOI] {
        return None;
    }
    let mut tables = Vec::new();
    let mut at = 2;
    loop {
        // Markers may be padded with any number of 0xFF bytes.
        while *bytes.get(at)? == 0xFF && *bytes.get(at + 1)? == 0xFF {
            at += 1;
        }
        if *bytes.get(at)? != 0xFF {
            return None;
        }
        let marker = *bytes.get(at + 1)?;
        if marker == SOS {
            break;
        }
        if marker == 0x01 || (0xD0..=0xD7).contains(&marker) {
            at += 2; // standalone markers carry no length
            continue;
        }
        let len = usize::from(u16::from_be_bytes([*bytes.get(at + 2)?, *bytes.get(at + 3)?]));
        let payload = bytes.get(at + 4..(at + 2 + len).max(at + 4))?;
        if marker == DQT {
            tables.extend_from_slice(payload);
        }
        at += 2 + len.max(2);
    }
    (!tables.is_empty()).then_some(tables)
}

/// One control step. Its payload, little-endian: timestamp f64, episode u32, step u32, flags
/// u8 (1 pose, 2 obstacle, 4 truncated, 8 terminated, 16 measured velocity, 32 frame capture
/// time, 64 true pose), the commanded and the executed action (3 x f32 each), then as the flags
/// say the pose (3 x f64), the obstacle distance (f32), the measured velocity (3 x f32), the
/// capture time (f64) and the true pose (3 x f64), then the frame (format u8, 3 reserved
/// bytes, width u16, height u16, length u32, the bytes).
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// The robot's clock at the observation, seconds.
    pub timestamp_s: f64,
    /// The episode this step belongs to.
    pub episode: u32,
    /// The step's index within its episode.
    pub step: u32,
    /// The action the policy (noise) commanded.
    pub commanded: Action,
    /// The action executed after the safety layer.
    pub executed: Action,
    /// The odometry pose at the observation, if any.
    pub pose: Option<Pose2>,
    /// The nearest obstacle distance at the observation, metres, if known.
    pub nearest_obstacle_m: Option<f32>,
    /// The body velocity the robot measured at the observation (v_x, v_y in m/s, omega_z in
    /// rad/s), if it reports one: what it did, beside what it was told.
    pub measured: Option<[f32; 3]>,
    /// When the camera captured the frame, on the robot's clock (as `timestamp_s`), if known.
    pub frame_captured_s: Option<f64>,
    /// The true pose at the observation, where a simulator knows it and `pose` (its odometry)
    /// differs from it: for measuring the odometry's error, never for learning.
    pub true_pose: Option<Pose2>,
    /// Whether the episode ended after this step.
    pub end: EpisodeEnd,
    /// The camera frame seen at this step.
    pub frame: Frame,
}

const FLAG_POSE: u8 = 1;
const FLAG_OBSTACLE: u8 = 2;
const FLAG_TRUNCATED: u8 = 4;
const FLAG_TERMINATED: u8 = 8;
const FLAG_MEASURED: u8 = 16;
const FLAG_CAPTURED: u8 = 32;
const FLAG_TRUE_POSE: u8 = 64;

impl Record {
    /// The payload bytes (without the frame marker, length and CRC).
    pub fn encode_payload(&self) -> Vec<u8> {
        let frame_len = match &self.frame {
            Frame::Jpeg { bytes, .. } => bytes.len(),
            Frame::Raw(img) => img.as_bytes().len(),
        };
        let mut out = Vec::with_capacity(80 + frame_len);
        out.extend_from_slice(&self.timestamp_s.to_le_bytes());
        out.extend_from_slice(&self.episode.to_le_bytes());
        out.extend_from_slice(&self.step.to_le_bytes());
        let mut flags = 0u8;
        if self.pose.is_some() {
            flags |= FLAG_POSE;
        }
        if self.nearest_obstacle_m.is_some() {
            flags |= FLAG_OBSTACLE;
        }
        if self.measured.is_some() {
            flags |= FLAG_MEASURED;
        }
        if self.frame_captured_s.is_some() {
            flags |= FLAG_CAPTURED;
        }
        if self.true_pose.is_some() {
            flags |= FLAG_TRUE_POSE;
        }
        flags |= match self.end {
            EpisodeEnd::Continues => 0,
            EpisodeEnd::Truncated => FLAG_TRUNCATED,
            EpisodeEnd::Terminated => FLAG_TERMINATED,
        };
        out.push(flags);
        for v in self.commanded.to_array().into_iter().chain(self.executed.to_array()) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(p) = self.pose {
            for v in [p.x, p.y, p.yaw] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        if let Some(d) = self.nearest_obstacle_m {
            out.extend_from_slice(&d.to_le_bytes());
        }
        for v in self.measured.iter().flatten() {
            out.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(t) = self.frame_captured_s {
            out.extend_from_slice(&t.to_le_bytes());
        }
        if let Some(p) = self.true_pose {
            for v in [p.x, p.y, p.yaw] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        let (format, (w, h), bytes): (u8, _, &[u8]) = match &self.frame {
            Frame::Jpeg { width, height, bytes } => (0, (*width, *height), bytes),
            Frame::Raw(img) => (1, (img.width() as u16, img.height() as u16), img.as_bytes()),
        };
        out.push(format);
        out.extend_from_slice(&[0, 0, 0]);
        out.extend_from_slice(&w.to_le_bytes());
        out.extend_from_slice(&h.to_le_bytes());
        out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
        out.extend_from_slice(bytes);
        out
    }

    /// Parses a payload. `Err` carries a description of what is wrong.
    pub fn decode_payload(p: &[u8]) -> std::result::Result<Self, String> {
        let mut c = Cursor { buf: p, pos: 0 };
        let timestamp_s = c.f64()?;
        if !timestamp_s.is_finite() {
            return Err(format!("timestamp is {timestamp_s}"));
        }
        let episode = c.u32()?;
        let step = c.u32()?;
        let flags = c.u8()?;
        let known = FLAG_POSE
            | FLAG_OBSTACLE
            | FLAG_TRUNCATED
            | FLAG_TERMINATED
            | FLAG_MEASURED
            | FLAG_CAPTURED
            | FLAG_TRUE_POSE;
        if flags & !known != 0 || flags & (FLAG_TRUNCATED | FLAG_TERMINATED) == (FLAG_TRUNCATED | FLAG_TERMINATED) {
            return Err(format!("bad flags {flags:#04x}"));
        }
        let mut a = [0f32; 6];
        for v in &mut a {
            *v = c.f32()?;
        }
        let commanded = Action::new(a[0], a[1], a[2]).map_err(|e| format!("commanded action: {e}"))?;
        let executed = Action::new(a[3], a[4], a[5]).map_err(|e| format!("executed action: {e}"))?;
        let pose = if flags & FLAG_POSE != 0 { Some(c.pose("pose")?) } else { None };
        let nearest_obstacle_m = if flags & FLAG_OBSTACLE != 0 {
            let d = c.f32()?;
            if d.is_nan() || d < 0.0 {
                return Err(format!("obstacle distance is {d}"));
            }
            Some(d)
        } else {
            None
        };
        let measured = if flags & FLAG_MEASURED != 0 {
            let v = [c.f32()?, c.f32()?, c.f32()?];
            if v.iter().any(|x| !x.is_finite()) {
                return Err(format!("measured velocity is {v:?}"));
            }
            Some(v)
        } else {
            None
        };
        let frame_captured_s = if flags & FLAG_CAPTURED != 0 {
            let t = c.f64()?;
            if !t.is_finite() {
                return Err(format!("frame capture time is {t}"));
            }
            Some(t)
        } else {
            None
        };
        let true_pose = if flags & FLAG_TRUE_POSE != 0 { Some(c.pose("true pose")?) } else { None };
        let end = if flags & FLAG_TRUNCATED != 0 {
            EpisodeEnd::Truncated
        } else if flags & FLAG_TERMINATED != 0 {
            EpisodeEnd::Terminated
        } else {
            EpisodeEnd::Continues
        };
        let head = c.take(FRAME_HEADER_LEN)?;
        let format = head[0];
        let w = u16::from_le_bytes([head[4], head[5]]);
        let h = u16::from_le_bytes([head[6], head[7]]);
        let len = u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize;
        let bytes = c.take(len)?;
        if c.pos != p.len() {
            return Err(format!("{} trailing bytes after the frame", p.len() - c.pos));
        }
        let frame = match format {
            0 => Frame::Jpeg { width: w, height: h, bytes: bytes.to_vec() },
            1 => Frame::Raw(RgbImage::new(u32::from(w), u32::from(h), bytes.to_vec()).map_err(|e| e.to_string())?),
            f => return Err(format!("unknown frame format {f}")),
        };
        Ok(Self {
            timestamp_s,
            episode,
            step,
            commanded,
            executed,
            pose,
            nearest_obstacle_m,
            measured,
            frame_captured_s,
            true_pose,
            end,
            frame,
        })
    }

    /// The framed bytes: marker, length, CRC and payload.
    pub fn encode_framed(&self) -> Vec<u8> {
        let payload = self.encode_payload();
        frame_payload(&payload)
    }
}

fn frame_payload(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u32).to_le_bytes();
    let mut h = crc32fast::Hasher::new();
    h.update(&len);
    h.update(payload);
    let mut out = Vec::with_capacity(12 + payload.len());
    out.extend_from_slice(&RECORD_MARKER);
    out.extend_from_slice(&len);
    out.extend_from_slice(&h.finalize().to_le_bytes());
    out.extend_from_slice(payload);
    out
}

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> std::result::Result<&'a [u8], String> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or_else(|| {
            format!("payload ends at {} but {} more bytes are needed at {}", self.buf.len(), n, self.pos)
        })?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> std::result::Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> std::result::Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    fn f32(&mut self) -> std::result::Result<f32, String> {
        Ok(f32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    fn f64(&mut self) -> std::result::Result<f64, String> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    /// A finite pose (x, y, yaw as f64); `what` names it in the error.
    fn pose(&mut self, what: &str) -> std::result::Result<Pose2, String> {
        let pose = Pose2 { x: self.f64()?, y: self.f64()?, yaw: self.f64()? };
        if pose.is_finite() { Ok(pose) } else { Err(format!("{what} is not finite")) }
    }
}

/// The outcome of parsing one framed record at an offset.
enum Parsed {
    /// A valid record spanning `len` bytes.
    Ok(Record, usize),
    /// Not a valid record here, with the reason.
    Bad(String),
}

fn parse_at(buf: &[u8], at: usize) -> Parsed {
    let rest = &buf[at..];
    if rest.len() < 12 {
        return Parsed::Bad(format!("incomplete record header ({} of 12 bytes)", rest.len()));
    }
    if rest[..4] != RECORD_MARKER {
        return Parsed::Bad("no record marker".into());
    }
    let len = u32::from_le_bytes(rest[4..8].try_into().expect("4 bytes"));
    if len > MAX_PAYLOAD_BYTES {
        return Parsed::Bad(format!("record length {len} exceeds the {MAX_PAYLOAD_BYTES}-byte limit"));
    }
    let total = 12 + len as usize;
    if rest.len() < total {
        return Parsed::Bad(format!("incomplete record ({} of {total} bytes)", rest.len()));
    }
    let crc = u32::from_le_bytes(rest[8..12].try_into().expect("4 bytes"));
    let mut h = crc32fast::Hasher::new();
    h.update(&rest[4..8]);
    h.update(&rest[12..total]);
    if h.finalize() != crc {
        return Parsed::Bad("CRC mismatch".into());
    }
    match Record::decode_payload(&rest[12..total]) {
        Ok(r) => Parsed::Ok(r, total),
        Err(e) => Parsed::Bad(format!("bad payload: {e}")),
    }
}

/// The offset of the next valid record at or after `from`, if any.
fn resync(buf: &[u8], from: usize) -> Option<usize> {
    let mut at = from;
    while at + 4 <= buf.len() {
        let pos = buf[at..].windows(4).position(|w| w == RECORD_MARKER)?;
        let cand = at + pos;
        if let Parsed::Ok(..) = parse_at(buf, cand) {
            return Some(cand);
        }
        at = cand + 1;
    }
    None
}

/// The name of segment `i`.
pub fn segment_name(i: usize) -> String {
    format!("segment-{i:06}.mrec")
}

fn list_segments(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    for entry in fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if let Some(num) = name.strip_prefix("segment-").and_then(|n| n.strip_suffix(".mrec"))
            && let Ok(i) = num.parse::<usize>()
        {
            found.push(i);
        }
    }
    found.sort_unstable();
    for (expected, &i) in found.iter().enumerate() {
        if i != expected {
            return Err(Error::Inconsistent {
                path: dir.to_owned(),
                field: "segments".into(),
                reason: format!("expected {} but the next segment is {}", segment_name(expected), segment_name(i)),
            });
        }
    }
    Ok(found.into_iter().map(|i| dir.join(segment_name(i))).collect())
}

fn check_segment_header(path: &Path, buf: &[u8]) -> Result<()> {
    if buf.len() < SEGMENT_HEADER_LEN || &buf[..8] != SEGMENT_MAGIC {
        return Err(Error::Corrupt {
            path: path.to_owned(),
            offset: 0,
            reason: "not a minav segment (bad or missing header)".into(),
        });
    }
    let version = u32::from_le_bytes(buf[8..12].try_into().expect("4 bytes"));
    if version != RECORDING_VERSION {
        return Err(Error::Schema {
            path: path.to_owned(),
            found: format!("segment format v{version}"),
            expected: format!("v{RECORDING_VERSION}"),
        });
    }
    Ok(())
}

fn segment_header() -> [u8; SEGMENT_HEADER_LEN] {
    let mut h = [0u8; SEGMENT_HEADER_LEN];
    h[..8].copy_from_slice(SEGMENT_MAGIC);
    h[8..12].copy_from_slice(&RECORDING_VERSION.to_le_bytes());
    h
}

/// Options of the recording writer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WriterOptions {
    /// A new segment starts once the current one holds this many bytes. Default 64 MiB.
    pub segment_max_bytes: u64,
    /// Longest time between two `fsync`s while appending. Default 1 s.
    pub sync_interval: Duration,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self { segment_max_bytes: 64 << 20, sync_interval: Duration::from_secs(1) }
    }
}

/// What [`RecordingWriter::open_append`] found and repaired.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recovery {
    /// Valid records already in the recording.
    pub records: u64,
    /// The torn tail that was cut off, if any: the segment, the offset and the bytes, which were
    /// moved to a `.torn` file beside the segment rather than deleted.
    pub torn_tail: Option<TornTail>,
    /// The last episode id seen, if any.
    pub last_episode: Option<u32>,
}

/// An incomplete record at the end of the last segment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TornTail {
    /// The segment file.
    pub segment: PathBuf,
    /// Where the torn bytes start.
    pub offset: u64,
    /// How many bytes are torn.
    pub bytes: u64,
    /// Why the bytes are not a record.
    pub reason: String,
}

/// Appends records to a recording.
#[derive(Debug)]
pub struct RecordingWriter {
    dir: PathBuf,
    options: WriterOptions,
    segment: usize,
    file: File,
    segment_bytes: u64,
    last_sync: Instant,
    dirty: bool,
    records: u64,
}

impl RecordingWriter {
    /// Creates a new recording in `dir` (created if missing; it must not hold a recording).
    ///
    /// # Errors
    ///
    /// [`Error::Io`]; [`Error::Inconsistent`] if `dir` already holds a `meta.json` or segments.
    pub fn create(dir: &Path, meta: &RecordingMeta) -> Result<Self> {
        Self::create_with(dir, meta, WriterOptions::default())
    }

    /// [`create`](Self::create) with explicit options.
    ///
    /// # Errors
    ///
    /// As [`create`](Self::create).
    pub fn create_with(dir: &Path, meta: &RecordingMeta, options: WriterOptions) -> Result<Self> {
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        if dir.join("meta.json").exists() || !list_segments(dir)?.is_empty() {
            return Err(Error::Inconsistent {
                path: dir.to_owned(),
                field: "meta.json".into(),
                reason: "a recording already exists here; append to it with open_append or choose another directory"
                    .into(),
            });
        }
        write_json(&dir.join("meta.json"), meta)?;
        let file = Self::new_segment(dir, 0)?;
        sync_dir(dir)?;
        Ok(Self {
            dir: dir.to_owned(),
            options,
            segment: 0,
            file,
            segment_bytes: SEGMENT_HEADER_LEN as u64,
            last_sync: Instant::now(),
            dirty: false,
            records: 0,
        })
    }

    /// Opens an existing recording for appending, after a clean stop or a crash. A torn tail in
    /// the last segment is moved to `segment-N.mrec.torn` and cut off; appending continues in a
    /// new segment.
    ///
    /// # Errors
    ///
    /// As [`RecordingReader::open`], and [`Error::Corrupt`] if the recording is damaged anywhere
    /// but its tail (nothing is modified then).
    pub fn open_append(dir: &Path) -> Result<(Self, Recovery)> {
        Self::open_append_with(dir, WriterOptions::default())
    }

    /// [`open_append`](Self::open_append) with explicit options.
    ///
    /// # Errors
    ///
    /// As [`open_append`](Self::open_append).
    pub fn open_append_with(dir: &Path, options: WriterOptions) -> Result<(Self, Recovery)> {
        let reader = RecordingReader::open(dir)?;
        let mut recovery = Recovery::default();
        let mut iter = reader.records();
        for r in iter.by_ref() {
            let r = r?;
            recovery.records += 1;
            recovery.last_episode = Some(r.episode);
        }
        let report = iter.report();
        if let Some(tail) = report.torn_tail.clone() {
            let buf = fs::read(&tail.segment).map_err(|e| Error::io(&tail.segment, e))?;
            let torn_path = tail.segment.with_extension(format!("mrec.torn-{}", tail.offset));
            let mut torn = File::create(&torn_path).map_err(|e| Error::io(&torn_path, e))?;
            torn.write_all(&buf[tail.offset as usize..])
                .and_then(|()| torn.sync_all())
                .map_err(|e| Error::io(&torn_path, e))?;
            if tail.offset < SEGMENT_HEADER_LEN as u64 {
                // Not even the header survived: drop the segment and reuse its number.
                fs::remove_file(&tail.segment).map_err(|e| Error::io(&tail.segment, e))?;
            } else {
                let f = OpenOptions::new().write(true).open(&tail.segment).map_err(|e| Error::io(&tail.segment, e))?;
                f.set_len(tail.offset).and_then(|()| f.sync_all()).map_err(|e| Error::io(&tail.segment, e))?;
            }
            recovery.torn_tail = Some(tail);
        }
        let segment = list_segments(dir)?.len();
        let file = Self::new_segment(dir, segment)?;
        sync_dir(dir)?;
        let writer = Self {
            dir: dir.to_owned(),
            options,
            segment,
            file,
            segment_bytes: SEGMENT_HEADER_LEN as u64,
            last_sync: Instant::now(),
            dirty: false,
            records: recovery.records,
        };
        Ok((writer, recovery))
    }

    fn new_segment(dir: &Path, i: usize) -> Result<File> {
        let path = dir.join(segment_name(i));
        let mut f = OpenOptions::new().create_new(true).append(true).open(&path).map_err(|e| Error::io(&path, e))?;
        f.write_all(&segment_header()).and_then(|()| f.sync_all()).map_err(|e| Error::io(&path, e))?;
        Ok(f)
    }

    fn segment_path(&self) -> PathBuf {
        self.dir.join(segment_name(self.segment))
    }

    /// Appends one record. It reaches the operating system before this returns; an `fsync`
    /// follows when the last one is older than the sync interval.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming the segment; [`Error::Shape`] if the frame is over the size limit.
    pub fn append(&mut self, record: &Record) -> Result<()> {
        let payload = record.encode_payload();
        if payload.len() > MAX_PAYLOAD_BYTES as usize {
            return Err(Error::shape("record payload", format!("<= {MAX_PAYLOAD_BYTES} bytes"), payload.len()));
        }
        let framed = frame_payload(&payload);
        if self.segment_bytes > SEGMENT_HEADER_LEN as u64
            && self.segment_bytes + framed.len() as u64 > self.options.segment_max_bytes
        {
            self.sync()?;
            self.segment += 1;
            self.file = Self::new_segment(&self.dir, self.segment)?;
            sync_dir(&self.dir)?;
            self.segment_bytes = SEGMENT_HEADER_LEN as u64;
        }
        self.file.write_all(&framed).map_err(|e| Error::io(self.segment_path(), e))?;
        self.segment_bytes += framed.len() as u64;
        self.records += 1;
        self.dirty = true;
        if self.last_sync.elapsed() >= self.options.sync_interval {
            self.sync()?;
        }
        Ok(())
    }

    /// Forces everything appended so far to stable storage.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming the segment.
    pub fn sync(&mut self) -> Result<()> {
        if self.dirty {
            self.file.sync_data().map_err(|e| Error::io(self.segment_path(), e))?;
            self.dirty = false;
        }
        self.last_sync = Instant::now();
        Ok(())
    }

    /// Records appended, including those found by [`open_append`](Self::open_append).
    pub fn records(&self) -> u64 {
        self.records
    }

    /// The recording's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Syncs and closes the recording.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming the segment.
    pub fn finish(mut self) -> Result<()> {
        self.sync()
    }
}

impl Drop for RecordingWriter {
    fn drop(&mut self) {
        // Best effort: every record is already with the OS; make it durable too.
        let _ = self.file.sync_data();
    }
}

fn sync_dir(dir: &Path) -> Result<()> {
    // Durable directory entries for new segments (a no-op where directories cannot be opened).
    if let Ok(d) = File::open(dir) {
        d.sync_all().map_err(|e| Error::io(dir, e))?;
    }
    Ok(())
}

/// How the reader treats damage in the middle of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// Skip damaged bytes that have valid records after them, and report each skip, instead of
    /// failing with [`Error::Corrupt`]. Default false.
    pub skip_corrupt: bool,
}

/// Damaged bytes skipped with [`ReadOptions::skip_corrupt`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// The segment.
    pub segment: PathBuf,
    /// Where the damage starts.
    pub offset: u64,
    /// How many bytes were skipped.
    pub bytes: u64,
    /// Why the bytes are not a record.
    pub reason: String,
}

/// What a full read found besides the records.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReadReport {
    /// Valid records read.
    pub records: u64,
    /// The torn tail at the end of the last segment, if any.
    pub torn_tail: Option<TornTail>,
    /// Damaged stretches skipped (only with [`ReadOptions::skip_corrupt`]).
    pub skipped: Vec<Skipped>,
}

/// Reads a recording.
#[derive(Debug, Clone)]
pub struct RecordingReader {
    dir: PathBuf,
    meta: RecordingMeta,
    segments: Vec<PathBuf>,
    options: ReadOptions,
}

impl RecordingReader {
    /// Opens the recording in `dir`.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] if the directory or `meta.json` is missing, [`Error::Schema`] for an
    /// unknown schema version, [`Error::Inconsistent`] if a segment is missing from the sequence.
    pub fn open(dir: &Path) -> Result<Self> {
        Self::open_with(dir, ReadOptions::default())
    }

    /// [`open`](Self::open) with explicit options.
    ///
    /// # Errors
    ///
    /// As [`open`](Self::open).
    pub fn open_with(dir: &Path, options: ReadOptions) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "recording directory not found"),
            ));
        }
        let meta = RecordingMeta::load(dir)?;
        let segments = list_segments(dir)?;
        Ok(Self { dir: dir.to_owned(), meta, segments, options })
    }

    /// The recording's metadata.
    pub fn meta(&self) -> &RecordingMeta {
        &self.meta
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The segment files, in order.
    pub fn segments(&self) -> &[PathBuf] {
        &self.segments
    }

    /// The SHA-256 of the recording's content, hex: its `meta.json` and every segment in order
    /// ([`files::sha256_of_files`](crate::files::sha256_of_files): each file's name and length
    /// hashed before its bytes, streamed). Two recordings with the same digest hold the same
    /// bytes; a processed dataset keeps it (`source.recording_sha256` in its `meta.json`) to tell
    /// whether it was made from this recording.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming the file that could not be read.
    pub fn content_sha256(&self) -> Result<String> {
        crate::files::sha256_of_files(std::iter::once(self.dir.join("meta.json")).chain(self.segments.iter().cloned()))
    }

    /// Iterates the records in order. Each segment is read whole (segments are at most 64 MiB by
    /// default), so memory stays bounded by one segment.
    pub fn records(&self) -> RecordIter {
        RecordIter {
            segments: self.segments.clone(),
            options: self.options,
            next_segment: 0,
            buf: Vec::new(),
            pos: 0,
            path: PathBuf::new(),
            report: ReadReport::default(),
            done: false,
        }
    }

    /// Reads every record, returning them with the read report.
    ///
    /// # Errors
    ///
    /// The first error the iterator yields.
    pub fn read_all(&self) -> Result<(Vec<Record>, ReadReport)> {
        let mut it = self.records();
        let mut out = Vec::new();
        for r in it.by_ref() {
            out.push(r?);
        }
        Ok((out, it.report()))
    }

    /// Reads every record without keeping them and summarises the recording.
    ///
    /// # Errors
    ///
    /// The first error the iterator yields.
    pub fn summary(&self) -> Result<RecordingSummary> {
        let mut it = self.records();
        let mut s = RecordingSummary::default();
        let (mut last_episode, mut lag_sum, mut sq_sum) = (None, 0.0, 0.0);
        for r in it.by_ref() {
            let r = r?;
            if last_episode != Some(r.episode) {
                s.episodes += 1;
                last_episode = Some(r.episode);
            }
            if s.records == 0 {
                s.first_timestamp_s = r.timestamp_s;
            }
            s.last_timestamp_s = r.timestamp_s;
            s.records += 1;
            s.with_pose += u64::from(r.pose.is_some());
            s.safety_modified += u64::from(r.commanded != r.executed);
            s.with_measured += u64::from(r.measured.is_some());
            if let Some(t) = r.frame_captured_s {
                s.with_capture_time += 1;
                lag_sum += r.timestamp_s - t;
            }
            if let (Some(p), Some(t)) = (r.pose, r.true_pose) {
                s.with_true_pose += 1;
                sq_sum += (p.x - t.x).powi(2) + (p.y - t.y).powi(2);
            }
            s.frame_size = Some(r.frame.size());
        }
        s.mean_capture_lag_s = (s.with_capture_time > 0).then(|| lag_sum / s.with_capture_time as f64);
        s.trajectory_error_m = (s.with_true_pose > 0).then(|| (sq_sum / s.with_true_pose as f64).sqrt());
        let report = it.report();
        s.torn_tail = report.torn_tail;
        s.skipped = report.skipped;
        Ok(s)
    }
}

/// A recording's summary, from [`RecordingReader::summary`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingSummary {
    /// Valid records.
    pub records: u64,
    /// Episodes (runs of consecutive records with the same id).
    pub episodes: u64,
    /// The first record's timestamp, seconds.
    pub first_timestamp_s: f64,
    /// The last record's timestamp, seconds.
    pub last_timestamp_s: f64,
    /// Records with a pose.
    pub with_pose: u64,
    /// Records whose executed action differs from the commanded one (the safety layer acted).
    pub safety_modified: u64,
    /// Records with the body velocity the robot measured.
    pub with_measured: u64,
    /// Records with the frame's capture time.
    pub with_capture_time: u64,
    /// The mean time from a frame's capture to its record's timestamp, seconds, over the
    /// records that have one.
    pub mean_capture_lag_s: Option<f64>,
    /// Records with a true pose beside the odometry (a simulator's drifting odometry).
    pub with_true_pose: u64,
    /// The absolute trajectory error of the recorded poses: the root mean square distance
    /// between the odometry and the true position, metres, over the records that have both
    /// (no alignment: the odometry starts at the truth).
    pub trajectory_error_m: Option<f64>,
    /// The last frame's size.
    pub frame_size: Option<(u32, u32)>,
    /// The torn tail, if any.
    pub torn_tail: Option<TornTail>,
    /// Skipped damage, if read with [`ReadOptions::skip_corrupt`].
    pub skipped: Vec<Skipped>,
}

/// The iterator of [`RecordingReader::records`]. After it ends, [`report`](RecordIter::report)
/// says whether a torn tail was found and what was skipped. After an `Err` it yields nothing more.
#[derive(Debug)]
pub struct RecordIter {
    segments: Vec<PathBuf>,
    options: ReadOptions,
    next_segment: usize,
    buf: Vec<u8>,
    pos: usize,
    path: PathBuf,
    report: ReadReport,
    done: bool,
}

impl RecordIter {
    /// What has been found so far (complete once the iterator has ended).
    pub fn report(&self) -> ReadReport {
        self.report.clone()
    }

    fn load_next_segment(&mut self) -> Result<bool> {
        let Some(path) = self.segments.get(self.next_segment).cloned() else {
            return Ok(false);
        };
        let buf = fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let last = self.next_segment + 1 == self.segments.len();
        if last && buf.len() < SEGMENT_HEADER_LEN && segment_header().starts_with(&buf) {
            // A crash while the segment was being created: its header is torn.
            self.report.torn_tail = Some(TornTail {
                segment: path.clone(),
                offset: 0,
                bytes: buf.len() as u64,
                reason: format!("incomplete segment header ({} of {SEGMENT_HEADER_LEN} bytes)", buf.len()),
            });
            self.next_segment += 1;
            return Ok(false);
        }
        check_segment_header(&path, &buf)?;
        self.buf = buf;
        self.pos = SEGMENT_HEADER_LEN;
        self.path = path;
        self.next_segment += 1;
        Ok(true)
    }

    fn step(&mut self) -> Result<Option<Record>> {
        loop {
            if self.pos >= self.buf.len() {
                if !self.load_next_segment()? {
                    return Ok(None);
                }
                continue;
            }
            match parse_at(&self.buf, self.pos) {
                Parsed::Ok(r, len) => {
                    self.pos += len;
                    self.report.records += 1;
                    return Ok(Some(r));
                }
                Parsed::Bad(reason) => {
                    let offset = self.pos as u64;
                    match resync(&self.buf, self.pos + 1) {
                        None if self.next_segment == self.segments.len() => {
                            self.report.torn_tail = Some(TornTail {
                                segment: self.path.clone(),
                                offset,
                                bytes: (self.buf.len() - self.pos) as u64,
                                reason,
                            });
                            self.pos = self.buf.len();
                            return Ok(None);
                        }
                        found => {
                            let resume = found.unwrap_or(self.buf.len());
                            if !self.options.skip_corrupt {
                                let what = if found.is_some() {
                                    "valid records follow"
                                } else {
                                    "the segment ends without a valid record; later segments follow"
                                };
                                return Err(Error::Corrupt {
                                    path: self.path.clone(),
                                    offset,
                                    reason: format!("{reason} ({what})"),
                                });
                            }
                            self.report.skipped.push(Skipped {
                                segment: self.path.clone(),
                                offset,
                                bytes: (resume - self.pos) as u64,
                                reason,
                            });
                            self.pos = resume;
                        }
                    }
                }
            }
        }
    }
}

impl Iterator for RecordIter {
    type Item = Result<Record>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.step() {
            Ok(Some(r)) => Some(Ok(r)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}
