//! The processed dataset: round trip, every inconsistency named by file and field, damage that
//! never panics the loader.

use std::fs;
use std::path::Path;

use minav_core::Error;
use minav_core::processed::{ActionSource, PROCESSED_SCHEMA, PROCESSED_VERSION, ProcessedDataset, ProcessedMeta};
use ndarray::{Array1, Array2};
use proptest::prelude::*;

/// A dataset of two episodes (5 and 3 frames), d = 4.
fn dataset() -> ProcessedDataset {
    let n = 8;
    let d = 4;
    let embeddings = Array2::from_shape_fn((n, d), |(i, j)| (i * d + j) as f32 * 0.1 - 1.0);
    let actions = Array2::from_shape_fn((n, 3), |(i, j)| ((i + j) as f32 * 0.13).sin());
    let ssd = Array1::from_iter((0..n).map(|i| if i == 2 { 0.01 } else { 0.05 + i as f32 * 0.01 }));
    let threshold = 0.02;
    let valid_goal = ssd.iter().map(|&s| s > threshold).collect();
    let mut truncations = vec![false; n];
    truncations[4] = true;
    let mut terminals = vec![false; n];
    terminals[7] = true;
    ProcessedDataset {
        embeddings,
        actions,
        episode_starts: vec![0, 5],
        terminals,
        truncations,
        ssd,
        valid_goal,
        timestamps: Array1::from_iter((0..n).map(|i| i as f64 * 0.2)),
        poses: Some(Array2::from_shape_fn((n, 3), |(i, j)| (i + j) as f32)),
        meta: ProcessedMeta {
            schema: PROCESSED_SCHEMA.into(),
            version: PROCESSED_VERSION,
            library_version: minav_core::VERSION.into(),
            encoder: "test-encoder@0000".into(),
            dim: d,
            frames: n,
            episodes: 2,
            goal_filter: "pixel-std".into(),
            ssd_threshold: threshold,
            action_rate_hz: 5.0,
            actions: minav_core::processed::ActionSource::Executed,
            codec: None,
            encoder_spec: None,
            source: serde_json::json!({"recording": "rec/"}),
            config: serde_json::Value::Null,
        },
    }
}

#[test]
fn round_trip_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset();
    ds.save(dir.path()).unwrap();
    let back = ProcessedDataset::load(dir.path()).unwrap();
    assert_eq!(back, ds);
    let idx = back.index().unwrap();
    assert_eq!(idx.episode_count(), 2);
    assert!(!idx.is_valid_goal(2));
    assert_eq!(idx.transitions(), vec![0, 1, 2, 3, 5, 6]);
    // Without poses the file is removed and the dataset still loads.
    let mut no_pose = ds.clone();
    no_pose.poses = None;
    no_pose.save(dir.path()).unwrap();
    assert!(!dir.path().join("poses.npy").exists());
    assert_eq!(ProcessedDataset::load(dir.path()).unwrap().poses, None);
}

#[test]
fn datasets_written_before_the_action_source_field_read_as_executed() {
    let dir = tempfile::tempdir().unwrap();
    let mut ds = dataset();
    ds.meta.actions = ActionSource::Commanded;
    ds.save(dir.path()).unwrap();
    assert_eq!(ProcessedDataset::load(dir.path()).unwrap().meta.actions, ActionSource::Commanded);
    let meta_path = dir.path().join("meta.json");
    let mut meta: serde_json::Value = serde_json::from_slice(&fs::read(&meta_path).unwrap()).unwrap();
    assert_eq!(meta["actions"], "commanded");
    meta.as_object_mut().unwrap().remove("actions");
    fs::write(&meta_path, serde_json::to_vec(&meta).unwrap()).unwrap();
    assert_eq!(ProcessedDataset::load(dir.path()).unwrap().meta.actions, ActionSource::Executed);
    meta["actions"] = "wished-for".into();
    fs::write(&meta_path, serde_json::to_vec(&meta).unwrap()).unwrap();
    let err = ProcessedDataset::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("meta.json") && err.contains("wished-for"), "{err}");
}

fn expect_inconsistent(err: Error, file: &str, field: &str) {
    match &err {
        Error::Inconsistent { path, field: f, .. } => {
            assert!(path.ends_with(file), "{err} should name {file}");
            assert!(f.contains(field), "{err} should name field {field}");
        }
        other => panic!("expected Inconsistent naming {file}/{field}, got {other:?}"),
    }
}

