//! Helpers shared by the minav integration tests.

/// Recipe fields (TOML) that shrink the quickstart's recipe to a test's budget: 2 minutes (600
/// steps at 5 Hz) of exploration in two episodes, 16 whitened components fitted on 200 frames,
/// loop closures from 100 records apart, 200 updates of a narrow GCIVL with two checkpoints, a
/// short FQE and 50 steps of driving.
/// Merge it over `Recipe::quickstart()` with `merged_toml`.
pub const SMALL_RECIPE: &str = r#"
minutes = 2.0
steps_per_episode = 300
fit_frames = 200
whitening = { components = 16 }
pose_graph = { min_gap_records = 100 }
[train]
steps = 200
batch_size = 64
checkpoint_every = 100
log_every = 50
gcivl = { hidden = 32, threads = 1 }
[fqe]
hidden = 32
steps = 40
batch_size = 32
eval_pairs = 16
[navigate]
max_steps = 50
"#;

/// Starts collecting with `robot` behind a safety layer with `safety` (pink noise, 5 Hz, far
/// more steps than a test lasts) into `recording`, on its own thread, until a fault ends the
/// collection; the thread returns the collection's error, as text.
///
/// # Panics
///
/// On the thread, if the collection ends without an error.
pub fn collect_until_fault<R: minav_core::Robot + Send + 'static>(
    robot: R,
    safety: minav_robots::safety::SafetyConfig,
    recording: std::path::PathBuf,
) -> std::thread::JoinHandle<String> {
    use minav_core::loops::{CollectConfig, Progress, collect_recording};
    std::thread::spawn(move || {
        let mut robot = minav_robots::safety::SafetyLayer::new(robot, safety).unwrap();
        let config = CollectConfig { total_steps: 10_000, steps_per_episode: 100, ..CollectConfig::default() };
        let mut noise = minav_noise::NoiseKind::PinkUniform.build(minav_noise::DimRange::unit(3), 100).unwrap();
        let go = &mut |_: &Progress| std::ops::ControlFlow::Continue(());
        let made = serde_json::json!({});
        collect_recording(&mut robot, &mut *noise, "pink", &recording, &config, 1, made, go).unwrap_err().to_string()
    })
}

/// The records of the recording in `dir`, which must read to its end with no damage skipped.
///
/// # Panics
///
/// If it cannot be read, or holds damage.
pub fn readable_records(dir: &std::path::Path) -> u64 {
    let summary = minav_core::recording::RecordingReader::open(dir).unwrap().summary().unwrap();
    assert!(summary.skipped.is_empty(), "{summary:?}");
    summary.records
}
