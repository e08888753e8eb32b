//! Your own robot in minav's pipeline: a `Robot` written here (a differential-drive base in a
//! walled 5 m room, with a ray-cast camera and exact wheel odometry, on its own simulated
//! clock: the shape of a driver for your hardware), checked with minav's conformance kit, then
//! driven through every stage with the quickstart's recipe: collect behind the safety layer,
//! process, localize, train, select, and drive to a goal photo taken by its own camera.
//!
//! ```text
//! cargo run --release -p minav-examples --example custom_robot -- --out custom-robot/ [--minutes 60 --steps 10000]
//! ```

use std::ops::ControlFlow::Continue;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Result, anyhow};
use clap::Parser;
use minav_core::localize::store::{localize_into, route_map};
use minav_core::loops::{encode_goal, navigate};
use minav_core::waypoints::Guided;
use minav_core::{Action, Observation, OfflineAgent, Pose2, RgbImage, Robot, VelocityLimits};
use minav_encoders::DatasetEncoder;
use minav_rl::recipe::Recipe;
use minav_rl::run::{Policy, rank_run};
use minav_rl::train::train;
use minav_robots::safety::{SafetyConfig, SafetyLayer};

/// The room's side, metres.
const SIDE: f64 = 5.0;

/// A differential-drive base: it cannot move sideways, so the `vy` of every command is dropped
/// (and the executed action says so). Velocities hold until the next command; time passes in
/// `wait_until`, as on hardware that moves while the loop waits.
struct BoxBot {
    pose: Pose2,
    velocity: [f64; 3],
    now_s: f64,
    limits: VelocityLimits,
}

impl BoxBot {
    fn new(pose: Pose2) -> Self {
        Self { pose, velocity: [0.0; 3], now_s: 0.0, limits: VelocityLimits::default() }
    }
}

impl Robot for BoxBot {
    fn observe(&mut self) -> minav_core::Result<Observation> {
        let p = self.pose;
        let nearest = p.x.min(SIDE - p.x).min(p.y).min(SIDE - p.y).max(0.0);
        Ok(Observation {
            pose: Some(p),
            nearest_obstacle_m: Some(nearest as f32),
            ..Observation::new(self.now_s, view(&p))
        })
    }

    fn command(&mut self, action: Action) -> minav_core::Result<Action> {
        let executed = Action::new(action.vx(), 0.0, action.wz())?;
        self.velocity = executed.to_velocity(&self.limits);
        Ok(executed)
    }

    fn stop(&mut self) -> minav_core::Result<()> {
        self.velocity = [0.0; 3];
        Ok(())
    }

    fn limits(&self) -> VelocityLimits {
        self.limits
    }

    fn now_s(&self) -> f64 {
        self.now_s
    }

    fn wait_until(&mut self, t_s: f64) -> minav_core::Result<()> {
        let dt = (t_s - self.now_s).max(0.0);
        let [vx, vy, wz] = self.velocity.map(|v| v * dt);
        let moved = self.pose.compose(&Pose2::new(vx, vy, wz));
        self.pose = Pose2::new(moved.x.clamp(0.05, SIDE - 0.05), moved.y.clamp(0.05, SIDE - 0.05), moved.yaw);
        self.now_s = self.now_s.max(t_s);
        Ok(())
    }

    fn name(&self) -> String {
        "boxbot".into()
    }
}

/// A pinhole camera 90 degrees wide, 48x32: each column's ray is cast to the wall it hits (each
/// wall its own colour, striped every half metre), drawn as tall as it is near.
fn view(pose: &Pose2) -> RgbImage {
    let (w, h) = (48u32, 32u32);
    let mut pixels = Vec::with_capacity((w * h * 3) as usize);
    let columns: Vec<(u32, [u8; 3])> = (0..w)
        .map(|c| {
            let angle = pose.yaw + (0.5 - (f64::from(c) + 0.5) / f64::from(w)) * std::f64::consts::FRAC_PI_2;
            let (dx, dy) = (angle.cos(), angle.sin());
            let to = |wall: f64, from: f64, d: f64| if d.abs() < 1e-9 { f64::INFINITY } else { (wall - from) / d };
            let walls = [
                (to(SIDE, pose.x, dx), [200, 40, 40]),
                (to(0.0, pose.x, dx), [40, 40, 200]),
                (to(SIDE, pose.y, dy), [40, 200, 40]),
                (to(0.0, pose.y, dy), [200, 200, 40]),
            ];
            let (t, colour) =
                walls.into_iter().filter(|h| h.0 > 0.0).min_by(|a, b| a.0.total_cmp(&b.0)).unwrap_or((SIDE, [0, 0, 0]));
            let along = (pose.x + t * dx) + (pose.y + t * dy);
            let shade = if (along * 2.0).floor() as i64 % 2 == 0 { 1.0 } else { 0.6 };
            let half = ((4.0 / t.max(0.1)) as u32).min(h / 2);
            (half, colour.map(|v: u8| (f64::from(v) * shade) as u8))
        })
        .collect();
    for r in 0..h {
        for &(half, colour) in &columns {
            let rgb = if r < h / 2 - half {
                [220, 220, 230]
            } else if r >= h / 2 + half {
                [60, 50, 40]
            } else {
                colour
            };
            pixels.extend_from_slice(&rgb);
        }
    }
    RgbImage::new(w, h, pixels).expect("w * h * 3 bytes")
}

