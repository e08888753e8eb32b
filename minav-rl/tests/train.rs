//! The training loop: logs, checkpoints, early stop, and resume equal to never stopping.

use std::ops::ControlFlow;

use minav_core::OfflineAgent;
use minav_rl::Td3BcConfig;
use minav_rl::testing_data::line_dataset;
use minav_rl::train::{TrainConfig, list_checkpoints, train};

fn cfg(steps: u64) -> TrainConfig {
    TrainConfig {
        steps,
        batch_size: 32,
        checkpoint_every: 10,
        log_every: 5,
        seed: 3,
        agent: Td3BcConfig { hidden: 16, threads: 1, ..Td3BcConfig::default() },
        ..TrainConfig::default()
    }
}

#[test]
fn stop_and_resume_equals_one_run() {
    let data = line_dataset(4, 30, 6);
    let straight = tempfile::tempdir().unwrap();
    let s = train(&data, straight.path(), &cfg(30), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(s.steps, 30);
    let steps: Vec<u64> = list_checkpoints(straight.path()).unwrap().iter().map(|c| c.0).collect();
    assert_eq!(steps, vec![10, 20, 30]);
    let log = std::fs::read_to_string(straight.path().join("metrics.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 6);
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    for key in ["step", "critic_loss", "mean_q", "steps_per_s"] {
        assert!(first.get(key).is_some(), "metrics line lacks {key}: {first}");
    }

    // Stop at step 15 (as Ctrl-C would), then resume to 30.
    let split = tempfile::tempdir().unwrap();
    let s = train(&data, split.path(), &cfg(30), &mut |p| {
        if p.step >= 15 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .unwrap();
    assert!(s.stopped_early);
    assert_eq!(s.steps, 15);
    let s = train(&data, split.path(), &cfg(30), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.resumed_from, s.steps), (15, 30));
    let a = minav_rl::checkpoint::load(&minav_rl::train::checkpoint_dir(straight.path(), 30), None).unwrap();
    let b = minav_rl::checkpoint::load(&minav_rl::train::checkpoint_dir(split.path(), 30), None).unwrap();
    assert_eq!(a.state(), b.state(), "resumed training matches one uninterrupted run bit for bit");
    assert_eq!(a.steps(), 30);

    // The run says what it was trained with (the stages that read its checkpoints use it).
    assert_eq!(minav_rl::train::run_config(split.path()).unwrap(), cfg(30));
    let err = minav_rl::train::run_config(&split.path().join("missing")).unwrap_err().to_string();
    assert!(err.contains("train.json"), "{err}");

    // Another config in the same directory is refused.
    let other = TrainConfig { seed: 4, ..cfg(30) };
    let err = train(&data, split.path(), &other, &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("another config"), "{err}");
}

#[test]
fn another_dataset_in_the_same_run_directory_is_refused() {
    let data = line_dataset(4, 30, 6);
    let run = tempfile::tempdir().unwrap();
    train(&data, run.path(), &cfg(10), &mut |_| ControlFlow::Continue(())).unwrap();
    let stamp: minav_rl::train::DatasetStamp =
        serde_json::from_slice(&std::fs::read(run.path().join("dataset.json")).unwrap()).unwrap();
    assert_eq!(stamp, minav_rl::train::DatasetStamp::of(&data));
    assert_eq!((stamp.frames, stamp.dim), (120, 6));
    // The same data resumes; one action changed (same shapes) is another dataset.
    let s = train(&data, run.path(), &cfg(20), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.resumed_from, s.steps), (10, 20));
    let mut other = data.clone();
    let a = other.actions[[7, 1]];
    other.actions[[7, 1]] = if a > 0.0 { a - 0.5 } else { a + 0.5 };
    assert_ne!(minav_rl::train::DatasetStamp::of(&other), stamp);
    let err = train(&other, run.path(), &cfg(30), &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(err.contains("another dataset") && err.contains("dataset.json"), "{err}");
    assert_eq!(list_checkpoints(run.path()).unwrap().last().unwrap().0, 20, "nothing was trained on it");
    // The check the stages that read a run with a dataset (FQE's select) make.
    assert_eq!(minav_rl::train::check_dataset(run.path(), &data).unwrap(), stamp);
    let err = minav_rl::train::check_dataset(run.path(), &other).unwrap_err().to_string();
    assert!(err.contains("another dataset") && err.contains(&stamp.fingerprint), "{err}");
    // A run from before the stamp existed resumes and is stamped.
    std::fs::remove_file(run.path().join("dataset.json")).unwrap();
    let s = train(&data, run.path(), &cfg(30), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.resumed_from, s.steps), (20, 30));
    assert!(run.path().join("dataset.json").exists());
}
