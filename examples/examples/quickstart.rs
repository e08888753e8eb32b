//! The whole method on the simulator in one command: collect exploration data with pink noise,
//! encode it, look every view up in the exploration, train an offline policy, pick a checkpoint
//! with FQE, and drive to image goals, with a report.
//!
//! ```text
//! cargo run --release -p minav-examples --example quickstart
//! cargo run --release -p minav-examples --example quickstart -- --layout standard --minutes 120 --seed 2 --out qs-standard/
//! cargo run --release -p minav-examples --example quickstart -- --config examples/configs/quickstart-1h-td3bc.toml --out qs-td3bc/
//! ```
//!
//! The defaults ([`QuickstartConfig`]'s `Default`) are the configuration measured best within
//! 15 minutes on a 2-core CPU: 4 simulated hours of pink-uniform noise, strip colour
//! histograms, every view looked up among the recorded frames (`minav_core::localize`, the
//! dataset in `localized/`, so that the policy and the arrival test work on where each view was
//! taken), and GCIVL with a critic on the recorded poses (`minav_rl::gcivl`; the deployed actor
//! sees only the features); the evaluation guides the policy along the exploration's routes to
//! a far goal (`[eval.waypoints]`, `minav_core::waypoints`; `navigate --waypoints` does the same
//! on a robot). These are the library's recipe, `minav_rl::recipe::Recipe::quickstart`;
//! `--recipe method` runs the paper's TD3+BC on 1 h of the histograms as encoded instead
//! (`Recipe::method`, the same as `examples/configs/quickstart-1h-td3bc.toml`).
//!
//! Everything goes under `--out` (default `quickstart/`): `recording/`, `processed/`,
//! `localized/`, `run/` (checkpoints, metrics, plots, `ranking.json`), `report.json`,
//! `report.md`, `map.png`, `checkpoints.png` (success and false arrivals per checkpoint, FQE's
//! choice marked), `fqe.png` (FQE's score against success) and `meta.json`. Running the same
//! command again reuses every finished stage (and resumes an unfinished one); each
//! checkpoint's evaluation is kept in `run/evaluations/` under the checkpoint's content and
//! everything else it depends on, and driven again only when that changed. `--config FILE`
//! reads any fields of [`QuickstartConfig`] from TOML, merged over the defaults table by table
//! (given again, the files are merged in order); an optional table is switched off with
//! `false` (`localize = false`, `[train] pose_critic = false`: `minav_core::switch`). An
//! `[arrival]` table also trains a learned arrival test on the recorded poses
//! (`minav_rl::arrival`) into `run/arrival/` and declares arrival by it when evaluating.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use minav_core::aliasing::{AliasProbeConfig, AliasReport, alias_probe_dataset};
use minav_core::files::StageMeta;
use minav_core::localize::LocalizeConfig;
use minav_core::localize::store::{self, Localized};
use minav_core::process::{ProcessConfig, process_recording};
use minav_core::processed::ProcessedDataset;
use minav_core::readout::{ReadoutConfig, ReadoutReport, pose_readout_dataset};
use minav_core::{Encoder, GoalFilterConfig, PixelGoalFilter};
use minav_encoders::{EncoderSpec, HistogramEncoderConfig, PixelEncoderConfig, WhiteningConfig, stack};
use minav_examples::stages;
use minav_noise::NoiseKind;
use minav_rl::FqeConfig;
use minav_rl::arrival::{ArrivalHead, ArrivalHeadConfig};
use minav_rl::recipe::Recipe;
use minav_rl::run::{RANKING, rank_run};
use minav_rl::train::{TrainConfig, train};
use minav_robots::safety::SafetyConfig;
use minav_robots::sim::eval::{EvalConfig, EvalSummary, EvalWorker, evaluate_parallel, sample_pairs};
use minav_robots::sim::{CameraConfig, SimConfig, SimRobot};
use serde::{Deserialize, Serialize};

#[derive(Parser, Debug)]
#[command(about = "The whole minav pipeline on the simulator, with a report")]
struct Args {
    /// Simulator layout: simple, standard, complex or a layout file [default: simple, or the
    /// config's].
    #[arg(long)]
    layout: Option<String>,
    /// Simulated collection time, minutes [default: 240, or the config's].
    #[arg(long)]
    minutes: Option<f64>,
    /// Seed of everything (collection, training, evaluation pairs) [default: 1, or the config's].
    #[arg(long)]
    seed: Option<u64>,
    /// Output directory.
    #[arg(long, default_value = "quickstart")]
    out: PathBuf,
    /// The recipe the config starts from: quickstart (the defaults) or method (the paper's
    /// TD3+BC on the features as encoded, 1 h).
    #[arg(long, default_value = "quickstart")]
    recipe: String,
    /// A TOML file with any fields of the quickstart config, over the recipe's; given again,
    /// the files are merged in order (a later one wins; command-line options win over all).
    #[arg(long)]
    config: Vec<PathBuf>,
    /// Use DINOv3 instead of the weight-free encoder (`encoder`, strip colour histograms by
    /// default): its config.json ...
    #[arg(long, requires = "dinov3_weights")]
    dinov3_config: Option<PathBuf>,
    /// ... and its model.safetensors.
    #[arg(long, requires = "dinov3_config")]
    dinov3_weights: Option<PathBuf>,
    /// Episodes evaluated at once, each thread with its own encoder and policy (0: one per
    /// core). The reports are the same at any count.
    #[arg(long, default_value_t = 0)]
    eval_threads: usize,
}

