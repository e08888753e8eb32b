use std::ops::ControlFlow::Continue;
use std::path::Path;
use std::sync::Arc;

use minav_core::localize::store::{localize_into, route_map};
use minav_core::loops::{encode_goal, navigate};
use minav_core::waypoints::Guided;
use minav_core::{OfflineAgent, Pose2, Result, Robot};
use minav_encoders::DatasetEncoder;
use minav_rl::recipe::Recipe;
use minav_rl::run::{Policy, rank_run};
use minav_rl::train::train;
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};

fn main() -> Result<()> {
    run(&Recipe::quickstart().settled()?, Path::new("minav-out"))
}

/// Collect, process, correct the poses, localize, train, select and drive to one goal photo with `recipe`.
pub fn run(recipe: &Recipe, out: &Path) -> Result<()> {
    let camera = CameraConfig { width: 64, height: 64, ..CameraConfig::default() };
    let world = SimConfig { camera, seed: recipe.seed, ..SimConfig::default() };
    let safe = |robot| SafetyLayer::new(robot, SafetyConfig::default());
    let (rec, processed, run) = (out.join("rec"), out.join("processed"), out.join("run"));

    let mut robot = safe(SimRobot::new(world.clone())?)?;
    recipe.collect(&mut robot, &rec, world.streamer.action_rate_hz, &mut |_| Continue(()))?;
    let base = recipe.process(&rec, &processed, &mut |_| Continue(()))?.dataset;
    let (base, _) = recipe.correct_poses(base, &processed)?;
    let (data, dir) = match &recipe.localize {
        Some(config) => {
            (localize_into(&base, &processed, &out.join("localized"), config)?.dataset, out.join("localized"))
        }
        None => (base, processed),
    };

    train(&data, &run, &recipe.train, &mut |p| {
        eprintln!("train: {}/{}", p.step, p.total);
        Continue(())
    })?;
    rank_run(&data, &run, &recipe.fqe, None, false, &mut |_, _| {})?;

    let policy = Policy::best_of(&run, &data.meta)?;
    let agent: Box<dyn OfflineAgent> = match &recipe.waypoints {
        Some(w) => Box::new(Guided::new(policy.agent, Arc::new(route_map(&dir, w)?))),
        None => policy.agent,
    };
    let mut encoder = DatasetEncoder::open(&dir)?.build()?;
    let goal_view = SimConfig { start: Some(Pose2::new(3.5, 3.5, 0.0)), ..world.clone() };
    let goal = encode_goal(&mut *encoder, &SimRobot::new(goal_view)?.observe()?.frame)?;
    let mut robot = safe(SimRobot::new(world)?)?;
    let outcome = navigate(&mut robot, &mut *encoder, &*agent, &goal, &recipe.navigate)?;
    println!("arrival declared: {} after {} steps", outcome.declared_arrival, outcome.steps);
    Ok(())
}
