//! Your own encoder in minav's pipeline: an `Encoder` written here (hue and brightness
//! histograms of vertical bands of the image), checked with minav's conformance kit, then used
//! exactly where DINOv3 or the pixel encoder would be: process a recording, train TD3+BC,
//! evaluate in the simulator.
//!
//! ```text
//! cargo run --release -p minav-examples --example custom_encoder -- --out custom-encoder/ [--minutes 20 --steps 5000]
//! ```

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use clap::Parser;
use minav_core::process::{ProcessConfig, process_recording};
use minav_core::{Encoder, GoalFilterConfig, PixelGoalFilter, RgbImage};
use minav_rl::recipe::Recipe;
use minav_rl::{Td3BcConfig, TrainConfig};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::{EvalConfig, EvalSummary, evaluate, sample_pairs};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use ndarray::Array2;

/// Histograms of hue (12 bins, weighted by saturation) and brightness (4 bins) in each of
/// `bands` vertical bands: where which colours are, left to right, ignoring fine texture.
#[derive(Debug, Clone)]
struct BandHistogramEncoder {
    bands: usize,
}

const HUE_BINS: usize = 12;
const VALUE_BINS: usize = 4;

impl BandHistogramEncoder {
    fn encode_one(&self, image: &RgbImage, out: &mut [f32]) {
        let (w, h) = (image.width() as usize, image.height() as usize);
        let per_band = HUE_BINS + VALUE_BINS;
        for y in 0..h {
            for x in 0..w {
                let [r, g, b] = image.pixel(x as u32, y as u32).map(|c| f32::from(c) / 255.0);
                let (max, min) = (r.max(g).max(b), r.min(g).min(b));
                let sat = if max > 0.0 { (max - min) / max } else { 0.0 };
                let hue = if max == min {
                    0.0
                } else if max == r {
                    ((g - b) / (max - min)).rem_euclid(6.0)
                } else if max == g {
                    (b - r) / (max - min) + 2.0
                } else {
                    (r - g) / (max - min) + 4.0
                } / 6.0;
                let band = (x * self.bands / w) * per_band;
                out[band + ((hue * HUE_BINS as f32) as usize).min(HUE_BINS - 1)] += sat;
                out[band + HUE_BINS + ((max * VALUE_BINS as f32) as usize).min(VALUE_BINS - 1)] += 1.0;
            }
        }
        // Unit length, so cosine similarity compares layouts, not image sizes.
        let norm = out.iter().map(|v| v * v).sum::<f32>().sqrt().max(f32::MIN_POSITIVE);
        out.iter_mut().for_each(|v| *v /= norm);
    }
}

impl Encoder for BandHistogramEncoder {
    fn dim(&self) -> usize {
        self.bands * (HUE_BINS + VALUE_BINS)
    }

    fn identity(&self) -> String {
        format!("band-histogram-{}", self.bands)
    }

    fn encode(&mut self, images: &[RgbImage]) -> minav_core::Result<Array2<f32>> {
        let mut out = Array2::zeros((images.len(), self.dim()));
        for (image, mut row) in images.iter().zip(out.rows_mut()) {
            self.encode_one(image, row.as_slice_mut().expect("standard layout"));
        }
        Ok(out)
    }
}

