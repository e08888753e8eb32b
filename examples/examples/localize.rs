//! Localizes a processed dataset in itself (`minav_core::localize`): every frame's embedding is
//! looked up among the other frames' (those more than `exclude_records` away in recorded
//! order), and replaced by the pose features of the pose read off the nearest ones (by default
//! a local linear fit from their embeddings to their recorded poses; `--fit mean` averages them).
//! The result is a processed dataset of its own, which `train`, `select`, `evaluate` and
//! `navigate` take as any other: its encoder (the base encoder looked up in the map, the base
//! dataset's embeddings at its recorded poses, kept beside it) is rebuilt from the directory.
//! Needs recorded poses (odometry on a robot).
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
