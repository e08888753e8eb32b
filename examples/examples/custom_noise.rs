//! Your own exploration noise in minav's pipeline: a `NoiseProcess` written here (a telegraph
//! process: each action component holds one of three levels and jumps to another at random
//! times, so the robot drives one way for a while, then another), checked with minav's
//! conformance kit, then used where pink noise would be: collect in the simulator behind the
//! safety layer, then process, localize, train, select and evaluate with the quickstart's
//! recipe.
//!
//! ```text
//! cargo run --release -p minav-examples --example custom_noise -- --out custom-noise/ [--minutes 60 --steps 10000]
//! ```

use std::ops::ControlFlow::Continue;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Result, anyhow, bail};
use clap::Parser;
use minav_core::localize::store::{localize_into, route_map};
use minav_core::loops::collect_recording;
use minav_core::waypoints::Guided;
use minav_core::{Error, NoiseProcess, OfflineAgent};
use minav_encoders::DatasetEncoder;
use minav_rl::recipe::Recipe;
use minav_rl::run::{Policy, rank_run};
use minav_rl::train::train;
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::{EvalConfig, EvalSummary, evaluate, sample_pairs};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use rand::{Rng, RngExt};

/// Each of the three components holds one of `levels` and, at every step, jumps to a level
/// drawn afresh with probability `switch_prob`: straight runs of about `1 / switch_prob` steps.
#[derive(Debug, Clone)]
struct Telegraph {
    switch_prob: f64,
    levels: [f32; 3],
    state: [f32; 3],
}

impl Telegraph {
    fn new(switch_prob: f64) -> Self {
        Self { switch_prob, levels: [-1.0, 0.0, 1.0], state: [0.0; 3] }
    }

    fn draw(&self, rng: &mut dyn Rng) -> f32 {
        self.levels[rng.random_range(0..self.levels.len())]
    }
}

impl NoiseProcess for Telegraph {
    fn dims(&self) -> usize {
        3
    }

    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> minav_core::Result<()> {
        if out.len() != 3 {
            return Err(Error::shape("telegraph noise sample", 3, out.len()));
        }
        for (state, o) in self.state.iter_mut().zip(out) {
            if rng.random::<f64>() < self.switch_prob {
                *state = self.levels[rng.random_range(0..self.levels.len())];
            }
            *o = *state;
        }
        Ok(())
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> minav_core::Result<()> {
        self.state = [self.draw(rng), self.draw(rng), self.draw(rng)];
        Ok(())
    }

    fn name(&self) -> String {
        format!("telegraph-{}", self.switch_prob)
    }
}

#[derive(Parser, Debug)]
#[command(about = "A user-written exploration noise in the minav pipeline, on the simulator")]
struct Args {
    /// Output directory (recording, processed, localized, run).
    #[arg(long, default_value = "custom-noise")]
    out: PathBuf,
    /// Simulated collection time, minutes.
    #[arg(long, default_value_t = 60.0)]
    minutes: f64,
    /// Probability per step that a component jumps to a new level.
    #[arg(long, default_value_t = 0.1)]
    switch_prob: f64,
    /// Training updates.
    #[arg(long, default_value_t = 10_000)]
    steps: u64,
    /// Evaluation episodes.
    #[arg(long, default_value_t = 20)]
    episodes: u32,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if !(0.0..=1.0).contains(&args.switch_prob) {
        bail!("--switch-prob must lie in [0, 1], got {}", args.switch_prob);
    }
    let mut recipe = Recipe { minutes: args.minutes, ..Recipe::quickstart() };
    recipe.train.steps = args.steps;
    recipe.train.checkpoint_every = args.steps.div_ceil(4).max(1);
    let recipe = recipe.settled()?;

    // 1. The conformance kit: the same checks minav's own noises pass.
    minav_core::testing::check_noise(&mut || Box::new(Telegraph::new(args.switch_prob)), 2000)
        .map_err(|v| anyhow!("{v}"))?;
    println!("{}: passes minav_core::testing::check_noise", Telegraph::new(args.switch_prob).name());

    // 2. Collect with it, behind the safety layer.
    let camera = CameraConfig { width: 64, height: 64, ..CameraConfig::default() };
    let world = SimConfig { camera, seed: recipe.seed, ..SimConfig::default() };
    let (rec, processed, localized, run) =
        (args.out.join("recording"), args.out.join("processed"), args.out.join("localized"), args.out.join("run"));
    let mut robot = SafetyLayer::new(SimRobot::new(world.clone())?, SafetyConfig::default())?;
    let mut noise = Telegraph::new(args.switch_prob);
    let name = noise.name();
    let config = recipe.collect_config(world.streamer.action_rate_hz);
    let made = serde_json::json!({"sim": world, "collect": config, "switch_prob": args.switch_prob});
    let collected = collect_recording(&mut robot, &mut noise, &name, &rec, &config, recipe.seed, made, &mut |p| {
        if p.done % 6000 == 0 {
            eprintln!("collect: {}/{} steps", p.done, p.total);
        }
        Continue(())
    })?;
    match collected {
        Some(s) => println!("collected {} steps ({} stopped by the safety layer)", s.steps, s.safety_modified),
        None => println!("kept the recording in {}", rec.display()),
    }

    // 3. The rest is the quickstart's recipe.
    let base = recipe.process(&rec, &processed, &mut |_| Continue(()))?.dataset;
    let lookup = recipe.localize.as_ref().ok_or_else(|| anyhow!("the quickstart recipe localizes"))?;
    let localized_done = localize_into(&base, &processed, &localized, lookup)?;
    println!("localized: {}", localized_done.report.summary());
    let data = localized_done.dataset;
    train(&data, &run, &recipe.train, &mut |p| {
        eprintln!("train: {}/{} updates", p.step, p.total);
        Continue(())
    })?;
    rank_run(&data, &run, &recipe.fqe, None, false, &mut |_, _| {})?;
    let policy = Policy::best_of(&run, &data.meta)?;
    println!("FQE's choice: {}", policy.checkpoint.display());

    // 4. Evaluate, guided along the exploration's routes as the quickstart is.
    let agent: Box<dyn OfflineAgent> = match &recipe.waypoints {
        Some(w) => Box::new(Guided::new(policy.agent, Arc::new(route_map(&localized, w)?))),
        None => policy.agent,
    };
    let mut encoder = DatasetEncoder::open(&localized)?.build()?;
    let eval =
        EvalConfig { episodes: args.episodes, seed: recipe.seed, navigate: recipe.navigate, ..EvalConfig::default() };
    let pairs = sample_pairs(&SimRobot::new(world.clone())?, &eval)?;
    let eps = evaluate(&world, &pairs, &mut *encoder, &*agent, &eval, &mut |_, _| {})?;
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
