//! The quickstart's recipe on a robot that is not the simulator: a fake robot from the testing
//! kit, which serves camera frames of a walled box and its odometry, goes through every stage a
//! recording from a Go2 or Limo goes through, by the crates' public APIs alone and on a small
//! budget: collect behind the safety layer, fit and process the weight-free histogram
//! features, localize, train GCIVL with a critic on the poses, rank by FQE, load the best
//! policy and the dataset's encoder back from their directories, and drive with waypoints
//! along the exploration's routes.

use std::f64::consts::{FRAC_PI_2, PI};
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::Arc;

use minav_core::localize::store::{self, localize_into, route_map};
use minav_core::loops::{encode_goal, navigate};
use minav_core::processed::{ProcessedDataset, ProcessedMeta};
use minav_core::testing::FakeRobot;
use minav_core::waypoints::Guided;
use minav_core::{Pose2, RgbImage};
use minav_encoders::HistogramEncoderConfig;
use minav_encoders::stack::{DatasetEncoder, EncoderSpec};
use minav_rl::recipe::Recipe;
use minav_rl::run::{Policy, rank_run};
use minav_rl::train::{Algorithm, train};
use minav_robots::safety::{SafetyConfig, SafetyLayer};

/// The box the fake robot lives in, metres.
const SIDE: f64 = 4.0;
const WIDTH: u32 = 32;
const HEIGHT: u32 = 24;

/// What a pinhole camera 90 degrees wide sees from `pose` in a 4 m box whose four walls have
/// their own colour, striped along their length: each column's ray is cast to the wall it hits,
/// drawn as tall as it is near, over a dark floor and under a pale ceiling.
fn view(pose: &Pose2) -> RgbImage {
    let mut pixels = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    for c in 0..WIDTH {
        let angle = pose.yaw + (0.5 - (f64::from(c) + 0.5) / f64::from(WIDTH)) * std::f64::consts::FRAC_PI_2;
        let (dx, dy) = (angle.cos(), angle.sin());
        let to = |wall: f64, from: f64, d: f64| if d.abs() < 1e-9 { f64::INFINITY } else { (wall - from) / d };
        let hits = [
            (to(SIDE, pose.x, dx), [200u8, 40, 40]), // east: red
            (to(0.0, pose.x, dx), [40, 40, 200]),    // west: blue
            (to(SIDE, pose.y, dy), [40, 200, 40]),   // north: green
            (to(0.0, pose.y, dy), [200, 200, 40]),   // south: yellow
        ];
        let (t, colour) = hits.into_iter().filter(|h| h.0 > 0.0).min_by(|a, b| a.0.total_cmp(&b.0)).unwrap();
        let (hx, hy) = (pose.x + t * dx, pose.y + t * dy);
        let stripe = if ((hx + hy) * 2.0).floor() as i64 % 2 == 0 { 1.0 } else { 0.6 };
        let half = ((3.0 / t.max(0.1)) as u32).min(HEIGHT / 2);
        for r in 0..HEIGHT {
            let above = r < HEIGHT / 2 - half;
            let below = r >= HEIGHT / 2 + half;
            let rgb = match (above, below) {
                (true, _) => [220, 220, 230],
                (_, true) => [60, 50, 40],
                _ => colour.map(|v| (f64::from(v) * stripe) as u8),
            };
            let i = ((r * WIDTH + c) * 3) as usize;
            pixels[i..i + 3].copy_from_slice(&rgb);
        }
    }
    RgbImage::new(WIDTH, HEIGHT, pixels).unwrap()
}

fn robot(start: Pose2) -> FakeRobot {
    FakeRobot::new(start).with_bounds([0.0, 0.0], [SIDE, SIDE]).with_view(|p| Ok(view(p)))
}

fn go_on<T>(_: &T) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

/// The fake robot acts at 5 Hz (0.2 s a command).
const RATE_HZ: f64 = 5.0;

/// The quickstart's recipe on a small budget ([`minav_tests::SMALL_RECIPE`]), seed 7.
fn small_recipe() -> Recipe {
    let recipe = Recipe::quickstart().merged_toml(minav_tests::SMALL_RECIPE).unwrap();
    recipe.merged_toml("seed = 7").unwrap().settled().unwrap()
}

