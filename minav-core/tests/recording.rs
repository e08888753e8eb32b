//! The recording format: round trips, torn tails, corruption, and damage that must never panic.

use std::fs;
use std::path::Path;
use std::time::Duration;

use minav_core::recording::{
    EpisodeEnd, Frame, ReadOptions, Record, RecordingMeta, RecordingReader, RecordingWriter, WriterOptions,
    jpeg_quality, segment_name,
};
use minav_core::{Action, Error, Pose2, RgbImage, VelocityLimits};
use proptest::prelude::*;

fn meta() -> RecordingMeta {
    RecordingMeta::new("test-robot", "test-noise", 5.0, VelocityLimits::default())
}

fn record(i: u32) -> Record {
    let img = RgbImage::filled(8, 6, [(i % 256) as u8, 7, 200]).unwrap();
    Record {
        timestamp_s: f64::from(i) * 0.2,
        episode: i / 10,
        step: i % 10,
        commanded: Action::new(0.5, -0.25, (i as f32 / 1000.0).min(1.0)).unwrap(),
        executed: Action::new(0.0, -0.25, 0.1).unwrap(),
        pose: (!i.is_multiple_of(3)).then(|| Pose2::new(f64::from(i), -1.0, 0.3)),
        nearest_obstacle_m: (i.is_multiple_of(2)).then_some(1.25),
        measured: i.is_multiple_of(3).then_some([0.25, -0.125, 0.5]),
        frame_captured_s: (i % 4 == 1).then_some(i as f64 * 0.2 - 0.03),
        true_pose: (i % 5 == 2 && !i.is_multiple_of(3)).then(|| Pose2::new(f64::from(i) + 0.3, -1.4, 0.2)),
        end: if i % 10 == 9 { EpisodeEnd::Truncated } else { EpisodeEnd::Continues },
        frame: if i.is_multiple_of(4) { Frame::Raw(img) } else { Frame::jpeg(&img, 90).unwrap() },
    }
}

fn small_segments() -> WriterOptions {
    WriterOptions { segment_max_bytes: 600, sync_interval: Duration::from_secs(1) }
}

fn write(dir: &Path, n: u32, options: WriterOptions) {
    let mut w = RecordingWriter::create_with(dir, &meta(), options).unwrap();
    for i in 0..n {
        w.append(&record(i)).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn round_trip_across_segments() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 40, small_segments());
    let reader = RecordingReader::open(dir.path()).unwrap();
    assert!(reader.segments().len() > 3, "small segments should rotate: {}", reader.segments().len());
    let (records, report) = reader.read_all().unwrap();
    assert_eq!(records, (0..40).map(record).collect::<Vec<_>>());
    assert!(report.torn_tail.is_none() && report.skipped.is_empty());
    assert_eq!(reader.meta(), &meta());
    let summary = reader.summary().unwrap();
    assert_eq!((summary.records, summary.episodes), (40, 4));
    assert_eq!(summary.frame_size, Some((8, 6)));
    // Six records carry a true pose beside their odometry, each 0.5 m off.
    assert_eq!(summary.with_true_pose, 6);
    assert!((summary.trajectory_error_m.unwrap() - 0.5).abs() < 1e-12, "{:?}", summary.trajectory_error_m);
    let img = records[1].frame.decode().unwrap();
    assert_eq!((img.width(), img.height()), (8, 6));
}

#[test]
fn payload_round_trip_is_exact() {
    for i in 0..20 {
        let r = record(i);
        assert_eq!(Record::decode_payload(&r.encode_payload()).unwrap(), r);
    }
}

#[test]
fn a_torn_tail_is_reported_repaired_and_appended_after() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 12, WriterOptions::default());
    let seg = dir.path().join(segment_name(0));
    let len = fs::metadata(&seg).unwrap().len();
    // Cut the last record in half.
    let f = fs::OpenOptions::new().write(true).open(&seg).unwrap();
    f.set_len(len - 20).unwrap();
    drop(f);
    let (records, report) = RecordingReader::open(dir.path()).unwrap().read_all().unwrap();
    assert_eq!(records.len(), 11);
    let tail = report.torn_tail.expect("the torn tail must be reported");
    assert_eq!(tail.segment, seg);
    assert!(tail.bytes > 0 && tail.offset < len, "{tail:?}");

    let (mut w, recovery) = RecordingWriter::open_append(dir.path()).unwrap();
    assert_eq!(recovery.records, 11);
    assert_eq!(recovery.last_episode, Some(1));
    assert!(recovery.torn_tail.is_some());
    // The torn bytes are kept beside the segment, not deleted.
    let torn = fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .find(|e| e.file_name().to_string_lossy().contains(".torn-"));
    assert_eq!(fs::metadata(torn.unwrap().path()).unwrap().len(), tail.bytes);
    for i in 11..15 {
        w.append(&record(i)).unwrap();
    }
    w.finish().unwrap();
    let (records, report) = RecordingReader::open(dir.path()).unwrap().read_all().unwrap();
    assert_eq!(records, (0..15).map(record).collect::<Vec<_>>());
    assert!(report.torn_tail.is_none());
}

