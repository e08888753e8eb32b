//! Pieces of the stage examples' command lines: the arrival head options, the arrival head's
//! progress line, and the simulated world a dataset's policies are evaluated in.

use std::path::Path;

use anyhow::{Context, Result, bail};

/// Loads the arrival head in `dir`, checked against the dataset it will see (same encoder and
/// dimension, `ArrivalHead::load_for`), at `threshold` (`--arrival-threshold`) if given.
///
/// # Errors
///
/// If it cannot be read, was trained on another encoder's embeddings, or the threshold is
/// not in (0, 1).
pub fn load_arrival(
    dir: &Path,
    meta: &minav_core::processed::ProcessedMeta,
    threshold: Option<f32>,
) -> Result<minav_rl::ArrivalHead> {
    let head = minav_rl::ArrivalHead::load_for(dir, meta)
        .with_context(|| format!("loading the arrival head {}", dir.display()))?;
    Ok(match threshold {
        Some(t) => head.with_threshold(t).context("--arrival-threshold")?,
        None => head,
    })
}

/// Trains an arrival head on `data` with a progress line, printing the loss and held-out
/// scores every quarter of the way.
///
/// # Errors
///
/// [`minav_rl::arrival::ArrivalHead::train`]'s errors (a dataset without poses, a bad
/// config).
pub fn train_arrival(
    data: &minav_core::processed::ProcessedDataset,
    config: &minav_rl::arrival::ArrivalHeadConfig,
) -> Result<minav_rl::arrival::ArrivalHead> {
    let mut bar = crate::Progress::new("arrival", config.steps);
    let mut reports = 0u32;
    let head = minav_rl::arrival::ArrivalHead::train(data, config, &mut |p| {
        reports += 1;
        if reports.is_multiple_of(5) || p.step == p.steps {
            let held_out = p.validation.map_or_else(|| "no holdout".to_owned(), |v| format!("held out: {v}"));
            eprintln!("\rarrival step {}: loss {:.4}, {held_out}", p.step, p.loss);
        }
        bar.update(p.step);
    })?;
    bar.finish();
    Ok(head)
}

/// The simulated world (layout, seed) to evaluate a dataset's policies in: `layout` and
/// `seed` where given, else those the dataset's recording was made in (its source robot
/// `sim:LAYOUT` and seed). The seed sets the simulator's wall textures and lighting, so a
/// policy driven in another seed's world sees walls it was never trained on.
///
/// # Errors
///
/// If one is not given and the dataset's recording did not come from the simulator (or does
/// not say).
pub fn sim_world(
    meta: &minav_core::processed::ProcessedMeta,
    layout: Option<&str>,
    seed: Option<u64>,
) -> Result<(String, u64)> {
    let robot = meta.source.get("robot").and_then(serde_json::Value::as_str);
    let recorded_layout = robot.and_then(|r| r.strip_prefix("sim:"));
    let recorded_seed = recorded_layout.and(meta.source.get("seed").and_then(serde_json::Value::as_u64));
    let what = || robot.map_or("an unknown robot".to_string(), |r| format!("robot {r}"));
    let layout = match (layout, recorded_layout) {
        (Some(l), _) => l.to_string(),
        (None, Some(l)) => l.to_string(),
        (None, None) => {
            bail!("the dataset was not recorded in the simulator ({}); pass --layout and --world-seed", what())
        }
    };
    let seed = match (seed, recorded_seed) {
        (Some(s), _) | (None, Some(s)) => s,
        (None, None) => {
            bail!("the dataset's recording names no simulator seed ({}); pass --world-seed", what())
        }
    };
    Ok((layout, seed))
}
