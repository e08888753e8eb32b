//! Pieces the stage examples share: `meta.json` files, JSON output, simulator collection,
//! coverage, the fitted encoder and the dataset's encoder, reports.

use std::path::Path;

use anyhow::{Context, Result, bail};
use minav_core::Encoder;
use minav_core::recording::RecordingReader;
use minav_encoders::CenteredEncoder;
use ndarray_npy::{ReadNpyExt, WriteNpyExt};

/// The file a fitted encoder mean is kept in, inside the processed dataset.
pub const ENCODER_MEAN: &str = "encoder_mean.npy";

/// Writes `value` as pretty JSON, atomically (`minav_core::files::write_json`).
///
/// # Errors
///
/// If the file cannot be written (the error names it).
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    Ok(minav_core::files::write_json(path, value)?)
}

/// The SHA-256 of a file, hex.
///
/// # Errors
///
/// If the file cannot be read.
pub fn file_sha256(path: &Path) -> Result<String> {
    use sha2::Digest;
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

/// Writes `dir/meta.json` for a stage: its name, config, minav's version, and the SHA-256 of
/// each input file.
///
/// # Errors
///
/// If an input cannot be read or the file cannot be written.
pub fn write_meta(dir: &Path, stage: &str, config: &serde_json::Value, inputs: &[&Path]) -> Result<()> {
    let mut hashes = serde_json::Map::new();
    for p in inputs {
        hashes.insert(p.display().to_string(), file_sha256(p)?.into());
    }
    write_json(
        &dir.join("meta.json"),
        &serde_json::json!({
            "schema": "minav.stage",
            "stage": stage,
            "minav_version": env!("CARGO_PKG_VERSION"),
            "config": config,
            "inputs_sha256": hashes,
        }),
    )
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
    use minav_core::Robot;
    use minav_core::loops::{CollectConfig, collect};
    use minav_core::recording::{RecordingMeta, RecordingWriter};
    use minav_robots::safety::{SafetyConfig, SafetyLayer};
    use rand::SeedableRng;
    if rec.join("meta.json").exists() {
        let s = RecordingReader::open(rec)?.summary()?;
        if s.records == total_steps {
            println!("collect: reusing {} ({} steps)", rec.display(), s.records);
            return Ok(());
        }
        bail!(
            "{} holds {} steps, not the {total_steps} asked for; remove it or choose another output directory",
            rec.display(),
            s.records
        );
    }
    let mut robot = SafetyLayer::new(minav_robots::sim::SimRobot::new(sim_config.clone())?, SafetyConfig::default())?;
    let config = CollectConfig { total_steps, steps_per_episode, ..CollectConfig::default() };
    let mut process = noise.build(minav_noise::DimRange::unit(3), steps_per_episode.max(2) as usize)?;
    let mut meta = RecordingMeta::new(robot.name(), noise.as_str(), config.action_rate_hz, robot.limits());
    meta.seed = Some(seed);
    meta.config = serde_json::json!({"sim": sim_config, "collect": config, "safety": SafetyConfig::default()});
    let mut writer = RecordingWriter::create(rec, &meta)?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
    let mut bar = crate::Progress::new("collect", total_steps);
    let s = collect(&mut robot, &mut *process, &mut writer, &config, &mut rng, &mut |p| {
        bar.update(p.done);
        std::ops::ControlFlow::Continue(())
    })?;
    bar.finish();
    writer.finish()?;
    println!("collected {} steps in {} episodes into {}", s.steps, s.episodes, rec.display());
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

/// The file a fitted whitening projection (`[k, d]`) is kept in, beside the mean.
pub const ENCODER_PROJECTION: &str = "encoder_projection.npy";

/// `inner` fitted to the recording: centred on its mean embedding, and PCA-whitened onto
/// `whiten` components when given. Read from `processed/encoder_mean.npy` (and
/// `encoder_projection.npy`) when they exist, else fitted on up to `frames` evenly spaced
/// frames of the recording and saved there.
///
/// # Errors
///
/// If saved parts do not match the encoder, the recording has no frames, the fit fails, or a
/// file cannot be read or written.
pub fn fitted_encoder(
    inner: Box<dyn Encoder>,
    recording: &Path,
    processed: &Path,
    frames: usize,
    whiten: Option<minav_encoders::WhiteningConfig>,
) -> Result<Box<dyn Encoder>> {
    if processed.join(ENCODER_MEAN).exists() {
        let enc = load_fitted(inner, processed)?;
        let whitened = processed.join(ENCODER_PROJECTION).exists();
        if whitened != whiten.is_some() {
            bail!(
                "{} holds an encoder fit {} whitening, but this run asks for one {}; use another output \
                 directory or the same settings",
                processed.display(),
                if whitened { "with" } else { "without" },
                if whiten.is_some() { "with" } else { "without" }
            );
        }
        if let Some(cfg) = whiten
            && enc.dim() != cfg.components
        {
            bail!(
                "{} holds an encoder whitened onto {} components, but this run asks for {}; use another \
                 output directory or the same settings",
                processed.display(),
                enc.dim(),
                cfg.components
            );
        }
        return Ok(enc);
    }
    let reader = RecordingReader::open(recording)?;
    let total = reader.summary()?.records as usize;
    if total == 0 {
        bail!("{}: the recording has no frames to fit on", recording.display());
    }
    let stride = total.div_ceil(frames.max(1)).max(1);
    let mut images = Vec::new();
    for (i, record) in reader.records().enumerate() {
        if i % stride == 0 {
            images.push(record?.frame.decode()?);
        }
    }
    std::fs::create_dir_all(processed).with_context(|| format!("creating {}", processed.display()))?;
    match whiten {
        Some(cfg) => {
            let enc = minav_encoders::WhitenedEncoder::fit(inner, &images, &cfg)
                .with_context(|| format!("whitening the encoder on {} frames", images.len()))?;
            write_npy(&processed.join(ENCODER_PROJECTION), enc.projection())?;
            write_npy(&processed.join(ENCODER_MEAN), &ndarray::Array1::from(enc.mean().to_vec()))?;
            Ok(Box::new(enc))
        }
        None => {
            let enc = CenteredEncoder::fit(inner, &images)?;
            write_npy(&processed.join(ENCODER_MEAN), &ndarray::Array1::from(enc.mean().to_vec()))?;
            Ok(Box::new(enc))
        }
    }
}

fn read_npy<A: ReadNpyExt>(path: &Path, what: &str) -> Result<A> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    A::read_npy(std::io::BufReader::new(file)).with_context(|| format!("reading {} ({what})", path.display()))
}

fn write_npy<A: WriteNpyExt>(path: &Path, array: &A) -> Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    array.write_npy(std::io::BufWriter::new(file)).with_context(|| format!("writing {}", path.display()))
}

