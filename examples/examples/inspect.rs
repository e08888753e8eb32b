//! Summarises a recording or a processed dataset, and checks it: exits with status 1 if it is
//! corrupt or inconsistent (a torn tail, the normal trace of a crash, is reported but is not an
//! error).
//!
//! ```text
//! cargo run --release -p minav-examples --example inspect -- rec/
//! cargo run --release -p minav-examples --example inspect -- processed/ --json
//! cargo run --release -p minav-examples --example inspect -- processed/ --alias
//! cargo run --release -p minav-examples --example inspect -- processed/ --travel
//! cargo run --release -p minav-examples --example inspect -- processed/ --readout
//! ```
//!
//! `--alias` also measures how well the dataset's embeddings tell places apart
//! ([`minav_core::aliasing::alias_probe`]; needs recorded poses): how often a view near a goal
//! reaches the arrival threshold, and how often one far from it does. `--travel [SECONDS]`
//! (default 10) measures how far the exploration got in that time, and how fast it drove.
//! `--readout [METRES]` (default 1) measures how much of a goal's pose relative to the robot,
//! within that distance, the two views' embeddings determine ([`minav_core::readout`]).

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Parser;
use minav_core::aliasing::{AliasProbeConfig, AliasReport, alias_probe_dataset};
use minav_core::metrics::Travel;
use minav_core::processed::{PROCESSED_SCHEMA, ProcessedDataset};
use minav_core::readout::{ReadoutConfig, ReadoutReport, pose_readout_dataset};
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
    /// For a processed dataset with poses: probe its embeddings for aliasing (seeded goal frames
    /// from the valid goals, each compared with every frame).
    #[arg(long)]
    alias: bool,
    /// With --alias: goal frames to draw.
    #[arg(long, default_value_t = 200, requires = "alias")]
    alias_goals: usize,
    /// With --alias: the similarity that counts as arrival (the reward's delta_done).
    #[arg(long, default_value_t = 0.8, requires = "alias")]
    threshold: f32,
    /// For a processed dataset with poses: how far the robot got in this many seconds (median
    /// and mean straight-line displacement within episodes) and its mean speed
    /// (`minav_core::metrics::travel`).
    #[arg(long, num_args = 0..=1, default_missing_value = "10")]
    travel: Option<f64>,
    /// For a processed dataset with poses: how much of the pose of a goal within this many
    /// metres, relative to the robot, its embedding and the robot's determine (seeded pairs, read
    /// out by nearest neighbours; `minav_core::readout::pose_readout`).
    #[arg(long, num_args = 0..=1, default_missing_value = "1")]
    readout: Option<f64>,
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
        let lag =
            s.mean_capture_lag_s.map_or(String::new(), |l| format!(", captured {:.0} ms before, on average", 1e3 * l));
        println!(
            "  {} with the velocity the robot measured, {} with the frame's capture time{lag}",
            s.with_measured, s.with_capture_time
        );
        if let Some(e) = s.trajectory_error_m {
            println!("  {} with the true pose: the recorded poses are off it by {e:.3} m rms", s.with_true_pose);
        }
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
        "with_measured": s.with_measured, "with_capture_time": s.with_capture_time, "mean_capture_lag_s": s.mean_capture_lag_s,
        "with_true_pose": s.with_true_pose, "trajectory_error_m": s.trajectory_error_m,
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
    let alias = if args.alias { Some(alias(args, &ds)?) } else { None };
    let travel = args.travel.map(|seconds| travel(args, &ds, seconds)).transpose()?;
    let readout = args.readout.map(|metres| readout(args, &ds, metres)).transpose()?;
    Ok(json!({
        "kind": "processed", "path": args.path, "encoder": m.encoder, "dim": m.dim, "frames": ds.len(), "episodes": m.episodes,
        "valid_goals": valid, "goal_filter": m.goal_filter, "ssd_threshold": m.ssd_threshold, "poses": ds.poses.is_some(),
        "alias": alias, "travel": travel, "readout": readout,
    }))
}