/// Every setting of the quickstart, with its defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct QuickstartConfig {
    layout: String,
    minutes: f64,
    seed: u64,
    noise: NoiseKind,
    steps_per_episode: u32,
    camera: CameraConfig,
    /// The weight-free encoder used when DINOv3 is not given: `pixel` or `histogram`.
    encoder: SimEncoder,
    /// The pixel encoder's grid (with `encoder = "pixel"`).
    pixel: PixelEncoderConfig,
    /// The histogram encoder's bins (with `encoder = "histogram"`).
    histogram: HistogramEncoderConfig,
    /// Frames the encoder's mean (and whitening) is fitted on (0: no fit, raw embeddings).
    fit_frames: usize,
    /// PCA-whiten the fitted embeddings (`minav_encoders::WhitenedEncoder`); false: only centre.
    whiten: bool,
    /// How to whiten.
    whitening: WhiteningConfig,
    /// Processing: chunk size, and which action of each record to train on.
    process: ProcessConfig,
    /// Look every view up in the exploration (`[localize]`, `minav_core::localize::LocalizeConfig`;
    /// an empty table takes its defaults): the policy, the reward and the arrival test then work
    /// on the pose features of where each view was estimated to be taken, the dataset in
    /// `localized/`. Default: on, at its defaults; `localize = false` uses the features as
    /// encoded.
    #[serde(deserialize_with = "minav_core::switch::table")]
    localize: Option<LocalizeConfig>,
    train: TrainConfig,
    fqe: FqeConfig,
    eval: EvalConfig,
    /// A learned arrival test (`[arrival]`, `minav_rl::arrival::ArrivalHeadConfig`; an empty
    /// table takes its defaults), trained on the recorded poses into `run/arrival/` and used in
    /// place of the similarity threshold when evaluating. Default: none (`arrival = false`).
    #[serde(deserialize_with = "minav_core::switch::table")]
    arrival: Option<ArrivalHeadConfig>,
}

/// The defaults are the library's quickstart recipe ([`Recipe::quickstart`]) on the simulator's
/// `simple` layout with a 64x64 camera, evaluated behind a safety layer that slides off walls
/// (`slide_distance_m = 0.4`). `--recipe method` starts from [`Recipe::method`] instead (the
/// paper's TD3+BC on the histograms as encoded, 1 h: 2.5%); `examples/configs/recipe-8h-localized.toml`
/// is the quickstart at 8 h and 90,000 updates with a teacher actor on the poses (82% on
/// `simple`, about 45 minutes).
impl Default for QuickstartConfig {
    fn default() -> Self {
        Self::of_recipe(Recipe::quickstart()).expect("the quickstart recipe's encoder is weight-free")
    }
}

impl QuickstartConfig {
    /// `recipe` on the simulator: the `simple` layout, a 64x64 camera, and the evaluation's
    /// defaults with a safety layer that slides off walls.
    fn of_recipe(recipe: Recipe) -> Result<Self> {
        let pixel = PixelEncoderConfig { width: 8, height: 8, color: true };
        let (encoder, pixel, histogram) = match recipe.encoder {
            EncoderSpec::Pixel(p) => (SimEncoder::Pixel, p, HistogramEncoderConfig::default()),
            EncoderSpec::Histogram(h) => (SimEncoder::Histogram, pixel, h),
            other => bail!(
                "the quickstart's recipe names the encoder {other:?}; the quickstart takes a weight-free encoder \
                 (pixel or histogram) from its recipe, and DINOv3 from --dinov3-config and --dinov3-weights"
            ),
        };
        Ok(Self {
            layout: "simple".into(),
            minutes: recipe.minutes,
            seed: recipe.seed,
            noise: recipe.noise,
            steps_per_episode: recipe.steps_per_episode,
            camera: CameraConfig { width: 64, height: 64, ..CameraConfig::default() },
            encoder,
            pixel,
            histogram,
            fit_frames: recipe.fit_frames,
            whiten: recipe.whitening.is_some(),
            whitening: recipe.whitening.unwrap_or(WhiteningConfig { components: 64, ..WhiteningConfig::default() }),
            process: recipe.process,
            localize: recipe.localize,
            train: recipe.train,
            fqe: recipe.fqe,
            eval: EvalConfig {
                safety: SafetyConfig { slide_distance_m: 0.4, ..SafetyConfig::default() },
                navigate: recipe.navigate,
                waypoints: recipe.waypoints,
                ..EvalConfig::default()
            },
            arrival: None,
        })
    }
}

