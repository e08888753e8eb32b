//! The learned arrival test: its label and input functions, its scores, that it learns to tell
//! the goal from its neighbours where the similarity test cannot, determinism, its files, and
//! errors for data it cannot learn from.

use minav_core::{ArrivalTest, Error, SimilarityArrival, similarity};
use minav_rl::Normalizer;
use minav_rl::arrival::{ArrivalHead, ArrivalHeadConfig, ArrivalScores, at_goal, head_input};
use minav_rl::nn::{AdamConfig, CosineDecay};
use minav_rl::testing_data::{line_dataset, line_embedding};
use proptest::prelude::*;

const D: usize = 8;

fn small() -> ArrivalHeadConfig {
    ArrivalHeadConfig {
        hidden: 32,
        steps: 1_500,
        batch_size: 64,
        optim: minav_rl::nn::AdamConfig { lr: 1e-3, ..Default::default() },
        validation_pairs: 512,
        threads: 1,
        ..ArrivalHeadConfig::default()
    }
}

/// The state of standing at `x` on the line (four identical frames).
fn standing(x: usize) -> Vec<f32> {
    line_embedding(x as f32, 12, D).repeat(4)
}

proptest! {
    /// The label depends only on the distance and the wrapped heading difference: moving both
    /// poses together, or turning one by a full turn, changes nothing.
    #[test]
    fn at_goal_is_invariant_to_shifts_and_full_turns(
        x in -20.0f32..20.0, y in -20.0f32..20.0, yaw in -3.0f32..3.0,
        dx in -1.0f32..1.0, dy in -1.0f32..1.0, dyaw in -3.0f32..3.0, sx in -5.0f32..5.0, sy in -5.0f32..5.0,
    ) {
        let a = [x, y, yaw];
        let b = [x + dx, y + dy, yaw + dyaw];
        let label = at_goal(a, b, 0.5, 0.785);
        prop_assert_eq!(label, at_goal([x + sx, y + sy, yaw], [x + dx + sx, y + dy + sy, yaw + dyaw], 0.5, 0.785));
        let turned = at_goal(a, [b[0], b[1], b[2] + std::f32::consts::TAU], 0.5, 0.785);
        // A full turn moves the wrapped difference by float rounding only; away from the boundary
        // the label is the same.
        if (dyaw.abs() - 0.785).abs() > 1e-3 {
            prop_assert_eq!(label, turned);
        }
        prop_assert_eq!(label, at_goal(b, a, 0.5, 0.785), "symmetric");
        prop_assert_eq!(label, (dx * dx + dy * dy).sqrt() <= 0.5 && dyaw.abs() <= 0.785);
    }
}

#[test]
fn scores_count_by_hand() {
    // Positives: two called, one missed. Negatives: near (<= 2 m) one of two called, far one of
    // three called.
    let called = [true, true, false, true, false, false, true, false];
    let positive = [true, true, true, false, false, false, false, false];
    let dist = [0.1, 0.2, 0.3, 1.0, 1.5, 3.0, 4.0, 5.0];
    let s = ArrivalScores::of(&called, &positive, &dist, 2.0);
    assert_eq!((s.positives, s.negatives), (3, 5));
    assert!((s.precision - 0.5).abs() < 1e-12, "{s:?}");
    assert!((s.recall - 2.0 / 3.0).abs() < 1e-12, "{s:?}");
    assert!((s.near_false_positive_rate - 0.5).abs() < 1e-12, "{s:?}");
    assert!((s.far_false_positive_rate - 1.0 / 3.0).abs() < 1e-12, "{s:?}");
    let none = ArrivalScores::of(&[false], &[false], &[1.0], 2.0);
    assert_eq!((none.precision, none.recall), (1.0, 0.0), "nothing called: precision 1, no positives: recall 0");
}

