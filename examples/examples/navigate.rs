//! Drives the robot to the place a goal photo was taken, with a trained policy, until the view
//! matches the goal (the policy declares arrival) or the step limit; prints the outcome and
//! writes it as JSON.
//!
//! ```text
//! cargo run --release -p minav-examples --example navigate -- --robot sim --layout simple \
//!     --data processed/ --run run/ --goal goal.png [--start 1.5,1.5,0] --out outcome.json
//! # on hardware (the goal photo taken by the same robot's camera):
//! cargo run --release -p minav-examples --example navigate -- --robot go2 --iface eth0 \
//!     --data processed/ --run run/ --goal goal.jpg
//! cargo run --release -p minav-examples --example navigate -- --robot limo --port /dev/ttyTHS1 \
//!     --lidar-port /dev/ydlidar --camera /dev/video0 --data processed/ --run run/ --goal goal.jpg
//! ```
//!
//! `--run` takes the best checkpoint of the run's `ranking.json`; `--checkpoint` names one. The
//! encoder options must be those the dataset was processed with (checked against the dataset).
//! The goal image must have the camera's size. The camera's frames and the goal photo are
//! encoded as the recording stored its frames: through its JPEG codec at its quality, which the
//! processed dataset's `meta.json` records (`codec`), so that they look to the encoder as the
//! frames it was trained on did. Ctrl-C stops the robot at once. On a localized
//! dataset (the quickstart's `localized/`), `--waypoints` guides the policy along the
//! exploration's routes to a far goal, as the quickstart's evaluation does by default.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Parser;
use minav_core::Robot;
use minav_core::localize::store::route_map;
use minav_core::loops::{NavigateConfig, encode_goal, navigate_until};
use minav_core::waypoints::WaypointConfig;
use minav_examples::{EncoderArgs, Policy, PolicyArgs};
use minav_robots::safety::SafetyLayer;
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};

#[derive(Parser, Debug)]
#[command(about = "Drive to an image goal with a trained policy")]
struct Args {
    #[command(flatten)]
    robot: minav_examples::RobotArgs,
    /// The goal photo (PNG or JPEG), taken by the robot's camera.
    #[arg(long)]
    goal: PathBuf,
    #[command(flatten)]
    policy: PolicyArgs,
    #[command(flatten)]
    encoder: EncoderArgs,
    /// Simulator: layout (simple, standard, complex, random:KIND:SEED or a file). Default: the layout the
    /// dataset was recorded in.
    #[arg(long)]
    layout: Option<String>,
    /// Simulator: seed of the world (its textures and lighting). Default: the seed the dataset
    /// was recorded with (`sim_view --world-seed` must match it for the goal photo).
    #[arg(long)]
    world_seed: Option<u64>,
    /// Simulator: start pose x,y,yaw (metres, radians); the layout's start by default.
    #[arg(long)]
    start: Option<String>,
    /// A TOML file with fields of `minav_core::loops::NavigateConfig` (max_steps, [reward]
    /// delta_done, the finishing behaviours' tables); examples/configs/navigate-best.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Drive through waypoints along the exploration's routes (`minav_core::waypoints`): the
    /// policy aims `lookahead_m` along the cheapest route through the places the recording
    /// visited. Needs a localized dataset (`--data`).
    #[arg(long)]
    waypoints: bool,
    /// A TOML file with WaypointConfig fields (cell_m, lookahead_m, heading = "goal" or
    /// "travel", clearance_m, clearance_cost); implies --waypoints.
    #[arg(long)]
    waypoints_config: Option<PathBuf>,
    /// Where the outcome goes (JSON).
    #[arg(long, default_value = "outcome.json")]
    out: PathBuf,
    /// With --recipe, the navigation settings are the recipe's (under --config), and a recipe
    /// with waypoints drives through them (`--recipe quickstart` on the quickstart's
    /// `localized/`).
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let recipe = args.recipe.load()?;
    let base = recipe.as_ref().map(|r| r.navigate).unwrap_or_default();
    let config: NavigateConfig = minav_examples::load_config_over(base, args.config.as_deref())?;
    config.validate()?;
    let safety = args.robot.safety_config()?;
    let goal_image = minav_examples::read_image(&args.goal)?;
    let Policy { checkpoint, agent, mut encoder, meta, arrival, arrival_with } = args.policy.load(&args.encoder)?;
    let recipe_waypoints = recipe.as_ref().and_then(|r| r.waypoints);
    let waypoints = if args.waypoints || args.waypoints_config.is_some() || recipe_waypoints.is_some() {
        let base = recipe_waypoints.unwrap_or_default();
        let w: WaypointConfig = minav_examples::load_config_over(base, args.waypoints_config.as_deref())?;
        w.validate().context("--waypoints-config")?;
        Some(w)
    } else {
        None
    };
    let routes = waypoints.as_ref().map(|w| route_map(&args.policy.data, w).map(Arc::new)).transpose()?;
    let agent = minav_rl::sim::guided(agent, routes.as_ref());
    let robot: Box<dyn Robot> = match args.robot.hardware()? {
        Some(robot) => robot,
        None => {
            let (height, width) = match &args.robot.camera {
                Some(t) => minav_examples::parse_size(t).context("--camera")?,
                None => (goal_image.height(), goal_image.width()),
            };
            let start = args.start.as_deref().map(minav_examples::parse_pose).transpose().context("--start")?;
            let camera = CameraConfig { width, height, ..CameraConfig::default() };
            let (layout, seed) = minav_examples::sim_world(&meta, args.layout.as_deref(), args.world_seed)?;
            Box::new(SimRobot::new(SimConfig { layout, camera, start, seed, ..SimConfig::default() })?)
        }
    };
    let mut robot = SafetyLayer::new(robot, safety)?;
    robot.ensure_ranges()?;
    let (frame, goal_size) = (robot.observe()?.frame, (goal_image.width(), goal_image.height()));
    if (frame.width(), frame.height()) != goal_size {
        let (w, h, goal) = (frame.width(), frame.height(), args.goal.display());
        bail!(
            "{goal} is {goal_size:?}, but the camera gives {w}x{h} frames; take the goal photo with the robot's camera"
        );
    }
    let goal = encode_goal(&mut *encoder, &goal_image).with_context(|| format!("encoding {}", args.goal.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::SeqCst));
    let mut robot = minav_core::robot::Interruptible::new(robot, stop);
    let test = minav_examples::arrival_test(arrival.as_ref().map(|a| &a.1), arrival_with, config.reward.delta_done);
    let outcome = navigate_until(&mut robot, &mut *encoder, &*agent, &goal, &*test, &config)?;
    minav_core::files::write_json(
        &args.out,
        &serde_json::json!({
            "schema": "minav.navigate", "goal": args.goal, "checkpoint": checkpoint, "outcome": outcome,
            "arrival_test": test.describe(), "arrival_head": arrival.as_ref().map(|a| &a.0), "safety": safety,
            "waypoints": waypoints,
        }),
    )?;
    let ended = if outcome.declared_arrival { "arrival declared" } else { "step limit reached" };
    let (steps, time, similarity) = (outcome.steps, outcome.time_s, outcome.final_similarity);
    let arrival = test.describe();
    println!("{ended} after {steps} steps ({time:.1} s), final similarity {similarity:.3} (arrival: {arrival})");
    println!("  wrote {}", args.out.display());
    if let Some(p) = outcome.path.last() {
        println!("  final pose ({:.2}, {:.2}, {:.2} rad)", p.x, p.y, p.yaw);
    }
    Ok(())
}
