//! Ranks a run's checkpoints by fitted Q-evaluation and writes `ranking.json` into the run.
//!
//! ```text
//! cargo run --release -p minav-examples --example select -- --data processed/ --run run/ [--steps 20000] [--repeats 3]
//! ```
//!
//! A run trained with a privileged pose critic (`[train.pose_critic]`) is ranked by FQE critics
//! that learn on the same pose features (`minav_rl::select_with_critic`).
//!
//! A `ranking.json` already in the run for the same checkpoints and FQE settings is kept and
//! printed, not fitted again (FQE is seeded: a new fit gives the same scores); `--refit` fits
//! it anyway.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::processed::ProcessedDataset;
use minav_rl::FqeConfig;
use minav_rl::run::rank_run;

#[derive(Parser, Debug)]
#[command(about = "Rank checkpoints by fitted Q-evaluation")]
struct Args {
    /// The processed dataset the run was trained on.
    #[arg(long)]
    data: PathBuf,
    /// The run directory.
    #[arg(long)]
    run: PathBuf,
    /// FQE gradient steps per checkpoint (overrides the config file).
    #[arg(long)]
    steps: Option<u64>,
    /// Independent FQE fits per checkpoint, seeds seed, seed + 1, ... (overrides the config
    /// file): the score is their mean, and the ranking says whether the choice's lead exceeds
    /// twice its standard error.
    #[arg(long)]
    repeats: Option<usize>,
    /// Where FQE's updates run: cpu (default, the fastest on a CPU), burn-cpu, or wgpu / cuda:N
    /// with the examples' `wgpu` / `cuda` feature (overrides the config file).
    #[arg(long)]
    device: Option<minav_core::ComputeDevice>,
    #[command(flatten)]
    recipe: minav_examples::RecipeArgs,
    /// A TOML file with FqeConfig fields, over the recipe's when --recipe is given.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fit FQE again even when the run's ranking.json was made for these checkpoints with
    /// these settings.
    #[arg(long)]
    refit: bool,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let base = args.recipe.load()?.map_or_else(FqeConfig::default, |r| r.fqe);
    let mut config: FqeConfig = minav_examples::load_config_over(base, args.config.as_deref())?;
    if let Some(s) = args.steps {
        config.steps = s;
    }
    if let Some(r) = args.repeats {
        config.repeats = r;
    }
    if let Some(d) = args.device {
        config.device = d;
    }
    let data =
        ProcessedDataset::load(&args.data).with_context(|| format!("loading the dataset {}", args.data.display()))?;
    if minav_rl::train::run_config(&args.run)?.pose_critic.is_some() {
        // A run whose critic learned on pose features is ranked by an FQE critic on them too.
        println!("the run's critic learned on pose features: FQE ranks it with a critic on them too");
    }
    println!("FQE fits on {}", config.device);
    let mut bar = minav_examples::Progress::new("fqe", 0);
    let selection = rank_run(&data, &args.run, &config, Some(config.threads), args.refit, &mut |done, total| {
        bar.set_total(total);
        bar.update(done);
    })
    .with_context(|| format!("ranking {} on {}", args.run.display(), args.data.display()))?;
    bar.finish();
    let (out, ranking) = (args.run.join(minav_rl::run::RANKING), selection.ranking);
    if selection.kept {
        println!("{} already ranks these checkpoints with these settings (--refit fits again)", out.display());
    } else {
        println!("wrote {}", out.display());
    }
    for (i, r) in ranking.ranking.iter().enumerate() {
        println!("  {}. {} (step {}): FQE score {:.4}", i + 1, r.checkpoint.display(), r.policy_steps, r.score);
    }
    if let Some(line) = minav_examples::describe_lead(&ranking) {
        println!("{line}");
    }
    Ok(())
}
