//! Takes goal photos with the robot's own camera, at the camera's size, each with the pose the
//! robot's odometry gave when it was taken: what `navigate --goal` drives to. Drive the robot
//! by its remote (or carry it) to each goal; the program never commands motion.
//!
//! ```text
//! cargo run --release -p minav-examples --example capture_goal -- --robot go2 --iface eth0 --count 3 --out goals/
//! cargo run --release -p minav-examples --example capture_goal -- --robot limo --port /dev/ttyTHS1 \
//!     --lidar-port /dev/ydlidar --camera /dev/video0 --out goals/
//! # in the simulator, at a chosen pose (the camera of the recording, 64x64 for the quickstart):
//! cargo run --release -p minav-examples --example capture_goal -- --camera 64x64 --start 6.5,2.5,1.57 --out goals/
//! ```
//!
//! Each photo is `goal-N.png` beside `goal-N.json` (schema `minav.goal`: the robot, the pose,
//! the time, the nearest obstacle). With `--count` above 1 the program waits for Enter before
//! each photo (`--every-s S` takes them S seconds apart instead).

use std::io::BufRead;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::Robot;
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};

#[derive(Parser, Debug)]
#[command(about = "Take goal photos with the robot's camera")]
struct Args {
    #[command(flatten)]
    robot: minav_examples::RobotArgs,
    /// Simulator: the layout.
    #[arg(long, default_value = "simple")]
    layout: String,
    /// Simulator: the world's seed (the recording's, `collect --seed`).
    #[arg(long, default_value_t = 1)]
    world_seed: u64,
    /// Simulator: the pose x,y,yaw (metres, radians); the layout's start by default.
    #[arg(long)]
    start: Option<String>,
    /// How many photos.
    #[arg(long, default_value_t = 1)]
    count: usize,
    /// Take the photos this many seconds apart instead of waiting for Enter before each.
    #[arg(long)]
    every_s: Option<f64>,
    /// Output directory.
    #[arg(long, default_value = "goals")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    if let Some(s) = args.every_s {
        anyhow::ensure!(s.is_finite() && s >= 0.0, "--every-s must be a number of seconds >= 0, got {s}");
    }
    let mut robot: Box<dyn Robot> = match args.robot.hardware()? {
        Some(robot) => robot,
        None => {
            let size = args.robot.camera.as_deref().unwrap_or("224x224");
            let (height, width) = minav_examples::parse_size(size).context("--camera")?;
            let start = args.start.as_deref().map(minav_examples::parse_pose).transpose().context("--start")?;
            let camera = CameraConfig { width, height, ..CameraConfig::default() };
            let config =
                SimConfig { layout: args.layout.clone(), camera, start, seed: args.world_seed, ..Default::default() };
            Box::new(SimRobot::new(config)?)
        }
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut lines = std::io::stdin().lock().lines();
    for i in 0..args.count {
        match args.every_s {
            _ if args.count == 1 => {}
            Some(s) => {
                let deadline = robot.now_s() + if i == 0 { 0.0 } else { s };
                robot.wait_until(deadline)?;
            }
            None => {
                eprintln!("goal {i}: place the robot, then press Enter");
                if lines.next().transpose()?.is_none() {
                    break;
                }
            }
        }
        let obs = robot.observe().context("observing")?;
        let path = args.out.join(format!("goal-{i}.png"));
        minav_examples::write_png(&path, &obs.frame)?;
        let about = serde_json::json!({
            "schema": "minav.goal", "robot": robot.name(), "image": path.file_name().map(|n| n.to_string_lossy()),
            "size": [obs.frame.width(), obs.frame.height()], "pose": obs.pose, "timestamp_s": obs.timestamp_s,
            "nearest_obstacle_m": obs.nearest_obstacle_m,
        });
        minav_core::files::write_json(&path.with_extension("json"), &about)?;
        let pose = obs.pose.map_or("no pose".into(), |p| format!("pose ({:.2}, {:.2}, {:.2} rad)", p.x, p.y, p.yaw));
        println!("{}: {}x{}, {pose}", path.display(), obs.frame.width(), obs.frame.height());
    }
    // Only a stop: the robot stays standing (a Go2 would lie down on shutdown).
    robot.stop().context("stopping the robot")?;
    Ok(())
}
