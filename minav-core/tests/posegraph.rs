//! The pose graph: exact poses stay as they are, a known drift on a loop is undone, a false
//! loop closure among true ones barely moves the map, and a recording made on a robot (the
//! fake robot, no ground truth) goes through the same correction.

use std::ops::ControlFlow;

use minav_core::loops::{CollectConfig, collect_recording};
use minav_core::posegraph::{
    CORRECTED_POSES, Closure, POSE_GRAPH, PoseGraphConfig, correct_into, correct_poses, optimise,
};
use minav_core::process::{ProcessConfig, process_recording};
use minav_core::processed::{ProcessedDataset, read_npy};
use minav_core::testing::{FakeRobot, MeanColourEncoder};
use minav_core::{Error, GoalFilterConfig, NoiseProcess, PixelGoalFilter, Pose2, Result, RgbImage};
use ndarray::{Array2, Ix2};
use proptest::prelude::*;
use rand::{Rng, RngExt};

/// `laps` laps of a `side` m square, `per_side` nodes a side, starting at the origin facing
/// along x (the heading turns at each corner).
fn square(laps: usize, per_side: usize, side: f64) -> Vec<Pose2> {
    let mut out = Vec::new();
    for _ in 0..laps {
        for s in 0..4 {
            for k in 0..per_side {
                let t = k as f64 / per_side as f64 * side;
                let (x, y) = [(t, 0.0), (side, t), (side - t, side), (0.0, side - t)][s];
                out.push(Pose2::new(x, y, s as f64 * std::f64::consts::FRAC_PI_2));
            }
        }
    }
    out
}

/// `truth` as an odometry that errs: each step's distance scaled by `1 + scale` and its turn
/// off by `bias` radians.
fn drifted(truth: &[Pose2], scale: f64, bias: f64) -> Vec<Pose2> {
    let mut out = vec![truth[0]];
    for w in truth.windows(2) {
        let step = w[0].inverse().compose(&w[1]);
        let last = *out.last().unwrap();
        out.push(last.compose(&Pose2::new(step.x * (1.0 + scale), step.y * (1.0 + scale), step.yaw + bias)));
    }
    out
}

/// Every pair of nodes a lap (or more) apart: they are at the same place.
fn lap_closures(nodes: usize, per_lap: usize) -> Vec<Closure> {
    (0..nodes)
        .flat_map(|a| (1..).map(move |l| (a, a + l * per_lap)).take_while(|&(_, b)| b < nodes))
        .map(|(a, b)| Closure { a, b })
        .collect()
}

