//! The whole method on the simulator in one command: collect exploration data with pink noise,
//! encode it, look every view up in the exploration, train an offline policy, pick a checkpoint
//! with FQE, and drive to image goals, with a report. The defaults are the library's recipe
//! (`minav_rl::recipe::Recipe::quickstart`) on the `simple` layout; `--recipe method` runs the
//! paper's TD3+BC; `--config FILE` changes any field (`minav_examples::quickstart`).
//!
//! ```text
//! cargo run --release -p minav-examples --example quickstart
//! cargo run --release -p minav-examples --example quickstart -- --layout standard --minutes 120 --seed 2 --out qs-standard/
//! cargo run --release -p minav-examples --example quickstart -- --config examples/configs/quickstart-1h-td3bc.toml --out qs-td3bc/
//! ```
//!
//! Everything goes under `--out`: `recording/`, `processed/`, `localized/`, `run/`
//! (checkpoints, `ranking.json`, `evaluations/`), `report.json`, `report.md`, `map.png`,
//! `checkpoints.png`, `fqe.png` and `meta.json`. The same command again reuses every finished
//! stage and resumes an unfinished one; a checkpoint's evaluation is driven again only when
//! something it depends on changed.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use minav_core::aliasing::AliasProbeConfig;
use minav_core::files::{StageMeta, sha256_of_dir};
use minav_core::localize::store::{self, Localized};
use minav_core::metrics::{COVERAGE_BINS_PER_M, recording_coverage};
use minav_core::recording::RecordingReader;
use minav_encoders::{DatasetEncoder, EncoderSpec, stack};
use minav_examples::quickstart::{Findings, Overrides, QuickstartArgs, QuickstartConfig, report, settle};
use minav_examples::{Progress, lock};
use minav_rl::run::{RANKING, rank_run};
use minav_rl::sim::{Evaluation, checkpoint_charts, write_report};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::sample_pairs;
use minav_robots::sim::{OdometryModel, SimConfig, SimRobot};

fn main() {
    minav_examples::run(|| real_main(QuickstartArgs::parse()));
}

