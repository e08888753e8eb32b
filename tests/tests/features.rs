//! The weight-free encoders on the simulator's views, through the alias probe: the strip colour
//! histogram tells places apart better than downsampled pixels (fewer far views reach the
//! arrival threshold, more of the views that do are near the goal); through the pose read-out;
//! and the floor line against the renderer's ray casts.

use minav_core::aliasing::{AliasProbeConfig, AliasReport, alias_probe};
use minav_core::{Encoder, Pose2, RgbImage};
use minav_encoders::{CenteredEncoder, HistogramEncoder, HistogramEncoderConfig, PixelEncoder, PixelEncoderConfig};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use ndarray::Array2;
use rand::{RngExt, SeedableRng};

/// `simple` with world seed 1, seen by the quickstart's 64x64 camera.
fn simple_64() -> SimRobot {
    SimRobot::new(SimConfig {
        layout: "simple".into(),
        camera: CameraConfig { width: 64, height: 64, ..Default::default() },
        seed: 1,
        ..SimConfig::default()
    })
    .unwrap()
}

/// Views of `simple` (64x64, world seed 1) in clusters: 300 seeded free poses, each with three
/// more within 0.25 m and 0.2 rad of it, so that every goal has near views to compare with.
fn views() -> (Vec<RgbImage>, Array2<f32>) {
    let sim = simple_64();
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(7);
    let (mut images, mut poses) = (Vec::new(), Vec::new());
    while images.len() < 1200 {
        let base = sim.random_free_pose(&mut rng, 0.3);
        for k in 0..4 {
            let p = if k == 0 {
                base
            } else {
                Pose2::new(
                    base.x + rng.random_range(-0.18..0.18),
                    base.y + rng.random_range(-0.18..0.18),
                    base.yaw + rng.random_range(-0.2..0.2),
                )
            };
            images.push(sim.render(&p));
            poses.extend([p.x as f32, p.y as f32, p.yaw as f32]);
        }
    }
    let n = images.len();
    (images, Array2::from_shape_vec((n, 3), poses).unwrap())
}

/// The probe's report for `encoder` centred on every 4th view.
fn probe<E: Encoder + Clone>(encoder: E, images: &[RgbImage], poses: &Array2<f32>) -> AliasReport {
    let fit: Vec<RgbImage> = images.iter().step_by(4).cloned().collect();
    let mut enc = CenteredEncoder::fit(encoder, &fit).unwrap();
    let emb = enc.encode(images).unwrap();
    let all: Vec<usize> = (0..images.len()).collect();
    alias_probe(emb.view(), poses.view(), &all, &AliasProbeConfig::default()).unwrap()
}

#[test]
fn strip_histograms_alias_less_than_pixels_in_the_simulator() {
    let (images, poses) = views();
    let pixel =
        probe(PixelEncoder::new(PixelEncoderConfig { width: 8, height: 8, color: true }).unwrap(), &images, &poses);
    let hist = probe(HistogramEncoder::new(HistogramEncoderConfig::default()).unwrap(), &images, &poses);
    assert!(pixel.near_pairs > 500, "{pixel:?}");
    assert!(hist.far_match_rate < pixel.far_match_rate / 3.0, "histogram {hist:?}\npixel {pixel:?}");
    assert!(hist.match_precision.unwrap() > pixel.match_precision.unwrap(), "histogram {hist:?}\npixel {pixel:?}");
    assert!(hist.near_match_rate > pixel.near_match_rate, "histogram {hist:?}\npixel {pixel:?}");
    // And both similarities fall with distance for views facing the same way.
    for r in [&pixel, &hist] {
        assert!(r.profile[0].mean_similarity > r.profile[4].mean_similarity + 0.2, "{:?}", r.profile);
    }
}

/// Finer strips locate each colour's bearing more finely, so a view 0.5 to 1 m short of a goal,
/// facing the same way, matches it less often: the early arrivals that cap a perfect planner's
/// success on image features (docs/results.md, "More strips").
#[test]
fn more_strips_tell_nearby_views_apart() {
    let (images, poses) = views();
    let strips = |n| {
        probe(
            HistogramEncoder::new(HistogramEncoderConfig { strips: n, ..Default::default() }).unwrap(),
            &images,
            &poses,
        )
    };
    let (four, sixteen) = (strips(4), strips(16));
    let short = |r: &AliasReport| {
        let bin = &r.profile[1];
        assert_eq!((bin.from_m, bin.to_m), (0.5, 1.0));
        assert!(bin.pairs > 1000, "{bin:?}");
        bin.match_rate
    };
    assert!(short(&sixteen) < short(&four) / 2.0, "16 strips {sixteen:?}\n4 strips {four:?}");
    assert!(sixteen.match_precision.unwrap() > four.match_precision.unwrap(), "16 {sixteen:?}\n4 {four:?}");
    assert!(sixteen.far_match_rate <= four.far_match_rate, "16 {sixteen:?}\n4 {four:?}");
}