/// `inner` with the fit saved in `processed`: whitened when `encoder_projection.npy` is
/// there, else centred on `encoder_mean.npy`.
///
/// # Errors
///
/// If a file cannot be read or does not match the encoder's dimension.
pub fn load_fitted(inner: Box<dyn Encoder>, processed: &Path) -> Result<Box<dyn Encoder>> {
    let projection = processed.join(ENCODER_PROJECTION);
    let mean_path = processed.join(ENCODER_MEAN);
    if !projection.exists() {
        return load_centered(inner, &mean_path);
    }
    let w: ndarray::Array2<f32> = read_npy(&projection, "a 2-D float32 .npy")?;
    let mean: ndarray::Array1<f32> = read_npy(&mean_path, "a 1-D float32 .npy")?;
    let enc = minav_encoders::WhitenedEncoder::new(inner, mean.to_vec(), w)
        .with_context(|| format!("the encoder fit in {}", processed.display()))?;
    Ok(Box::new(enc))
}

/// How the frames of a processed dataset were stored: its meta's
/// [`codec`](minav_core::processed::ProcessedMeta::codec), or, for a dataset processed before
/// the field existed, its recording's first frame (when the recording its meta names is still
/// there); `None` when neither says.
pub fn stored_codec(meta: &minav_core::processed::ProcessedMeta) -> Option<minav_core::processed::FrameCodec> {
    meta.codec.or_else(|| {
        let rec = meta.source.get("recording")?.as_str()?;
        let first = RecordingReader::open(Path::new(rec)).ok()?.records().next()?.ok()?;
        Some(minav_core::processed::FrameCodec::of(&first.frame))
    })
}

/// `inner` (a base encoder, before any fit) seeing live images as the recording stored its
/// frames: behind a [`JpegRoundTrip`](minav_core::encoder::JpegRoundTrip) at the recording's
/// quality for JPEG frames, unchanged for raw frames or an unknown codec.
///
/// # Errors
///
/// None in practice (a detected quality is always valid).
pub fn as_stored(
    inner: Box<dyn Encoder>,
    codec: Option<minav_core::processed::FrameCodec>,
) -> Result<Box<dyn Encoder>> {
    Ok(match codec.and_then(|c| c.round_trip_quality()) {
        Some(q) => Box::new(minav_core::encoder::JpegRoundTrip::new(inner, q)?),
        None => inner,
    })
}