fn max_off(a: &[Pose2], b: &[Pose2]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p.distance(q)).fold(0.0, f64::max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// Exact odometry and closures that agree with it: nothing to correct, nothing moves.
    #[test]
    fn exact_poses_stay_as_they_are(
        steps in prop::collection::vec((0.0f64..0.3, -0.4f64..0.4), 40..120),
        seed in 0u64..1000,
    ) {
        let mut truth = vec![Pose2::new(1.0, -2.0, 0.3)];
        truth.push(truth[0].compose(&Pose2::new(0.1, 0.0, 0.0)));
        for (forward, turn) in &steps {
            let last = *truth.last().unwrap();
            truth.push(last.compose(&Pose2::new(*forward, 0.0, *turn)));
        }
        let config = PoseGraphConfig::default();
        // Closures between nodes near each other far apart in order (and a few forced).
        let mut closures: Vec<Closure> = Vec::new();
        for a in 0..truth.len() {
            for b in (a + 10)..truth.len() {
                let (p, q) = (truth[a], truth[b]);
                let near = (p.x - q.x).hypot(p.y - q.y) < 0.8 * config.closure_radius_m;
                let facing = minav_core::types::wrap_angle(p.yaw - q.yaw).abs() < 0.8 * config.closure_heading_rad;
                if near && facing && (a * 31 + b + seed as usize).is_multiple_of(3) {
                    closures.push(Closure { a, b });
                }
            }
        }
        closures.push(Closure { a: 0, b: 1 });
        let out = optimise(&truth, &closures, &config).unwrap();
        prop_assert!(max_off(&out.poses, &truth) < 1e-9, "moved {}", max_off(&out.poses, &truth));
        prop_assert_eq!(out.agreeing, closures.len());
    }

    /// Three laps of a square with a scale error and a heading bias: the laps come back metres
    /// off; with the closures between laps every node ends within 1.25 m of the truth and the
    /// largest error falls to half or less. (The closures tie the laps to each other and
    /// each lap to its start, not to the truth: the bias bends the loop they close.)
    #[test]
    fn a_drift_on_a_loop_is_undone(scale in -0.03f64..0.03, bias in prop_oneof![-0.006f64..-0.002, 0.002f64..0.006]) {
        let truth = square(3, 15, 6.0);
        let odometry = drifted(&truth, scale, bias);
        let before = max_off(&odometry, &truth);
        prop_assert!(before > 1.0, "the drift is large: {before}");
        let closures = lap_closures(truth.len(), 60);
        let out = optimise(&odometry, &closures, &PoseGraphConfig::default()).unwrap();
        let after = max_off(&out.poses, &truth);
        prop_assert!(after < 1.25 && after < before / 2.0, "{before:.2} m -> {after:.2} m");
    }

    /// One false closure (two corners of the square diagonal to each other) among the true
    /// ones moves no node more than 0.2 m from where the true closures alone put it.
    #[test]
    fn a_false_closure_does_not_bend_the_map(bias in 0.002f64..0.006, corner in 0usize..2) {
        let truth = square(3, 15, 6.0);
        let odometry = drifted(&truth, 0.01, bias);
        let mut closures = lap_closures(truth.len(), 60);
        let config = PoseGraphConfig::default();
        let honest = optimise(&odometry, &closures, &config).unwrap();
        // Node 60 + 15 * corner against the corner across the square in the third lap.
        closures.push(Closure { a: 60 + 15 * corner, b: 120 + 15 * (corner + 2) });
        let fooled = optimise(&odometry, &closures, &config).unwrap();
        let moved = max_off(&honest.poses, &fooled.poses);
        prop_assert!(moved < 0.2, "the false closure moved the map {moved:.3} m");
        prop_assert_eq!(fooled.agreeing, honest.agreeing, "the false closure is not agreed with");
    }
}

#[test]
fn bad_graphs_are_refused_by_name() {
    let poses = square(1, 3, 1.0);
    let e = optimise(&poses, &[Closure { a: 0, b: 12 }], &PoseGraphConfig::default()).unwrap_err();
    assert!(matches!(e, Error::Shape { .. }) && e.to_string().contains("12"), "{e}");
    let e = optimise(&poses, &[Closure { a: 3, b: 3 }], &PoseGraphConfig::default()).unwrap_err();
    assert!(e.to_string().contains("3 and 3"), "{e}");
    let mut nan = poses.clone();
    nan[4].x = f64::NAN;
    let e = optimise(&nan, &[Closure { a: 0, b: 5 }], &PoseGraphConfig::default()).unwrap_err();
    assert!(e.to_string().contains("node 4"), "{e}");
    let bad = PoseGraphConfig { robust_schedule: vec![3.0, 0.0], ..PoseGraphConfig::default() };
    let e = optimise(&poses, &[], &bad).unwrap_err();
    assert!(e.to_string().contains("robust_schedule"), "{e}");
    let e = correct_poses(&poses, Array2::zeros((3, 2)).view(), &PoseGraphConfig::default()).unwrap_err();
    assert!(e.to_string().contains("one per pose"), "{e}");
}

/// Embeddings that say where a view was taken (a smooth code of the true position), beside
/// drifted poses: the closures found from them undo the drift of a recording-sized loop.
#[test]
fn closures_from_embeddings_undo_the_drift_of_a_recording() {
    let truth = square(4, 150, 6.0); // 2,400 records, 0.04 m apart
    let odometry = drifted(&truth, 0.02, 0.0004);
    let embeddings = Array2::from_shape_fn((truth.len(), 8), |(i, j)| {
        let (p, k) = (truth[i], (j / 2 + 1) as f64);
        let v =
            if j % 2 == 0 { (k * p.x).sin() + 0.3 * (k * p.y).cos() } else { (k * p.y).sin() + 0.3 * (k * p.x).cos() };
        v as f32
    });
    let config = PoseGraphConfig { keyframe_every: 5, min_gap_records: 300, ..PoseGraphConfig::default() };
    let (corrected, report) = correct_poses(&odometry, embeddings.view(), &config).unwrap();
    let rms =
        |p: &[Pose2]| (p.iter().zip(&truth).map(|(a, b)| a.distance(b).powi(2)).sum::<f64>() / p.len() as f64).sqrt();
    let (before, after) = (rms(&odometry), rms(&corrected));
    assert!(report.closures > 20 && report.nodes == 481, "{report:?}");
    assert!(before > 1.0 && after < before / 4.0, "{before:.2} m rms -> {after:.2} m rms ({})", report.summary());
    assert_eq!(corrected.len(), truth.len());
    assert_eq!(corrected[0], odometry[0], "the first pose is the map's origin");
}

