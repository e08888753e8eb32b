//! Your own learner in minav's pipeline: an `OfflineAgent` written here (a goal-conditioned
//! linear policy, a = tanh(W [s, g] + b), fitted by behaviour cloning on hindsight-relabelled
//! batches), checked with minav's conformance kit, trained by minav-rl's training loop
//! (`train_agent`: checkpoints, log, resume) on its hindsight sampler's batches, reloaded and
//! evaluated in the simulator like a TD3+BC checkpoint.
//!
//! ```text
//! cargo run --release -p minav-examples --example custom_agent -- --out custom-agent/ [--minutes 20 --steps 3000]
//! ```

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use clap::Parser;
use minav_core::{Action, Batch, Error, Metrics, OfflineAgent};
use minav_encoders::DatasetEncoder;
use minav_rl::recipe::Recipe;
use minav_rl::train::{TrainConfig, train_agent};
use minav_rl::{BatchSampler, HindsightConfig, HindsightGoalSampler};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::{EvalConfig, EvalSummary, evaluate, sample_pairs};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// a = tanh(W [s, g] + b), W `[3, n]` row-major, trained by SGD on the mean squared error to the
/// batch's actions with the actor goals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct LinearBc {
    inputs: usize,
    weights: Vec<f32>,
    bias: [f32; 3],
    lr: f32,
    steps: u64,
}

impl LinearBc {
    fn new(state_dim: usize, goal_dim: usize) -> Self {
        let inputs = state_dim + goal_dim;
        Self { inputs, weights: vec![0.0; 3 * inputs], bias: [0.0; 3], lr: 0.05, steps: 0 }
    }

    fn forward(&self, x: impl Iterator<Item = f32> + Clone) -> [f32; 3] {
        let mut out = self.bias;
        for (k, o) in out.iter_mut().enumerate() {
            *o += x.clone().zip(&self.weights[k * self.inputs..]).map(|(a, w)| a * w).sum::<f32>();
        }
        out.map(f32::tanh)
    }
}

impl OfflineAgent for LinearBc {
    fn update(&mut self, batch: &Batch, _rng: &mut dyn Rng) -> minav_core::Result<Metrics> {
        batch.validate()?;
        let (n, sd, gd) = (batch.len(), batch.states.ncols(), batch.actor_goals.ncols());
        if sd + gd != self.inputs {
            return Err(Error::shape("LinearBc inputs", self.inputs, sd + gd));
        }
        let mut grad_w = vec![0.0f32; self.weights.len()];
        let mut grad_b = [0.0f32; 3];
        let mut loss = 0.0f64;
        for i in 0..n {
            let x = batch.states.row(i).iter().chain(batch.actor_goals.row(i).iter()).copied().collect::<Vec<_>>();
            let y = self.forward(x.iter().copied());
            for k in 0..3 {
                let err = y[k] - batch.actions[[i, k]];
                loss += f64::from(err * err);
                let d = 2.0 * err * (1.0 - y[k] * y[k]) / n as f32;
                grad_b[k] += d;
                for (g, &xi) in grad_w[k * self.inputs..(k + 1) * self.inputs].iter_mut().zip(&x) {
                    *g += d * xi;
                }
            }
        }
        for (w, g) in self.weights.iter_mut().zip(&grad_w) {
            *w -= self.lr * g;
        }
        for (b, g) in self.bias.iter_mut().zip(grad_b) {
            *b -= self.lr * g;
        }
        self.steps += 1;
        Ok(Metrics::from([("bc_mse".to_string(), loss / (3 * n) as f64)]))
    }

    fn act(&self, state: &[f32], goal: &[f32]) -> minav_core::Result<Action> {
        if state.len() + goal.len() != self.inputs {
            return Err(Error::shape("LinearBc inputs", self.inputs, state.len() + goal.len()));
        }
        minav_core::error::ensure_finite("LinearBc state", state)?;
        minav_core::error::ensure_finite("LinearBc goal", goal)?;
        Action::from_array(self.forward(state.iter().chain(goal).copied()))
    }

