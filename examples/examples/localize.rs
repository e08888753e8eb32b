//! Localizes a processed dataset in itself (`minav_core::localize`): every frame's embedding is
//! looked up among the other frames' (those more than `exclude_records` away in recorded
//! order), and replaced by the pose features of the pose read off the nearest ones (by default
//! a local linear fit from their embeddings to their recorded poses; `--fit mean` averages them).
//! The result is a processed dataset of its own, which `train`, `select`, `evaluate` and
//! `navigate` take as any other: its encoder (the base encoder looked up in the map, the base
//! dataset's embeddings at its recorded poses, kept beside it) is rebuilt from the directory.
//! Needs recorded poses (odometry on a robot).
//!
//! Odometry drifts, so before the lookup reads the recorded poses they are made one map by
//! pose-graph optimisation over the odometry and the loop closures the embeddings show
//! (`minav_core::posegraph`): the corrected poses go to `poses-corrected.npy` beside the base
//! dataset's `poses.npy` (which stays as recorded), and the localized dataset, and every stage
//! after it, holds them. `--pose-graph auto` (the default) corrects a robot's recording and a
//! simulator's recorded with `--odometry`, and uses a simulator's exact poses as recorded.
//!
//! ```text
//! cargo run --release -p minav-examples --example localize -- --data processed/ --out localized/
//! cargo run --release -p minav-examples --example localize -- --data processed/ --out localized/ --config l.toml
//! ```
//!
//! The config file is a `LocalizeConfig` in TOML (`neighbours`, `fit`, `ridge`,
//! `exclude_records`, and a `[features]` table of `PoseFeatureConfig`); `--neighbours`, `--fit`
//! and `--exclude-records` override it. Run again with the same dataset and settings, it keeps the localized dataset.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::localize::store::{self, Localized};
use minav_core::localize::{LocalizeConfig, PoseFit};
use minav_core::posegraph::PoseGraphConfig;
use minav_core::processed::ProcessedDataset;

#[derive(Parser, Debug)]
#[command(
    about = "Localize a processed dataset's frames in itself: embeddings become pose features of where each view was taken"
)]
struct Args {
    /// The processed dataset (with `poses.npy`).
    #[arg(long)]
    data: PathBuf,
    /// Where the localized dataset goes (not the base's own directory).
    #[arg(long, default_value = "localized")]
    out: PathBuf,
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
    /// A TOML `LocalizeConfig`, over the recipe's when --recipe is given; its defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Recorded frames per estimate (overrides the config).
    #[arg(long)]
    neighbours: Option<usize>,
    /// How the estimate is read off them: linear (a local linear fit) or mean (overrides the
    /// config).
    #[arg(long, value_parser = parse_fit)]
    fit: Option<PoseFit>,
    /// Records either side of a frame left out when it is looked up (overrides the config).
    #[arg(long)]
    exclude_records: Option<usize>,
    /// Correct the recorded poses by pose-graph optimisation first: auto (when they drift: a
    /// robot's recording, or a simulator's made with --odometry), on, off, or a TOML
    /// `PoseGraphConfig` file (over the recipe's, or its defaults). With --recipe, auto and on
    /// take the recipe's pose graph, none where it has `pose_graph = false`.
    #[arg(long, default_value = "auto")]
    pose_graph: String,
    /// Then look up this many new views at random free poses of the simulated world the
    /// dataset was recorded in (as evaluation goals are drawn), once as the recording stored its
    /// frames (what `evaluate` and `navigate` encode) and once as rendered, and print how far
    /// each lands from where it was taken. 0: none.
    #[arg(long, default_value_t = 0)]
    sim_views: usize,
    /// Seed of those poses.
    #[arg(long, default_value_t = 0)]
    views_seed: u64,
}

