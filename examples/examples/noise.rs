//! Writes exploration noise to a `.npy` file, `[steps, dims]` f32, and prints its statistics.
//!
//! ```text
//! cargo run --release -p minav-examples --example noise -- \
//!     --kind pink-uniform --dims 3 --steps 65536 --seq-len 4096 --seed 1 --out noise.npy
//! ```
//!
//! Kinds: pink-uniform, pink-gaussian, white-uniform, white-gaussian, ou. Every dimension ranges
//! over [-1, 1] unless `--low`/`--high` give one value per dimension.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use minav_noise::{DimRange, NoiseKind};
use ndarray::Array2;
use rand::SeedableRng;

#[derive(Parser, Debug)]
#[command(about = "Write exploration noise to a .npy file")]
struct Args {
    /// pink-uniform, pink-gaussian, white-uniform, white-gaussian or ou.
    #[arg(long, default_value = "pink-uniform")]
    kind: NoiseKind,
    /// Number of dimensions.
    #[arg(long, default_value_t = 3)]
    dims: usize,
    /// Samples to write.
    #[arg(long, default_value_t = 65_536)]
    steps: usize,
    /// Samples per independent sequence (one episode).
    #[arg(long, default_value_t = 4096)]
    seq_len: usize,
    /// Seed of the random number generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Lower bound of each dimension (one per dimension; default -1).
    #[arg(long, num_args = 1.., allow_negative_numbers = true)]
    low: Vec<f32>,
    /// Upper bound of each dimension (one per dimension; default 1).
    #[arg(long, num_args = 1.., allow_negative_numbers = true)]
    high: Vec<f32>,
    /// Output `.npy` file.
    #[arg(long, default_value = "noise.npy")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    if args.dims == 0 || args.steps == 0 {
        bail!("--dims and --steps must be at least 1");
    }
    let pick = |v: &[f32], default: f32, name: &str| -> Result<Vec<f32>> {
        match v.len() {
            0 => Ok(vec![default; args.dims]),
            n if n == args.dims => Ok(v.to_vec()),
            n => bail!("--{name} has {n} values but --dims is {}", args.dims),
        }
    };
    let ranges: Vec<DimRange> = pick(&args.low, -1.0, "low")?
        .into_iter()
        .zip(pick(&args.high, 1.0, "high")?)
        .map(|(low, high)| DimRange { low, high })
        .collect();
    let mut noise = args.kind.build(ranges, args.seq_len)?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(args.seed);
    noise.reset(&mut rng)?;
    let mut data = Array2::<f32>::zeros((args.steps, args.dims));
    for mut row in data.rows_mut() {
        noise.sample(&mut rng, row.as_slice_mut().expect("rows of a standard array are contiguous"))?;
    }
    ndarray_npy::write_npy(&args.out, &data).with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "wrote {} ({} x {} f32, {}, seq_len {}, seed {})",
        args.out.display(),
        args.steps,
        args.dims,
        args.kind,
        args.seq_len,
        args.seed
    );
    println!("dim      mean       std    min    max   lag-1 autocorrelation");
    for (d, col) in data.columns().into_iter().enumerate() {
        let x: Vec<f64> = col.iter().map(|&v| f64::from(v)).collect();
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let lag1 = x.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum::<f64>() / (n * var).max(f64::MIN_POSITIVE);
        let (min, max) = x.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        println!("{d:>3} {mean:>9.4} {:>9.4} {min:>6.3} {max:>6.3} {lag1:>10.3}", var.sqrt());
    }
    Ok(())
}
