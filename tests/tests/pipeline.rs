//! A miniature pipeline through the public APIs of every crate: collect in the simulator behind
//! the safety layer, process with the pixel encoder, train TD3+BC, rank checkpoints with FQE, and
//! navigate to image goals (the live images through the recording's JPEG codec), against a
//! random policy on the same goals.

use std::ops::ControlFlow;
use std::path::Path;

use minav_core::loops::{CollectConfig, NavigateConfig, collect};
use minav_core::process::{ProcessConfig, process_recording};
use minav_core::processed::{ActionSource, ProcessedDataset};
use minav_core::recording::{RecordingMeta, RecordingReader, RecordingWriter};
use minav_core::{
    Action, Batch, GoalFilterConfig, JpegRoundTrip, Metrics, OfflineAgent, PixelGoalFilter, Result, RgbImage, Robot,
};
use minav_encoders::{CenteredEncoder, PixelEncoder, PixelEncoderConfig};
use minav_noise::{DimRange, NoiseKind};
use minav_rl::train::{TrainConfig, list_checkpoints, train};
use minav_rl::{BatchSampler, FqeConfig, HindsightGoalSampler, Td3BcConfig, select};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::{EvalConfig, EvalPair, EvalSummary, evaluate, sample_pairs};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use rand::{Rng, RngExt, SeedableRng};

fn sim_config() -> SimConfig {
    SimConfig {
        layout: "simple".into(),
        camera: CameraConfig { width: 64, height: 64, ..Default::default() },
        seed: 1,
        ..SimConfig::default()
    }
}

fn pixels() -> PixelEncoder {
    PixelEncoder::new(PixelEncoderConfig { width: 8, height: 8, color: true }).unwrap()
}

/// The pixel encoder centred on the mean embedding of every 10th recorded frame (raw pixel
/// embeddings of far-apart views are too alike for the sparse reward; see `CenteredEncoder`).
fn fitted_encoder(rec: &Path) -> CenteredEncoder<PixelEncoder> {
    let frames: Vec<RgbImage> =
        RecordingReader::open(rec).unwrap().records().step_by(10).map(|r| r.unwrap().frame.decode().unwrap()).collect();
    CenteredEncoder::fit(pixels(), &frames).unwrap()
}

/// Acts uniformly at random (seeded), for the baseline.
struct RandomPolicy(std::cell::RefCell<rand::rngs::ChaCha8Rng>);

impl OfflineAgent for RandomPolicy {
    fn update(&mut self, _b: &Batch, _r: &mut dyn Rng) -> Result<Metrics> {
        Ok(Metrics::new())
    }
    fn act(&self, _s: &[f32], _g: &[f32]) -> Result<Action> {
        let mut r = self.0.borrow_mut();
        Action::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0), r.random_range(-1.0..1.0))
    }
    fn save(&self, _d: &Path) -> Result<()> {
        Ok(())
    }
    fn load(&mut self, _d: &Path) -> Result<()> {
        Ok(())
    }
    fn steps(&self) -> u64 {
        0
    }
}

/// How a policy did on the pairs, through the simulator's evaluation harness.
#[derive(Debug)]
struct Outcome {
    /// Arrivals declared within 0.5 m of the goal pose.
    successes: usize,
    /// Mean over episodes of the closest the robot came to the goal, metres.
    closest_m: f64,
    /// Mean S(s_t, g) at the last observation.
    final_similarity: f64,
}

fn outcome(
    agent: &dyn OfflineAgent,
    pairs: &[EvalPair],
    encoder: &JpegRoundTrip<CenteredEncoder<PixelEncoder>>,
) -> Outcome {
    let cfg = eval_config();
    let eps = evaluate(&sim_config(), pairs, &mut encoder.clone(), agent, &cfg, &mut |_, _| {}).unwrap();
    assert_eq!(eps.len(), pairs.len());
    let summary = EvalSummary::of(&eps);
    let successes = eps.iter().filter(|e| e.outcome.success).count();
    assert!((summary.success_rate - successes as f64 / pairs.len() as f64).abs() < 1e-12);
    let mean =
        |f: &dyn Fn(&minav_robots::sim::eval::EpisodeReport) -> f64| eps.iter().map(f).sum::<f64>() / eps.len() as f64;
    Outcome {
        successes,
        closest_m: mean(&|e| e.path.iter().map(|p| p.distance(&e.pair.goal)).fold(f64::INFINITY, f64::min)),
        final_similarity: mean(&|e| f64::from(e.final_similarity)),
    }
}

/// Collects `steps` of pink-uniform noise in the simulator behind the safety layer, seeded.
fn record(dir: &Path, steps: u64, steps_per_episode: u32) -> minav_core::loops::CollectSummary {
    let mut robot = SafetyLayer::new(SimRobot::new(sim_config()).unwrap(), SafetyConfig::default()).unwrap();
    let mut noise = NoiseKind::PinkUniform.build(DimRange::unit(3), steps_per_episode as usize).unwrap();
    let meta = RecordingMeta::new(robot.name(), noise.name(), 5.0, robot.limits());
    let mut writer = RecordingWriter::create(dir, &meta).unwrap();
    let cfg = CollectConfig { total_steps: steps, steps_per_episode, ..CollectConfig::default() };
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
    let s = collect(&mut robot, &mut *noise, &mut writer, &cfg, &mut rng, &mut |_| ControlFlow::Continue(())).unwrap();
    writer.finish().unwrap();
    s
}

