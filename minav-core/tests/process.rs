//! The processing stage: an interrupted run continues where it stopped, a finished one is
//! reused only for the same inputs, and the result never depends on how often it was started.

use std::cell::Cell;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use minav_core::process::{ProcessConfig, Processed, process_recording};
use minav_core::processed::{ActionSource, FrameCodec, ProcessedDataset};
use minav_core::recording::{EpisodeEnd, Frame, Record, RecordingMeta, RecordingReader, RecordingWriter};
use minav_core::{Action, Encoder, Error, GoalFilterConfig, PixelGoalFilter, Pose2, Result, RgbImage, VelocityLimits};
use ndarray::Array2;

/// Record `i` of a recording whose frames are coloured by `shade` (so two recordings of the same
/// length can differ in one frame).
fn record(i: u32, shade: impl Fn(u32) -> u8) -> Record {
    let mut img = RgbImage::filled(8, 6, [shade(i), (i * 7 % 256) as u8, 90]).unwrap();
    img.as_bytes_mut()[0] = 255; // texture for the goal filter
    Record {
        timestamp_s: f64::from(i) * 0.2,
        episode: i / 25,
        step: i % 25,
        commanded: Action::new(0.5, 0.0, -0.5).unwrap(),
        executed: Action::new(0.25, 0.0, -0.5).unwrap(),
        pose: Some(Pose2::new(f64::from(i) * 0.1, 0.0, 0.0)),
        nearest_obstacle_m: None,
        measured: None,
        frame_captured_s: None,
        true_pose: None,
        end: if i % 25 == 24 { EpisodeEnd::Truncated } else { EpisodeEnd::Continues },
        frame: Frame::Raw(img),
    }
}

fn write(dir: &Path, n: u32, shade: impl Fn(u32) -> u8) {
    let meta = RecordingMeta::new("test-robot", "test-noise", 5.0, VelocityLimits::default());
    let mut w = RecordingWriter::create(dir, &meta).unwrap();
    for i in 0..n {
        w.append(&record(i, &shade)).unwrap();
    }
    w.finish().unwrap();
}

fn plain(i: u32) -> u8 {
    (i * 3 % 256) as u8
}

/// Mean colour and the first pixel: counts the frames it encodes.
#[derive(Clone)]
struct Counting {
    encoded: Rc<Cell<usize>>,
    identity: &'static str,
}

impl Counting {
    fn new(identity: &'static str) -> Self {
        Self { encoded: Rc::new(Cell::new(0)), identity }
    }
}

impl Encoder for Counting {
    fn dim(&self) -> usize {
        4
    }
    fn identity(&self) -> String {
        self.identity.into()
    }
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        self.encoded.set(self.encoded.get() + images.len());
        let mut out = Array2::zeros((images.len(), 4));
        for (k, img) in images.iter().enumerate() {
            let px = img.as_bytes();
            for c in 0..3 {
                out[[k, c]] = px.iter().skip(c).step_by(3).map(|&v| f32::from(v)).sum::<f32>() / (px.len() / 3) as f32;
            }
            out[[k, 3]] = f32::from(px[0]);
        }
        Ok(out)
    }
}

fn filter() -> PixelGoalFilter {
    PixelGoalFilter::new(GoalFilterConfig::default()).unwrap()
}

const CHUNKS: ProcessConfig = ProcessConfig { chunk_frames: 16, actions: ActionSource::Executed };

fn run(rec: &Path, enc: &mut Counting, out: &Path, config_json: serde_json::Value) -> Result<ProcessedDataset> {
    let before = enc.encoded.get();
    let done = process_recording(rec, enc, &filter(), out, &CHUNKS, config_json, &mut |_| ControlFlow::Continue(()))?;
    check_counts(&done, enc.encoded.get() - before);
    Ok(done.dataset)
}

/// What a call says it did is what its encoder saw: `encoded` frames went through it, and every
/// frame was either encoded or resumed, unless the whole dataset was kept.
fn check_counts(done: &Processed, encoder_saw: usize) {
    assert_eq!(done.encoded, encoder_saw as u64, "{done:?}");
    if done.kept {
        assert_eq!((done.encoded, done.resumed), (0, 0));
    } else {
        assert_eq!(done.encoded + done.resumed, done.dataset.len() as u64);
    }
}