fn parse_fit(s: &str) -> std::result::Result<PoseFit, String> {
    match s {
        "linear" => Ok(PoseFit::Linear),
        "mean" => Ok(PoseFit::Mean),
        _ => Err(format!("{s:?}: expected linear or mean")),
    }
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let base = match args.recipe.load()? {
        Some(r) => r.localize.context("--recipe: the recipe does not localize (localize = false)")?,
        None => LocalizeConfig::default(),
    };
    let mut config: LocalizeConfig = minav_examples::load_config_over(base, args.config.as_deref())?;
    config.neighbours = args.neighbours.unwrap_or(config.neighbours);
    config.fit = args.fit.unwrap_or(config.fit);
    config.exclude_records = args.exclude_records.unwrap_or(config.exclude_records);
    config.validate().context("the localizer's settings")?;
    let same = |a: &std::path::Path, b: &std::path::Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same(&args.data, &args.out) {
        anyhow::bail!("--out {} is the base dataset's own directory; name another", args.out.display());
    }
    let base = ProcessedDataset::load(&args.data).with_context(|| format!("loading {}", args.data.display()))?;
    if base.poses.is_none() {
        anyhow::bail!("{} has no poses.npy: localizing needs the recorded poses", args.data.display());
    }
    let base = match pose_graph(&args, &base)? {
        Some(pg) => {
            let started = std::time::Instant::now();
            let corrected = minav_core::posegraph::correct_into(&base, &args.data, &pg)?;
            let kept = if corrected.kept { " (kept)" } else { "" };
            println!("pose graph{kept} in {:.1} s: {}", started.elapsed().as_secs_f64(), corrected.report.summary());
            if let Some(rec) = base.meta.recording().filter(|r| r.join("meta.json").exists()) {
                let [recorded, fixed] = [&base, &corrected.dataset].map(|ds| ds.poses.as_ref().expect("checked"));
                let both = [recorded.view(), fixed.view()];
                if let Some(e) = minav_core::metrics::trajectory_errors(&rec, &both)? {
                    println!("  {}", minav_examples::truth_line(&e[0], &e[1]));
                }
            }
            corrected.dataset
        }
        None => base,
    };
    let started = std::time::Instant::now();
    eprintln!("localizing {} frames among each other (one pass over the map per frame) ...", base.len());
    let Localized { dataset: ds, report, kept } = store::localize_into(&base, &args.data, &args.out, &config)?;
    let (from, to, kept) = (args.data.display(), args.out.display(), if kept { " (kept)" } else { "" });
    println!("localized {from} -> {to}{kept} in {:.1} s", started.elapsed().as_secs_f64());
    println!("  {} frames, encoder {} (d = {})", ds.len(), ds.meta.encoder, ds.dim());
    let (away, neighbours) = (config.exclude_records, config.neighbours);
    println!("  each frame looked up among the frames over {away} records away, {neighbours} neighbours:");
    println!("  {}", report.summary());
    if args.sim_views > 0 {
        new_views(&args)?;
    }
    Ok(())
}

/// The pose graph `--pose-graph` asks for, if any.
fn pose_graph(args: &Args, base: &ProcessedDataset) -> Result<Option<PoseGraphConfig>> {
    let recipe = args.recipe.load()?;
    let of_recipe = match &recipe {
        Some(r) => r.pose_graph.clone(),
        None => Some(PoseGraphConfig::default()),
    };
    let config = match args.pose_graph.as_str() {
        "off" => None,
        "on" => of_recipe,
        "auto" => {
            let rec = base.meta.recording().context("the dataset names no recording: say --pose-graph on or off")?;
            if minav_examples::poses_drift(&rec)? { of_recipe } else { None }
        }
        file => {
            let over = of_recipe.unwrap_or_default();
            Some(minav_examples::load_config_over(over, Some(std::path::Path::new(file))).context("--pose-graph")?)
        }
    };
    if let Some(c) = &config {
        c.validate().context("the pose graph's settings")?;
    }
    Ok(config)
}

/// `--sim-views`: new views of the dataset's simulated world looked up in the localized map,
/// as stored and as rendered.
fn new_views(args: &Args) -> Result<()> {
    use minav_core::processed::FrameCodec;
    use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
    use rand::SeedableRng;
    let meta = minav_core::processed::ProcessedMeta::read(&args.data)?;
    let (layout, seed) =
        minav_examples::sim_world(&meta, None, None).context("--sim-views needs a simulator dataset")?;
    let (height, width) = meta.recorded_frame_size()?;
    let camera = CameraConfig { width, height, ..CameraConfig::default() };
    let sim = SimRobot::new(SimConfig { layout, camera, seed, ..SimConfig::default() })?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(args.views_seed);
    let margin = minav_robots::sim::eval::EvalConfig::default().clearance_m;
    let poses: Vec<minav_core::Pose2> = (0..args.sim_views).map(|_| sim.random_free_pose(&mut rng, margin)).collect();
    let images: Vec<minav_core::RgbImage> = poses.iter().map(|p| sim.render(p)).collect();
    let stored = minav_encoders::stack::stored_codec(&meta);
    let mut seen = vec![(stored, format!("as the recording stored its frames ({})", describe(stored)))];
    if stored.and_then(|c| c.round_trip_quality()).is_some() {
        seen.push((Some(FrameCodec::Raw), "as rendered".to_string()));
    }
    for (codec, how) in seen {
        let mut encoder = minav_encoders::DatasetEncoder::open(&args.out)?.seeing(codec).build_localized()?;
        let estimates = encoder.locate(&images)?;
        let report = minav_core::localize::LocalizationReport::of(&estimates, &poses)?;
        println!("  {} new views at random free poses, {how}: {}", poses.len(), report.summary());
    }
    Ok(())
}

fn describe(codec: Option<minav_core::processed::FrameCodec>) -> String {
    codec.map_or_else(|| "unknown".to_string(), |c| c.to_string())
}