/// The weight-free encoders the quickstart can use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
enum SimEncoder {
    /// `minav_encoders::PixelEncoder`.
    Pixel,
    /// `minav_encoders::HistogramEncoder`.
    Histogram,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

/// The config the run uses: the command line's options over the file's, one seed for
/// everything, one similarity threshold for the training reward and the arrival test, and
/// every part checked before any work.
fn settle(mut cfg: QuickstartConfig, args: &Args) -> Result<QuickstartConfig> {
    if let Some(l) = &args.layout {
        cfg.layout = l.clone();
    }
    if let Some(m) = args.minutes {
        cfg.minutes = m;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if !(cfg.minutes.is_finite() && cfg.minutes > 0.0) {
        bail!("--minutes must be a positive number, got {}", cfg.minutes);
    }
    cfg.train.seed = cfg.seed;
    // One threshold for the reward and the arrival test: `[eval.navigate.reward]` sets both.
    if cfg.train.reward != minav_core::RewardConfig::default() && cfg.train.reward != cfg.eval.navigate.reward {
        bail!(
            "[train.reward] delta_done = {} differs from [eval.navigate.reward] delta_done = {}: the quickstart \
             trains and evaluates with one threshold; set it in [eval.navigate.reward]",
            cfg.train.reward.delta_done,
            cfg.eval.navigate.reward.delta_done
        );
    }
    cfg.train.reward = cfg.eval.navigate.reward;
    cfg.eval.seed = cfg.seed;
    if let Some(a) = &mut cfg.arrival {
        a.seed = cfg.seed;
        a.validate().context("[arrival]")?;
    }
    if let Some(l) = &cfg.localize {
        l.validate().context("[localize]")?;
    }
    if cfg.eval.waypoints.is_some() && cfg.localize.is_none() {
        bail!(
            "[eval.waypoints] needs [localize]: waypoints read places out of the pose features of the looked-up \
             views; with localize = false, set waypoints = false in [eval]"
        );
    }
    cfg.train.validate().context("[train]")?;
    cfg.fqe.validate().context("[fqe]")?;
    cfg.eval.validate().context("[eval]")?;
    Ok(cfg)
}

fn real_main(args: Args) -> Result<()> {
    let started = Instant::now();
    let base = QuickstartConfig::of_recipe(Recipe::named(&args.recipe)?).context("--recipe")?;
    let cfg = settle(minav_examples::load_configs_over(base, &args.config)?, &args)?;
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let sim_config =
        SimConfig { layout: cfg.layout.clone(), camera: cfg.camera, seed: cfg.seed, ..SimConfig::default() };
    let sim = SimRobot::new(sim_config.clone())?; // the layout and camera are checked before any work
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::SeqCst));
    let mut timings = serde_json::Map::new();

    // 1. Collect.
    let t = Instant::now();
    let rec = out.join("recording");
    let total_steps = (cfg.minutes * 60.0 * sim_config.streamer.action_rate_hz).round() as u64;
    stages::collect_sim(&rec, &sim_config, cfg.noise, total_steps, cfg.steps_per_episode, cfg.seed)?;
    timings.insert("collect_s".into(), t.elapsed().as_secs_f64().into());
    let coverage = stages::coverage(&rec, sim.grid().extent(), stages::COVERAGE_BINS_PER_M)?;
    println!("coverage (normalised entropy): {}", coverage.summary());

    // 2. Process.
    let t = Instant::now();
    let processed = out.join("processed");
    let mut encoder = build_encoder(&args, &cfg, &rec, &processed, None)?;
    let filter = PixelGoalFilter::new(GoalFilterConfig::default())?;
    let mut bar = minav_examples::Progress::new("process", 0);
    let done = process_recording(
        &rec,
        &mut *encoder,
        &filter,
        &processed,
        &cfg.process,
        serde_json::json!({"quickstart": cfg}),
        &mut |p| {
            bar.set_total(p.total);
            bar.update(p.done);
            stop_requested(&stop)
        },
    )?;
    bar.finish();
    let how = done.summary();
    let mut ds = done.dataset;
    // The evaluation's live views and goal photos go through the codec the recording's frames
    // went through (unless `[eval] live_images = "as-taken"`).
    let codec = cfg.eval.live_images.codec(ds.meta.codec);
    println!("processed: {} frames, d = {}, encoder {}; {how}", ds.len(), ds.dim(), ds.meta.encoder);
    let mut localized = None;
    if let Some(l) = &cfg.localize {
        let dir = out.join("localized");
        let Localized { dataset: lds, report, kept } = store::localize_into(&ds, &processed, &dir, l)?;
        println!(
            "localized{}: each frame looked up among the frames over {} records away: {}",
            if kept { " (kept)" } else { "" },
            l.exclude_records,
            report.summary()
        );
        encoder = Box::new(store::open(encoder, &dir)?);
        ds = lds;
        localized = Some((*l, report));
    }
    let probe_config = AliasProbeConfig { threshold: cfg.eval.navigate.reward.delta_done, ..Default::default() };
    let aliasing = probe_features(&ds, &probe_config)?;
    let readout = read_out_poses(&ds);
    timings.insert("process_s".into(), t.elapsed().as_secs_f64().into());

    // 3. Train.
    let t = Instant::now();
    let run = out.join("run");
    let mut bar = minav_examples::Progress::new("train", cfg.train.steps);
    let summary = train(&ds, &run, &cfg.train, &mut |p| {
        bar.update(p.step);
        stop_requested(&stop)
    })?;
    bar.finish();
    if summary.stopped_early {
        println!("stopped during training at step {}; run the same command again to resume", summary.steps);
        return Ok(());
    }
    println!(
        "trained {} steps ({} this time), {} checkpoints written",
        summary.steps,
        summary.steps - summary.resumed_from,
        summary.checkpoints.len()
    );
    timings.insert("train_s".into(), t.elapsed().as_secs_f64().into());

    // 3b. The learned arrival test, if asked for (reused when run/arrival holds one of this
    //     config and encoder).
    let head = match &cfg.arrival {
        Some(a) => {
            let t = Instant::now();
            let dir = run.join("arrival");
            let head = match ArrivalHead::load(&dir) {
                Ok(h) if h.meta().config == *a && h.meta().encoder == ds.meta.encoder => h,
                _ => {
                    let h = stages::train_arrival(&ds, a)?;
                    h.save(&dir)?;
                    h
                }
            };
            if let Some(v) = head.meta().validation {
                println!("arrival head: held-out episodes at p >= {}: {v}", head.threshold());
            }
            timings.insert("arrival_s".into(), t.elapsed().as_secs_f64().into());
            Some(head)
        }
        None => None,
    };
    let arrival = minav_examples::arrival_test(
        head.as_ref(),
        minav_examples::WithSimilarity::Alone,
        cfg.eval.navigate.reward.delta_done,
    );