fn alias(args: &Args, ds: &ProcessedDataset) -> Result<AliasReport> {
    if ds.poses.is_none() {
        bail!(
            "--alias: {} has no poses.npy (only a recording with poses, such as the simulator's, can be probed)",
            args.path.display()
        );
    }
    let config = AliasProbeConfig { goals: args.alias_goals, threshold: args.threshold, ..AliasProbeConfig::default() };
    let r = alias_probe_dataset(ds, &config).map_err(|e| anyhow::anyhow!("--alias on {}: {e}", args.path.display()))?;
    if !args.json {
        println!(
            "  aliasing at similarity >= {} ({} goals x {} frames, seed {}):",
            config.threshold, r.goals, r.frames, config.seed
        );
        println!(
            "    near the goal (<= {} m, <= {} rad): {:.1}% match ({} pairs)",
            config.near_m,
            config.near_rad,
            100.0 * r.near_match_rate,
            r.near_pairs
        );
        println!(
            "    far from it (> {} m): {:.3}% match ({} pairs); {:.1}% of goals have such an alias",
            config.far_m,
            100.0 * r.far_match_rate,
            r.far_pairs,
            100.0 * r.aliased_goal_rate
        );
        match r.match_precision {
            Some(p) => println!("    of all matches, {:.1}% lie within {} m of the goal", 100.0 * p, config.near_m),
            None => println!("    nothing matched"),
        }
        let cells: Vec<String> = r
            .profile
            .iter()
            .map(|b| {
                format!(
                    "{:.0}-{}: {:.2}",
                    b.from_m * 10.0,
                    if b.to_m.is_finite() { format!("{:.0}", b.to_m * 10.0) } else { "..".into() },
                    b.mean_similarity
                )
            })
            .collect();
        println!("    mean similarity facing the same way, by distance (dm): {}", cells.join(", "));
    }
    Ok(r)
}

fn readout(args: &Args, ds: &ProcessedDataset, within_m: f64) -> Result<ReadoutReport> {
    if ds.poses.is_none() {
        bail!(
            "--readout: {} has no poses.npy (only a recording with poses, such as the simulator's, can be probed)",
            args.path.display()
        );
    }
    let config = ReadoutConfig { within_m, ..ReadoutConfig::default() };
    let r =
        pose_readout_dataset(ds, &config).map_err(|e| anyhow::anyhow!("--readout on {}: {e}", args.path.display()))?;
    if !args.json {
        println!(
            "  the goal's pose read out of the two embeddings ({} pairs within {} m by their {} nearest of {}, seed {}):",
            config.queries, config.within_m, config.neighbours, config.references, config.seed
        );
        println!("    {}", r.summary());
    }
    Ok(r)
}

fn travel(args: &Args, ds: &ProcessedDataset, seconds: f64) -> Result<Travel> {
    let Some(poses) = &ds.poses else {
        bail!(
            "--travel: {} has no poses.npy (only a recording with poses, such as the simulator's, has one)",
            args.path.display()
        );
    };
    let lag = (seconds * ds.meta.action_rate_hz).round();
    if !(lag >= 1.0 && lag.is_finite()) {
        bail!("--travel {seconds}: must be at least one record ({} Hz)", ds.meta.action_rate_hz);
    }
    let positions: Vec<[f64; 2]> = poses.rows().into_iter().map(|p| [f64::from(p[0]), f64::from(p[1])]).collect();
    let timestamps = ds.timestamps.to_vec();
    let r = minav_core::metrics::travel(&positions, &timestamps, &ds.episode_starts, lag as usize)
        .map_err(|e| anyhow::anyhow!("--travel on {}: {e}", args.path.display()))?;
    if !args.json {
        println!(
            "  travel over {seconds} s ({} records, {} pairs within episodes): median {:.2} m, mean {:.2} m; mean speed {:.3} m/s",
            r.lag, r.pairs, r.median_m, r.mean_m, r.speed_m_s
        );
    }
    Ok(r)
}
