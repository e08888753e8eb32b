//! Pieces the stage examples share: JSON output, simulator collection, coverage, arrival
//! heads, kept evaluations and reports.

use std::path::Path;

use anyhow::{Context, Result, bail};
use minav_core::recording::RecordingReader;

/// Writes `value` as pretty JSON, atomically (`minav_core::files::write_json`).
///
/// # Errors
///
/// If the file cannot be written (the error names it).
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    Ok(minav_core::files::write_json(path, value)?)
}

/// Collects `total_steps` of `noise` exploration in the simulator behind the safety layer into
/// the recording `rec`, with a progress line; a complete recording already there is reused.
///
/// # Errors
///
/// If `rec` holds a recording of another length, or the simulator, noise or writer fails.
pub fn collect_sim(
    rec: &Path,
    sim_config: &minav_robots::sim::SimConfig,
    noise: minav_noise::NoiseKind,
    total_steps: u64,
    steps_per_episode: u32,
    seed: u64,
) -> Result<()> {
    use minav_robots::safety::{SafetyConfig, SafetyLayer};
    let mut robot = SafetyLayer::new(minav_robots::sim::SimRobot::new(sim_config.clone())?, SafetyConfig::default())?;
    let config = minav_core::loops::CollectConfig { total_steps, steps_per_episode, ..Default::default() };
    let mut process = noise.build(minav_noise::DimRange::unit(3), steps_per_episode.max(2) as usize)?;
    let made = serde_json::json!({"sim": sim_config, "collect": config, "safety": SafetyConfig::default()});
    let mut bar = crate::Progress::new("collect", total_steps);
    let collected = minav_core::loops::collect_recording(
        &mut robot,
        &mut *process,
        noise.as_str(),
        rec,
        &config,
        seed,
        made,
        &mut |p| {
            bar.update(p.done);
            std::ops::ControlFlow::Continue(())
        },
    )?;
    bar.finish();
    match collected {
        Some(s) => println!("collected {} steps in {} episodes into {}", s.steps, s.episodes, rec.display()),
        None => println!("collect: reusing {} ({total_steps} steps)", rec.display()),
    }
    Ok(())
}

/// Loads the arrival head in `dir`, checked against the dataset it will see (same encoder and
/// dimension), at `threshold` if given.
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
    let head =
        minav_rl::ArrivalHead::load(dir).with_context(|| format!("loading the arrival head {}", dir.display()))?;
    if head.meta().encoder != meta.encoder || head.dim() != meta.dim {
        anyhow::bail!(
            "the arrival head {} was trained on {} embeddings (d = {}), but the dataset is {} (d = {})",
            dir.display(),
            head.meta().encoder,
            head.dim(),
            meta.encoder,
            meta.dim
        );
    }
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

/// Writes an evaluation into `out`: `report.json` (schema, layout, success_rate,
/// false_arrival_rate, mean_time_s, stl, timeouts, by_distance (the metrics per metre of
/// shortest path, [`by_distance`](minav_robots::sim::eval::by_distance)), eval, episodes, plus the keys of `extra`; its
/// `arrival_test`, if any, names the arrival test in `report.md`),
/// `report.md` (the summary and per-episode tables, then `extra_md`) and `map.png`.
///
/// # Errors
///
/// If a file cannot be written.
pub fn write_eval_report(
    out: &Path,
    sim: &minav_robots::sim::SimRobot,
    title: &str,
    episodes: &[minav_robots::sim::eval::EpisodeReport],
    config: &minav_robots::sim::eval::EvalConfig,
    extra: serde_json::Value,
    extra_md: &str,
) -> Result<minav_robots::sim::eval::EvalSummary> {
    use minav_robots::sim::eval::{DISTANCE_BAND_M, EvalSummary, by_distance, render_map, report_markdown};
    let summary = EvalSummary::of(episodes);
    let bands = by_distance(episodes, DISTANCE_BAND_M)?;
    // The arrival test, as the caller described it in `extra` (else the method's).
    let arrival = extra.get("arrival_test").and_then(|v| v.as_str()).map_or_else(
        || {
            minav_core::ArrivalTest::describe(&minav_core::SimilarityArrival {
                delta_done: config.navigate.reward.delta_done,
            })
        },
        str::to_owned,
    );
    let mut report = serde_json::json!({
        "schema": "minav.report", "layout": sim.config().layout,
        "success_rate": summary.success_rate, "false_arrival_rate": summary.false_arrival_rate,
        "mean_time_s": summary.mean_time_s, "stl": summary.stl, "timeouts": summary.timeouts,
        "by_distance": bands, "eval": config, "episodes": episodes,
    });
    if let (Some(map), serde_json::Value::Object(more)) = (report.as_object_mut(), extra) {
        map.extend(more);
    }
    write_json(&out.join("report.json"), &report)?;
    let md = report_markdown(title, &summary, &bands, episodes, config, &arrival) + extra_md;
    let md_path = out.join("report.md");
    std::fs::write(&md_path, md).with_context(|| format!("writing {}", md_path.display()))?;
    crate::write_png(&out.join("map.png"), &render_map(sim, episodes, 40.0)?)?;
    Ok(summary)
}