/// How [`as_stored`] treats live images for `codec`, for reports: "through JPEG at quality 90"
/// or "as taken".
pub fn describe_live(codec: Option<minav_core::processed::FrameCodec>) -> String {
    match codec.and_then(|c| c.round_trip_quality()) {
        Some(q) => format!("through JPEG at quality {q}, as the recording stored its frames"),
        None => "as taken".into(),
    }
}

/// The processed dataset's `meta.json`, without loading its arrays.
///
/// # Errors
///
/// If the file is missing or not a processed dataset's meta.
pub fn processed_meta(processed: &Path) -> Result<minav_core::processed::ProcessedMeta> {
    let path = processed.join("meta.json");
    let bytes = std::fs::read(&path)
        .with_context(|| format!("reading {} (is {} a processed dataset?)", path.display(), processed.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("{}: not a processed dataset's meta.json", path.display()))
}

/// The encoder a processed dataset was made with: built from `args` (or, when `args` names
/// no encoder, from the dataset's own identity if that encoder needs no weights), seeing
/// images as the recording stored its frames ([`as_stored`]: a live image or goal photo goes
/// through the recording's JPEG codec first, as every frame of the dataset did), with the
/// dataset's saved fit (`encoder_mean.npy`, and `encoder_projection.npy` when whitened)
/// when it has one, looked up in its map when it is localized ([`localized_dataset`]), and checked against the identity and dimension the dataset records, so
/// a policy never sees embeddings of another encoder.
///
/// # Errors
///
/// If the encoder cannot be built, or its identity or dimension differs from the dataset's.
pub fn dataset_encoder(
    args: &crate::EncoderArgs,
    processed: &Path,
) -> Result<(Box<dyn Encoder>, minav_core::processed::ProcessedMeta)> {
    let meta = processed_meta(processed)?;
    dataset_encoder_seeing(args, processed, stored_codec(&meta))
}

/// [`dataset_encoder`], seeing its images as `codec` stores them (`None`: as they come) rather
/// than as the dataset's recording stored its frames: for diagnostics that compare the two.
///
/// # Errors
///
/// As [`dataset_encoder`].
pub fn dataset_encoder_seeing(
    args: &crate::EncoderArgs,
    processed: &Path,
    codec: Option<minav_core::processed::FrameCodec>,
) -> Result<(Box<dyn Encoder>, minav_core::processed::ProcessedMeta)> {
    let meta = processed_meta(processed)?;
    // No --encoder given: the dataset's own, if it needs no weights.
    let inferred = match args.encoder {
        None => crate::EncoderArgs::for_identity(&meta.encoder)?,
        Some(_) => None,
    };
    let (encoder, _) = inferred.as_ref().unwrap_or(args).build()?;
    let mut encoder = as_stored(encoder, codec)?;
    if processed.join(ENCODER_MEAN).exists() {
        encoder = load_fitted(encoder, processed)?;
    }
    if processed.join(LOCALIZER_CONFIG).exists() {
        encoder = load_localized(encoder, processed)?;
    }
    if encoder.identity() != meta.encoder || encoder.dim() != meta.dim {
        bail!(
            "{} was encoded by {} (d = {}), but the encoder options give {} (d = {}); pass the \
             options the dataset was processed with{}",
            processed.display(),
            meta.encoder,
            meta.dim,
            encoder.identity(),
            encoder.dim(),
            encoder_flags(&meta.encoder).map_or(String::new(), |f| format!(" ({f})"))
        );
    }
    Ok((encoder, meta))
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

/// The command-line options that rebuild a weight-free encoder from a dataset's encoder
/// identity (`pixel-8x8-rgb`, `hist-4x16x3`, `hist-4x16x3-b2-f16`, or either inside a fitted identity such as
/// `centered-<hash>-hist-4x16x3`); `None` for the others, which need their weights named.
pub fn encoder_flags(identity: &str) -> Option<String> {
    let base = identity
        .rsplit_once("-pixel-")
        .map(|(_, b)| format!("pixel-{b}"))
        .or_else(|| identity.rsplit_once("-hist-").map(|(_, b)| format!("hist-{b}")));
    let base = base.as_deref().unwrap_or(identity);
    if let Some((w, h)) = base.strip_prefix("pixel-").and_then(|g| g.strip_suffix("-rgb")?.split_once('x')) {
        // The identity says WIDTHxHEIGHT, the option HEIGHTxWIDTH.
        return Some(format!("--encoder pixel --pixel-grid {h}x{w}"));
    }
    let rest = base.strip_prefix("hist-")?;
    let (rest, floor) = match rest.split_once("-f") {
        Some((rest, bins)) => (rest, format!(" --floor-line {bins}")),
        None => (rest, String::new()),
    };
    Some(match rest.split_once("-b") {
        Some((bins, bands)) => format!("--encoder histogram --histogram {bins} --histogram-bands {bands}{floor}"),
        None => format!("--encoder histogram --histogram {rest}{floor}"),
    })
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

/// The best checkpoint of `run/ranking.json` (written by `select`).
///
/// # Errors
///
/// If the file is missing, malformed or empty.
pub fn best_checkpoint(run: &Path) -> Result<std::path::PathBuf> {
    let path = run.join("ranking.json");
    let bytes = std::fs::read(&path)
        .with_context(|| format!("reading {} (run `select` first, or pass --checkpoint)", path.display()))?;
    let ranking: minav_rl::Ranking =
        serde_json::from_slice(&bytes).with_context(|| format!("{}: not a ranking", path.display()))?;
    ranking.ranking.first().map(|r| r.checkpoint.clone()).with_context(|| format!("{}: ranks nothing", path.display()))
}

/// The ranking kept at `path` (a run's `ranking.json`) if it ranks exactly `checkpoints`
/// with `config`, with a privileged critic or without as asked, also when the run directory
/// was moved or copied since (its checkpoints are then found by name, and the file is
/// rewritten with their new paths; [`minav_rl::Ranking::relocated`]), and each checkpoint
/// still holds the bytes it was ranked with ([`minav_rl::Ranking::same_content`]). FQE is
/// seeded, so fitting it again would give the same scores. `None` for a missing or
/// unreadable file, one made for other checkpoints, contents or settings, or one written
/// before contents were kept: the caller fits and replaces it.
///
/// # Errors
///
/// If a checkpoint cannot be read, or a relocated ranking cannot be written back.
pub fn kept_ranking(
    path: &Path,
    checkpoints: &[std::path::PathBuf],
    config: &minav_rl::FqeConfig,
    privileged_critic: bool,
) -> Result<Option<minav_rl::Ranking>> {
    let Ok(previous) = minav_core::files::read_json::<minav_rl::Ranking>(path) else { return Ok(None) };
    let Some(kept) = previous.relocated(checkpoints).filter(|r| r.ranks(checkpoints, config, privileged_critic)) else {
        return Ok(None);
    };
    if !kept.same_content()? {
        return Ok(None);
    }
    if kept != previous {
        minav_core::files::write_json(path, &kept)?;
    }
    Ok(Some(kept))
}

/// Fits FQE for every checkpoint of a run trained with `train` on `ds` and writes the
/// ranking to `out` (`minav_rl::select_with_critic`), with a progress bar: goals relabelled
/// and rewarded as in training, and for a run whose critic learned on pose features
/// (`train.pose_critic`), FQE critics on the same pose features. `threads` is passed to
/// [`minav_rl::checkpoint::load_agent`].
///
/// # Errors
///
/// If the samplers cannot be built (no valid goals, no poses for a pose critic) or FQE
/// fails for a checkpoint.
pub fn fit_ranking(
    ds: &minav_core::processed::ProcessedDataset,
    train: &minav_rl::TrainConfig,
    checkpoints: &[std::path::PathBuf],
    fqe: &minav_rl::FqeConfig,
    threads: Option<usize>,
    out: &Path,
) -> Result<minav_rl::Ranking> {
    let sampler = minav_rl::HindsightGoalSampler::new(train.hindsight)?;
    let batches = minav_rl::BatchSampler::new(ds, &sampler, train.reward)?;
    let pose_ds = train.pose_critic.map(|pc| minav_rl::train::pose_dataset(ds, &pc)).transpose()?;
    let critic_batches =
        pose_ds.as_ref().map(|p| minav_rl::train::critic_sampler(ds, p, &sampler, train)).transpose()?;
    let per_checkpoint = fqe.updates_per_checkpoint();
    let mut bar = crate::Progress::new("fqe", per_checkpoint * checkpoints.len() as u64);
    let ranking = minav_rl::select_with_critic(
        checkpoints,
        &mut |d| minav_rl::checkpoint::load_agent(d, threads),
        &batches,
        critic_batches.as_ref(),
        fqe,
        Some(out),
        &mut |k, t, _| bar.update(k as u64 * per_checkpoint + t),
    )?;
    bar.finish();
    Ok(ranking)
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

/// `inner` centred on the mean saved at `path` (an `encoder_mean.npy`).
///
/// # Errors
///
/// If the file cannot be read or its length is not the encoder's dimension.
pub fn load_centered(inner: Box<dyn Encoder>, path: &Path) -> Result<Box<dyn Encoder>> {
    let mean: ndarray::Array1<f32> = read_npy(path, "a 1-D float32 .npy")?;
    if mean.len() != inner.dim() {
        bail!("{}: a mean of {} values, but the encoder gives d = {}", path.display(), mean.len(), inner.dim());
    }
    Ok(Box::new(CenteredEncoder::new(inner, mean.to_vec()).with_context(|| path.display().to_string())?))
}

/// The file a localized dataset keeps its map in: the embeddings of the dataset it was
/// localized from (`[N, d]`), taken at its `poses.npy`.
pub const LOCALIZER_MAP: &str = "localizer_map.npy";

/// The file a localized dataset keeps its [`LocalizeConfig`](minav_core::localize::LocalizeConfig)
/// in, with the identity of the encoder it was localized from.
pub const LOCALIZER_CONFIG: &str = "localizer.json";

/// What [`LOCALIZER_CONFIG`] holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LocalizerFile {
    config: minav_core::localize::LocalizeConfig,
    /// The identity of the encoder whose embeddings the map holds.
    inner: String,
    /// How far each frame's estimate lies from its recorded pose.
    report: minav_core::localize::LocalizationReport,
}

/// A [`LOCALIZER_CONFIG`] file. One written before the config had a `fit` averaged its
/// neighbours, and says so by leaving the field out: it is read as `"mean"` (the config's
/// default is now the linear fit), so that a dataset localized then keeps its encoder.
fn read_localizer_file(bytes: &[u8]) -> Result<LocalizerFile> {
    let mut value: serde_json::Value = serde_json::from_slice(bytes)?;
    if let Some(config) = value.get_mut("config").and_then(serde_json::Value::as_object_mut) {
        config.entry("fit").or_insert_with(|| serde_json::json!("mean"));
    }
    Ok(serde_json::from_value(value)?)
}

/// The localizer config of the localized dataset in `processed`.
fn localizer_file(processed: &Path) -> Result<LocalizerFile> {
    let path = processed.join(LOCALIZER_CONFIG);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    read_localizer_file(&bytes).with_context(|| format!("{}: not a localizer config", path.display()))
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

/// The routes through the cells the localized dataset in `processed` visited, for waypoints
/// ([`minav_core::waypoints::RouteMap`]): its recorded poses, binned as `config` says, with the
/// pose features its localizer gives.
///
/// # Errors
///
/// If `processed` is not a localized dataset (waypoints read places out of pose features), or
/// its files cannot be read.
pub fn route_map(
    processed: &Path,
    config: &minav_core::waypoints::WaypointConfig,
) -> Result<std::sync::Arc<minav_core::waypoints::RouteMap>> {
    if !processed.join(LOCALIZER_CONFIG).exists() {
        bail!(
            "waypoints need a localized dataset (its features say where a view was taken), but {} has no {}",
            processed.display(),
            LOCALIZER_CONFIG
        );
    }
    let file = localizer_file(processed)?;
    let poses: ndarray::Array2<f32> = read_npy(&processed.join("poses.npy"), "a 2-D float32 .npy")?;
    let map = minav_core::waypoints::RouteMap::new(poses.view(), &file.config.features, config)
        .with_context(|| format!("the recorded poses in {}", processed.display()))?;
    Ok(std::sync::Arc::new(map))
}

/// `base` (the processed dataset in `base_dir`) localized in itself
/// ([`minav_core::localize::localize_dataset`]), as a processed dataset of its own in `out`:
/// the pose features of each frame's estimate as its embeddings, the map ([`LOCALIZER_MAP`]),
/// the config ([`LOCALIZER_CONFIG`]) and the base encoder's fit (`encoder_mean.npy`,
/// `encoder_projection.npy`) beside it, so that [`dataset_encoder`] rebuilds its encoder from
/// `out` alone. A dataset already in `out` from the same base and config is loaded instead.
/// Returns the dataset, how far its frames' estimates lie from their recorded poses, and
/// whether it was kept.
///
/// # Errors
///
/// If the base has no poses, the config is invalid, or a file cannot be read or written.
pub fn localized_dataset(
    base: &minav_core::processed::ProcessedDataset,
    base_dir: &Path,
    out: &Path,
    config: &minav_core::localize::LocalizeConfig,
) -> Result<(minav_core::processed::ProcessedDataset, minav_core::localize::LocalizationReport, bool)> {
    use minav_core::localize::{Localizer, localized_identity};
    if let Ok(bytes) = std::fs::read(out.join(LOCALIZER_CONFIG))
        && let Ok(file) = read_localizer_file(&bytes)
        && file.config == *config
        && file.inner == base.meta.encoder
        && let Ok(kept) = minav_core::processed::ProcessedDataset::load(out)
    {
        let poses = base.poses.as_ref().context("the base dataset has no poses.npy")?;
        let localizer = Localizer::of_config(base.embeddings.clone(), poses.view(), config)?;
        if kept.meta.encoder == localized_identity(&localizer, &config.features, &base.meta.encoder)
            && kept.len() == base.len()
        {
            let mut kept = kept;
            if kept.meta.codec != base.meta.codec {
                // Localized before the base recorded its codec: the base's, as it says now.
                kept.meta.codec = base.meta.codec;
                write_json(&out.join("meta.json"), &serde_json::to_value(&kept.meta)?)?;
            }
            return Ok((kept, file.report, true));
        }
    }
    let (mut ds, localizer, report) = minav_core::localize::localize_dataset(base, config)
        .with_context(|| format!("localizing {} in itself", base_dir.display()))?;
    ds.meta.config = serde_json::json!({"localize": config, "base": base_dir, "base_config": base.meta.config});
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for fit in [ENCODER_MEAN, ENCODER_PROJECTION] {
        let from = base_dir.join(fit);
        if from.exists() {
            std::fs::copy(&from, out.join(fit))
                .with_context(|| format!("copying {} into {}", from.display(), out.display()))?;
        }
    }
    write_npy(&out.join(LOCALIZER_MAP), &localizer.map().to_owned())?;
    ds.save(out).with_context(|| format!("writing the localized dataset {}", out.display()))?;
    // Last: its presence says the rest is complete.
    let file = LocalizerFile { config: *config, inner: base.meta.encoder.clone(), report };
    write_json(&out.join(LOCALIZER_CONFIG), &serde_json::to_value(&file)?)?;
    Ok((ds, report, false))
}

/// `inner` (the base encoder, with its fit) looked up in the map a localized dataset keeps in
/// `processed` ([`LOCALIZER_MAP`], its `poses.npy` and [`LOCALIZER_CONFIG`]).
///
/// # Errors
///
/// If a file is missing or unreadable, or the map does not match `inner`.
pub fn load_localized(inner: Box<dyn Encoder>, processed: &Path) -> Result<Box<dyn Encoder>> {
    Ok(Box::new(localized_encoder(inner, processed)?))
}

/// [`load_localized`]'s encoder as itself, which also tells the poses it reads off a view
/// ([`LocalizedEncoder::locate`](minav_core::localize::LocalizedEncoder::locate)).
///
/// # Errors
///
/// As [`load_localized`].
pub fn localized_encoder(
    inner: Box<dyn Encoder>,
    processed: &Path,
) -> Result<minav_core::localize::LocalizedEncoder<Box<dyn Encoder>>> {
    let file = localizer_file(processed)?;
    if inner.identity() != file.inner {
        bail!(
            "{} maps embeddings of {}, but the encoder is {}",
            processed.join(LOCALIZER_MAP).display(),
            file.inner,
            inner.identity()
        );
    }
    let map: ndarray::Array2<f32> = read_npy(&processed.join(LOCALIZER_MAP), "a 2-D float32 .npy")?;
    let poses: ndarray::Array2<f32> = read_npy(&processed.join("poses.npy"), "a 2-D float32 .npy")?;
    let localizer = minav_core::localize::Localizer::of_config(map, poses.view(), &file.config)
        .with_context(|| format!("the map in {}", processed.display()))?;
    minav_core::localize::LocalizedEncoder::new(inner, localizer, &file.config.features)
        .with_context(|| format!("the map in {}", processed.display()))
}