/// The arrays and every meta field but where it came from and the caller's config.
fn same_data(a: &ProcessedDataset, b: &ProcessedDataset) -> bool {
    let strip = |d: &ProcessedDataset| {
        let mut d = d.clone();
        d.meta.source = serde_json::Value::Null;
        d.meta.config = serde_json::Value::Null;
        d
    };
    strip(a) == strip(b)
}

#[test]
fn an_interrupted_run_continues_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    write(&rec, 100, plain);
    let whole = run(&rec, &mut Counting::new("count"), &dir.path().join("whole"), serde_json::Value::Null).unwrap();

    let out = dir.path().join("out");
    let mut enc = Counting::new("count");
    let mut calls = 0;
    let err = process_recording(&rec, &mut enc, &filter(), &out, &CHUNKS, serde_json::Value::Null, &mut |p| {
        calls += 1;
        assert_eq!(p.total, 100);
        if calls == 3 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .unwrap_err();
    assert!(matches!(err, Error::Cancelled(ref m) if m.contains("48 of 100")), "{err}");
    assert_eq!(enc.encoded.get(), 48);
    assert!(ProcessedDataset::load(&out).is_err(), "a stopped run must not leave a dataset that loads");

    let mut again = Counting::new("count");
    let done = process_recording(&rec, &mut again, &filter(), &out, &CHUNKS, serde_json::Value::Null, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(again.encoded.get(), 100 - 48, "the three finished chunks are not encoded again");
    check_counts(&done, 100 - 48);
    assert_eq!((done.kept, done.resumed), (false, 48));
    assert_eq!(done.summary(), "encoded 52 frames, 48 resumed from an interrupted run");
    let ds = done.dataset;
    assert!(same_data(&ds, &whole));
    assert_eq!(ds, ProcessedDataset::load(&out).unwrap());
    assert!(!out.join(".partial").exists());
}

#[test]
fn a_finished_dataset_of_the_same_inputs_is_reused() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    write(&rec, 60, plain);
    let out = dir.path().join("out");
    let first = run(&rec, &mut Counting::new("count"), &out, serde_json::json!({"run": 1})).unwrap();
    let sha = RecordingReader::open(&rec).unwrap().content_sha256().unwrap();
    assert_eq!(first.meta.source["recording_sha256"], sha.as_str());

    let mut enc = Counting::new("count");
    let mut reported = Vec::new();
    let again = process_recording(&rec, &mut enc, &filter(), &out, &CHUNKS, serde_json::json!({"run": 1}), &mut |p| {
        reported.push((p.done, p.total));
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(enc.encoded.get(), 0);
    assert_eq!(reported, [(60, 60)]);
    assert!(again.kept, "{again:?}");
    check_counts(&again, 0);
    assert!(again.summary().starts_with("kept from an earlier run"), "{}", again.summary());
    assert_eq!(again.dataset, first);

    // Another caller's config (or the recording moved) is written into meta.json; the data stay.
    let moved = dir.path().join("moved");
    std::fs::rename(&rec, &moved).unwrap();
    let third = run(&moved, &mut enc, &out, serde_json::json!({"run": 2})).unwrap();
    assert_eq!(enc.encoded.get(), 0);
    assert!(same_data(&third, &first));
    let on_disk = ProcessedDataset::load(&out).unwrap();
    assert_eq!(on_disk.meta.config, serde_json::json!({"run": 2}));
    assert_eq!(on_disk.meta.source["recording"], moved.display().to_string());
}

#[test]
fn the_dataset_says_how_its_frames_were_stored() {
    let (dir, _rec, out, first) = processed_once(30);
    assert_eq!(first.meta.codec, Some(FrameCodec::Raw));
    assert_eq!(ProcessedDataset::load(&out).unwrap().meta.codec, Some(FrameCodec::Raw));

    // JPEG frames at quality 75: the quality is read off the first frame's tables.
    let jpeg = dir.path().join("jpeg");
    let meta = RecordingMeta::new("test-robot", "test-noise", 5.0, VelocityLimits::default());
    let mut w = RecordingWriter::create(&jpeg, &meta).unwrap();
    for i in 0..30 {
        let mut r = record(i, plain);
        let Frame::Raw(img) = &r.frame else { unreachable!() };
        r.frame = Frame::jpeg(img, 75).unwrap();
        w.append(&r).unwrap();
    }
    w.finish().unwrap();
    let jout = dir.path().join("jout");
    let ds = run(&jpeg, &mut Counting::new("count"), &jout, serde_json::Value::Null).unwrap();
    assert_eq!(ds.meta.codec, Some(FrameCodec::Jpeg { quality: Some(75) }));
    assert_eq!(ds.meta.codec.unwrap().round_trip_quality(), Some(75));
    assert_eq!(FrameCodec::Raw.round_trip_quality(), None);

    // A dataset processed before the field existed is kept, and gains it.
    let path = jout.join("meta.json");
    let mut json: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(json["codec"], serde_json::json!({"kind": "jpeg", "quality": 75}));
    json.as_object_mut().unwrap().remove("codec");
    std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
    assert_eq!(ProcessedDataset::load(&jout).unwrap().meta.codec, None);
    let mut enc = Counting::new("count");
    let again = process_recording(&jpeg, &mut enc, &filter(), &jout, &CHUNKS, serde_json::Value::Null, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert!(again.kept && enc.encoded.get() == 0, "{again:?}");
    assert_eq!(ProcessedDataset::load(&jout).unwrap().meta.codec, Some(FrameCodec::Jpeg { quality: Some(75) }));
}

/// A recording of `frames` plain records in a new directory, processed once into `out`.
fn processed_once(frames: u32) -> (tempfile::TempDir, PathBuf, PathBuf, ProcessedDataset) {
    let dir = tempfile::tempdir().unwrap();
    let (rec, out) = (dir.path().join("rec"), dir.path().join("out"));
    write(&rec, frames, plain);
    let first = run(&rec, &mut Counting::new("count"), &out, serde_json::Value::Null).unwrap();
    (dir, rec, out, first)
}

#[test]
fn other_inputs_are_processed_again() {
    let (dir, rec, out, first) = processed_once(40);

    // Another encoder identity.
    let mut other = Counting::new("count-v2");
    let ds = run(&rec, &mut other, &out, serde_json::Value::Null).unwrap();
    assert_eq!((other.encoded.get(), ds.meta.encoder.as_str()), (40, "count-v2"));

    // Another action source.
    let mut enc = Counting::new("count");
    let commanded = ProcessConfig { actions: ActionSource::Commanded, ..CHUNKS };
    let done = process_recording(&rec, &mut enc, &filter(), &out, &commanded, serde_json::Value::Null, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    check_counts(&done, 40);
    assert_eq!((done.kept, done.summary().as_str()), (false, "encoded 40 frames"));
    assert_eq!((enc.encoded.get(), done.dataset.meta.actions), (40, ActionSource::Commanded));

    // A recording of the same length that differs in one frame.
    let rec2 = dir.path().join("rec2");
    write(&rec2, 40, |i| if i == 39 { 200 } else { plain(i) });
    let mut enc = Counting::new("count");
    let ds = run(&rec2, &mut enc, &out, serde_json::Value::Null).unwrap();
    assert_eq!(enc.encoded.get(), 40);
    assert_ne!(ds.embeddings.row(39), first.embeddings.row(39));
    assert_eq!(ds.embeddings.row(38), first.embeddings.row(38));
}

#[test]
fn a_damaged_finished_dataset_is_replaced() {
    let (_dir, rec, out, first) = processed_once(40);
    let emb = out.join("embeddings.npy");
    let bytes = std::fs::read(&emb).unwrap();
    std::fs::write(&emb, &bytes[..bytes.len() / 2]).unwrap();
    assert!(ProcessedDataset::load(&out).is_err());

    let mut enc = Counting::new("count");
    let ds = run(&rec, &mut enc, &out, serde_json::Value::Null).unwrap();
    assert_eq!(enc.encoded.get(), 40);
    assert_eq!(ds, first);
    assert_eq!(ProcessedDataset::load(&out).unwrap(), first);
}

#[test]
fn the_content_digest_follows_the_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    write(&a, 30, plain);
    write(&b, 30, plain);
    write(&c, 30, |i| if i == 0 { 1 } else { plain(i) });
    let sha = |d: &Path| RecordingReader::open(d).unwrap().content_sha256().unwrap();
    assert_eq!(sha(&a), sha(&b));
    assert_ne!(sha(&a), sha(&c));
    assert_eq!(sha(&a).len(), 64);
    let seg = RecordingReader::open(&a).unwrap().segments()[0].clone();
    let mut bytes = std::fs::read(&seg).unwrap();
    bytes.truncate(bytes.len() - 1);
    std::fs::write(&seg, &bytes).unwrap();
    assert_ne!(sha(&a), sha(&b), "a torn tail changes the digest");
}