#[test]
fn head_input_lays_out_the_newest_frame_the_goal_and_every_cosine() {
    let n = Normalizer { mean: vec![1.0, 0.0], std: vec![2.0, 1.0] };
    let state = [3.0, 1.0, 5.0, 2.0]; // two frames: [3, 1] then [5, 2]
    let goal = [1.0, 2.0];
    let mut x = vec![9.0]; // appended, not overwritten
    head_input(&state, &goal, &n, 2, &mut x).unwrap();
    let (s, g): ([f32; 2], [f32; 2]) = ([2.0, 2.0], [0.0, 2.0]); // n([5, 2]), n([1, 2])
    let cos = |a: [f32; 2]| minav_core::reward::cosine(&a, &goal);
    let expected = [
        9.0,
        s[0],
        s[1],
        g[0],
        g[1],
        s[0] * g[0],
        s[1] * g[1],
        (s[0] - g[0]).abs(),
        (s[1] - g[1]).abs(),
        cos([3.0, 1.0]),
        cos([5.0, 2.0]),
    ];
    assert_eq!(x, expected);
    assert!(matches!(head_input(&state, &[1.0], &n, 2, &mut x), Err(Error::Shape { .. })));
    assert!(matches!(head_input(&state[..3], &goal, &n, 2, &mut x), Err(Error::Shape { .. })));
}

#[test]
fn the_head_tells_the_goal_from_its_neighbours_where_the_similarity_test_cannot() {
    let data = line_dataset(12, 40, D);
    let head = ArrivalHead::train(&data, &small(), &mut |_| {}).unwrap();
    let threshold_test = SimilarityArrival { delta_done: 0.8 };
    let goal = |g: usize| line_embedding(g as f32, 12, D);
    // The test is meaningful: the similarity threshold calls neighbours on the line "arrived".
    let neighbours_matched = (0..11).filter(|&x| threshold_test.arrived(&standing(x), &goal(x + 1)).unwrap()).count();
    assert!(neighbours_matched >= 6, "only {neighbours_matched} neighbours match at 0.8");
    let (mut right, mut neighbours_right) = (0, 0);
    for x in 0..12 {
        for g in 0..12 {
            let called = head.arrived(&standing(x), &goal(g)).unwrap();
            right += usize::from(called == (x == g));
            if x.abs_diff(g) == 1 {
                neighbours_right += usize::from(!called);
            }
        }
    }
    assert!(right >= 140, "{right} of 144 pairs right");
    assert!(neighbours_right >= 20, "{neighbours_right} of 22 neighbour pairs refused");
    let v = head.meta().validation.expect("a holdout was asked for");
    assert!(v.precision >= 0.9 && v.recall >= 0.9, "held out: {v}");
    assert_eq!(head.meta().validation_sweep.len(), minav_rl::arrival::SWEEP_THRESHOLDS.len());
    // Probabilities are probabilities, and similarity is unchanged by any of this.
    let p = head.probability(&standing(3), &goal(3)).unwrap();
    assert!(p > 0.5 && p <= 1.0, "{p}");
    assert!(similarity(&standing(3), &goal(3)).unwrap() > 0.99);
    assert!(head.describe().contains("learned arrival head"), "{}", head.describe());
    // It keeps the contract every arrival test is held to.
    minav_core::testing::check_arrival_test(&head, D, 50).unwrap();
}

#[test]
fn same_seed_same_bytes_and_files_round_trip() {
    let data = line_dataset(6, 30, D);
    let cfg = ArrivalHeadConfig { steps: 200, ..small() };
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    ArrivalHead::train(&data, &cfg, &mut |_| {}).unwrap().save(&a).unwrap();
    let head = ArrivalHead::train(&data, &cfg, &mut |_| {}).unwrap();
    head.save(&b).unwrap();
    ArrivalHead::train(&data, &ArrivalHeadConfig { seed: 1, ..cfg }, &mut |_| {}).unwrap().save(&c).unwrap();
    let read = |d: &std::path::Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert_eq!(read(&a), read(&b), "same seed, same bytes");
    assert_ne!(read(&a), read(&c), "another seed, another head");
    let loaded = ArrivalHead::load(&b).unwrap();
    assert_eq!(loaded.meta(), head.meta());
    for (x, g) in [(0, 0), (3, 4), (7, 2)] {
        let goal = line_embedding(g as f32, 12, D);
        assert_eq!(loaded.probability(&standing(x), &goal).unwrap(), head.probability(&standing(x), &goal).unwrap());
    }
    // A test-time threshold changes only the decision.
    let strict = loaded.clone().with_threshold(0.999).unwrap();
    assert_eq!(strict.threshold(), 0.999);
    assert!(loaded.clone().with_threshold(1.0).is_err());
    assert!(loaded.with_threshold(f32::NAN).is_err());
}

