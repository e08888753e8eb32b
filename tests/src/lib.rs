//! Helpers shared by the minav integration tests.

/// Recipe fields (TOML) that shrink the quickstart's recipe to a test's budget: 2 minutes (600
/// steps at 5 Hz) of exploration in two episodes, 16 whitened components fitted on 200 frames,
/// 200 updates of a narrow GCIVL with two checkpoints, a short FQE and 50 steps of driving.
/// Merge it over `Recipe::quickstart()` with `merged_toml`.
pub const SMALL_RECIPE: &str = r#"
minutes = 2.0
steps_per_episode = 300
fit_frames = 200
whitening = { components = 16 }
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