#[test]
fn a_segment_torn_while_being_created_is_dropped_on_append() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 5, WriterOptions::default());
    fs::write(dir.path().join(segment_name(1)), b"MINAVR").unwrap();
    let (records, report) = RecordingReader::open(dir.path()).unwrap().read_all().unwrap();
    assert_eq!(records.len(), 5);
    assert_eq!(report.torn_tail.unwrap().offset, 0);
    let (mut w, recovery) = RecordingWriter::open_append(dir.path()).unwrap();
    assert_eq!(recovery.records, 5);
    w.append(&record(5)).unwrap();
    w.finish().unwrap();
    let reader = RecordingReader::open(dir.path()).unwrap();
    assert_eq!(reader.segments().len(), 2);
    assert_eq!(reader.read_all().unwrap().0, (0..6).map(record).collect::<Vec<_>>());
}

#[test]
fn mid_file_corruption_is_an_error_naming_file_and_offset_or_a_reported_skip() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 10, WriterOptions::default());
    let seg = dir.path().join(segment_name(0));
    let mut bytes = fs::read(&seg).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0xFF;
    fs::write(&seg, &bytes).unwrap();

    let err = RecordingReader::open(dir.path()).unwrap().read_all().unwrap_err();
    match &err {
        Error::Corrupt { path, offset, .. } => {
            assert_eq!(path, &seg);
            assert!(*offset as usize <= at, "the damaged record starts at or before the flipped byte");
        }
        other => panic!("expected Corrupt, got {other:?}"),
    }
    assert!(err.to_string().contains("segment-000000.mrec"), "{err}");
    // Appending refuses to touch a damaged recording.
    assert!(RecordingWriter::open_append(dir.path()).is_err());

    let reader = RecordingReader::open_with(dir.path(), ReadOptions { skip_corrupt: true }).unwrap();
    let (records, report) = reader.read_all().unwrap();
    assert_eq!(records.len(), 9, "exactly the damaged record is lost");
    assert_eq!(report.skipped.len(), 1);
    assert_eq!(report.skipped[0].segment, seg);
}

#[test]
fn bad_metadata_and_missing_things_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let err = RecordingReader::open(&missing).unwrap_err();
    assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("nope"), "{err}");

    write(dir.path(), 3, WriterOptions::default());
    assert!(RecordingWriter::create(dir.path(), &meta()).is_err(), "must not overwrite a recording");
    let meta_path = dir.path().join("meta.json");
    let text = fs::read_to_string(&meta_path).unwrap().replace("\"version\": 1", "\"version\": 99");
    fs::write(&meta_path, text).unwrap();
    let err = RecordingReader::open(dir.path()).unwrap_err();
    assert!(matches!(err, Error::Schema { .. }), "{err}");
    assert!(err.to_string().contains("v99"), "{err}");

    fs::write(&meta_path, "{ not json").unwrap();
    assert!(matches!(RecordingReader::open(dir.path()).unwrap_err(), Error::Json { .. }));
}

#[test]
fn a_missing_segment_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 40, small_segments());
    fs::remove_file(dir.path().join(segment_name(1))).unwrap();
    let err = RecordingReader::open(dir.path()).unwrap_err();
    assert!(err.to_string().contains(&segment_name(1)), "{err}");
}

fn damaged_read_never_panics(flips: &[(usize, u8)], cut: Option<usize>) {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 25, small_segments());
    let reader = RecordingReader::open(dir.path()).unwrap();
    let segs = reader.segments().to_vec();
    for (k, &(at, v)) in flips.iter().enumerate() {
        let seg = &segs[k % segs.len()];
        let mut bytes = fs::read(seg).unwrap();
        let n = bytes.len();
        bytes[at % n] ^= v.max(1);
        fs::write(seg, bytes).unwrap();
    }
    if let Some(cut) = cut {
        let seg = segs.last().unwrap();
        let n = fs::metadata(seg).unwrap().len() as usize;
        fs::OpenOptions::new().write(true).open(seg).unwrap().set_len((cut % (n + 1)) as u64).unwrap();
    }
    for options in [ReadOptions::default(), ReadOptions { skip_corrupt: true }] {
        let reader = RecordingReader::open_with(dir.path(), options).unwrap();
        let mut good = 0;
        for r in reader.records() {
            match r {
                Ok(rec) => {
                    // Whatever survives is a record that was written, never a silently wrong value.
                    assert!((0..25).map(record).any(|w| w == rec), "a record that was never written: {rec:?}");
                    good += 1;
                }
                Err(e) => assert!(!e.to_string().is_empty()),
            }
        }
        assert!(good <= 25);
    }
}