    fn save(&self, dir: &Path) -> minav_core::Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join("linear_bc.json");
        let text = serde_json::to_vec(self).map_err(|e| Error::plugin("serialising LinearBc", e))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
    }

    fn load(&mut self, dir: &Path) -> minav_core::Result<()> {
        let path = dir.join("linear_bc.json");
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let loaded: LinearBc =
            serde_json::from_slice(&bytes).map_err(|e| Error::plugin(path.display().to_string(), e))?;
        if loaded.inputs != self.inputs {
            return Err(Error::shape(format!("{}: inputs", path.display()), self.inputs, loaded.inputs));
        }
        *self = loaded;
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.steps
    }
}

#[derive(Parser, Debug)]
#[command(about = "A user-written agent in the minav pipeline, on the simulator")]
struct Args {
    /// Output directory (recording, processed, agent).
    #[arg(long, default_value = "custom-agent")]
    out: PathBuf,
    /// Simulated collection time, minutes.
    #[arg(long, default_value_t = 20.0)]
    minutes: f64,
    /// Updates.
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 20)]
    episodes: u32,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(args.minutes.is_finite() && args.minutes > 0.0) {
        bail!("--minutes must be a positive number, got {}", args.minutes);
    }
    let camera = CameraConfig { width: 64, height: 64, ..CameraConfig::default() };
    let sim_config = SimConfig { camera, seed: 1, ..SimConfig::default() };

    // 1. Data, with the quickstart recipe's exploration and features: pink noise, strip colour
    //    histograms centred and whitened on the recording.
    let recipe = Recipe { minutes: args.minutes, ..Recipe::quickstart() };
    let (rec, processed) = (args.out.join("recording"), args.out.join("processed"));
    collect_sim(&rec, &sim_config, &recipe)?;
    let ds = recipe.process(&rec, &processed, &mut |_| ControlFlow::Continue(()))?.dataset;

    // 2. Batches from minav-rl's hindsight sampler; the conformance kit on one of them.
    let sampler = HindsightGoalSampler::new(HindsightConfig::default())?;
    let batches = BatchSampler::new(&ds, &sampler, minav_core::RewardConfig::default())?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
    let probe = batches.sample(32, &mut rng)?;
    let (sd, gd) = (probe.states.ncols(), probe.goals.ncols());
    minav_core::testing::check_agent(&mut || Box::new(LinearBc::new(sd, gd)), &probe, 3).map_err(|v| anyhow!("{v}"))?;
    println!("LinearBc over [s, g] of {sd} + {gd}: passes minav_core::testing::check_agent");

    // 3. Train through minav-rl's loop, as the built-in agents are: checkpoints, the log, and
    //    resuming where a stopped run left off. Then reload the last checkpoint.
    let run = args.out.join("run");
    let config =
        TrainConfig { steps: args.steps, checkpoint_every: args.steps, log_every: 500, ..TrainConfig::default() };
    let mut agent = LinearBc::new(sd, gd);
    let mut last = Metrics::new();
    let summary = train_agent(&ds, &sampler, &mut agent, &run, &config, &mut |p| {
        eprintln!("train: {}/{} updates", p.step, p.total);
        last.clone_from(&p.metrics);
        ControlFlow::Continue(())
    })?;
    let dir = summary.checkpoints.last().context("no checkpoint written")?;
    let mut reloaded = LinearBc::new(sd, gd);
    reloaded.load(dir)?;
    let mse = last.get("bc_mse").copied().unwrap_or(f64::NAN);
    println!("trained {} updates (bc_mse {mse:.4}), saved to {}", reloaded.steps(), dir.display());

    // 4. Evaluate like any checkpoint, with the dataset's encoder rebuilt from its directory:
    //    the live views and goal photos through the recording's codec, then the encoder and its
    //    saved fit (as `evaluate` does).
    let sim = SimRobot::new(sim_config.clone())?;
    let eval = EvalConfig { episodes: args.episodes, seed: 1, ..EvalConfig::default() };
    let pairs = sample_pairs(&sim, &eval)?;
    let mut encoder = DatasetEncoder::open(&processed)?.build()?;
    let eps = evaluate(&sim_config, &pairs, &mut *encoder, &reloaded, &eval, &mut |_, _| {})?;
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