#[derive(Parser, Debug)]
#[command(about = "A user-written robot driven through the minav pipeline")]
struct Args {
    /// Output directory (recording, processed, localized, run).
    #[arg(long, default_value = "custom-robot")]
    out: PathBuf,
    /// Exploration time on the robot's clock, minutes.
    #[arg(long, default_value_t = 60.0)]
    minutes: f64,
    /// Training updates.
    #[arg(long, default_value_t = 10_000)]
    steps: u64,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut recipe = Recipe { minutes: args.minutes, ..Recipe::quickstart() };
    recipe.train.steps = args.steps;
    recipe.train.checkpoint_every = args.steps.div_ceil(4).max(1);
    let recipe = recipe.settled()?;
    let start = Pose2::new(2.5, 2.5, 0.0);

    // 1. The conformance kit: the same checks the simulator, the Go2 and the Limo pass.
    minav_core::testing::check_robot(&mut BoxBot::new(start), 50).map_err(|v| anyhow!("{v}"))?;
    println!("boxbot: passes minav_core::testing::check_robot");

    // 2. Every stage with the quickstart's recipe, behind the safety layer.
    let (rec, processed, localized, run) =
        (args.out.join("recording"), args.out.join("processed"), args.out.join("localized"), args.out.join("run"));
    let rate_hz = recipe.navigate.action_rate_hz;
    let mut robot = SafetyLayer::new(BoxBot::new(start), SafetyConfig::default())?;
    recipe.collect(&mut robot, &rec, rate_hz, &mut |p| {
        if p.done % 6000 == 0 {
            eprintln!("collect: {}/{} steps", p.done, p.total);
        }
        Continue(())
    })?;
    let base = recipe.process(&rec, &processed, &mut |_| Continue(()))?.dataset;
    let lookup = recipe.localize.as_ref().ok_or_else(|| anyhow!("the quickstart recipe localizes"))?;
    let data = localize_into(&base, &processed, &localized, lookup)?.dataset;
    train(&data, &run, &recipe.train, &mut |p| {
        eprintln!("train: {}/{} updates", p.step, p.total);
        Continue(())
    })?;
    rank_run(&data, &run, &recipe.fqe, None, false, &mut |_, _| {})?;

    // 3. A goal photo from the robot's own camera, and the drive there.
    let goal_pose = Pose2::new(4.0, 1.0, std::f64::consts::FRAC_PI_2);
    let policy = Policy::best_of(&run, &data.meta)?;
    let agent: Box<dyn OfflineAgent> = match &recipe.waypoints {
        Some(w) => Box::new(Guided::new(policy.agent, Arc::new(route_map(&localized, w)?))),
        None => policy.agent,
    };
    let mut encoder = DatasetEncoder::open(&localized)?.build()?;
    let goal = encode_goal(&mut *encoder, &BoxBot::new(goal_pose).observe()?.frame)?;
    let mut robot = SafetyLayer::new(BoxBot::new(Pose2::new(1.0, 4.0, 0.0)), SafetyConfig::default())?;
    let outcome = navigate(&mut robot, &mut *encoder, &*agent, &goal, &recipe.navigate)?;
    let end = outcome.path.last().copied().unwrap_or(start);
    println!(
        "{} after {} steps; ended {:.2} m from the goal",
        if outcome.declared_arrival { "arrival declared" } else { "step limit reached" },
        outcome.steps,
        end.distance(&goal_pose)
    );
    Ok(())
}