#[test]
fn inconsistencies_are_named_by_file_and_field() {
    let dir = Path::new("/data/p");
    let mut ds = dataset();
    ds.ssd = Array1::zeros(7);
    expect_inconsistent(ds.validate(dir).unwrap_err(), "ssd.npy", "ssd");

    let mut ds = dataset();
    ds.actions[[3, 1]] = 1.5;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "actions.npy", "actions");

    let mut ds = dataset();
    ds.embeddings[[1, 1]] = f32::NAN;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "embeddings.npy", "embeddings");

    let mut ds = dataset();
    ds.truncations[4] = false;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "truncations.npy", "terminals/truncations");

    let mut ds = dataset();
    ds.terminals[2] = true;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "terminals.npy", "terminals");

    let mut ds = dataset();
    ds.valid_goal[2] = true;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "valid_goal.npy", "valid_goal");

    let mut ds = dataset();
    ds.episode_starts = vec![0, 9];
    ds.meta.episodes = 2;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "episode_starts.npy", "episode_starts");

    let mut ds = dataset();
    ds.meta.dim = 5;
    expect_inconsistent(ds.validate(dir).unwrap_err(), "embeddings.npy", "embeddings");

    let mut ds = dataset();
    ds.meta.version = 7;
    assert!(matches!(ds.validate(dir).unwrap_err(), Error::Schema { .. }));
}

#[test]
fn files_on_disk_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    dataset().save(dir.path()).unwrap();
    // A missing file.
    fs::remove_file(dir.path().join("ssd.npy")).unwrap();
    let err = ProcessedDataset::load(dir.path()).unwrap_err();
    assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("ssd.npy"), "{err}");
    // A file of the wrong dtype.
    dataset().save(dir.path()).unwrap();
    ndarray_npy::write_npy(dir.path().join("embeddings.npy"), &Array2::<f64>::zeros((8, 4))).unwrap();
    let err = ProcessedDataset::load(dir.path()).unwrap_err();
    assert!(matches!(err, Error::Corrupt { .. }) && err.to_string().contains("embeddings.npy"), "{err}");
    // A file of the wrong length.
    dataset().save(dir.path()).unwrap();
    ndarray_npy::write_npy(dir.path().join("valid_goal.npy"), &Array1::from(vec![true; 3])).unwrap();
    expect_inconsistent(ProcessedDataset::load(dir.path()).unwrap_err(), "valid_goal.npy", "valid_goal");
    // An unknown schema version.
    dataset().save(dir.path()).unwrap();
    let meta = dir.path().join("meta.json");
    fs::write(&meta, fs::read_to_string(&meta).unwrap().replace("\"version\": 1", "\"version\": 2")).unwrap();
    assert!(matches!(ProcessedDataset::load(dir.path()).unwrap_err(), Error::Schema { .. }));
    // A missing directory.
    let err = ProcessedDataset::load(&dir.path().join("absent")).unwrap_err();
    assert!(err.to_string().contains("absent"), "{err}");
}

const FILES: [&str; 9] = [
    "embeddings.npy",
    "actions.npy",
    "episode_starts.npy",
    "terminals.npy",
    "truncations.npy",
    "ssd.npy",
    "valid_goal.npy",
    "timestamps.npy",
    "poses.npy",
];

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]
    /// Byte flips and truncations of any file never panic the loader; it loads or names an error.
    #[test]
    fn damage_never_panics_the_loader(
        file in proptest::sample::select(FILES.to_vec()),
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4),
        cut in proptest::option::of(any::<usize>()),
    ) {
        let dir = tempfile::tempdir().unwrap();
        dataset().save(dir.path()).unwrap();
        let path = dir.path().join(file);
        let mut bytes = fs::read(&path).unwrap();
        for (at, v) in flips {
            let n = bytes.len();
            bytes[at % n] ^= v;
        }
        if let Some(c) = cut {
            let n = bytes.len();
            bytes.truncate(c % (n + 1));
        }
        fs::write(&path, &bytes).unwrap();
        match ProcessedDataset::load(dir.path()) {
            Ok(ds) => prop_assert!(ds.validate(dir.path()).is_ok()),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
    }
}