    // 4. Select with FQE.
    let t = Instant::now();
    // A ranking of these checkpoints with this FQE config is reused (FQE is seeded: it would
    // give the same scores), also when the run directory has moved since (its checkpoints are
    // found by name); any other, or an unreadable one, is fitted again and replaced. A run
    // whose critic learned on pose features is ranked by FQE critics on them too.
    let mut bar = minav_examples::Progress::new("fqe", 0);
    let selection = rank_run(&ds, &run, &cfg.fqe, None, false, &mut |done, total| {
        bar.set_total(total);
        bar.update(done);
    })?;
    bar.finish();
    let ranking = selection.ranking;
    if selection.kept {
        println!("select: reusing {} ({} checkpoints)", run.join(RANKING).display(), ranking.ranking.len());
    }
    timings.insert("select_s".into(), t.elapsed().as_secs_f64().into());

    // 5. Evaluate every checkpoint on the same pairs (the chosen one for the report, all of them
    //    for FQE's rank correlation with true success). Each evaluation is kept in
    //    run/evaluations/ under everything it depends on, and read back when run again.
    let t = Instant::now();
    let pairs = sample_pairs(&sim, &cfg.eval)?;
    println!("evaluate: live views and goal photos encoded {}", stack::describe_live(codec));
    let bar =
        std::sync::Mutex::new(minav_examples::Progress::new("evaluate", (pairs.len() * ranking.ranking.len()) as u64));
    // Each evaluation thread's own encoder, built as above (the fit and the map are read back
    // from where they were saved), and checked to be the same.
    let identity = encoder.identity();
    let make_encoder = || -> Result<Box<dyn Encoder>> {
        let mut e = build_encoder(&args, &cfg, &rec, &processed, codec)?;
        if cfg.localize.is_some() {
            e = Box::new(store::open(e, &out.join("localized"))?);
        }
        anyhow::ensure!(e.identity() == identity, "an evaluation thread's encoder is {}, not {identity}", e.identity());
        Ok(e)
    };
    let common_key = serde_json::json!({
        "encoder": &identity,
        "live_images": codec.and_then(|c| c.round_trip_quality()).map(|q| format!("jpeg-{q}")),
        "arrival": arrival.describe(),
        "arrival_head": head.as_ref().map(|_| minav_core::files::sha256_of_dir(&run.join("arrival"))).transpose()?,
        "eval": cfg.eval,
        "world": sim_config,
        "pairs": pairs,
        "minav_version": env!("CARGO_PKG_VERSION"),
    });
    // `settle` has checked that waypoints come with the localized dataset they read.
    let routes =
        cfg.eval.waypoints.as_ref().map(|w| store::route_map(&out.join("localized"), w).map(Arc::new)).transpose()?;
    let mut rows = Vec::new();
    let mut chosen = None;
    let mut reused = 0;
    for (k, r) in ranking.ranking.iter().enumerate() {
        let name = r.checkpoint.file_name().map_or_else(|| format!("{k}"), |n| n.to_string_lossy().into_owned());
        // The ranking holds each checkpoint's digest (computed by the fit, or checked when it
        // was kept), so the checkpoint is not read again for its key.
        let digest = match &r.checkpoint_sha256 {
            Some(d) => d.clone(),
            None => minav_core::files::sha256_of_dir(&r.checkpoint)?,
        };
        let key = serde_json::json!({"checkpoint": digest, "of": common_key});
        let cache = run.join("evaluations").join(format!("{name}.json"));
        let (eps, was_kept) = stages::cached_evaluation(&cache, &key, k == 0, || {
            let make_worker = || -> minav_core::Result<EvalWorker> {
                let e =
                    make_encoder().map_err(|e| minav_core::Error::plugin("building the evaluation's encoder", e))?;
                Ok((e, stages::guided(minav_rl::checkpoint::load_agent(&r.checkpoint, Some(1))?, routes.as_ref())))
            };
            let progress = |i: usize, _: usize| minav_examples::lock(&bar).update((k * pairs.len() + i) as u64);
            Ok(evaluate_parallel(
                &sim_config,
                &pairs,
                &make_worker,
                &*arrival,
                &cfg.eval,
                args.eval_threads,
                &progress,
            )?)
        })?;
        reused += usize::from(was_kept);
        minav_examples::lock(&bar).update(((k + 1) * pairs.len()) as u64);
        let s = EvalSummary::of(&eps);
        rows.push((r.clone(), s));
        if k == 0 {
            chosen = Some(eps);
        }
    }
    minav_examples::lock(&bar).finish();
    if reused > 0 {
        println!(
            "evaluate: {reused} of {} checkpoints' evaluations reused from {}",
            rows.len(),
            run.join("evaluations").display()
        );
    }
    let episodes = chosen.context("FQE ranked no checkpoints")?;
    timings.insert("evaluate_s".into(), t.elapsed().as_secs_f64().into());