/// One checkpoint's row for [`checkpoint_charts`]: its updates, FQE score, and the
/// success and false-arrival rates (fractions) its evaluation measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckpointRow {
    /// Policy updates at the checkpoint.
    pub steps: u64,
    /// FQE's score.
    pub fqe_score: f64,
    /// Success rate, 0 to 1.
    pub success_rate: f64,
    /// False-arrival rate, 0 to 1.
    pub false_arrival_rate: f64,
}

/// Two charts of a run's checkpoints: `checkpoints.png`, success and false arrivals (%)
/// against the updates with FQE's choice (`chosen`, an index into `rows`) marked, and
/// `fqe.png`, FQE's score against success (what FQE's rank correlation measures).
/// Returns the two images, in that order, for the caller to write.
///
/// # Errors
///
/// If `chosen` is not a row, or a value is not finite (the chart names the series).
pub fn checkpoint_charts(rows: &[CheckpointRow], chosen: usize) -> Result<[minav_core::RgbImage; 2]> {
    use minav_rl::plot::{LineChart, LineStyle, Series, render_lines};
    let Some(choice) = rows.get(chosen) else {
        bail!("the chosen checkpoint is row {chosen} of {}", rows.len());
    };
    let mut by_steps = rows.to_vec();
    by_steps.sort_by_key(|r| r.steps);
    let x: Vec<f64> = by_steps.iter().map(|r| r.steps as f64).collect();
    let percent = |f: fn(&CheckpointRow) -> f64| by_steps.iter().map(|r| 100.0 * f(r)).collect::<Vec<f64>>();
    let series = |name: &str, x: Vec<f64>, y: Vec<f64>, color, style| Series { name: name.into(), x, y, color, style };
    let (w, h) = crate::figures::SIZE;
    let over_steps = LineChart {
        title: "Checkpoints: success and false arrivals".into(),
        x_label: "updates".into(),
        y_label: "% of episodes".into(),
        x_range: None,
        y_range: None,
        series: vec![
            series("success", x.clone(), percent(|r| r.success_rate), [20, 90, 170], LineStyle::Solid),
            series("false arrivals", x, percent(|r| r.false_arrival_rate), [220, 60, 40], LineStyle::Dashed),
            series(
                "FQE choice",
                vec![choice.steps as f64],
                vec![100.0 * choice.success_rate],
                [0, 0, 0],
                LineStyle::Points,
            ),
        ],
    };
    let scatter = LineChart {
        title: "FQE score against success, per checkpoint".into(),
        x_label: "FQE score".into(),
        y_label: "success %".into(),
        x_range: None,
        y_range: None,
        series: vec![series(
            "checkpoint",
            rows.iter().map(|r| r.fqe_score).collect(),
            rows.iter().map(|r| 100.0 * r.success_rate).collect(),
            [20, 90, 170],
            LineStyle::Points,
        )],
    };
    Ok([render_lines(&over_steps, w, h)?, render_lines(&scatter, w, h)?])
}

