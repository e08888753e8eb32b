//! Turns a recording into a processed dataset: every frame through an encoder and the goal
//! filter. Resumable: run it again after an interruption and it continues where it stopped.
//!
//! ```text
//! cargo run --release -p minav-examples --example process -- --recording rec/ --encoder pixel --out processed/
//! ```

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Result, bail};
use clap::Parser;
use minav_core::process::{ProcessConfig, process_recording};
use minav_core::{Encoder, GoalFilterConfig, PixelGoalFilter};
use minav_encoders::{PixelEncoder, PixelEncoderConfig};

#[derive(Parser, Debug)]
#[command(about = "Encode a recording into a processed dataset")]
struct Args {
    /// The recording directory.
    #[arg(long)]
    recording: PathBuf,
    /// The encoder: pixel (weight-free). dinov3 and onnx are not built yet.
    #[arg(long, default_value = "pixel")]
    encoder: String,
    /// Goal filter threshold delta_ssd.
    #[arg(long, default_value_t = 0.02)]
    ssd_threshold: f32,
    /// Frames per resumable chunk.
    #[arg(long, default_value_t = 512)]
    chunk_frames: usize,
    /// Output directory.
    #[arg(long, default_value = "processed")]
    out: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let mut encoder: Box<dyn Encoder> = match args.encoder.as_str() {
        "pixel" => Box::new(PixelEncoder::new(PixelEncoderConfig::default())?),
        "dinov3" | "onnx" => {
            bail!("--encoder {}: not built yet (see the minav-encoders issue); use --encoder pixel", args.encoder)
        }
        other => bail!("--encoder {other}: unknown encoder (pixel, dinov3 or onnx)"),
    };
    let filter = PixelGoalFilter::new(GoalFilterConfig { threshold: args.ssd_threshold })?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::SeqCst));
    let mut progress = minav_examples::Progress::new("process", 0);
    let config = ProcessConfig { chunk_frames: args.chunk_frames };
    let ds = process_recording(
        &args.recording,
        &mut *encoder,
        &filter,
        &args.out,
        &config,
        serde_json::json!({"encoder": args.encoder, "ssd_threshold": args.ssd_threshold, "chunk_frames": args.chunk_frames}),
        &mut |p| {
            progress.set_total(p.total);
            progress.update(p.done);
            if stop.load(Ordering::SeqCst) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
        },
    )?;
    progress.finish();
    let valid = ds.valid_goal.iter().filter(|&&v| v).count();
    println!("processed {} -> {}", args.recording.display(), args.out.display());
    println!("  {} frames, {} episodes, encoder {} (d = {})", ds.len(), ds.meta.episodes, ds.meta.encoder, ds.dim());
    println!(
        "  {valid} valid goals ({:.1}%) at delta_ssd {}",
        100.0 * valid as f64 / ds.len().max(1) as f64,
        args.ssd_threshold
    );
    Ok(())
}