    // 6. Report.
    let scores: Vec<f64> = rows.iter().map(|(r, _)| r.score).collect();
    let success: Vec<f64> = rows.iter().map(|(_, s)| s.success_rate).collect();
    let spearman = minav_core::metrics::spearman(&scores, &success)?;
    timings.insert("total_s".into(), started.elapsed().as_secs_f64().into());
    let extra = serde_json::json!({
        "encoder": ds.meta.encoder,
        "checkpoint": ranking.ranking[0].checkpoint,
        "fqe_spearman": spearman,
        "fqe_privileged_critic": ranking.privileged_critic,
        "fqe_leads": ranking.leads(),
        "arrival_test": arrival.describe(),
        "arrival_head": head.as_ref().map(|h| serde_json::json!({
            "dir": run.join("arrival"), "validation": h.meta().validation,
        })),
        "noise": cfg.noise.as_str(),
        "minutes": cfg.minutes,
        "coverage": coverage,
        "aliasing": aliasing,
        "readout": readout,
        "localized": localized.map(|(config, report)| serde_json::json!({
            "dir": out.join("localized"), "config": config, "report": report,
        })),
        "checkpoints": rows.iter().map(|(r, s)| serde_json::json!({
            "checkpoint": r.checkpoint, "policy_steps": r.policy_steps, "fqe_score": r.score, "fqe_scores": r.scores,
            "success_rate": s.success_rate, "false_arrival_rate": s.false_arrival_rate, "stl": s.stl,
            "timeouts": s.timeouts,
        })).collect::<Vec<_>>(),
        "timings": timings,
    });
    let mut md = String::from(
        "\n## Checkpoints (FQE's ranking, best first)\n\n| checkpoint | steps | FQE score | success rate |\n|---|---:|---:|---:|\n",
    );
    for (r, s) in &rows {
        md.push_str(&format!(
            "| {} | {} | {:.4} | {:.1}% |\n",
            r.checkpoint.display(),
            r.policy_steps,
            r.score,
            100.0 * s.success_rate
        ));
    }
    md.push_str(&format!(
        "\nCollection coverage, normalised entropy H / ln B ({}): {}.\n",
        coverage.bins(),
        coverage.summary()
    ));
    md.push_str(&format!(
        "\nThe features' aliasing at the arrival threshold ({} goal frames against all {} frames; \
         `minav_core::aliasing`): {:.1}% of views within {} m and {} rad of a goal reach it, {:.3}% of views \
         farther than {} m do; {:.1}% of matches lie within {} m.\n",
        aliasing.goals,
        aliasing.frames,
        100.0 * aliasing.near_match_rate,
        probe_config.near_m,
        probe_config.near_rad,
        100.0 * aliasing.far_match_rate,
        probe_config.far_m,
        100.0 * aliasing.match_precision.unwrap_or(0.0),
        probe_config.near_m,
    ));
    if let Some((config, report)) = &localized {
        md.push_str(&format!(
            "\nEvery view looked up among the recorded frames (`minav_core::localize`, the dataset in \
             `localized/`). How far each recorded frame, looked up among the frames over {} records away, was \
             placed from where it was recorded: {}. The probes below are of these features.\n",
            config.exclude_records,
            report.summary()
        ));
    }
    if let Some(r) = &readout {
        md.push_str(&format!(
            "\nHow much of a goal's pose within {} m the two views' embeddings tell (`minav_core::readout`, a \
             nearest-neighbour read-out): {}.\n",
            r.config.within_m,
            r.summary()
        ));
    }
    md.push_str(&format!("\nArrival declared by: {}.\n", arrival.describe()));
    md.push_str(&format!(
        "\nFQE's Spearman rank correlation with true success: {}\n",
        spearman.map_or("undefined (constant scores or success)".into(), |v| format!("{v:.3}"))
    ));
    if let Some(line) = minav_examples::describe_lead(&ranking) {
        md.push_str(&format!("\n{line}.\n"));
    }
    let chart_rows: Vec<stages::CheckpointRow> = rows
        .iter()
        .map(|(r, s)| stages::CheckpointRow {
            steps: r.policy_steps,
            fqe_score: r.score,
            success_rate: s.success_rate,
            false_arrival_rate: s.false_arrival_rate,
        })
        .collect();
    for (image, file) in stages::checkpoint_charts(&chart_rows, 0)?.iter().zip(["checkpoints.png", "fqe.png"]) {
        minav_examples::write_png(&out.join(file), image)?;
    }
    md.push_str(
        "\n![Success and false arrivals per checkpoint](checkpoints.png)\n\n![FQE score against success](fqe.png)\n",
    );
    let title = format!("minav quickstart: layout {}, {} min of {} noise", cfg.layout, cfg.minutes, cfg.noise.as_str());
    let summary = stages::write_eval_report(out, &sim, &title, &episodes, &cfg.eval, extra, &md)?;
    StageMeta::new("quickstart", &cfg, &[&rec.join("meta.json")])?.write(out)?;