/// Normalised coverage entropies of a recording (specs/method.md "Coverage"): of the visited
/// states (x, y, yaw), the executed actions, and the joint state-action histogram.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Coverage {
    /// State bins per metre in x and y.
    pub bins_per_m: f64,
    /// Over (x, y, yaw): `bins_per_m` bins per metre in x and y over the world's extent,
    /// [`COVERAGE_YAW_BINS`] in yaw.
    pub state: minav_core::metrics::EntropyReport,
    /// Over (v_x, v_y, omega_z): [`COVERAGE_ACTION_BINS`] bins each over [-1, 1].
    pub action: minav_core::metrics::EntropyReport,
    /// Over the six together.
    pub joint: minav_core::metrics::EntropyReport,
}

/// State bins per metre in x and y that `collect` and the quickstart report coverage with.
pub const COVERAGE_BINS_PER_M: f64 = 2.0;
/// Yaw bins of [`Coverage::state`], over [-pi, pi].
pub const COVERAGE_YAW_BINS: usize = 12;
/// Bins per action component of [`Coverage::action`], over [-1, 1].
pub const COVERAGE_ACTION_BINS: usize = 10;

impl Coverage {
    /// How the histograms are binned, for a report: "x, y at 2 bins/m, yaw 12 bins;
    /// actions 10 bins each".
    pub fn bins(&self) -> String {
        format!(
            "x, y at {} bins/m, yaw {COVERAGE_YAW_BINS} bins; actions {COVERAGE_ACTION_BINS} bins each",
            self.bins_per_m
        )
    }

    /// "state S, action A, joint J", each normalised entropy to three decimals, with the
    /// sample limit ([`EntropyReport::sample_limit`](minav_core::metrics::EntropyReport::sample_limit))
    /// of any histogram with more bins than samples, which it cannot exceed: the joint one of
    /// an hour's recording reaches at most 0.637.
    pub fn summary(&self) -> String {
        let one = |name: &str, r: &minav_core::metrics::EntropyReport| {
            let limit = r.sample_limit();
            if limit < 1.0 {
                format!(
                    "{name} {:.3} (at most {limit:.3}: {} samples over {:.0} bins)",
                    r.normalized, r.samples, r.total_bins
                )
            } else {
                format!("{name} {:.3}", r.normalized)
            }
        };
        format!("{}, {}, {}", one("state", &self.state), one("action", &self.action), one("joint", &self.joint))
    }
}

/// The [`Coverage`] of the recording at `recording`, in a world `extent_m` (width, height)
/// metres, `bins_per_m` state bins per metre.
///
/// # Errors
///
/// If the recording cannot be read, has no poses, or a value is not finite.
pub fn coverage(recording: &Path, extent_m: (f64, f64), bins_per_m: f64) -> Result<Coverage> {
    use minav_core::metrics::{BinSpec, histogram_entropy};
    let mut rows = Vec::new();
    for record in RecordingReader::open(recording)?.records() {
        let r = record?;
        let Some(p) = r.pose else { bail!("{}: a record without a pose", recording.display()) };
        let a = r.executed.to_array();
        rows.extend([p.x, p.y, p.yaw, f64::from(a[0]), f64::from(a[1]), f64::from(a[2])]);
    }
    let n = rows.len() / 6;
    if n == 0 {
        bail!("{}: no records", recording.display());
    }
    let all = ndarray::Array2::from_shape_vec((n, 6), rows)?;
    let pi = std::f64::consts::PI;
    let bins = [
        BinSpec::new(0.0, extent_m.0, (extent_m.0 * bins_per_m).ceil().max(1.0) as usize)?,
        BinSpec::new(0.0, extent_m.1, (extent_m.1 * bins_per_m).ceil().max(1.0) as usize)?,
        BinSpec::new(-pi, pi, COVERAGE_YAW_BINS)?,
        BinSpec::new(-1.0, 1.0, COVERAGE_ACTION_BINS)?,
        BinSpec::new(-1.0, 1.0, COVERAGE_ACTION_BINS)?,
        BinSpec::new(-1.0, 1.0, COVERAGE_ACTION_BINS)?,
    ];
    use ndarray::s;
    Ok(Coverage {
        bins_per_m,
        state: histogram_entropy(all.slice(s![.., 0..3]), &bins[0..3])?,
        action: histogram_entropy(all.slice(s![.., 3..6]), &bins[3..6])?,
        joint: histogram_entropy(all.view(), &bins)?,
    })
}

