//! Renders the simulator's camera at a few poses of a layout into PNG files, with the LiDAR's
//! nearest distance, for looking at the world.
//!
//! ```text
//! cargo run --release -p minav-examples --example sim_view -- --layout standard --out views/
//! cargo run --release -p minav-examples --example sim_view -- --size 64x64 --pose 6.5,2.5,1.57 --out goal/
//! ```
//!
//! `--pose` renders one chosen pose (a goal photo for `navigate`); `--size` must match the
//! camera the policy's data was recorded with (64x64 for `quickstart`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::Robot;
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use rand::SeedableRng;

#[derive(Parser, Debug)]
#[command(about = "Render simulator views to PNG")]
struct Args {
    /// Built-in layout (simple, standard, complex) or a layout file.
    #[arg(long, default_value = "simple")]
    layout: String,
    /// How many random poses.
    #[arg(long, default_value_t = 4)]
    count: usize,
    /// Seed of the world (its textures and lighting): the `--seed` the recording was collected
    /// with (`collect` and `quickstart` default to 1), for goal photos of the world the policy
    /// learned.
    #[arg(long, default_value_t = 1)]
    world_seed: u64,
    /// Seed for the poses.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Camera size HEIGHTxWIDTH.
    #[arg(long, default_value = "224x224")]
    size: String,
    /// Render this pose x,y,yaw (metres, radians) instead of random ones.
    #[arg(long)]
    pose: Option<String>,
    /// Output directory.
    #[arg(long, default_value = "views")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let (height, width) = minav_examples::parse_size(&args.size).context("--size")?;
    let camera = CameraConfig { width, height, ..CameraConfig::default() };
    let mut sim = SimRobot::new(SimConfig {
        layout: args.layout.clone(),
        camera,
        seed: args.world_seed,
        ..SimConfig::default()
    })?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(args.seed);
    let chosen = args.pose.as_deref().map(minav_examples::parse_pose).transpose()?;
    for i in 0..if chosen.is_some() { 1 } else { args.count } {
        let pose = chosen.unwrap_or_else(|| sim.random_free_pose(&mut rng, 0.05));
        sim.set_pose(pose)?;
        let obs = sim.observe()?;
        let path = args.out.join(format!("view-{i}.png"));
        minav_examples::write_png(&path, &obs.frame)?;
        println!(
            "{}: pose ({:.2}, {:.2}, {:.2} rad), nearest obstacle {:.2} m",
            path.display(),
            pose.x,
            pose.y,
            pose.yaw,
            obs.nearest_obstacle_m.unwrap_or(f32::NAN)
        );
    }
    Ok(())
}