    println!("\n{}", out.join("report.md").display());
    println!("| layout | episodes | success | false arrivals | mean time (s) | STL | FQE Spearman |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    println!(
        "| {} | {} | {:.1}% | {:.1}% | {:.1} | {:.3} | {} |",
        cfg.layout,
        summary.episodes,
        100.0 * summary.success_rate,
        100.0 * summary.false_arrival_rate,
        summary.mean_time_s,
        summary.stl,
        spearman.map_or("n/a".into(), |v| format!("{v:.2}"))
    );
    println!("of the {} episodes, {}", summary.episodes, summary.timeouts);
    println!("total {:.0} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// The features' aliasing (the recording's poses say where each frame was), printed and
/// returned for the report.
fn probe_features(ds: &ProcessedDataset, config: &AliasProbeConfig) -> Result<AliasReport> {
    let r = alias_probe_dataset(ds, config)?;
    println!(
        "features at similarity >= {}: {:.1}% of views near a goal match it, {:.3}% of views over {} m away do \
         ({:.1}% of matches are within {} m)",
        config.threshold,
        100.0 * r.near_match_rate,
        100.0 * r.far_match_rate,
        config.far_m,
        100.0 * r.match_precision.unwrap_or(0.0),
        config.near_m
    );
    Ok(r)
}

/// How much of a nearby goal's pose the features tell (`minav_core::readout`), printed and
/// returned for the report; a diagnostic, so a read-out that cannot run (too few pairs in a
/// short recording) is a warning, not the run's end.
fn read_out_poses(ds: &ProcessedDataset) -> Option<ReadoutReport> {
    match pose_readout_dataset(ds, &ReadoutConfig::default()) {
        Ok(r) => {
            println!("features' read-out of a goal within {} m: {}", r.config.within_m, r.summary());
            Some(r)
        }
        Err(e) => {
            eprintln!("warning: the features' pose read-out did not run: {e}");
            None
        }
    }
}

fn stop_requested(stop: &AtomicBool) -> ControlFlow<()> {
    if stop.load(Ordering::SeqCst) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
}

/// The encoder: DINOv3 when given, else the configured weight-free one; seeing its images as
/// `codec` stores them (the evaluation's live views and goal photos; `None` for the recording's
/// own frames, already decoded); centred on the recording's mean and whitened (fitted once,
/// saved beside the processed dataset, reused after).
fn build_encoder(
    args: &Args,
    cfg: &QuickstartConfig,
    rec: &Path,
    processed: &Path,
    codec: Option<minav_core::processed::FrameCodec>,
) -> Result<Box<dyn Encoder>> {
    let inner: Box<dyn Encoder> = match (&args.dinov3_config, &args.dinov3_weights) {
        (Some(c), Some(w)) => {
            let options = minav_encoders::Dinov3Options::default();
            Box::new(
                minav_encoders::Dinov3Encoder::from_files(c, w, options)
                    .with_context(|| format!("loading DINOv3 from {} and {}", c.display(), w.display()))?,
            )
        }
        _ => match cfg.encoder {
            SimEncoder::Pixel => Box::new(minav_encoders::PixelEncoder::new(cfg.pixel)?),
            SimEncoder::Histogram => Box::new(minav_encoders::HistogramEncoder::new(cfg.histogram)?),
        },
    };
    let inner = stack::as_stored(inner, codec)?;
    if cfg.fit_frames == 0 {
        return Ok(inner);
    }
    let whitening = cfg.whiten.then_some(&cfg.whitening);
    Ok(stack::fit_encoder(inner, rec, processed, cfg.fit_frames, whitening)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use minav_core::waypoints::WaypointConfig;
    use minav_rl::TeacherConfig;
    use minav_rl::train::Algorithm;
    use minav_robots::sim::eval::LiveImages;

    fn args(extra: &[&str]) -> Args {
        Args::try_parse_from(std::iter::once("quickstart").chain(extra.iter().copied())).unwrap()
    }

    fn load(path: &Path) -> Result<QuickstartConfig> {
        minav_examples::load_config(Some(path))
    }

    /// The committed recipe loads and settles, and says what its header says.
    #[test]
    fn the_8h_recipe_loads_as_documented() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/recipe-8h.toml");
        let cfg = settle(load(&path).unwrap(), &args(&[])).unwrap();
        assert_eq!(cfg.minutes, 480.0);
        assert_eq!(cfg.train.algorithm, minav_rl::train::Algorithm::Gcivl);
        assert_eq!((cfg.train.steps, cfg.train.checkpoint_every), (90_000, 15_000));
        assert!(cfg.train.pose_critic.is_some() && cfg.train.gcivl.teacher.is_some());
        assert_eq!(cfg.eval.safety.slide_distance_m, 0.4);
        // Everything it does not set is the quickstart's default.
        let defaults = QuickstartConfig::default();
        assert_eq!(
            (cfg.layout.as_str(), cfg.encoder, cfg.camera),
            (defaults.layout.as_str(), defaults.encoder, defaults.camera)
        );
        assert_eq!(cfg.eval.navigate, defaults.eval.navigate);
    }

    /// The localized recipe is the 8 h recipe plus `[localize]` with the mean of 5 it was
    /// measured with, nothing else.
    #[test]
    fn the_localized_recipe_is_the_8h_recipe_looked_up() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let recipe = settle(load(&dir.join("recipe-8h.toml")).unwrap(), &args(&[])).unwrap();
        let localized = settle(load(&dir.join("recipe-8h-localized.toml")).unwrap(), &args(&[])).unwrap();
        let mean =
            LocalizeConfig { fit: minav_core::localize::PoseFit::Mean, neighbours: 5, ..LocalizeConfig::default() };
        assert_eq!(localized.localize, Some(mean));
        assert_eq!(QuickstartConfig { localize: None, ..localized }, recipe);
    }

    /// The defaults are the localized recipe with six values cut to the 15 minutes, without the
    /// teacher, with the lookup's linear fit, with waypoints and with live images as stored,
    /// nothing else; `quickstart-mean-lookup.toml` is the defaults with the mean of 5, no
    /// waypoints and live images as rendered.
    #[test]
    fn the_defaults_are_the_localized_recipe_cut_to_the_budget() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let recipe = settle(load(&dir.join("recipe-8h-localized.toml")).unwrap(), &args(&[])).unwrap();
        let quick = settle(QuickstartConfig::default(), &args(&[])).unwrap();
        assert_eq!(quick.minutes, 240.0);
        assert_eq!((quick.train.steps, quick.train.checkpoint_every), (40_000, 10_000));
        let g = quick.train.gcivl;
        assert_eq!((g.tau, g.actor_optim.lr, g.value_optim.lr), (0.02, 1e-3, 1e-3));
        let mut back = quick.clone();
        back.minutes = recipe.minutes;
        back.train.steps = recipe.train.steps;
        back.train.checkpoint_every = recipe.train.checkpoint_every;
        back.train.gcivl.tau = recipe.train.gcivl.tau;
        back.train.gcivl.actor_optim = recipe.train.gcivl.actor_optim;
        back.train.gcivl.value_optim = recipe.train.gcivl.value_optim;
        assert_eq!((quick.train.gcivl.teacher, recipe.train.gcivl.teacher), (None, Some(TeacherConfig::default())));
        back.train.gcivl.teacher = recipe.train.gcivl.teacher;
        assert_eq!(quick.localize, Some(LocalizeConfig::default()));
        back.localize = recipe.localize;
        assert_eq!((quick.eval.waypoints, recipe.eval.waypoints), (Some(WaypointConfig::default()), None));
        back.eval.waypoints = None;
        assert_eq!((quick.eval.live_images, recipe.eval.live_images), (LiveImages::AsStored, LiveImages::AsTaken));
        back.eval.live_images = LiveImages::AsTaken;
        assert_eq!(back, recipe);
        let mean = settle(load(&dir.join("quickstart-mean-lookup.toml")).unwrap(), &args(&[])).unwrap();
        let mut plain = quick.clone();
        plain.eval.waypoints = None;
        plain.eval.live_images = LiveImages::AsTaken;
        assert_eq!(QuickstartConfig { localize: quick.localize, ..mean }, plain);
        assert_eq!(mean.localize, recipe.localize);
    }

