//! Collects an exploration recording: the robot executes exploration noise behind the safety
//! layer, and every step (frame, commanded and executed action, pose, obstacle distance) goes
//! into a recording in minav-core's format.
//!
//! ```text
//! cargo run --release -p minav-examples --example collect -- \
//!     --robot sim --layout simple --minutes 60 --noise pink-uniform --seed 1 --out rec/
//! # on a Go2 (laptop wired at 192.168.123.99/24) or a Limo:
//! cargo run --release -p minav-examples --example collect -- --robot go2 --iface eth0 --minutes 60 --out rec/
//! cargo run --release -p minav-examples --example collect -- --robot limo --port /dev/ttyTHS1 \
//!     --lidar-port /dev/ydlidar --camera /dev/video0 --minutes 60 --out rec/
//! ```
//!
//! `--recipe quickstart` explores as the quickstart does (4 h of pink-uniform noise,
//! `minav_rl::recipe::Recipe`); without it, the method's 1 h. Ctrl-C stops the robot and
//! finishes the recording with the steps so far.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use minav_core::Robot;
use minav_core::recording::RecordingReader;
use minav_noise::NoiseKind;
use minav_robots::safety::SafetyLayer;
use minav_robots::sim::{Grid, OdometryModel, SimConfig, SimRobot, coverage};