#[derive(Parser, Debug)]
#[command(about = "A user-written encoder in the minav pipeline, on the simulator")]
struct Args {
    /// Output directory (recording, processed, run).
    #[arg(long, default_value = "custom-encoder")]
    out: PathBuf,
    /// Simulated collection time, minutes.
    #[arg(long, default_value_t = 20.0)]
    minutes: f64,
    /// TD3+BC updates.
    #[arg(long, default_value_t = 5000)]
    steps: u64,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 20)]
    episodes: u32,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.minutes.is_finite() && args.minutes > 0.0) {
        anyhow::bail!("--minutes must be a positive number, got {}", args.minutes);
    }
    let sim_config = SimConfig {
        camera: CameraConfig { width: 64, height: 64, ..CameraConfig::default() },
        seed: 1,
        ..SimConfig::default()
    };
    let mut encoder = BandHistogramEncoder { bands: 8 };

    // 1. The conformance kit: the same checks minav's own encoders pass.
    let sim = SimRobot::new(sim_config.clone())?;
    let views: Vec<RgbImage> = (0..6).map(|i| sim.render(&minav_core::Pose2::new(2.5, 2.5, f64::from(i)))).collect();
    minav_core::testing::check_encoder(&mut encoder, &views).map_err(|v| anyhow!("{v}"))?;
    println!("{}: d = {}, passes minav_core::testing::check_encoder", encoder.identity(), encoder.dim());

    // 2. Collect, then process with it.
    let rec = args.out.join("recording");
    collect_sim(&rec, &sim_config, &Recipe { minutes: args.minutes, ..Recipe::quickstart() })?;
    let filter = PixelGoalFilter::new(GoalFilterConfig::default())?;
    let stage_config = serde_json::json!({"encoder": encoder.identity()});
    let ds = process_recording(
        &rec,
        &mut encoder,
        &filter,
        &args.out.join("processed"),
        &ProcessConfig::default(),
        stage_config,
        &mut |_| ControlFlow::Continue(()),
    )?
    .dataset;
    println!("processed {} frames into d = {} embeddings", ds.len(), ds.dim());

    // 3. Train TD3+BC on its embeddings.
    let config = TrainConfig {
        steps: args.steps,
        checkpoint_every: args.steps,
        agent: Td3BcConfig { hidden: 256, alpha: 30.0, ..Td3BcConfig::default() },
        ..TrainConfig::default()
    };
    let summary = minav_rl::train(&ds, &args.out.join("run"), &config, &mut |p| {
        if p.step % 1000 == 0 {
            eprintln!("train: {}/{} updates", p.step, config.steps);
        }
        ControlFlow::Continue(())
    })?;

    // 4. Drive to image goals, encoded by the same encoder, the live views and goal photos first
    //    through the codec the recording stored its frames with (JPEG at the quality the
    //    dataset's meta records), so that the encoder sees them as it saw the frames.
    let last = summary.checkpoints.last().ok_or_else(|| anyhow!("training wrote no checkpoint"))?;
    let agent = minav_rl::checkpoint::load(last, None)?;
    let eval = EvalConfig { episodes: args.episodes, seed: 1, ..EvalConfig::default() };
    let pairs = sample_pairs(&sim, &eval)?;
    let mut live = minav_encoders::stack::as_stored(Box::new(encoder), ds.meta.codec)?;
    let eps = evaluate(&sim_config, &pairs, &mut live, &agent, &eval, &mut |_, _| {})?;
    let s = EvalSummary::of(&eps);
    println!(
        "{} episodes: success {:.0}%, false arrivals {:.0}%, STL {:.3}",
        s.episodes,
        100.0 * s.success_rate,
        100.0 * s.false_arrival_rate,
        s.stl
    );
    Ok(())
}

/// The recipe's exploration of the simulator behind the safety layer into the recording `rec`
/// (kept when a complete one is already there).
fn collect_sim(rec: &Path, sim_config: &SimConfig, recipe: &Recipe) -> Result<()> {
    let mut robot = SafetyLayer::new(SimRobot::new(sim_config.clone())?, SafetyConfig::default())?;
    let collected = recipe.collect(&mut robot, rec, sim_config.streamer.action_rate_hz, &mut |p| {
        if p.done % 6000 == 0 {
            eprintln!("collect: {}/{} steps", p.done, p.total);
        }
        ControlFlow::Continue(())
    })?;
    match collected {
        Some(s) => println!("collected {} steps in {} episodes into {}", s.steps, s.episodes, rec.display()),
        None => println!("kept the recording in {}", rec.display()),
    }
    Ok(())
}