    /// `evaluate-quickstart.toml` is the defaults' evaluation, so `evaluate` with it reproduces
    /// the quickstart's numbers.
    #[test]
    fn the_evaluate_config_is_the_defaults_evaluation() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/evaluate-quickstart.toml");
        let eval: EvalConfig = minav_examples::load_config(Some(&path)).unwrap();
        assert_eq!(eval, settle(QuickstartConfig::default(), &args(&[])).unwrap().eval);
    }

    /// The old defaults' file is the method's TD3+BC on 1 h of the histograms as encoded.
    #[test]
    fn the_1h_td3bc_config_is_the_method_on_the_histograms() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quickstart-1h-td3bc.toml");
        let cfg = settle(load(&path).unwrap(), &args(&[])).unwrap();
        assert_eq!((cfg.minutes, cfg.train.algorithm), (60.0, Algorithm::Td3bc));
        assert_eq!((cfg.train.steps, cfg.train.checkpoint_every), (20_000, 2_000));
        assert_eq!((cfg.localize, cfg.train.pose_critic, cfg.train.gcivl.teacher), (None, None, None));
        assert_eq!(cfg.train.agent, minav_rl::Td3BcConfig { hidden: 256, ..minav_rl::Td3BcConfig::default() });
        assert_eq!(cfg.eval.safety, SafetyConfig::default());
    }

    /// Files given with `--config` again merge in order, and `false` switches off a table that
    /// the defaults or an earlier file had on; a bad file is named.
    #[test]
    fn config_files_merge_in_order_and_false_switches_a_table_off() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let off = write("off.toml", "minutes = 30.0\nlocalize = false\n");
        let critic_off = write("critic-off.toml", "[train]\npose_critic = false\n");
        let on = write("on.toml", "minutes = 45.0\n[localize]\nneighbours = 3\n");
        let both = |paths: &[&PathBuf]| minav_examples::load_configs_over(QuickstartConfig::default(), paths);
        let cfg = both(&[&off]).unwrap();
        assert_eq!((cfg.minutes, cfg.localize), (30.0, None));
        assert!(cfg.train.pose_critic.is_some(), "a table the file does not name keeps its default");
        assert_eq!(both(&[&critic_off]).unwrap().train.pose_critic, None);
        let cfg = both(&[&off, &critic_off, &on]).unwrap();
        assert_eq!(cfg.minutes, 45.0);
        assert_eq!(cfg.localize, Some(LocalizeConfig { neighbours: 3, ..LocalizeConfig::default() }));
        assert_eq!(cfg.train.pose_critic, None);
        let cfg = both(&[&on, &off]).unwrap();
        assert_eq!((cfg.minutes, cfg.localize), (30.0, None));
        let bad = write("bad.toml", "[localize]\nneighbors = 3\n");
        let err = format!("{:#}", both(&[&off, &bad]).unwrap_err());
        assert!(err.contains("bad.toml") && err.contains("neighbors"), "{err}");
        let bad = write("bad2.toml", "localize = 3\n");
        let err = format!("{:#}", both(&[&bad]).unwrap_err());
        assert!(err.contains("bad2.toml") && err.contains("true") && err.contains("false"), "{err}");
        // And on the command line.
        let a = args(&["--config", "a.toml", "--config", "b.toml"]);
        assert_eq!(a.config, [PathBuf::from("a.toml"), PathBuf::from("b.toml")]);
    }

    /// `--recipe method` is the committed 1 h TD3+BC config in everything a recipe holds (the
    /// file also evaluates the views as rendered, without sliding off walls).
    #[test]
    fn the_method_recipe_is_the_committed_1h_td3bc_config() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quickstart-1h-td3bc.toml");
        let file = settle(load(&path).unwrap(), &args(&[])).unwrap();
        let method = QuickstartConfig::of_recipe(Recipe::named(&args(&["--recipe", "method"]).recipe).unwrap());
        let method = settle(method.unwrap(), &args(&[])).unwrap();
        let eval = EvalConfig { live_images: method.eval.live_images, safety: method.eval.safety, ..file.eval };
        assert_eq!(QuickstartConfig { eval, ..file }, method);
        assert_eq!(QuickstartConfig::of_recipe(Recipe::quickstart()).unwrap(), QuickstartConfig::default());
        let dinov3 = EncoderSpec::Dinov3 {
            config: "c.json".into(),
            weights: "w.safetensors".into(),
            options: minav_encoders::Dinov3Options::default(),
        };
        let e = QuickstartConfig::of_recipe(Recipe::quickstart().with_encoder(dinov3)).unwrap_err().to_string();
        assert!(e.contains("--dinov3-config"), "{e}");
    }

    /// Each committed config, and the defaults, settle to the config recorded in
    /// `tests/resolved/` (every field, as the quickstart writes it into `meta.json`): a change
    /// of the defaults cannot silently change what a committed recipe, and the numbers measured
    /// with it, mean. After a deliberate change, `MINAV_BLESS_CONFIGS=1` rewrites the records.
    #[test]
    fn committed_configs_settle_to_their_recorded_configs() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut cases = vec![("defaults".to_string(), QuickstartConfig::default())];
        let mut names: Vec<_> = std::fs::read_dir(root.join("configs"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                let name = p.file_name().unwrap().to_string_lossy();
                name.starts_with("quickstart") || name.starts_with("recipe")
            })
            .collect();
        names.sort();
        for path in names {
            let name = path.file_stem().unwrap().to_string_lossy().into_owned();
            cases.push((name, load(&path).unwrap()));
        }
        let bless = std::env::var_os("MINAV_BLESS_CONFIGS").is_some();
        let mut wrong = Vec::new();
        for (name, cfg) in cases {
            let got = serde_json::to_value(settle(cfg, &args(&[])).unwrap()).unwrap();
            let path = root.join("tests/resolved").join(format!("{name}.json"));
            if bless {
                std::fs::create_dir_all(path.parent().unwrap()).unwrap();
                std::fs::write(&path, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let want: serde_json::Value = serde_json::from_str(&text).unwrap();
            let mut diffs = Vec::new();
            json_diffs("", &want, &got, &mut diffs);
            if !diffs.is_empty() {
                wrong.push(format!("{name} ({}):\n  {}", path.display(), diffs.join("\n  ")));
            }
        }
        assert!(wrong.is_empty(), "configs that no longer settle as recorded:\n{}", wrong.join("\n"));
    }

    /// The paths at which two JSON values differ, with both sides.
    fn json_diffs(at: &str, want: &serde_json::Value, got: &serde_json::Value, out: &mut Vec<String>) {
        use serde_json::Value::Object;
        match (want, got) {
            (Object(w), Object(g)) => {
                let mut keys: Vec<&String> = w.keys().chain(g.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let null = serde_json::Value::Null;
                    json_diffs(&format!("{at}.{k}"), w.get(k).unwrap_or(&null), g.get(k).unwrap_or(&null), out);
                }
            }
            (w, g) if w != g => out.push(format!("{at}: recorded {w}, now {g}")),
            _ => {}
        }
    }

    /// Options on the command line win over the file, and one seed reaches every stage.
    #[test]
    fn the_command_line_wins_and_one_seed_reaches_every_stage() {
        let cfg =
            settle(QuickstartConfig::default(), &args(&["--minutes", "30", "--seed", "7", "--layout", "standard"]))
                .unwrap();
        assert_eq!((cfg.minutes, cfg.layout.as_str()), (30.0, "standard"));
        assert_eq!((cfg.seed, cfg.train.seed, cfg.eval.seed), (7, 7, 7));
        let err = settle(QuickstartConfig::default(), &args(&["--minutes", "0"])).unwrap_err();
        assert!(err.to_string().contains("--minutes"), "{err:#}");
    }

    /// The defaults `--help` names for the options that override the config are the config's.
    #[test]
    fn the_help_names_the_configs_defaults() {
        let help = <Args as clap::CommandFactory>::command().render_long_help().to_string();
        let d = QuickstartConfig::default();
        for named in [&d.layout, &d.minutes.to_string(), &d.seed.to_string()] {
            assert!(help.contains(&format!("[default: {named},")), "{named}: {help}");
        }
    }

    /// A bad value anywhere is refused before any work, naming its table and field.
    #[test]
    fn bad_tables_are_refused_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        for (text, names) in [
            ("[train]\nsteps = 0\n", ["[train]", "steps"]),
            ("[fqe]\nhidden = 0\n", ["[fqe]", "hidden"]),
            ("[eval]\nepisodes = 0\n", ["[eval]", "episodes"]),
            ("[train.reward]\ndelta_done = 0.9\n", ["[train.reward]", "[eval.navigate.reward]"]),
            ("[localize]\nneighbours = 0\n", ["[localize]", "neighbours"]),
            ("[eval.waypoints]\nlookahead_m = 0\n", ["[eval]", "waypoints.lookahead_m"]),
            ("localize = false\n", ["[eval.waypoints]", "waypoints = false"]),
        ] {
            let path = dir.path().join("q.toml");
            std::fs::write(&path, text).unwrap();
            let err = format!("{:#}", settle(load(&path).unwrap(), &args(&[])).unwrap_err());
            assert!(names.iter().all(|n| err.contains(n)), "{text:?}: {err}");
        }
    }
}