fn process(rec: &Path, encoder: &CenteredEncoder<PixelEncoder>, out: &Path, config: ProcessConfig) -> ProcessedDataset {
    let filter = PixelGoalFilter::new(GoalFilterConfig::default()).unwrap();
    let mut encoder = encoder.clone();
    process_recording(rec, &mut encoder, &filter, out, &config, serde_json::Value::Null, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap()
    .dataset
}

#[test]
fn processing_keeps_the_chosen_action_of_every_record() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    record(&rec, 600, 300);
    let records: Vec<_> = RecordingReader::open(&rec).unwrap().records().map(|r| r.unwrap()).collect();
    let stopped = records.iter().filter(|r| r.commanded != r.executed).count();
    assert!(stopped > 0, "the safety layer never acted in 600 steps");
    let encoder = fitted_encoder(&rec);
    let mut by_source = Vec::new();
    for (name, source) in [("executed", ActionSource::Executed), ("commanded", ActionSource::Commanded)] {
        let out = dir.path().join(name);
        let ds = process(&rec, &encoder, &out, ProcessConfig { actions: source, ..ProcessConfig::default() });
        assert_eq!(ds.meta.actions, source);
        let reloaded = ProcessedDataset::load(&out).unwrap();
        assert_eq!(reloaded.meta.actions, source);
        for (i, r) in records.iter().enumerate() {
            let want = if source == ActionSource::Commanded { r.commanded } else { r.executed };
            assert_eq!(reloaded.actions.row(i).to_vec(), want.to_array().to_vec(), "{name}, record {i}");
        }
        by_source.push(reloaded);
    }
    // Only the actions differ, at exactly the records the safety layer changed.
    let (executed, commanded) = (&by_source[0], &by_source[1]);
    assert_eq!(executed.embeddings, commanded.embeddings);
    assert_eq!(executed.episode_starts, commanded.episode_starts);
    let differ = (0..records.len()).filter(|&i| executed.actions.row(i) != commanded.actions.row(i)).count();
    assert_eq!(differ, stopped);
}

fn eval_config() -> EvalConfig {
    EvalConfig {
        episodes: 12,
        seed: 9,
        min_path_m: 0.8,
        max_path_m: 2.0,
        navigate: NavigateConfig { max_steps: 60, ..NavigateConfig::default() },
        ..EvalConfig::default()
    }
}

#[test]
fn a_miniature_pipeline_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, processed, run) = (dir.path().join("rec"), dir.path().join("processed"), dir.path().join("run"));

    // Collect: 10 simulated minutes of pink-uniform noise.
    let s = record(&rec, 3000, 500);
    assert_eq!((s.steps, s.episodes), (3000, 6));
    assert_eq!(RecordingReader::open(&rec).unwrap().summary().unwrap().records, 3000);

    // Process.
    let encoder = fitted_encoder(&rec);
    let ds = process(&rec, &encoder, &processed, ProcessConfig::default());
    assert_eq!(ds, ProcessedDataset::load(&processed).unwrap());
    assert_eq!((ds.len(), ds.dim(), ds.meta.episodes), (3000, 192, 6));

    // Train, with checkpoints.
    let tcfg = TrainConfig {
        steps: 1500,
        batch_size: 128,
        checkpoint_every: 500,
        log_every: 100,
        seed: 2,
        agent: Td3BcConfig { hidden: 64, alpha: 30.0, seed: 3, ..Td3BcConfig::default() },
        ..TrainConfig::default()
    };
    let summary = train(&ds, &run, &tcfg, &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(summary.steps, 1500);
    let checkpoints: Vec<_> = list_checkpoints(&run).unwrap().into_iter().map(|c| c.1).collect();
    assert_eq!(checkpoints.len(), 3);

    // Select with FQE.
    let sampler = HindsightGoalSampler::new(tcfg.hindsight).unwrap();
    let batches = BatchSampler::new(&ds, &sampler, tcfg.reward).unwrap();
    let fqe = FqeConfig { hidden: 32, steps: 200, batch_size: 64, eval_pairs: 32, ..FqeConfig::default() };
    let ranking = select(
        &checkpoints,
        &mut |d| Ok(Box::new(minav_rl::checkpoint::load(d, None)?) as Box<dyn OfflineAgent>),
        &batches,
        &fqe,
        Some(&run.join("ranking.json")),
        &mut |_, _, _| {},
    )
    .unwrap();
    assert_eq!(ranking.ranking.len(), 3);
    assert!(ranking.ranking.windows(2).all(|w| w[0].score >= w[1].score));
    assert!(run.join("ranking.json").exists());

    // Navigate to image goals 0.8 to 2.0 m away, the chosen policy against a random one, the
    // live views and goal photos encoded as the recording stored its frames.
    let quality = ds.meta.codec.and_then(|c| c.round_trip_quality());
    assert_eq!(quality, Some(CollectConfig::default().jpeg_quality), "{:?}", ds.meta.codec);
    let encoder = JpegRoundTrip::new(encoder, quality.unwrap()).unwrap();
    let chosen = minav_rl::checkpoint::load(&ranking.ranking[0].checkpoint, None).unwrap();
    let pairs = sample_pairs(&SimRobot::new(sim_config()).unwrap(), &eval_config()).unwrap();
    let trained = outcome(&chosen, &pairs, &encoder);
    let random =
        outcome(&RandomPolicy(std::cell::RefCell::new(rand::rngs::ChaCha8Rng::seed_from_u64(4))), &pairs, &encoder);
    eprintln!("miniature pipeline: trained {trained:?}, random {random:?}");
    // The trained policy beats the random one on the same goals: at least as many arrivals, a
    // closer approach to the goal, and a view more like the goal's at the end. (At this scale
    // both arrive rarely: 1 and 0 of 12 when this was written; see docs/results.md for why.)
    assert!(trained.successes >= random.successes, "{trained:?} vs {random:?}");
    assert!(trained.closest_m < random.closest_m, "{trained:?} vs {random:?}");
    assert!(trained.final_similarity > random.final_similarity, "{trained:?} vs {random:?}");
}
