//! Evaluates a policy in the simulator: N seeded (start, goal photo) pairs, the navigate loop
//! behind the safety layer, and `report.json`, `report.md`, `map.png` and `meta.json` in `--out`.
//!
//! ```text
//! cargo run --release -p minav-examples --example evaluate -- --data processed/ --run run/ \
//!     --layout simple --episodes 200 --seed 1 --out eval/
//! ```
//!
//! `--run` takes the best checkpoint of the run's `ranking.json` (from `select`); `--checkpoint`
//! names one instead. The encoder options must be those the dataset was processed with (checked
//! against the dataset). `--config FILE` reads any fields of `EvalConfig` from TOML.
//! `--data quickstart/localized --config examples/configs/evaluate-quickstart.toml` drives a
//! quickstart checkpoint as the quickstart's own evaluation does (its pairs, safety layer and
//! waypoints).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::files::StageMeta;
use minav_core::localize::store::route_map;
use minav_encoders::stack;
use minav_examples::{EncoderArgs, Policy, PolicyArgs};
use minav_rl::sim::Evaluation;
use minav_robots::sim::eval::{EvalConfig, sample_pairs};
use minav_robots::sim::{CameraConfig, OdometryModel, SimConfig, SimRobot};

#[derive(Parser, Debug)]
#[command(about = "Evaluate a policy on image goals in the simulator")]
struct Args {
    #[command(flatten)]
    policy: PolicyArgs,
    #[command(flatten)]
    encoder: EncoderArgs,
    /// Simulator layout: simple, standard, complex, random:rooms:SEED, random:maze:SEED or a
    /// layout file. Default: the layout the
    /// dataset was recorded in.
    #[arg(long)]
    layout: Option<String>,
    /// Seed of the simulated world (its textures and lighting). Default: the seed the dataset
    /// was recorded with, so the policy drives in the world it learned.
    #[arg(long)]
    world_seed: Option<u64>,
    /// Camera size HEIGHTxWIDTH; by default the size of the dataset's recorded frames.
    #[arg(long)]
    camera: Option<String>,
    /// Relative standard deviation of the simulated odometry's displacement per physics step
    /// (`SimConfig::odometry_drift`): what a finish that drives on odometry
    /// (`[navigate.return_to_best]`) meets on a robot. Default 0 (odometry is the truth).
    #[arg(long, default_value_t = 0.0)]
    odometry_drift: f64,
    /// How the simulated odometry errs over an episode (the poses the robot's observations
    /// carry): exact, go2, limo, harsh or a TOML file of `minav_robots::sim::OdometryModel`
    /// fields (see `collect --odometry`) [default: exact].
    #[arg(long)]
    odometry: Option<String>,
    /// Relative standard deviation of the executed velocity per physics step
    /// (`SimConfig::actuation_noise`). Default 0.
    #[arg(long, default_value_t = 0.0)]
    actuation_noise: f64,
    /// Episodes (overrides the config file).
    #[arg(long)]
    episodes: Option<u32>,
    /// Seed of the start/goal pairs (overrides the config file). Default: the world's seed, as
    /// the quickstart's pairs.
    #[arg(long)]
    seed: Option<u64>,
    /// A TOML file with EvalConfig fields.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Guide the policy along the exploration's routes to a far goal, as the quickstart's
    /// evaluation does (`[waypoints]` at its defaults unless the config file sets the table;
    /// `minav_core::waypoints`). Needs a localized dataset (the quickstart's `localized/`).
    #[arg(long)]
    waypoints: bool,
    /// Episodes run at once, each thread with its own encoder and policy (0: one per core).
    /// The report is the same at any count.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Output directory.
    #[arg(long, default_value = "eval")]
    out: PathBuf,
    /// With --recipe, the navigation settings and the waypoints are the recipe's (under the
    /// config file and the options).
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let Policy { checkpoint, meta, arrival, arrival_with, .. } = args.policy.load(&args.encoder)?;
    let live = args.encoder.open_dataset(&args.policy.data)?;
    println!("encoding live images on {}", live.spec().map_or(minav_core::ComputeDevice::Cpu, |s| s.device()));
    let (layout, world_seed) = minav_examples::sim_world(&meta, args.layout.as_deref(), args.world_seed)?;
    // The pairs' seed defaults to the world's, as in the quickstart (one seed for everything),
    // so that evaluating a quickstart's checkpoint drives the quickstart's pairs.
    let mut defaults = EvalConfig { seed: world_seed, ..EvalConfig::default() };
    if let Some(r) = args.recipe.load()? {
        (defaults.navigate, defaults.waypoints) = (r.navigate, r.waypoints);
    }
    let mut config: EvalConfig = minav_examples::load_config_over(defaults, args.config.as_deref())?;
    (config.episodes, config.seed) = (args.episodes.unwrap_or(config.episodes), args.seed.unwrap_or(config.seed));
    if args.waypoints && config.waypoints.is_none() {
        config.waypoints = Some(minav_core::waypoints::WaypointConfig::default());
    }
    config.validate()?;
    let (height, width) = match &args.camera {
        Some(text) => minav_examples::parse_size(text).context("--camera")?,
        None => meta.recorded_frame_size().context("pass --camera HEIGHTxWIDTH")?,
    };
    let camera = CameraConfig { width, height, ..CameraConfig::default() };
    let sim_config = SimConfig {
        layout: layout.clone(),
        camera,
        seed: world_seed,
        odometry_drift: args.odometry_drift,
        odometry: args
            .odometry
            .as_deref()
            .map(OdometryModel::from_arg)
            .transpose()
            .context("--odometry")?
            .unwrap_or_default(),
        actuation_noise: args.actuation_noise,
        ..SimConfig::default()
    };
    let sim = SimRobot::new(sim_config.clone())?;
    let pairs = sample_pairs(&sim, &config)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = std::sync::Mutex::new(minav_examples::Progress::new("evaluate", pairs.len() as u64));
    let test =
        minav_examples::arrival_test(arrival.as_ref().map(|a| &a.1), arrival_with, config.navigate.reward.delta_done);
    let routes = config.waypoints.as_ref().map(|w| route_map(&args.policy.data, w).map(Arc::new)).transpose()?;
    let codec = config.live_images.codec(stack::stored_codec(&meta));
    // Each thread's own encoder: the dataset's, as loaded above.
    let encoder = || -> minav_core::Result<Box<dyn minav_core::Encoder>> {
        let open = args.encoder.open_dataset(&args.policy.data);
        open.map_err(|e| minav_core::Error::plugin("building an evaluation thread's encoder", e))?.seeing(codec).build()
    };
    let (world, threads) = (&sim_config, args.threads);
    let evaluation =
        Evaluation { world, pairs: &pairs, config: &config, arrival: &*test, routes, encoder: &encoder, threads };
    let episodes = evaluation.run(&checkpoint, &|i, _| minav_examples::lock(&bar).update(i as u64))?;
    minav_examples::lock(&bar).finish();
    let title = format!("minav evaluation: {} on layout {}", checkpoint.display(), sim.config().layout);
    let extra = serde_json::json!({
        "checkpoint": checkpoint, "encoder": meta.encoder, "arrival_test": test.describe(),
        "arrival_head": arrival.as_ref().map(|a| &a.0),
    });
    let summary = minav_rl::sim::write_report(&args.out, &sim, &title, &episodes, &config, extra, "")?;
    let mut inputs = vec![args.policy.data.join("meta.json"), checkpoint.join("agent.json")];
    inputs.extend(arrival.as_ref().map(|a| a.0.join("model.safetensors")));
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).filter(|p| p.exists()).collect();
    let stage_config = serde_json::json!({
        "eval": config, "layout": layout, "world_seed": world_seed, "camera": [height, width], "encoder": args.encoder.to_json(),
        "odometry_drift": args.odometry_drift, "odometry": sim_config.odometry, "actuation_noise": args.actuation_noise,
        "checkpoint": checkpoint, "arrival_head": arrival.as_ref().map(|a| &a.0), "arrival_test": test.describe(),
        "live_images_through": codec.and_then(|c| c.round_trip_quality()).map(|q| format!("jpeg-{q}")),
    });
    StageMeta::new("evaluate", &stage_config, &inputs)?.write(&args.out)?;
    let (n, layout) = (summary.episodes, &sim.config().layout);
    println!("{}: {n} episodes on {layout} (world seed {world_seed})", args.out.display());
    let (success, false_arrivals) = (100.0 * summary.success_rate, 100.0 * summary.false_arrival_rate);
    let (time, stl) = (summary.mean_time_s, summary.stl);
    println!("  success {success:.1}%, false arrivals {false_arrivals:.1}%, mean time {time:.1} s, STL {stl:.3}");
    println!("  {}; arrival: {}", summary.timeouts, test.describe());
    println!("  live views and goal photos encoded {}", stack::describe_live(codec));
    Ok(())
}