/// Uniform noise over the action box: drives the fake robot around its box.
struct Uniform;

impl NoiseProcess for Uniform {
    fn dims(&self) -> usize {
        3
    }
    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        for v in out {
            *v = rng.random_range(-1.0..1.0);
        }
        Ok(())
    }
}

#[test]
fn a_robot_recording_goes_through_the_same_correction() {
    let tmp = tempfile::tempdir().unwrap();
    let (rec, processed) = (tmp.path().join("recording"), tmp.path().join("processed"));
    // The view's colour says where the robot is.
    let view = |p: &Pose2| {
        let c = |v: f64| (v.clamp(0.0, 2.0) * 120.0) as u8;
        let mut img = RgbImage::filled(8, 6, [c(p.x), c(p.y), 90])?;
        img.as_bytes_mut()[0] = 255;
        Ok(img)
    };
    let mut robot = FakeRobot::new(Pose2::new(1.0, 1.0, 0.0)).with_bounds([0.0, 0.0], [2.0, 2.0]).with_view(view);
    let mut noise = Uniform;
    let config = CollectConfig { total_steps: 600, steps_per_episode: 100, ..CollectConfig::default() };
    let null = serde_json::Value::Null;
    collect_recording(&mut robot, &mut noise, "uniform", &rec, &config, 3, null.clone(), &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let filter = PixelGoalFilter::new(GoalFilterConfig::default()).unwrap();
    let ds = process_recording(
        &rec,
        &mut MeanColourEncoder,
        &filter,
        &processed,
        &ProcessConfig::default(),
        null,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap()
    .dataset;
    let pg = PoseGraphConfig { min_gap_records: 50, ..PoseGraphConfig::default() };
    let first = correct_into(&ds, &processed, &pg).unwrap();
    assert!(!first.kept && first.report.closures > 0, "{:?}", first.report);
    assert_eq!(first.report.records, ds.len());
    // The recording's poses stay in poses.npy; the corrected ones are beside them.
    let reloaded = ProcessedDataset::load(&processed).unwrap();
    assert_eq!(reloaded.poses, ds.poses);
    let written: Array2<f32> = read_npy::<f32, Ix2>(&processed.join(CORRECTED_POSES)).unwrap();
    assert_eq!(Some(&written), first.dataset.poses.as_ref());
    assert!(processed.join(POSE_GRAPH).exists());
    // The same inputs: read back, not optimised again; another config: optimised again.
    let again = correct_into(&ds, &processed, &pg).unwrap();
    assert!(again.kept);
    assert_eq!(again.dataset.poses, first.dataset.poses);
    let other = PoseGraphConfig { closure_fraction: 0.3, ..pg };
    assert!(!correct_into(&ds, &processed, &other).unwrap().kept);
    // No ground truth on a robot: no trajectory error to measure; poses of another length are refused.
    let recorded = ds.poses.as_ref().unwrap();
    assert_eq!(minav_core::metrics::trajectory_errors(&rec, &[recorded.view()]).unwrap(), None);
    let e = minav_core::metrics::trajectory_errors(&rec, &[Array2::zeros((3, 3)).view()]).unwrap_err();
    assert!(e.to_string().contains("600 rows"), "{e}");
    // No poses: refused by name.
    let mut blind = ds.clone();
    blind.poses = None;
    let e = correct_into(&blind, &processed, &PoseGraphConfig::default()).unwrap_err();
    assert!(e.to_string().contains("poses"), "{e}");
}
