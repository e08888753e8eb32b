//! Trains TD3+BC (or GCIVL, `algorithm = "gcivl"` in the config) on a processed dataset: checkpoints under `OUT/checkpoints/`, metrics in
//! `OUT/metrics.jsonl`. Ctrl-C stops with a final checkpoint; running again resumes.
//!
//! ```text
//! cargo run --release -p minav-examples --example train -- --data processed/ --out run/ --steps 100000 --seed 1 [--config train.toml]
//! ```
//!
//! `--recipe quickstart` trains as the quickstart does (GCIVL with a critic on the poses;
//! `minav_rl::recipe::Recipe`); `train.toml` holds any fields of `minav_rl::TrainConfig` over
//! the recipe's or the defaults (unknown keys are errors), e.g.
//! `batch_size = 256` and `[agent]` `alpha = 2.5`, or `algorithm = "gcivl"` and `[gcivl]`
//! `extraction = "ddpg-bc"`; command-line `--steps` and `--seed` win.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::processed::ProcessedDataset;
use minav_rl::{TrainConfig, train};

#[derive(Parser, Debug)]
#[command(about = "Train TD3+BC on a processed dataset")]
struct Args {
    /// The processed dataset directory.
    #[arg(long)]
    data: PathBuf,
    /// The run directory (checkpoints, metrics).
    #[arg(long, default_value = "run")]
    out: PathBuf,
    /// Total updates (overrides the config file).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed (overrides the config file).
    #[arg(long)]
    seed: Option<u64>,
    /// Where the updates run: cpu (default, the fastest on a CPU), burn-cpu, or wgpu / cuda:N
    /// with the examples' `wgpu` / `cuda` feature (overrides the config file).
    #[arg(long)]
    device: Option<minav_core::ComputeDevice>,
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
    /// A TOML file with TrainConfig fields, over the recipe's training settings when
    /// --recipe is given.
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let base = args.recipe.load()?.map_or_else(TrainConfig::default, |r| r.train);
    let mut config: TrainConfig = minav_examples::load_config_over(base, args.config.as_deref())?;
    if let Some(s) = args.steps {
        config.steps = s;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(d) = args.device {
        config.device = d;
    }
    let data =
        ProcessedDataset::load(&args.data).with_context(|| format!("loading the dataset {}", args.data.display()))?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::SeqCst));
    println!("training {:?} on {}", config.algorithm, config.device);
    let mut bar = minav_examples::Progress::new("train", config.steps);
    let summary = train(&data, &args.out, &config, &mut |p| {
        bar.update(p.step);
        if stop.load(Ordering::SeqCst) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })?;
    bar.finish();
    let inputs = [args.data.join("meta.json"), args.data.join("embeddings.npy")];
    minav_core::files::StageMeta::new("train", &config, &[&inputs[0], &inputs[1]])?.write(&args.out)?;
    println!(
        "run {}: {} steps ({} this time{}), {} checkpoints written",
        args.out.display(),
        summary.steps,
        summary.steps - summary.resumed_from,
        if summary.resumed_from > 0 { format!(", resumed from {}", summary.resumed_from) } else { String::new() },
        summary.checkpoints.len()
    );
    if let Some(last) =
        std::fs::read_to_string(args.out.join("metrics.jsonl")).ok().and_then(|t| t.lines().last().map(str::to_owned))
    {
        println!("  last metrics: {last}");
    }
    if summary.stopped_early {
        println!("  stopped early; run the same command again to resume");
    }
    Ok(())
}
