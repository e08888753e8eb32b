//! Turns a recording into a processed dataset: every frame through an encoder and the goal
//! filter. Resumable: run it again after an interruption and it continues where it stopped; run
//! it again after it finished, with the same recording (by content), encoder and goal filter,
//! and it loads the dataset instead of encoding again. `--recipe quickstart` encodes as the
//! quickstart does (strip colour histograms fitted on 2000 frames and whitened onto 64
//! components; `minav_rl::recipe::Recipe`); options given win over the recipe.
//!
//! ```text
//! cargo run --release -p minav-examples --example process -- --recording rec/ --encoder pixel --out processed/
//! cargo run --release -p minav-examples --example process -- --recording rec/ --encoder dinov3 \\
//!     --dinov3-dir dinov3-vits16-pretrain-lvd1689m/ --out processed/
//! ```

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Result, bail};
use clap::Parser;
use minav_core::processed::ActionSource;
use minav_core::{GoalFilter, GoalFilterConfig, PatchGoalFilter, PixelGoalFilter};
use minav_encoders::{WhiteningConfig, stack};
use minav_rl::recipe::Recipe;

#[derive(Parser, Debug)]
#[command(about = "Encode a recording into a processed dataset")]
struct Args {
    /// The recording directory.
    #[arg(long)]
    recording: PathBuf,
    #[command(flatten)]
    encoder: minav_examples::EncoderArgs,
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
    /// The goal filter: auto (patch tokens when the encoder gives them, else pixels), pixel or patch.
    #[arg(long, default_value = "auto")]
    goal_filter: String,
    /// Fit the encoder to up to this many evenly spaced frames of the recording: subtract their
    /// mean embedding and L2-normalise again (`minav_encoders::CenteredEncoder`), saved as
    /// `encoder_mean.npy` beside the dataset; 0 turns it off. Recommended for the weight-free
    /// encoders (histogram, pixel), whose raw embeddings are all alike [default: 0, or the
    /// recipe's].
    #[arg(long, alias = "center-frames")]
    fit_frames: Option<usize>,
    /// With a fit: also PCA-whiten onto this many components (the embedding dimension becomes
    /// K; `minav_encoders::WhitenedEncoder`), saved as `encoder_projection.npy` [default: none,
    /// or the recipe's].
    #[arg(long)]
    whiten: Option<usize>,
    /// Goal filter threshold delta_ssd.
    #[arg(long, default_value_t = 0.02)]
    ssd_threshold: f32,
    /// Frames per resumable chunk [default: 512, or the recipe's].
    #[arg(long)]
    chunk_frames: Option<usize>,
    /// Which action of each record to train on: `commanded` (before the safety layer) or
    /// `executed` (after it) [default: executed, or the recipe's]. See
    /// `minav_core::processed::ActionSource`.
    #[arg(long, value_parser = ["commanded", "executed"])]
    actions: Option<String>,
    /// Output directory.
    #[arg(long, default_value = "processed")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let given = args.recipe.load()?;
    // The recipe's processing with the options over it; without one, the options alone.
    let mut recipe = given.clone().unwrap_or_else(|| Recipe { fit_frames: 0, whitening: None, ..Recipe::method() });
    if given.is_none() || args.encoder.encoder.is_some() {
        recipe.encoder = args.encoder.spec()?;
    }
    recipe.fit_frames = args.fit_frames.unwrap_or(recipe.fit_frames);
    if let Some(components) = args.whiten {
        recipe.whitening = Some(WhiteningConfig { components, ..WhiteningConfig::default() });
    }
    let (fit_frames, whiten) = (recipe.fit_frames, recipe.whitening);
    if whiten.is_some() && fit_frames == 0 {
        bail!("--whiten needs a fit: give --fit-frames N as well");
    }
    recipe.process.chunk_frames = args.chunk_frames.unwrap_or(recipe.process.chunk_frames);
    match args.actions.as_deref() {
        Some("commanded") => recipe.process.actions = ActionSource::Commanded,
        Some(_) => recipe.process.actions = ActionSource::Executed,
        None => {}
    }
    if fit_frames == 0 && given.is_none() && matches!(args.encoder.name(), "histogram" | "pixel") {
        eprintln!(
            "note: raw {} embeddings of far-apart views are alike (`inspect --alias` measures it); \
             --fit-frames 2000 centres them, and --whiten 64 whitens them as the quickstart does",
            args.encoder.name()
        );
    }
    let threshold = GoalFilterConfig { threshold: args.ssd_threshold };
    let filter: Box<dyn GoalFilter> = match (args.goal_filter.as_str(), recipe.encoder.gives_patches()) {
        ("auto", true) | ("patch", true) => Box::new(PatchGoalFilter::new(threshold)?),
        ("patch", false) => bail!("--goal-filter patch: encoder {} gives no patch tokens", args.encoder.name()),
        ("auto", false) | ("pixel", _) => Box::new(PixelGoalFilter::new(threshold)?),
        (other, _) => bail!("--goal-filter {other}: expected auto, pixel or patch"),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::SeqCst));
    let mut progress = minav_examples::Progress::new("process", 0);
    let done = recipe.process_with(&args.recording, &args.out, &*filter, &mut |p| {
        progress.set_total(p.total);
        progress.update(p.done);
        if stop.load(Ordering::SeqCst) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })?;
    progress.finish();
    let ds = &done.dataset;
    if fit_frames > 0 {
        println!(
            "  encoder fitted on up to {} frames ({}{})",
            fit_frames,
            minav_core::processed::ENCODER_MEAN,
            if whiten.is_some() { format!(", {}", minav_core::processed::ENCODER_PROJECTION) } else { String::new() }
        );
    }
    let valid = ds.valid_goal.iter().filter(|&&v| v).count();
    println!("processed {} -> {}", args.recording.display(), args.out.display());
    println!(
        "  {} frames, {} episodes, encoder {} (d = {}) on {}",
        ds.len(),
        ds.meta.episodes,
        ds.meta.encoder,
        ds.dim(),
        recipe.encoder.device()
    );
    println!("  {}", done.summary());
    println!(
        "  {valid} valid goals ({:.1}%) at delta_ssd {}",
        100.0 * valid as f64 / ds.len().max(1) as f64,
        args.ssd_threshold
    );
    match ds.meta.codec {
        Some(c @ minav_core::processed::FrameCodec::Jpeg { quality: None }) => println!(
            "  frames stored as {c}: navigate and evaluate will encode live images as they come, not as the \
             frames were stored"
        ),
        Some(c) => println!("  frames stored as {c}; live images are encoded {}", stack::describe_live(Some(c))),
        None => {}
    }
    Ok(())
}