/// The floor line reads the distance of the wall in each direction: in the simulator's views
/// (camera 0.5 m high, walls 1 m, 90 degrees over 64 columns, so f = 32 pixels), a wall at
/// perpendicular distance `d` meets the floor `16 / d` rows below the middle row, a nearness of
/// `0.5 / d` (1 within 0.5 m). Per column, against the ray cast through that column.
#[test]
fn the_floor_line_reads_the_distance_of_the_wall_in_each_column() {
    let sim = simple_64();
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(11);
    let focal = 32.0 / (45f64).to_radians().tan();
    let (mut close, mut total, mut worst) = (0usize, 0usize, 0.0f64);
    for _ in 0..300 {
        let pose = sim.random_free_pose(&mut rng, 0.3);
        let line = minav_encoders::floor_line(&sim.render(&pose), 64);
        for (x, &nearness) in line.iter().enumerate() {
            let rel = ((32.0 - (x as f64 + 0.5)) / focal).atan();
            let hit = sim.grid().raycast(pose.x, pose.y, pose.yaw + rel, 1e3).unwrap();
            let d = hit.distance * rel.cos();
            let expected = (focal * 0.5 / d / 32.0).min(1.0);
            let err = (nearness - expected).abs();
            close += usize::from(err <= 1.5 / 32.0);
            total += 1;
            worst = worst.max(err);
        }
    }
    let share = close as f64 / total as f64;
    eprintln!("{close} of {total} columns within 1.5 rows ({share:.4}), worst {worst:.3}");
    assert!(share > 0.9, "{close} of {total} columns within 1.5 rows of the wall's foot");
}

/// The pose read-out (`minav_core::readout`) of the same views: the strip histograms tell how a
/// goal within 1 m is turned from the robot better than the pixels do (R² 0.53 against 0.17
/// when written), and the poses themselves tell where it is better than the histograms. (On 1,200
/// scattered views, 5,000 reference pairs are too sparse to read either image encoding's
/// positions out at all: both R² are below zero, the poses' 0.33 ahead. A recording's dense
/// passes read out more: docs/results.md, "How much the features tell".)
#[test]
fn strip_histograms_tell_the_heading_of_a_nearby_goal_better_than_pixels() {
    use minav_core::readout::{ReadoutConfig, pose_readout};
    let (images, poses) = views();
    let all: Vec<usize> = (0..images.len()).collect();
    let config = ReadoutConfig { references: 5000, queries: 500, ..ReadoutConfig::default() };
    let read_out = |emb: &Array2<f32>| pose_readout(emb.view(), poses.view(), &all, &config).unwrap();
    let encode = |encoder: &mut dyn Encoder| {
        let fit: Vec<RgbImage> = images.iter().step_by(4).cloned().collect();
        let mean = encoder.encode(&fit).unwrap().mean_axis(ndarray::Axis(0)).unwrap();
        encoder.encode(&images).unwrap() - &mean
    };
    let mut pixel = PixelEncoder::new(PixelEncoderConfig { width: 8, height: 8, color: true }).unwrap();
    let mut hist = HistogramEncoder::new(HistogramEncoderConfig::default()).unwrap();
    let (pixel, hist) = (read_out(&encode(&mut pixel)), read_out(&encode(&mut hist)));
    let pose_features = Array2::from_shape_fn((images.len(), 4), |(i, c)| match c {
        0 | 1 => poses[[i, c]],
        2 => poses[[i, 2]].cos(),
        _ => poses[[i, 2]].sin(),
    });
    let truth = read_out(&pose_features);
    assert!(hist.r2_heading > pixel.r2_heading + 0.2, "{hist:?}\n{pixel:?}");
    assert!(truth.r2_forward > hist.r2_forward && truth.rms_position_m < hist.rms_position_m, "{truth:?}\n{hist:?}");
}
