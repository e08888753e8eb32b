//! Trains a learned arrival test on a processed dataset's recorded poses and writes it into
//! `--out` (`model.safetensors`, `arrival.json`, `meta.json`).
//!
//! ```text
//! cargo run --release -p minav-examples --example arrival -- --data processed/ --out run/arrival/
//! cargo run --release -p minav-examples --example evaluate -- --data processed/ --run run/ --arrival run/arrival/
//! ```
//!
//! The head (`minav_rl::arrival::ArrivalHead`) learns from the embeddings of two frames whether
//! the first was taken within 0.5 m of the second, facing within 45 degrees; `navigate`,
//! `evaluate` and `quickstart` then declare arrival when it says so instead of at the
//! similarity threshold. `--config FILE` reads any fields of `ArrivalHeadConfig` from TOML.
//! Precision and recall on held-out episodes are printed as it trains and kept in
//! `arrival.json`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::processed::ProcessedDataset;
use minav_rl::arrival::ArrivalHeadConfig;

#[derive(Parser, Debug)]
#[command(about = "Train a learned arrival test on a dataset's recorded poses")]
struct Args {
    /// The processed dataset (it must have its poses).
    #[arg(long)]
    data: PathBuf,
    /// Output directory.
    #[arg(long, default_value = "arrival")]
    out: PathBuf,
    /// Updates (overrides the config file).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed (overrides the config file).
    #[arg(long)]
    seed: Option<u64>,
    /// A TOML file with ArrivalHeadConfig fields.
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let mut config: ArrivalHeadConfig = minav_examples::load_config(args.config.as_deref())?;
    if let Some(s) = args.steps {
        config.steps = s;
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    config.validate()?;
    let data =
        ProcessedDataset::load(&args.data).with_context(|| format!("loading the dataset {}", args.data.display()))?;
    let head = minav_examples::train_arrival(&data, &config)
        .with_context(|| format!("training an arrival head on {}", args.data.display()))?;
    head.save(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let inputs = [args.data.join("meta.json")];
    let inputs: Vec<&std::path::Path> = inputs.iter().map(PathBuf::as_path).filter(|p| p.exists()).collect();
    minav_core::files::StageMeta::new("arrival", &config, &inputs)?.write(&args.out)?;
    println!("wrote {}", args.out.display());
    for (t, v) in &head.meta().validation_sweep {
        println!("  held-out episodes at p >= {t}: {v}");
    }
    Ok(())
}
