//! Summarises a recording or a processed dataset, and checks it: exits with status 1 if it is
//! corrupt or inconsistent (a torn tail, the normal trace of a crash, is reported but is not an
//! error).
//!
//! ```text
//! cargo run --release -p minav-examples --example inspect -- rec/
//! cargo run --release -p minav-examples --example inspect -- processed/ --json
//! ```

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Parser;
use minav_core::processed::{PROCESSED_SCHEMA, ProcessedDataset};
use minav_core::recording::{RECORDING_SCHEMA, RecordingReader};
use serde_json::json;

#[derive(Parser, Debug)]
#[command(about = "Summarise and check a recording or processed dataset")]
struct Args {
    /// A recording or processed dataset directory.
    path: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let meta_path = args.path.join("meta.json");
    let text = std::fs::read_to_string(&meta_path)
        .map_err(|e| anyhow::anyhow!("{}: {e} (is this a recording or processed directory?)", meta_path.display()))?;
    let meta: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", meta_path.display()))?;
    let summary = match meta.get("schema").and_then(|s| s.as_str()) {
        Some(RECORDING_SCHEMA) => recording(&args)?,
        Some(PROCESSED_SCHEMA) => processed(&args)?,
        other => bail!(
            "{}: unknown schema {:?} (expected {RECORDING_SCHEMA} or {PROCESSED_SCHEMA})",
            meta_path.display(),
            other
        ),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

fn recording(args: &Args) -> Result<serde_json::Value> {
    let reader = RecordingReader::open(&args.path)?;
    let s = reader.summary()?;
    let m = reader.meta();
    let duration = s.last_timestamp_s - s.first_timestamp_s;
    if !args.json {
        println!(
            "recording {} ({} v{}, written by minav-core {})",
            args.path.display(),
            m.schema,
            m.version,
            m.library_version
        );
        println!("  robot {}, noise {}, {} Hz, seed {:?}", m.robot, m.noise, m.action_rate_hz, m.seed);
        println!(
            "  {} records in {} episodes over {} segments, {:.1} min of robot time",
            s.records,
            s.episodes,
            reader.segments().len(),
            duration / 60.0
        );
        println!("  {} with a pose; the safety layer changed {} commands", s.with_pose, s.safety_modified);
        if let Some((w, h)) = s.frame_size {
            println!("  frames {w}x{h}");
        }
        if let Some(t) = &s.torn_tail {
            println!(
                "  torn tail: {} bytes at byte {} of {} ({}); `RecordingWriter::open_append` repairs it",
                t.bytes,
                t.offset,
                t.segment.display(),
                t.reason
            );
        }
    }
    Ok(json!({
        "kind": "recording", "path": args.path, "robot": m.robot, "noise": m.noise, "action_rate_hz": m.action_rate_hz,
        "seed": m.seed, "records": s.records, "episodes": s.episodes, "segments": reader.segments().len(),
        "duration_s": duration, "with_pose": s.with_pose, "safety_modified": s.safety_modified,
        "frame_size": s.frame_size, "torn_tail": s.torn_tail.map(|t| json!({"segment": t.segment, "offset": t.offset, "bytes": t.bytes, "reason": t.reason})),
    }))
}

fn processed(args: &Args) -> Result<serde_json::Value> {
    let ds = ProcessedDataset::load(&args.path)?;
    let m = &ds.meta;
    let valid = ds.valid_goal.iter().filter(|&&v| v).count();
    if !args.json {
        println!(
            "processed dataset {} ({} v{}, written by minav-core {})",
            args.path.display(),
            m.schema,
            m.version,
            m.library_version
        );
        println!("  encoder {}, d = {}", m.encoder, m.dim);
        println!(
            "  {} frames in {} episodes, poses {}",
            ds.len(),
            m.episodes,
            if ds.poses.is_some() { "yes" } else { "no" }
        );
        println!(
            "  goal filter {} (threshold {}): {} valid goals ({:.1}%)",
            m.goal_filter,
            m.ssd_threshold,
            valid,
            100.0 * valid as f64 / ds.len().max(1) as f64
        );
    }
    Ok(json!({
        "kind": "processed", "path": args.path, "encoder": m.encoder, "dim": m.dim, "frames": ds.len(), "episodes": m.episodes,
        "valid_goals": valid, "goal_filter": m.goal_filter, "ssd_threshold": m.ssd_threshold, "poses": ds.poses.is_some(),
    }))
}