#[test]
fn damaged_files_are_refused_by_name() {
    let data = line_dataset(6, 30, D);
    let dir = tempfile::tempdir().unwrap();
    let head = ArrivalHead::train(&data, &ArrivalHeadConfig { steps: 10, ..small() }, &mut |_| {}).unwrap();
    head.save(dir.path()).unwrap();
    let model = dir.path().join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    let err = ArrivalHead::load(dir.path()).unwrap_err();
    assert!(matches!(err, Error::Corrupt { .. }) && err.to_string().contains("model.safetensors"), "{err}");
    std::fs::write(&model, &bytes).unwrap();
    // Another width in arrival.json than in the weights: the tensor is named.
    let json = dir.path().join("arrival.json");
    let text = std::fs::read_to_string(&json).unwrap();
    std::fs::write(&json, text.replace("\"hidden\": 32", "\"hidden\": 16")).unwrap();
    let err = ArrivalHead::load(dir.path()).unwrap_err();
    assert!(matches!(err, Error::Shape { .. }) && err.to_string().contains("head.0.weight"), "{err}");
    std::fs::write(&json, text.replace("minav.arrival", "minav.td3bc")).unwrap();
    let err = ArrivalHead::load(dir.path()).unwrap_err();
    assert!(matches!(err, Error::Schema { .. }), "{err}");
    std::fs::write(&json, "{ not json").unwrap();
    assert!(matches!(ArrivalHead::load(dir.path()).unwrap_err(), Error::Json { .. }));
    let err = ArrivalHead::load(&dir.path().join("missing")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }) && err.to_string().contains("arrival.json"), "{err}");
    // Inputs of the wrong size or NaN are refused at deployment.
    let head = ArrivalHead::train(&data, &ArrivalHeadConfig { steps: 10, ..small() }, &mut |_| {}).unwrap();
    let goal = line_embedding(1.0, 12, D);
    assert!(matches!(head.probability(&standing(1)[..D], &goal), Err(Error::Shape { .. })));
    let mut bad = standing(1);
    bad[3] = f32::NAN;
    assert!(matches!(head.arrived(&bad, &goal), Err(Error::NonFinite { .. })));
}

#[test]
fn data_it_cannot_learn_from_is_refused() {
    let mut data = line_dataset(6, 30, D);
    let cfg = ArrivalHeadConfig { steps: 10, ..small() };
    let mut no_poses = data.clone();
    no_poses.poses = None;
    let err = ArrivalHead::train(&no_poses, &cfg, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("poses.npy"), "{err}");
    let one_episode = line_dataset(1, 30, D);
    let err = ArrivalHead::train(&one_episode, &cfg, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("holdout = 0"), "{err}");
    assert!(ArrivalHead::train(&one_episode, &ArrivalHeadConfig { holdout: 0.0, ..cfg }, &mut |_| {}).is_ok());
    data.poses.as_mut().unwrap()[[17, 1]] = f32::NAN;
    let err = ArrivalHead::train(&data, &cfg, &mut |_| {}).unwrap_err();
    assert!(matches!(err, Error::NonFinite { index: 52, .. }), "{err}");
    for (field, bad) in [
        ("radius_m", ArrivalHeadConfig { radius_m: 0.0, ..cfg }),
        ("near_m", ArrivalHeadConfig { near_m: 0.4, ..cfg }),
        ("near_fraction", ArrivalHeadConfig { close_fraction: 0.7, near_fraction: 0.5, ..cfg }),
        ("threshold", ArrivalHeadConfig { threshold: 1.0, ..cfg }),
        ("holdout", ArrivalHeadConfig { holdout: 1.0, ..cfg }),
        ("steps", ArrivalHeadConfig { steps: 0, ..cfg }),
        // The optimiser is checked as the agents' are, its schedule included.
        ("optim", ArrivalHeadConfig { optim: AdamConfig { lr: 0.0, ..cfg.optim }, ..cfg }),
        ("optim", ArrivalHeadConfig { optim: AdamConfig { beta1: 1.0, ..cfg.optim }, ..cfg }),
        (
            "optim",
            ArrivalHeadConfig {
                optim: AdamConfig { cosine: Some(CosineDecay { steps: 0, final_lr: 0.0 }), ..cfg.optim },
                ..cfg
            },
        ),
    ] {
        let err = ArrivalHead::train(&line_dataset(6, 30, D), &bad, &mut |_| {}).unwrap_err();
        assert!(matches!(err, Error::InvalidConfig { field: f, .. } if f == field), "{field}: {err}");
    }
}