fn real_main(args: QuickstartArgs) -> Result<()> {
    let started = Instant::now();
    let base = QuickstartConfig::of_recipe(args.recipe.load()?.unwrap_or_default()).context("--recipe")?;
    let overrides = Overrides { layout: args.layout.clone(), minutes: args.minutes, seed: args.seed };
    let mut cfg = settle(minav_examples::load_configs_over(base, &args.config)?, &overrides)?;
    if let Some(device) = args.device {
        (cfg.train.device, cfg.fqe.device) = (device, device);
    }
    let device = args.device.unwrap_or(cfg.train.device);
    let dinov3 = args.dinov3_config.clone().zip(args.dinov3_weights.clone()).map(|(config, weights)| {
        let options = minav_encoders::Dinov3Options { device, ..Default::default() };
        EncoderSpec::Dinov3 { config, weights, options }
    });
    let recipe = cfg.recipe(dinov3)?;
    println!(
        "encoding on {}, training on {}, FQE on {}",
        recipe.encoder.device(),
        recipe.train.device,
        recipe.fqe.device
    );
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let odometry = args.odometry.as_deref().map(OdometryModel::from_arg).transpose().context("--odometry")?;
    let world = SimConfig {
        layout: cfg.layout.clone(),
        camera: cfg.camera,
        seed: cfg.seed,
        odometry: odometry.unwrap_or_default(),
        ..SimConfig::default()
    };
    let sim = SimRobot::new(world.clone())?; // the layout and camera are checked before any work
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    minav_examples::on_ctrl_c(move || flag.store(true, Ordering::SeqCst));
    let until_stopped = || if stop.load(Ordering::SeqCst) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) };
    let mut timings = serde_json::Map::new();
    let mut lap = |name: &str, t: Instant| timings.insert(format!("{name}_s"), t.elapsed().as_secs_f64().into());

    let (t, rec) = (Instant::now(), out.join("recording"));
    let mut robot = SafetyLayer::new(SimRobot::new(world.clone())?, SafetyConfig::default())?;
    let rate = world.streamer.action_rate_hz;
    let mut bar = Progress::new("collect", recipe.collect_steps(rate));
    // A drifting odometry is part of what the recording holds (and of what reuses it).
    let settings = if world.odometry.is_exact() {
        serde_json::Value::Null
    } else {
        serde_json::json!({ "odometry": world.odometry })
    };
    let collected = recipe.collect_on(&mut robot, settings, &rec, rate, &mut |p| {
        bar.update(p.done);
        ControlFlow::Continue(())
    })?;
    bar.finish();
    match collected {
        Some(c) => println!("collected {} steps in {} episodes into {}", c.steps, c.episodes, rec.display()),
        None => println!("collect: reusing {}", rec.display()),
    }
    lap("collect", t);
    let coverage = recording_coverage(&rec, sim.grid().extent(), COVERAGE_BINS_PER_M)?;
    println!("coverage (normalised entropy): {}", coverage.summary());
    if let Some(e) = RecordingReader::open(&rec)?.summary()?.trajectory_error_m {
        println!("recorded poses (odometry) off the truth by {e:.3} m rms");
    }

    let (t, processed) = (Instant::now(), out.join("processed"));
    let mut bar = Progress::new("process", 0);
    let done = recipe.process(&rec, &processed, &mut |p| {
        bar.set(p.done, p.total);
        until_stopped()
    })?;
    bar.finish();
    let (how, mut ds, mut data_dir) = (done.summary(), done.dataset, processed.clone());
    println!("processed: {} frames, d = {}, encoder {}; {how}", ds.len(), ds.dim(), ds.meta.encoder);
    let mut pose_graph = None;
    if recipe.pose_graph.is_some() && world.odometry.is_exact() {
        println!("pose graph: the simulator's poses are exact; used as recorded");
    } else if recipe.pose_graph.is_some() {
        let recorded = ds.poses.clone().context("poses")?;
        let (corrected, report) = recipe.correct_poses(ds, &processed)?;
        ds = corrected;
        if let Some((report, kept)) = report {
            let both = [recorded.view(), ds.poses.as_ref().context("poses")?.view()];
            let errors = minav_core::metrics::trajectory_errors(&rec, &both)?;
            let (recorded, after) = (errors.as_ref().map(|e| e[0]), errors.as_ref().map(|e| e[1]));
            let kept = if kept { " (kept)" } else { "" };
            println!("pose graph{kept}: {}", report.summary());
            if let (Some(b), Some(a)) = (recorded, after) {
                println!("{}", minav_examples::truth_line(&b, &a));
            }
            pose_graph = Some(serde_json::json!({
                "report": report, "recorded_error_m": recorded, "corrected_error_m": after,
            }));
        }
    }
    let mut localized = None;
    if let Some(l) = &recipe.localize {
        let dir = out.join("localized");
        let Localized { dataset, report, kept } = store::localize_into(&ds, &processed, &dir, l)?;
        let kept = if kept { " (kept)" } else { "" };
        println!("localized{kept}: frames looked up over {} records away: {}", l.exclude_records, report.summary());
        (ds, data_dir) = (dataset, dir.clone());
        localized = Some((*l, report, dir));
    }
    let probe = AliasProbeConfig { threshold: recipe.navigate.reward.delta_done, ..Default::default() };
    let aliasing = (minav_examples::quickstart::probe_features(&ds, &probe)?, probe);
    let readout = minav_examples::quickstart::read_out_poses(&ds);
    lap("process", t);

    let (t, run) = (Instant::now(), out.join("run"));
    let mut bar = Progress::new("train", recipe.train.steps);
    let summary = minav_rl::train(&ds, &run, &recipe.train, &mut |p| {
        bar.update(p.step);
        until_stopped()
    })?;
    bar.finish();
    if summary.stopped_early {
        println!("stopped during training at step {}; run the same command again to resume", summary.steps);
        return Ok(());
    }
    let (steps, this_time, written) = (summary.steps, summary.steps - summary.resumed_from, summary.checkpoints.len());
    println!("trained {steps} steps ({this_time} this time), {written} checkpoints written");
    lap("train", t);

    // A learned arrival test, if asked for: kept in run/arrival while of this config and encoder.
    let t = Instant::now();
    let head = cfg.arrival.as_ref().map(|a| minav_examples::quickstart::arrival_head(&ds, a, &run)).transpose()?;
    if head.is_some() {
        lap("arrival", t);
    }
    let with = minav_examples::WithSimilarity::Alone;
    let arrival = minav_examples::arrival_test(head.as_ref(), with, recipe.navigate.reward.delta_done);

    // FQE's ranking of these checkpoints with this config is kept in run/ranking.json.
    let t = Instant::now();
    let mut bar = Progress::new("fqe", 0);
    let selection = rank_run(&ds, &run, &recipe.fqe, None, false, &mut |done, total| bar.set(done, total))?;
    bar.finish();
    let ranking = selection.ranking;
    if selection.kept {
        println!("select: reusing {} ({} checkpoints)", run.join(RANKING).display(), ranking.ranking.len());
    }
    lap("select", t);

    // Every checkpoint on the same pairs, each kept in run/evaluations/ under all it depends on.
    let t = Instant::now();
    let pairs = sample_pairs(&sim, &cfg.eval)?;
    let codec = cfg.eval.live_images.codec(ds.meta.codec);
    println!("evaluate: live views and goal photos encoded {}", stack::describe_live(codec));
    let encoder = || DatasetEncoder::open(&data_dir)?.seeing(codec).build();
    // What the kept evaluations depend on beyond what `Evaluation` knows itself.
    let key = serde_json::json!({
        "encoder": ds.meta.encoder,
        "live_images": codec.and_then(|c| c.round_trip_quality()).map(|q| format!("jpeg-{q}")),
        "arrival_head": head.as_ref().map(|_| sha256_of_dir(&run.join("arrival"))).transpose()?,
    });
    let routes = recipe.waypoints.as_ref().map(|w| store::route_map(&data_dir, w).map(Arc::new)).transpose()?;
    let evaluation = Evaluation {
        world: &world,
        pairs: &pairs,
        config: &cfg.eval,
        arrival: &*arrival,
        routes,
        encoder: &encoder,
        threads: args.eval_threads,
    };
    let bar = Mutex::new(Progress::new("evaluate", (pairs.len() * ranking.ranking.len()) as u64));
    let kept = run.join("evaluations");
    let all = evaluation.run_ranking(&ranking, Some((&kept, &key)), &|i, _| lock(&bar).update(i as u64))?;
    lock(&bar).finish();
    if all.reused > 0 {
        println!("evaluate: {} of {} kept in {}", all.reused, all.checkpoints.len(), kept.display());
    }
    lap("evaluate", t);

    let spearman = all.spearman()?;
    lap("total", started);
    let arrival_head =
        head.as_ref().map(|h| serde_json::json!({"dir": run.join("arrival"), "validation": h.meta().validation}));
    let findings = Findings {
        coverage,
        aliasing,
        readout,
        pose_graph,
        localized,
        evaluation: &all,
        arrival: arrival.describe(),
        arrival_head,
        spearman,
    };
    let (extra, md) = report(&cfg, &ds, &ranking, &findings, timings);
    for (image, file) in checkpoint_charts(&all.chart_rows(), 0)?.iter().zip(["checkpoints.png", "fqe.png"]) {
        minav_rl::plot::write_png(&out.join(file), image)?;
    }
    let title = format!("minav quickstart: layout {}, {} min of {} noise", cfg.layout, cfg.minutes, cfg.noise.as_str());
    let s = write_report(out, &sim, &title, &all.chosen, &cfg.eval, extra, &md)?;
    StageMeta::new("quickstart", &cfg, &[&rec.join("meta.json")])?.write(out)?;

    println!("\n{}", out.join("report.md").display());
    minav_examples::quickstart::print_table(&cfg.layout, &s, spearman);
    println!("total {:.0} s", started.elapsed().as_secs_f64());
    Ok(())
}