#[test]
fn a_jpegs_quality_is_read_off_its_tables() {
    let img = RgbImage::new(16, 8, (0..16 * 8 * 3).map(|i| (i * 37 % 251) as u8).collect()).unwrap();
    for q in [1, 10, 50, 75, 90, 95, 100] {
        assert_eq!(jpeg_quality(&img.to_jpeg(q).unwrap()), Some(q), "quality {q}");
    }
    assert_eq!(Frame::jpeg(&img, 90).unwrap().jpeg_quality(), Some(90));
    assert_eq!(Frame::Raw(img.clone()).jpeg_quality(), None, "a raw frame has no quality");
    // A table of no quality's (one value changed), and bytes that are not a JPEG.
    let mut odd = img.to_jpeg(90).unwrap();
    let dqt = odd.windows(2).position(|w| w == [0xFF, 0xDB]).unwrap();
    odd[dqt + 10] ^= 0x01;
    assert_eq!(jpeg_quality(&odd), None);
    assert_eq!(jpeg_quality(b"\x89PNG\r\n\x1a\n"), None);
    assert_eq!(jpeg_quality(&[]), None);
    // Cut before the first scan: the tables may be incomplete, so no quality.
    let whole = img.to_jpeg(90).unwrap();
    assert_eq!(jpeg_quality(&whole[..dqt + 20]), None);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// The quality read back compresses any image to the same bytes as the quality it was
    /// compressed at (two qualities whose scaled tables agree are one codec).
    #[test]
    fn the_quality_read_back_compresses_as_the_original(
        w in 1u32..24, h in 1u32..24, q in 1u8..=100, seed in any::<u64>(),
    ) {
        let n = (w * h * 3) as usize;
        let pixel = |i: usize| (seed.wrapping_mul(6364136223846793005).wrapping_add((i as u64).wrapping_mul(1442695040888963407)) >> 56) as u8;
        let bytes: Vec<u8> = (0..n).map(pixel).collect();
        let img = RgbImage::new(w, h, bytes).unwrap();
        let jpeg = img.to_jpeg(q).unwrap();
        let read = jpeg_quality(&jpeg);
        prop_assert!(read.is_some(), "quality {} not read back", q);
        prop_assert_eq!(img.to_jpeg(read.unwrap()).unwrap(), jpeg);
    }

    #[test]
    fn random_and_cut_bytes_never_panic_the_quality_reader(
        bytes in proptest::collection::vec(any::<u8>(), 0..256), cut in 0usize..2000,
    ) {
        let _ = jpeg_quality(&bytes);
        let mut prefixed = vec![0xFF, 0xD8];
        prefixed.extend_from_slice(&bytes);
        let _ = jpeg_quality(&prefixed);
        let whole = RgbImage::filled(8, 8, [9, 99, 199]).unwrap().to_jpeg(80).unwrap();
        let _ = jpeg_quality(&whole[..cut.min(whole.len())]);
    }

    #[test]
    fn random_flips_and_truncations_never_panic_the_reader(
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
        cut in proptest::option::of(any::<usize>()),
    ) {
        damaged_read_never_panics(&flips, cut);
    }

    #[test]
    fn what_the_robot_measured_round_trips_exactly(
        i in 0u32..1000,
        measured in proptest::option::of(proptest::array::uniform3(-10.0f32..10.0)),
        captured in proptest::option::of(-1e6f64..1e6),
        truth in proptest::option::of((-1e3f64..1e3, -1e3f64..1e3, -4.0f64..4.0)),
    ) {
        let true_pose = truth.map(|(x, y, yaw)| Pose2::new(x, y, yaw));
        let r = Record { measured, frame_captured_s: captured, true_pose, ..record(i) };
        prop_assert_eq!(Record::decode_payload(&r.encode_payload()).unwrap(), r);
    }

    #[test]
    fn random_payload_bytes_never_panic_the_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = Record::decode_payload(&bytes);
    }
}
