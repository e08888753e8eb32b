//! Your own hindsight relabelling in minav's pipeline: a `GoalSampler` written here (goals a
//! bounded number of steps ahead in the same episode, and for the critic sometimes any frame,
//! as negatives), checked with minav's conformance kit, then used where minav-rl's hindsight
//! sampler would be: TD3+BC trained on its goals by minav-rl's training loop (`train_agent`:
//! checkpoints, log, resume) on data made with the paper's method recipe, and evaluated in the
//! simulator.
//!
//! ```text
//! cargo run --release -p minav-examples --example custom_goal_sampler -- --out custom-goals/ [--minutes 60 --steps 20000]
//! ```

use std::ops::ControlFlow::Continue;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use minav_core::{DatasetIndex, Error, GoalRole, GoalSampler};
use minav_encoders::DatasetEncoder;
use minav_rl::recipe::Recipe;
use minav_rl::train::train_agent;
use minav_rl::{Normalizer, Td3Bc};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::{EvalConfig, EvalSummary, evaluate, sample_pairs};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use rand::{Rng, RngExt};

/// Goals uniformly 1 to `horizon` steps ahead in the transition's episode (the valid ones; the
/// episode's last valid goal when none lies that near), and for the critic, with probability
/// `random`, any valid goal of the dataset.
#[derive(Debug, Clone, Copy)]
struct WithinHorizon {
    horizon: usize,
    random: f64,
}

impl GoalSampler for WithinHorizon {
    fn sample_goal(
        &self,
        index: usize,
        role: GoalRole,
        data: &DatasetIndex,
        rng: &mut dyn Rng,
    ) -> minav_core::Result<usize> {
        let valid = data.valid_goals();
        if valid.is_empty() {
            return Err(Error::Inconsistent {
                path: PathBuf::new(),
                field: "valid_goal".into(),
                reason: "the dataset has no valid goal".into(),
            });
        }
        if role == GoalRole::Critic && rng.random::<f64>() < self.random {
            return Ok(valid[rng.random_range(0..valid.len())]);
        }
        let end = data.episode_bounds(index).end.min(index + 1 + self.horizon);
        let ahead: Vec<usize> = (index + 1..end).filter(|&i| data.is_valid_goal(i)).collect();
        if let Some(&goal) = (!ahead.is_empty()).then(|| &ahead[rng.random_range(0..ahead.len())]) {
            return Ok(goal);
        }
        // None that near: the episode's last valid goal, else any.
        let in_episode = data.episode_bounds(index).rev().find(|&i| data.is_valid_goal(i));
        Ok(in_episode.unwrap_or_else(|| valid[rng.random_range(0..valid.len())]))
    }
}

#[derive(Parser, Debug)]
#[command(about = "A user-written goal sampler in the minav pipeline, on the simulator")]
struct Args {
    /// Output directory (recording, processed, run).
    #[arg(long, default_value = "custom-goals")]
    out: PathBuf,
    /// Simulated collection time, minutes.
    #[arg(long, default_value_t = 60.0)]
    minutes: f64,
    /// Goals at most this many steps ahead.
    #[arg(long, default_value_t = 50)]
    horizon: usize,
    /// Training updates.
    #[arg(long, default_value_t = 20_000)]
    steps: u64,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 20)]
    episodes: u32,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut recipe = Recipe { minutes: args.minutes, ..Recipe::method() };
    recipe.train.steps = args.steps;
    recipe.train.checkpoint_every = args.steps;
    let recipe = recipe.settled()?;
    let sampler = WithinHorizon { horizon: args.horizon.max(1), random: 0.3 };

    // 1. Data with the method's recipe: pink noise, whitened strip colour histograms.
    let camera = CameraConfig { width: 64, height: 64, ..CameraConfig::default() };
    let world = SimConfig { camera, seed: recipe.seed, ..SimConfig::default() };
    let (rec, processed, run) = (args.out.join("recording"), args.out.join("processed"), args.out.join("run"));
    let mut robot = SafetyLayer::new(SimRobot::new(world.clone())?, SafetyConfig::default())?;
    recipe.collect(&mut robot, &rec, world.streamer.action_rate_hz, &mut |p| {
        if p.done % 6000 == 0 {
            eprintln!("collect: {}/{} steps", p.done, p.total);
        }
        Continue(())
    })?;
    let data = recipe.process(&rec, &processed, &mut |_| Continue(()))?.dataset;

    // 2. The conformance kit on the dataset's own index.
    minav_core::testing::check_goal_sampler(&sampler, &data.index()?, 2000).map_err(|v| anyhow!("{v}"))?;
    println!("goals within {} steps: pass minav_core::testing::check_goal_sampler", sampler.horizon);

    // 3. TD3+BC on its goals, through minav-rl's training loop.
    let mut agent = Td3Bc::new(recipe.train.agent, Normalizer::fit(data.embeddings.view())?)?;
    let summary = train_agent(&data, &sampler, &mut agent, &run, &recipe.train, &mut |p| {
        eprintln!("train: {}/{} updates", p.step, p.total);
        Continue(())
    })?;
    let last = summary.checkpoints.last().context("training wrote no checkpoint")?;
    println!("trained {} updates; last checkpoint {}", summary.steps, last.display());

    // 4. Evaluate the last checkpoint with the dataset's encoder.
    let policy = minav_rl::run::Policy::load(last, &data.meta)?;
    let mut encoder = DatasetEncoder::open(&processed)?.build()?;
    let eval = EvalConfig { episodes: args.episodes, seed: recipe.seed, ..EvalConfig::default() };
    let pairs = sample_pairs(&SimRobot::new(world.clone())?, &eval)?;
    let eps = evaluate(&world, &pairs, &mut *encoder, &*policy.agent, &eval, &mut |_, _| {})?;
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
