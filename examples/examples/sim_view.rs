//! Renders the simulator's camera at a few poses of a layout into PNG files, with the LiDAR's
//! nearest distance, for looking at the world.
//!
//! ```text
//! cargo run --release -p minav-examples --example sim_view -- --layout standard --out views/
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::Robot;
use minav_robots::sim::{SimConfig, SimRobot};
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
    /// Seed for the poses.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long, default_value = "views")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let mut sim = SimRobot::new(SimConfig { layout: args.layout.clone(), ..SimConfig::default() })?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(args.seed);
    for i in 0..args.count {
        let pose = sim.random_free_pose(&mut rng, 0.05);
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