#[test]
fn a_recording_from_a_robot_goes_through_every_stage_of_the_recipe() {
    let recipe = small_recipe();
    assert_eq!((recipe.train.algorithm, recipe.train.seed), (Algorithm::Gcivl, 7));
    assert!(recipe.train.pose_critic.is_some() && recipe.localize.is_some() && recipe.waypoints.is_some());
    let dir = tempfile::tempdir().unwrap();
    let path = |name: &str| dir.path().join(name);
    let (rec, processed, localized, run) = (path("rec"), path("processed"), path("localized"), path("run"));

    // Collect: the fake robot behind the safety layer, the recipe's pink noise, seeded.
    let mut safe = SafetyLayer::new(robot(Pose2::new(2.0, 2.0, 0.0)), SafetyConfig::default()).unwrap();
    let summary = recipe.collect(&mut safe, &rec, RATE_HZ, &mut go_on).unwrap().expect("a fresh directory");
    assert_eq!((summary.steps, summary.episodes), (600, 2));
    assert!(safe.inner().stops > 0, "the robot was stopped when collection ended");
    // The same directory and budget again: the recording is kept, not recorded over.
    assert!(recipe.collect(&mut safe, &rec, RATE_HZ, &mut go_on).unwrap().is_none());

    // Process: the recipe's histograms, fitted on the recording and whitened.
    let base = recipe.process(&rec, &processed, &mut go_on).unwrap().dataset;
    assert_eq!((base.len(), base.dim()), (600, 16));
    assert!(base.poses.is_some(), "the robot's odometry is the recording's poses");
    assert_eq!(
        ProcessedMeta::read(&processed).unwrap().encoder_spec.map(|s| EncoderSpec::from_json(&s).unwrap()),
        Some(EncoderSpec::Histogram(HistogramEncoderConfig::default())),
        "the dataset says how to rebuild its encoder"
    );

    // Correct: the odometry and the places its views show twice made one map (no ground
    // truth on a robot); the recording's poses stay in poses.npy, the corrected ones beside.
    let recorded = base.poses.clone();
    let (base, report) = recipe.correct_poses(base, &processed).unwrap();
    let (report, kept) = report.expect("the recipe corrects the recorded poses");
    assert!(!kept && report.records == 600 && report.nodes == 121 && report.closures > 0, "{report:?}");
    assert_eq!(ProcessedDataset::load(&processed).unwrap().poses, recorded);
    assert!(processed.join(minav_core::posegraph::CORRECTED_POSES).exists());
    assert!(base.poses.as_ref().unwrap().iter().all(|v| v.is_finite()));

    // Localize: every view looked up among the recorded frames.
    let done = localize_into(&base, &processed, &localized, recipe.localize.as_ref().unwrap()).unwrap();
    assert!(!done.kept);
    assert!(store::is_localized(&localized));
    assert!(done.report.rms_m.is_finite() && done.report.rms_m < SIDE, "{:?}", done.report);
    let data = ProcessedDataset::load(&localized).unwrap();

    // Train and rank: two checkpoints, the best by FQE, the ranking kept when asked again.
    let trained = train(&data, &run, &recipe.train, &mut go_on).unwrap();
    assert_eq!(trained.steps, 200);
    let selection = rank_run(&data, &run, &recipe.fqe, None, false, &mut |_, _| {}).unwrap();
    assert_eq!(selection.ranking.ranking.len(), 2);
    assert!(!selection.kept);
    assert!(rank_run(&data, &run, &recipe.fqe, None, false, &mut |_, _| {}).unwrap().kept);

    // Load back what navigation needs from the directories alone.
    let meta = ProcessedMeta::read(&localized).unwrap();
    let policy = Policy::best_of(&run, &meta).unwrap();
    assert_eq!(policy.checkpoint, selection.ranking.ranking[0].checkpoint);
    let mut live = DatasetEncoder::open(&localized).unwrap().build().unwrap();
    assert_eq!((live.identity(), live.dim()), (meta.encoder.clone(), meta.dim));
    let mut lookup = DatasetEncoder::open(&localized).unwrap().build_localized().unwrap();
    let goal_pose = Pose2::new(3.0, 1.0, FRAC_PI_2);
    let at = lookup.locate(&[view(&goal_pose)]).unwrap()[0];
    assert!(at.x.is_finite() && at.y.is_finite() && at.yaw.is_finite(), "{at:?}");
    assert!((0.0..=SIDE).contains(&at.x) && (0.0..=SIDE).contains(&at.y), "read out inside the box: {at:?}");

    // Navigate, guided along the exploration's routes, on a fresh robot behind the safety layer.
    let routes = Arc::new(route_map(&localized, recipe.waypoints.as_ref().unwrap()).unwrap());
    let agent = Guided::new(policy.agent, routes);
    let goal = encode_goal(&mut *live, &view(&goal_pose)).unwrap();
    // Start where the view is least like the goal's, so that driving is needed.
    let starts = [(1.0, 3.0, 0.0), (1.0, 3.0, PI), (0.8, 2.0, PI), (3.0, 3.5, -FRAC_PI_2), (1.0, 1.0, PI)];
    let mut similarity =
        |p: &Pose2| minav_core::similarity(&encode_goal(&mut *live, &view(p)).unwrap(), &goal).unwrap();
    let start = starts
        .map(|(x, y, yaw)| Pose2::new(x, y, yaw))
        .into_iter()
        .min_by(|a, b| similarity(a).total_cmp(&similarity(b)))
        .unwrap();
    assert!(similarity(&start) < recipe.navigate.reward.delta_done, "a start that looks unlike the goal");
    let mut safe = SafetyLayer::new(robot(start), SafetyConfig::default()).unwrap();
    let outcome = navigate(&mut safe, &mut *live, &agent, &goal, &recipe.navigate).unwrap();
    assert!(outcome.steps > 0 && outcome.steps <= 50, "{outcome:?}");
    assert!(outcome.final_similarity.is_finite());
    assert_eq!(outcome.path.len(), outcome.steps as usize + 1, "a pose at every observation");
    assert!(safe.inner().stops > 0, "the robot is stopped when navigation ends");
    assert!(!safe.inner().commands.is_empty());
}

#[test]
fn the_robot_path_is_deterministic() {
    let recipe = small_recipe();
    let record = |root: &Path| {
        let (rec, processed) = (root.join("rec"), root.join("processed"));
        let mut safe = SafetyLayer::new(robot(Pose2::new(2.0, 2.0, 0.0)), SafetyConfig::default()).unwrap();
        recipe.collect(&mut safe, &rec, RATE_HZ, &mut go_on).unwrap();
        recipe.process(&rec, &processed, &mut go_on).unwrap();
        std::fs::read(processed.join("embeddings.npy")).unwrap()
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    assert_eq!(record(a.path()), record(b.path()), "same seed, same embeddings, byte for byte");
}