/// The frame size of the recording a dataset came from (its meta's `source.recording`), as
/// (height, width).
///
/// # Errors
///
/// If the meta names no recording, or it cannot be read or holds no frames.
pub fn recorded_frame_size(meta: &minav_core::processed::ProcessedMeta) -> Result<(u32, u32)> {
    let rec = meta.source.get("recording").and_then(|v| v.as_str()).map(std::path::PathBuf::from);
    let size =
        rec.as_deref().and_then(|r| minav_core::recording::RecordingReader::open(r).ok()?.summary().ok()?.frame_size);
    match size {
        Some((w, h)) => Ok((h, w)),
        None => bail!("cannot find the dataset's recording to read its frame size"),
    }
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

/// A checkpoint's evaluation kept on disk (`cached_evaluation`): what it was made of, and
/// its episodes, with their driven paths or without.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct CachedEvaluation {
    schema: String,
    key: serde_json::Value,
    paths: bool,
    episodes: Vec<minav_robots::sim::eval::EpisodeReport>,
}

const CACHED_EVALUATION_SCHEMA: &str = "minav.cached-evaluation";

/// The episodes `evaluate` returns, kept at `path` under `key` (everything the result
/// depends on: the checkpoint's content, encoder, pairs, evaluation and world config) so that
/// a run started again does not drive them again. A file at `path` with the same key is
/// read instead of calling `evaluate` (if `with_paths`, only one kept with its driven
/// paths); any other, or one that does not read, is replaced. Without `with_paths` the
/// episodes are kept without their paths (a few KB instead of MB), and returned without.
/// Returns the episodes and whether they were read from `path`.
///
/// # Errors
///
/// `evaluate`'s, and if the file cannot be written.
pub fn cached_evaluation(
    path: &Path,
    key: &serde_json::Value,
    with_paths: bool,
    evaluate: impl FnOnce() -> Result<Vec<minav_robots::sim::eval::EpisodeReport>>,
) -> Result<(Vec<minav_robots::sim::eval::EpisodeReport>, bool)> {
    let kept = std::fs::read(path)
        .ok()
        .and_then(|b| serde_json::from_slice::<CachedEvaluation>(&b).ok())
        .filter(|c| c.schema == CACHED_EVALUATION_SCHEMA && c.key == *key && (c.paths || !with_paths));
    if let Some(c) = kept {
        return Ok((c.episodes, true));
    }
    let mut episodes = evaluate()?;
    if !with_paths {
        for e in &mut episodes {
            e.path = Vec::new();
        }
    }
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let cached =
        CachedEvaluation { schema: CACHED_EVALUATION_SCHEMA.into(), key: key.clone(), paths: with_paths, episodes };
    minav_core::files::write_json(path, &cached)?;
    Ok((cached.episodes, false))
}

/// `agent`, guided through the waypoints of `routes` when there are any.
pub fn guided(
    agent: Box<dyn minav_core::OfflineAgent>,
    routes: Option<&std::sync::Arc<minav_core::waypoints::RouteMap>>,
) -> Box<dyn minav_core::OfflineAgent> {
    match routes {
        Some(map) => Box::new(minav_core::waypoints::Guided::new(agent, std::sync::Arc::clone(map))),
        None => agent,
    }
}