#[derive(Parser, Debug)]
#[command(about = "Collect an exploration recording")]
struct Args {
    #[command(flatten)]
    robot: minav_examples::RobotArgs,
    /// Simulator layout: simple, standard, complex, random:rooms:SEED, random:maze:SEED (a
    /// generated one, optionally :ROWSxCOLS) or a layout file.
    #[arg(long, default_value = "simple")]
    layout: String,
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
    /// Collection budget in minutes of robot time (simulated time for the simulator)
    /// [default: 60, or the recipe's].
    #[arg(long)]
    minutes: Option<f64>,
    /// Exploration noise: pink-uniform, pink-gaussian, white-uniform, white-gaussian or ou
    /// [default: pink-uniform, or the recipe's].
    #[arg(long)]
    noise: Option<NoiseKind>,
    /// Steps per episode (one fresh noise sequence each) [default: 2048, or the recipe's].
    #[arg(long)]
    steps_per_episode: Option<u32>,
    /// Action steps per second.
    #[arg(long, default_value_t = 5.0)]
    action_rate_hz: f64,
    /// Simulator: how its odometry errs, the poses the recording stores: exact (the truth),
    /// go2 (legged odometry, about 2.2 m off after a 120 m loop), limo (wheel odometry, about
    /// 5 m), harsh (twice go2), or a TOML file of `minav_robots::sim::OdometryModel` fields.
    /// The recording keeps the true pose beside the odometry, for measuring [default: exact].
    #[arg(long)]
    odometry: Option<String>,
    /// Seed of the noise and the simulator [default: 1, or the recipe's].
    #[arg(long)]
    seed: Option<u64>,
    /// Output recording directory (must not hold a recording yet).
    #[arg(long, default_value = "rec")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    // The recipe's exploration settings, or the method's without one; the options win.
    let base = args.recipe.load()?.unwrap_or_else(minav_rl::recipe::Recipe::method);
    let recipe = minav_rl::recipe::Recipe {
        minutes: args.minutes.unwrap_or(base.minutes),
        noise: args.noise.unwrap_or(base.noise),
        steps_per_episode: args.steps_per_episode.unwrap_or(base.steps_per_episode),
        seed: args.seed.unwrap_or(base.seed),
        ..base
    };
    let (minutes, noise_name, seed) = (recipe.minutes, recipe.noise.as_str(), recipe.seed);
    if !(minutes.is_finite() && minutes > 0.0) {
        bail!("--minutes must be a positive number, got {minutes}");
    }
    let odometry = args.odometry.as_deref().map(OdometryModel::from_arg).transpose().context("--odometry")?;
    // The simulator's grid and robot radius, for measuring how much of the free space was visited.
    let (robot, world): (Box<dyn Robot>, Option<(Grid, f64)>) = match args.robot.hardware()? {
        Some(_) if odometry.is_some() => bail!("--odometry sets the simulator's odometry; a robot has its own"),
        Some(robot) => (robot, None),
        None => {
            let mut cfg = SimConfig {
                layout: args.layout.clone(),
                seed,
                odometry: odometry.unwrap_or_default(),
                ..SimConfig::default()
            };
            if let Some(size) = &args.robot.camera {
                (cfg.camera.height, cfg.camera.width) = minav_examples::parse_size(size).context("--camera")?;
            }
            cfg.streamer.action_rate_hz = args.action_rate_hz;
            let radius_m = cfg.radius_m;
            let sim = SimRobot::new(cfg)?;
            let world = Some((sim.grid().clone(), radius_m));
            (Box::new(sim), world)
        }
    };
    let mut robot = SafetyLayer::new(robot, args.robot.safety_config()?)?;
    robot.ensure_ranges()?;
    let total_steps = recipe.collect_steps(args.action_rate_hz);
    let started = Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::Relaxed));
    let mut progress = minav_examples::Progress::new("collect", total_steps);
    // A drifting simulated odometry is part of what the recording holds.
    let settings = match odometry.filter(|m| !m.is_exact()) {
        Some(m) => serde_json::json!({ "odometry": m }),
        None => serde_json::Value::Null,
    };
    let collected = recipe
        .collect_on(&mut robot, settings, &args.out, args.action_rate_hz, &mut |p| {
            progress.update(p.done);
            // Ctrl-C ends the collection after this step; the robot is stopped and the recording
            // finished as at the end of the budget.
            if stop.load(Ordering::Relaxed) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        })
        .with_context(|| format!("collecting into {}", args.out.display()))?;
    progress.finish();
    let Some(summary) = collected else {
        println!("{} already holds a complete recording of {total_steps} steps; kept", args.out.display());
        return Ok(());
    };
    let wall = started.elapsed().as_secs_f64();
    let s = RecordingReader::open(&args.out)?.summary()?;
    println!("recording {}", args.out.display());
    println!("  robot {}, noise {noise_name}, seed {seed}", robot.name());
    println!(
        "  {} steps in {} episodes, {:.1} min of robot time, collected in {wall:.1} s",
        s.records,
        s.episodes,
        (s.last_timestamp_s - s.first_timestamp_s) / 60.0
    );
    println!(
        "  safety layer changed {} commands ({:.1}%)",
        summary.safety_modified,
        100.0 * summary.safety_modified as f64 / s.records.max(1) as f64
    );
    if let Some((grid, radius_m)) = &world {
        let c = minav_core::metrics::recording_coverage(
            &args.out,
            grid.extent(),
            minav_core::metrics::COVERAGE_BINS_PER_M,
        )?;
        println!("  coverage, normalised entropy ({}): {}", c.bins(), c.summary());
        let samples = coverage::recording_samples(&args.out)?;
        let marks =
            coverage::doubling_hours(samples.last().map_or(0.0, |s| s.0) - samples.first().map_or(0.0, |s| s.0));
        for (what, patch_m) in [("cells", grid.cell_m()), ("patches of a quarter cell", grid.cell_m() / 4.0)] {
            let curve = coverage::coverage_curve(grid, *radius_m, patch_m, &samples, &marks)?;
            let at: Vec<String> =
                curve.iter().map(|c| format!("{:.1}% by {:.2} h", 100.0 * c.fraction(), c.time_s / 3600.0)).collect();
            println!("  free space visited, of {} {what}: {}", curve.first().map_or(0, |c| c.reachable), at.join(", "));
        }
    }
    if let Some(e) = s.trajectory_error_m {
        println!("  recorded poses (odometry) off the truth by {e:.3} m rms over {} records", s.with_true_pose);
    }
    if let Some((w, h)) = s.frame_size {
        println!("  frames {w}x{h} JPEG, {:.1} MB on disk", dir_size(&args.out) as f64 / 1e6);
    }
    Ok(())
}

fn dir_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir).map(|rd| rd.filter_map(|e| e.ok()?.metadata().ok()).map(|m| m.len()).sum()).unwrap_or(0)
}
