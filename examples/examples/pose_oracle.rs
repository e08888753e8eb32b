//! A diagnostic: the method on ground-truth pose features instead of image embeddings, to tell
//! failures of the features (aliasing, weak similarity) from failures of the learning (reward,
//! relabelling, value propagation).
//!
//! ```text
//! cargo run --release -p minav-examples --example quickstart -- --out qs/
//! cargo run --release -p minav-examples --example pose_oracle -- --quickstart qs/ --out oracle/
//! ```
//!
//! It reads the quickstart's processed dataset (for its actions, episodes and recorded poses),
//! replaces every embedding with pose features ([`PoseFeatures`]: random Fourier features of
//! the position plus the heading, so that cos >= 0.8 means about 0.3 m and a similar heading),
//! trains on them with its own training config (by default the method's TD3+BC, 256 wide,
//! 20,000 updates, with four checkpoints; GCIVL with
//! `[train] algorithm = "gcivl"`), drives three reference controllers that know the true poses
//! (straight at the goal, along the shortest path, and that path sliding off walls) to
//! calibrate what the pairs allow, and then, for every checkpoint:
//! - drives the simulator from the quickstart's seeded start/goal pairs (200 by default;
//!   fewer with `[eval] episodes` in the config), the goal given as
//!   its pose features and arrival declared at S >= delta_done as usual;
//! - probes the critic and actor on dataset states with goals at known distances: the mean
//!   Q(s, pi(s, g), g) (GCIVL: V(s, g)) per metre of distance, how well the actor's translation
//!   points at the goal (mean cosine; 0 is blind, 1 is straight at it), and (TD3+BC) the spread
//!   of Q over 16 headings.
//!
//! Every policy's episodes that time out are sorted by how they ended
//! ([`minav_robots::sim::eval::Ending`]): it passed within the success radius of the goal, it
//! ended blocked at a wall or pillar, it stalled in the open, or it was still wandering.
//!
//! With `q_choice = true` it also drives every checkpoint choosing each action by its critic
//! (TD3+BC's Q1, or GCIVL's DDPG+BC critic) among the actor's action and 16 full-speed headings.
//! With `commanded_actions = true` it trains on the actions the noise commanded (from the
//! quickstart's `recording/`) instead of those the safety layer let through.
//!
//! Everything goes to `--out`: `processed/`, `run/` and `report.json`. `--config FILE` reads
//! [`OracleConfig`] fields from TOML (`train`, `eval`, `features`).

use std::cell::Cell;
use std::path::PathBuf;
use std::rc::Rc;

use anyhow::{Context, Result, bail};
use clap::Parser;
use minav_core::loops::{navigate, navigate_until};
use minav_core::processed::ProcessedDataset;
use minav_core::{Action, Encoder, OfflineAgent, Pose2, RgbImage, Robot, VelocityLimits};
use minav_rl::train::{TrainConfig, list_checkpoints, train};
use minav_rl::{
    BatchSampler, Gcivl, GcivlConfig, HindsightGoalSampler, PoseFeatureConfig, PoseFeatures, Td3Bc, Td3BcConfig,
};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::eval::{Ending, EvalConfig, Timeouts, TrueTrail, ending, sample_pairs};
use minav_robots::sim::{SimConfig, SimRobot};
use ndarray::{Array1, Array2};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

#[derive(Parser, Debug)]
#[command(about = "Train and evaluate on ground-truth pose features (a diagnostic)")]
struct Args {
    /// A quickstart output directory (its processed/ dataset, with poses).
    #[arg(long)]
    quickstart: PathBuf,
    /// Output directory.
    #[arg(long, default_value = "oracle")]
    out: PathBuf,
    /// Simulator layout the quickstart ran on.
    #[arg(long, default_value = "simple")]
    layout: String,
    /// A TOML file with any fields of the oracle config.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Instead: probe every checkpoint of this run, trained on the quickstart's own (image)
    /// dataset, with the same value and actor-direction probes on that dataset's embeddings
    /// (poses from the dataset), print them and write `probe.json` into `--out`.
    #[arg(long)]
    probe_run: Option<PathBuf>,
    /// Instead of training: evaluate and probe the teachers of this run's checkpoints (a run
    /// trained on the quickstart's images with `[train.pose_critic]` and
    /// `[train.gcivl.teacher]`), acting on the run's own pose features, as the pose oracle's
    /// policies do.
    #[arg(long, conflicts_with = "probe_run")]
    teacher_of: Option<PathBuf>,
    /// With `image_arrival`: the references declare arrival by this learned arrival head (from
    /// the `arrival` stage, on the quickstart's dataset) instead of the image similarity.
    #[arg(long)]
    arrival: Option<PathBuf>,
    /// The arrival head's probability threshold (default: its own).
    #[arg(long, requires = "arrival")]
    arrival_threshold: Option<f32>,
    /// With `--arrival`: also require the image similarity to reach this.
    #[arg(long, requires = "arrival")]
    arrival_min_similarity: Option<f32>,
    /// With `--arrival`: declare arrival when the head fires or the image similarity reaches
    /// the threshold (`delta_done`).
    #[arg(long, requires = "arrival", conflicts_with = "arrival_min_similarity")]
    arrival_or_similarity: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct OracleConfig {
    /// The pose features ([`PoseFeatureConfig`]).
    features: PoseFeatureConfig,
    train: TrainConfig,
    eval: EvalConfig,
    /// Dataset states probed per checkpoint.
    probes: usize,
    /// Also drive every checkpoint choosing, at each step, the action its critic values most
    /// among the actor's own and 16 full-speed headings (with the actor's turn rate).
    q_choice: bool,
    /// Train on the actions the noise commanded (read from the quickstart's `recording/`)
    /// instead of those the safety layer let through.
    commanded_actions: bool,
    /// Decide every this many action steps: the dataset keeps every k-th frame of each episode
    /// with the mean of the k actions between, and the learned policies drive holding each
    /// action for k steps, their frame stack made of every k-th frame. 1: the recording's rate.
    decision_every: usize,
    /// Also drive every checkpoint with seeded Gaussian noise of these standard deviations added
    /// to each action of its actor (clamped to [-1, 1]): whether a policy that gets stuck is
    /// stuck for want of a nudge.
    eval_noise: Vec<f64>,
    /// Also drive every checkpoint behind a safety layer that slides off walls (its
    /// `slide_distance_m` at the stop distance plus 5 cm: the sliding reference's rule, from the
    /// robot's own LiDAR scan).
    slide_policies: bool,
    /// Also drive the three references with arrival declared by the quickstart's own image
    /// features (its processed dataset's weight-free encoder, in the world and at the camera
    /// size it was recorded with) instead of pose features: how far the features alone, as an
    /// arrival test, limit success when the driving is perfect.
    image_arrival: bool,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            features: PoseFeatureConfig::default(),
            // The method's TD3+BC, 256 wide, 20,000 updates (the training docs/results.md's
            // pose-oracle numbers were measured with), with four checkpoints.
            train: TrainConfig {
                steps: 20_000,
                checkpoint_every: 5_000,
                agent: Td3BcConfig { hidden: 256, ..Td3BcConfig::default() },
                gcivl: GcivlConfig { hidden: 256, ..GcivlConfig::default() },
                ..TrainConfig::default()
            },
            eval: EvalConfig { seed: 1, ..EvalConfig::default() },
            probes: 4000,
            q_choice: false,
            commanded_actions: false,
            decision_every: 1,
            eval_noise: Vec::new(),
            slide_policies: false,
            image_arrival: false,
        }
    }
}

/// The world and encoder of the quickstart's image features, for references whose arrival is
/// declared on them.
struct ImageWorld {
    sim: SimConfig,
    encoder: std::cell::RefCell<Box<dyn Encoder>>,
    identity: String,
}

impl ImageWorld {
    /// The weight-free encoder `processed` was made with (and its fit), in the world its
    /// recording was made in, at the quickstart's camera (or the recording's frame size, with
    /// the default field of view).
    fn of(processed: &std::path::Path, meta: &minav_core::processed::ProcessedMeta, layout: &str) -> Result<Self> {
        let encoder = minav_encoders::DatasetEncoder::open(processed)?
            .build()
            .with_context(|| format!("image_arrival: the encoder {} of {}", meta.encoder, processed.display()))?;
        // The quickstart's camera, or one of the recording's frame size.
        let camera = match meta.config.get("quickstart").and_then(|q| q.get("camera")) {
            Some(c) => serde_json::from_value(c.clone())?,
            None => {
                let (height, width) = meta
                    .recorded_frame_size()
                    .with_context(|| format!("image_arrival: {}'s meta.json names no camera", processed.display()))?;
                minav_robots::sim::CameraConfig { width, height, ..Default::default() }
            }
        };
        let (layout, seed) = minav_examples::sim_world(meta, Some(layout), None)?;
        let identity = encoder.identity();
        Ok(Self {
            sim: SimConfig { layout, camera, seed, ..SimConfig::default() },
            encoder: std::cell::RefCell::new(encoder),
            identity,
        })
    }
}

/// An encoder that ignores the image and returns the features of the pose its robot last saw.
struct PoseEncoder {
    pose: Rc<Cell<Pose2>>,
    features: PoseFeatures,
}

impl Encoder for PoseEncoder {
    fn dim(&self) -> usize {
        self.features.dim()
    }
    fn identity(&self) -> String {
        "pose-oracle".into()
    }
    fn encode(&mut self, images: &[RgbImage]) -> minav_core::Result<Array2<f32>> {
        let f = self.features.of(&self.pose.get());
        Ok(Array2::from_shape_fn((images.len(), f.len()), |(_, j)| f[j]))
    }
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let mut cfg: OracleConfig = minav_examples::load_config(args.config.as_deref())?;
    if let Some(run) = &args.teacher_of {
        // The teachers act on the run's own pose features, with its hindsight and rewards.
        let trained = minav_rl::train::run_config(run)?;
        cfg.features = trained.pose_critic.with_context(|| {
            format!("{}: --teacher-of needs a run trained with [train.pose_critic] and a teacher", run.display())
        })?;
        cfg.train = TrainConfig { pose_critic: None, ..trained };
    }
    cfg.train.validate()?;
    cfg.eval.validate()?;
    let features = PoseFeatures::new(&cfg.features).context("[features]")?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;

    // 1. The quickstart's dataset with pose features for embeddings.
    let source = args.quickstart.join("processed");
    let mut ds = ProcessedDataset::load(&source)?;
    if let Some(run) = &args.probe_run {
        return probe_image_run(&ds, run, &args.out, cfg.probes);
    }
    let image_world = if cfg.image_arrival { Some(ImageWorld::of(&source, &ds.meta, &args.layout)?) } else { None };
    if args.arrival.is_some() && image_world.is_none() {
        bail!("--arrival applies to the image-arrival references: set image_arrival = true in the config");
    }
    let head = match &args.arrival {
        Some(dir) => Some(minav_examples::load_arrival(dir, &ds.meta, args.arrival_threshold)?),
        None => None,
    };
    let image_test = minav_examples::arrival_test(
        head.as_ref(),
        minav_examples::WithSimilarity::of(args.arrival_min_similarity, args.arrival_or_similarity),
        cfg.eval.navigate.reward.delta_done,
    );
    let poses = ds.poses.clone().with_context(|| format!("{} has no poses.npy", source.display()))?;
    let n = ds.len();
    let dim = features.dim();
    ds.embeddings = features.embed(poses.view())?;
    if cfg.commanded_actions {
        let recording = args.quickstart.join("recording");
        let mut commanded = Vec::with_capacity(3 * n);
        for r in minav_core::recording::RecordingReader::open(&recording)?.records() {
            commanded.extend(r?.commanded.to_array());
        }
        if commanded.len() != 3 * n {
            bail!("{}: {} records, the processed dataset has {n} frames", recording.display(), commanded.len() / 3);
        }
        ds.actions = Array2::from_shape_vec((n, 3), commanded)?;
    }
    // Every pose is a valid goal (the image goal filter has no meaning here).
    ds.ssd = Array1::from_elem(n, 1.0);
    ds.valid_goal = vec![true; n];
    ds.meta.dim = dim;
    ds.meta.encoder = format!(
        "pose-oracle-{}x{}-w{}{}",
        cfg.features.frequencies,
        cfg.features.sigma_rad_per_m,
        cfg.features.heading_weight,
        if cfg.features.position_inputs { "-xy" } else { "" }
    );
    ds.meta.ssd_threshold = 0.0;
    if cfg.decision_every == 0 {
        bail!("decision_every must be >= 1");
    }
    if cfg.decision_every > 1 {
        ds = coarsen(&ds, cfg.decision_every)?;
    }
    let processed = args.out.join("processed");
    ds.save(&processed)?; // validates, so the dataset is trained on as saved

    let poses = ds.poses.clone().context("poses")?;
    let pose = |i: usize| pose_at(&poses, i);

    // 2. Train (unless the policies are another run's teachers).
    let run = match &args.teacher_of {
        Some(run) => run.clone(),
        None => {
            let run = args.out.join("run");
            let mut bar = minav_examples::Progress::new("train", cfg.train.steps);
            train(&ds, &run, &cfg.train, &mut |p| {
                bar.update(p.step);
                std::ops::ControlFlow::Continue(())
            })?;
            bar.finish();
            run
        }
    };

    // 3. Evaluate and probe every checkpoint.
    // The camera is rendered but unused: keep it small. Seed 1 as in the quickstart.
    let camera = minav_robots::sim::CameraConfig { width: 16, height: 16, ..Default::default() };
    let sim_config = SimConfig { layout: args.layout.clone(), camera, seed: 1, ..SimConfig::default() };
    let sim = SimRobot::new(sim_config.clone())?;
    let pairs = sample_pairs(&sim, &cfg.eval)?;
    let sampler = HindsightGoalSampler::new(cfg.train.hindsight)?;
    let batches = BatchSampler::new(&ds, &sampler, cfg.train.reward)?;
    // Which pairs start or end inside the safety layer's stop distance of a wall.
    let inside = |p: &Pose2| sim.scan_at(p).nearest() < cfg.eval.safety.stop_distance_m;
    let near_wall: Vec<bool> = pairs.iter().map(|p| inside(&p.start) || inside(&p.goal)).collect();
    // The shared cells: the robot publishes its true pose, the greedy reference reads the goal.
    let (pose_cell, goal_cell) = (Rc::new(Cell::new(Pose2::default())), Rc::new(Cell::new(Pose2::default())));
    // The sliding reference steers off obstacles nearer than this (where an episode that times
    // out counts as blocked).
    let blocked_at = f64::from(cfg.eval.safety.stop_distance_m) + minav_robots::sim::eval::BLOCKED_MARGIN_M;
    // Arrival is declared on pose features, or with `images` on the quickstart's image features.
    let drive_in = |agent: &dyn OfflineAgent,
                    every: usize,
                    sigma: f64,
                    safety: SafetyConfig,
                    images: Option<&ImageWorld>|
     -> Result<Driven> {
        let mut out = Driven::default();
        for (e, (pair, &near)) in pairs.iter().zip(&near_wall).enumerate() {
            let held = Held::new(agent, every, dim, sigma, cfg.train.seed ^ (e as u64 + 1));
            let agent: &dyn OfflineAgent = if every > 1 || sigma > 0.0 { &held } else { agent };
            pose_cell.set(pair.start);
            goal_cell.set(pair.goal);
            let mut s = SimRobot::new(images.map_or_else(|| sim_config.clone(), |w| w.sim.clone()))?;
            s.set_pose(pair.start)?;
            let goal_view = images.map(|_| s.render(&pair.goal));
            let mut robot = TrueTrail::new(SafetyLayer::new(s, safety)?).publishing(pose_cell.clone());
            let episode = match (images, goal_view) {
                (Some(w), Some(view)) => {
                    let mut encoder = w.encoder.borrow_mut();
                    let goal = minav_core::loops::encode_goal(&mut **encoder, &view)?;
                    navigate_until(&mut robot, &mut **encoder, agent, &goal, &*image_test, &cfg.eval.navigate)?
                }
                _ => {
                    let mut encoder = PoseEncoder { pose: pose_cell.clone(), features: features.clone() };
                    let goal = features.of(&pair.goal);
                    navigate(&mut robot, &mut encoder, agent, &goal, &cfg.eval.navigate)?
                }
            };
            let end = robot.inner().inner().true_pose();
            let d = end.distance(&pair.goal);
            let success = episode.declared_arrival && d <= cfg.eval.success_radius_m;
            out.closer += usize::from(d < pair.start.distance(&pair.goal));
            out.failed_near_wall += usize::from(near && !success);
            let clearance = f64::from(sim.scan_at(&end).nearest());
            let ending = ending(success, episode.declared_arrival, robot.trail(), &pair.goal, clearance, &cfg.eval);
            out.endings.push(ending);
            if !episode.declared_arrival {
                out.final_distance_m += d;
            } else if !success {
                out.false_arrival_m.push(d);
            }
        }
        Ok(out)
    };
    let drive_with = |agent: &dyn OfflineAgent, every: usize, sigma: f64, safety: SafetyConfig| {
        drive_in(agent, every, sigma, safety, None)
    };
    // The references decide every step, with no noise, behind the configured layer.
    let drive = |agent: &dyn OfflineAgent| drive_with(agent, 1, 0.0, cfg.eval.safety);
    let every = cfg.decision_every;
    let e = pairs.len() as f64;
    let near = near_wall.iter().filter(|&&n| n).count();
    println!(
        "{near} of {} pairs start or end within the safety stop distance ({:.2} m) of a wall",
        pairs.len(),
        cfg.eval.safety.stop_distance_m
    );
    let reference = |planner, slide| Greedy {
        pose: pose_cell.clone(),
        goal: goal_cell.clone(),
        limits: sim.limits(),
        planner,
        slide,
    };
    // Plan for a wider disc (0.45 m) so the path keeps clear of the safety layer's 0.35 m
    // stop zone, which a path hugging corners at the robot's 0.2 m radius runs into.
    let wide = SimRobot::new(SimConfig { radius_m: 0.45, ..sim_config.clone() })?;
    let greedy = drive(&reference(None, None))?;
    let planned = drive(&reference(Some([&wide, &sim]), None))?;
    let sliding = drive(&reference(Some([&wide, &sim]), Some((&sim, blocked_at))))?;
    for (what, r) in [
        ("straight at the goal", &greedy),
        ("along the shortest path", &planned),
        ("along the shortest path, sliding off walls", &sliding),
    ] {
        println!(
            "reference controller knowing both poses, {what}: success {:.0}%, false arrivals {:.0}%, ended closer {}/{}, \
             {} of its failures start or end near a wall; {}",
            100.0 * r.success() as f64 / e,
            100.0 * r.false_arrivals() as f64 / e,
            r.closer,
            pairs.len(),
            r.failed_near_wall,
            r.failure_line(),
        );
    }
    let mut image_references = serde_json::Map::new();
    if let Some(w) = &image_world {
        let references = [
            ("straight", "straight at the goal", reference(None, None)),
            ("planned", "along the shortest path", reference(Some([&wide, &sim]), None)),
            (
                "sliding",
                "along the shortest path, sliding off walls",
                reference(Some([&wide, &sim]), Some((&sim, blocked_at))),
            ),
        ];
        for (key, what, r) in references {
            let d = drive_in(&r, 1, 0.0, cfg.eval.safety, Some(w))?;
            println!(
                "reference {what}, arrival declared on the image features ({}, {}): {}",
                w.identity,
                image_test.describe(),
                d.line(pairs.len())
            );
            image_references.insert(key.into(), d.json(e));
        }
    }
    let mut rows = Vec::new();
    for (steps, dir) in list_checkpoints(&run)? {
        // Each checkpoint is read once.
        let mut loaded = Loaded::load(&dir, cfg.train.algorithm)?;
        if args.teacher_of.is_some() {
            let Loaded::Gcivl(student) = &loaded else { bail!("{}: a teacher needs GCIVL", dir.display()) };
            let teacher = student.teacher_agent().with_context(|| format!("{} has no teacher", dir.display()))?;
            loaded = Loaded::Gcivl(Box::new(teacher));
        }
        let agent = loaded.agent();
        let driven = drive_with(agent, every, 0.0, cfg.eval.safety)?;
        let (success, false_arrivals, closer) = (driven.success(), driven.false_arrivals(), driven.closer);
        let probe = loaded.probe(&batches, None, &pose, cfg.probes, cfg.train.seed)?;
        let q_choice = if cfg.q_choice {
            let (critic, normalizer) = match &loaded {
                Loaded::Td3bc(a) => (a.state().critic1.clone(), a.normalizer().clone()),
                Loaded::Gcivl(a) => {
                    let q = a.state().critic.as_ref().map(|(q, _)| q.clone());
                    (q.context("q_choice needs a critic: GCIVL with extraction = \"ddpg-bc\"")?, a.normalizer().clone())
                }
            };
            let d = drive_with(&QChoice { actor: agent, critic, normalizer }, every, 0.0, cfg.eval.safety)?;
            println!("step {steps} choosing by Q: {}", d.line(pairs.len()));
            Some(d.json(e))
        } else {
            None
        };
        println!(
            "step {steps}: success {:.0}%, false arrivals {:.0}%, ended closer {closer}/{}; Q(pi) per metre {:?}; actor cos {:?}",
            100.0 * success as f64 / e,
            100.0 * false_arrivals as f64 / e,
            pairs.len(),
            probe.q_by_metre.iter().map(|v| (v * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
            probe.actor_cos_by_metre.iter().map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>(),
        );
        println!("step {steps}: {}", driven.failure_line());
        let mut noisy = Vec::new();
        for &sigma in &cfg.eval_noise {
            let d = drive_with(agent, every, sigma, cfg.eval.safety)?;
            println!("step {steps} with action noise {sigma}: {}", d.line(pairs.len()));
            noisy.push(serde_json::json!({"sigma": sigma, "driven": d.json(e)}));
        }
        let slid = if cfg.slide_policies {
            let safety = SafetyConfig { slide_distance_m: blocked_at as f32, ..cfg.eval.safety };
            let d = drive_with(agent, every, 0.0, safety)?;
            println!("step {steps} sliding off walls: {}", d.line(pairs.len()));
            Some(d.json(e))
        } else {
            None
        };
        rows.push(serde_json::json!({
            "checkpoint": dir, "policy_steps": steps,
            "success_rate": success as f64 / e, "false_arrival_rate": false_arrivals as f64 / e,
            "ended_closer": closer as f64 / e, "failures": driven.failures_json(),
            "probe": probe, "q_choice": q_choice, "eval_noise": noisy, "sliding": slid,
        }));
    }
    minav_core::files::write_json(
        &args.out.join("report.json"),
        &serde_json::json!({
            "schema": "minav.pose-oracle", "config": cfg, "checkpoints": rows,
            "pairs_near_a_wall": near,
            "straight_reference": greedy.json(e),
            "planned_reference": planned.json(e),
            "sliding_reference": sliding.json(e),
            "image_arrival_references": image_world.as_ref().map(|_| image_references),
        }),
    )?;
    println!("{}", args.out.join("report.json").display());
    Ok(())
}

/// [`probe`] on every checkpoint of `run`, trained on `ds` itself (image embeddings), with the
/// run's own hindsight and reward settings.
fn probe_image_run(ds: &ProcessedDataset, run: &std::path::Path, out: &std::path::Path, n: usize) -> Result<()> {
    minav_rl::train::check_dataset(run, ds).with_context(|| format!("--probe-run {}", run.display()))?;
    let train_cfg = minav_rl::train::run_config(run)?;
    let poses = ds.poses.as_ref().context("the dataset has no poses")?;
    let pose = |i: usize| pose_at(poses, i);
    let sampler = HindsightGoalSampler::new(train_cfg.hindsight)?;
    let batches = BatchSampler::new(ds, &sampler, train_cfg.reward)?;
    // A run with a privileged pose critic: its values are probed on the same frames' features.
    let critic_data = train_cfg.pose_critic.map(|p| minav_rl::train::pose_dataset(ds, &p)).transpose()?;
    let critic_batches =
        critic_data.as_ref().map(|d| minav_rl::train::critic_sampler(ds, d, &sampler, &train_cfg)).transpose()?;
    let mut rows = Vec::new();
    for (steps, dir) in list_checkpoints(run)? {
        let loaded = Loaded::load(&dir, train_cfg.algorithm)?;
        let p = loaded.probe(&batches, critic_batches.as_ref(), &pose, n, train_cfg.seed)?;
        let round = |v: &[f64], k: f64| v.iter().map(|x| (x * k).round() / k).collect::<Vec<_>>();
        println!(
            "step {steps}: value per metre {:?}; actor cos {:?}",
            round(&p.q_by_metre, 1000.0),
            round(&p.actor_cos_by_metre, 100.0)
        );
        rows.push(serde_json::json!({"checkpoint": dir, "policy_steps": steps, "probe": p}));
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    minav_core::files::write_json(&out.join("probe.json"), &serde_json::json!({"run": run, "checkpoints": rows}))?;
    Ok(())
}

/// The pose of row `i` of a dataset's poses.
fn pose_at(poses: &Array2<f32>, i: usize) -> Pose2 {
    Pose2 { x: f64::from(poses[[i, 0]]), y: f64::from(poses[[i, 1]]), yaw: f64::from(poses[[i, 2]]) }
}

/// The dataset at one decision every `k` steps: each episode keeps frames 0, k, 2k, ... and the
/// mean of the k actions after each kept frame; an episode's end flag moves to its last kept
/// frame.
fn coarsen(ds: &ProcessedDataset, k: usize) -> Result<ProcessedDataset> {
    let n = ds.len();
    let mut keep = Vec::new();
    let mut starts = Vec::new();
    let (mut terminals, mut truncations) = (Vec::new(), Vec::new());
    let mut mean_actions = Vec::new();
    for (e, &start) in ds.episode_starts.iter().enumerate() {
        let end = ds.episode_starts.get(e + 1).copied().unwrap_or(n);
        starts.push(keep.len());
        let rows: Vec<usize> = (start..end).step_by(k).collect();
        for (j, &i) in rows.iter().enumerate() {
            keep.push(i);
            let last = j + 1 == rows.len();
            terminals.push(last && ds.terminals[end - 1]);
            truncations.push(last && ds.truncations[end - 1]);
            let to = (i + k).min(end);
            mean_actions.extend((0..3).map(|c| (i..to).map(|t| ds.actions[[t, c]]).sum::<f32>() / (to - i) as f32));
        }
    }
    let m = keep.len();
    let rows = |a: &Array2<f32>| Array2::from_shape_fn((m, a.ncols()), |(r, c)| a[[keep[r], c]]);
    let actions = Array2::from_shape_vec((m, 3), mean_actions)?;
    let mut out = ds.clone();
    out.embeddings = rows(&ds.embeddings);
    out.actions = actions;
    out.poses = ds.poses.as_ref().map(rows);
    out.episode_starts = starts;
    out.terminals = terminals;
    out.truncations = truncations;
    out.ssd = Array1::from_iter(keep.iter().map(|&i| ds.ssd[i]));
    out.valid_goal = keep.iter().map(|&i| ds.valid_goal[i]).collect();
    out.timestamps = Array1::from_iter(keep.iter().map(|&i| ds.timestamps[i]));
    out.meta.frames = m;
    out.meta.action_rate_hz = ds.meta.action_rate_hz / k as f64;
    Ok(out)
}

/// A policy deciding every `every` steps: it holds its action in between, and sees a frame
/// stack of every `every`-th frame (the newest frame of each state it is given when it decides).
/// With `sigma > 0`, seeded Gaussian noise is added to each decision.
struct Held<'a> {
    inner: &'a dyn OfflineAgent,
    every: usize,
    dim: usize,
    sigma: f64,
    memory: std::cell::RefCell<(usize, Action, std::collections::VecDeque<Vec<f32>>)>,
    rng: std::cell::RefCell<rand::rngs::ChaCha8Rng>,
}

impl<'a> Held<'a> {
    fn new(inner: &'a dyn OfflineAgent, every: usize, dim: usize, sigma: f64, seed: u64) -> Self {
        let memory = std::cell::RefCell::new((0, Action::default(), std::collections::VecDeque::new()));
        let rng = std::cell::RefCell::new(rand::rngs::ChaCha8Rng::seed_from_u64(seed));
        Self { inner, every, dim, sigma, memory, rng }
    }
}

impl OfflineAgent for Held<'_> {
    fn update(&mut self, _: &minav_core::Batch, _: &mut dyn rand::Rng) -> minav_core::Result<minav_core::Metrics> {
        Err(minav_core::Error::config("agent", "held", "the held-action wrapper does not train"))
    }
    fn act(&self, state: &[f32], goal: &[f32]) -> minav_core::Result<Action> {
        let mut m = self.memory.borrow_mut();
        let (count, action, frames) = &mut *m;
        if *count % self.every == 0 {
            let newest = state[state.len() - self.dim..].to_vec();
            if frames.is_empty() {
                // An episode starts with the first frame repeated, as the frame stack does.
                frames.extend(std::iter::repeat_n(newest.clone(), minav_core::STACK_LEN - 1));
            }
            frames.push_back(newest);
            while frames.len() > minav_core::STACK_LEN {
                frames.pop_front();
            }
            let stacked: Vec<f32> = frames.iter().flatten().copied().collect();
            *action = self.inner.act(&stacked, goal)?;
            if self.sigma > 0.0 {
                let mut rng = self.rng.borrow_mut();
                let mut n = || {
                    let z: f64 = StandardNormal.sample(&mut *rng);
                    (self.sigma * z) as f32
                };
                let [vx, vy, wz] = action.to_array();
                *action = Action::clamped(vx + n(), vy + n(), wz + n())?;
            }
        }
        *count += 1;
        Ok(*action)
    }
    fn save(&self, _: &std::path::Path) -> minav_core::Result<()> {
        Err(minav_core::Error::config("agent", "held", "the held-action wrapper has nothing to save"))
    }
    fn load(&mut self, _: &std::path::Path) -> minav_core::Result<()> {
        Err(minav_core::Error::config("agent", "held", "the held-action wrapper has nothing to load"))
    }
    fn steps(&self) -> u64 {
        self.inner.steps()
    }
}

/// A checkpoint read as its concrete agent (the probes need its networks).
enum Loaded {
    Td3bc(Box<Td3Bc>),
    Gcivl(Box<Gcivl>),
}

impl Loaded {
    /// The checkpoint in `dir`, of the agent `algorithm` trains.
    fn load(dir: &std::path::Path, algorithm: minav_rl::Algorithm) -> Result<Self> {
        Ok(match algorithm {
            minav_rl::Algorithm::Td3bc => Self::Td3bc(Box::new(minav_rl::checkpoint::load(dir, None)?)),
            minav_rl::Algorithm::Gcivl => Self::Gcivl(Box::new(minav_rl::checkpoint::load_gcivl(dir, None)?)),
        })
    }

    fn agent(&self) -> &dyn OfflineAgent {
        match self {
            Self::Td3bc(a) => a.as_ref(),
            Self::Gcivl(a) => a.as_ref(),
        }
    }

    /// [`probe`] with the agent's own value: Q of its policy (TD3+BC, whose critic also ranks
    /// headings) or V (GCIVL; a privileged critic's on the same frames of `critic_batches`).
    fn probe(
        &self,
        batches: &BatchSampler,
        critic_batches: Option<&BatchSampler>,
        pose: &dyn Fn(usize) -> Pose2,
        n: usize,
        seed: u64,
    ) -> Result<Probe> {
        match self {
            Self::Td3bc(a) => {
                let value = value_at(batches, |s, g| a.q_of_policy(s, g));
                probe(a.as_ref(), &value, Some(a.as_ref()), batches, pose, n, seed)
            }
            Self::Gcivl(a) => {
                let value = value_at(critic_batches.unwrap_or(batches), |s, g| a.value(s, g));
                probe(a.as_ref(), &value, None, batches, pose, n, seed)
            }
        }
    }
}

/// Episode counts of one policy on the pairs.
#[derive(Debug, Default)]
struct Driven {
    closer: usize,
    /// Failures (no arrival within 0.5 m) among the episodes that start or end inside the
    /// safety layer's stop distance of a wall.
    failed_near_wall: usize,
    /// How each episode ended.
    endings: Vec<Ending>,
    /// Sum over the episodes that timed out of the final distance to the goal.
    final_distance_m: f64,
    /// The distance to the goal where each false arrival was declared, metres.
    false_arrival_m: Vec<f64>,
}

impl Driven {
    fn count(&self, what: Ending) -> usize {
        self.endings.iter().filter(|&&e| e == what).count()
    }

    fn success(&self) -> usize {
        self.count(Ending::Success)
    }

    fn false_arrivals(&self) -> usize {
        self.count(Ending::FalseArrival)
    }

    fn json(&self, episodes: f64) -> serde_json::Value {
        serde_json::json!({
            "success_rate": self.success() as f64 / episodes,
            "false_arrival_rate": self.false_arrivals() as f64 / episodes,
            "ended_closer": self.closer as f64 / episodes,
            "failed_near_a_wall": self.failed_near_wall,
            "failures": self.failures_json(),
            "false_arrival_distances_m": self.false_arrival_m,
        })
    }

    fn timeouts(&self) -> Timeouts {
        Timeouts::of(self.endings.iter().copied())
    }

    fn failures_json(&self) -> serde_json::Value {
        let t = self.timeouts();
        serde_json::json!({
            "timeouts": t, "mean_final_distance_m": self.final_distance_m / t.total().max(1) as f64,
        })
    }

    /// Success, false arrivals (and how many of them within 1 m of the goal), episodes that
    /// ended closer and the timeouts, as one line.
    fn line(&self, episodes: usize) -> String {
        let e = episodes as f64;
        let within_1m = self.false_arrival_m.iter().filter(|&&d| d <= 1.0).count();
        format!(
            "success {:.0}%, false arrivals {:.0}% ({within_1m} within 1 m), ended closer {}/{episodes}; {}",
            100.0 * self.success() as f64 / e,
            100.0 * self.false_arrivals() as f64 / e,
            self.closer,
            self.failure_line()
        )
    }

    /// The timeouts as one line.
    fn failure_line(&self) -> String {
        let t = self.timeouts();
        format!("{t}; mean final distance {:.2} m", self.final_distance_m / t.total().max(1) as f64)
    }
}

/// A reference, not a learner: it reads the true pose and the goal pose and drives straight at
/// the goal (translation in the body frame, full speed until 0.5 m out), turning to the goal's
/// heading on the way. Walls and pillars in the straight line stop it (the safety layer), so
/// its success rate is what straight-line driving can reach on these pairs.
///
/// With a `planner` it heads instead for the next corner of the shortest path that keeps
/// 0.45 m from walls (re-planned at every step; where the robot stands too close to a wall
/// for that, the path for its own 0.2 m radius): what a policy that knew the map could reach.
///
/// With `slide` it also steers off walls it stands too close to: when the direction it wants
/// points within the safety layer's sector at an obstacle nearer than `slide` metres, it drops
/// the part of the direction towards that obstacle and adds a push away from it.
struct Greedy<'a> {
    pose: Rc<Cell<Pose2>>,
    goal: Rc<Cell<Pose2>>,
    limits: VelocityLimits,
    planner: Option<[&'a SimRobot; 2]>,
    slide: Option<(&'a SimRobot, f64)>,
}

impl OfflineAgent for Greedy<'_> {
    fn update(&mut self, _: &minav_core::Batch, _: &mut dyn rand::Rng) -> minav_core::Result<minav_core::Metrics> {
        Err(minav_core::Error::config("agent", "greedy", "the greedy reference does not train"))
    }
    fn act(&self, _: &[f32], _: &[f32]) -> minav_core::Result<Action> {
        let (p, g) = (self.pose.get(), self.goal.get());
        let path =
            self.planner.and_then(|[wide, narrow]| wide.shortest_path(&p, &g).or_else(|| narrow.shortest_path(&p, &g)));
        let (tx, ty) = match path {
            Some(path) if path.len() > 2 => path[1],
            _ => (g.x, g.y),
        };
        let (dx, dy) = (tx - p.x, ty - p.y);
        let (c, s) = (p.yaw.cos(), p.yaw.sin());
        let (mut bx, mut by) = (c * dx + s * dy, -s * dx + c * dy);
        if let Some((sim, near)) = self.slide {
            (bx, by) = slide_off(bx, by, &sim.scan_at(&p), near);
        }
        let dist = bx.hypot(by).max(1e-9);
        let speed = (dist / 0.5).min(1.0);
        // The body-frame direction in action units, scaled so the faster axis runs at `speed`.
        let (ax, ay) = if self.limits.vy_mps > 0.0 {
            let (rx, ry) = (bx / dist / self.limits.vx_mps, by / dist / self.limits.vy_mps);
            let k = speed / rx.abs().max(ry.abs()).max(1e-9);
            (rx * k, ry * k)
        } else {
            (bx.signum() * speed, 0.0)
        };
        let turn = (g.yaw - p.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        let wz = (2.0 * turn / self.limits.wz_radps.max(1e-9)).clamp(-1.0, 1.0);
        Action::clamped(ax as f32, ay as f32, wz as f32)
    }
    fn save(&self, _: &std::path::Path) -> minav_core::Result<()> {
        Err(minav_core::Error::config("agent", "greedy", "the greedy reference has nothing to save"))
    }
    fn load(&mut self, _: &std::path::Path) -> minav_core::Result<()> {
        Err(minav_core::Error::config("agent", "greedy", "the greedy reference has nothing to load"))
    }
    fn steps(&self) -> u64 {
        0
    }
}

/// The body-frame translation `(bx, by)` steered off the nearest obstacle when it is nearer
/// than `near` metres and the translation points within 60 degrees (the safety layer's sector)
/// of it: the part towards it is dropped and a push away added, at the same speed.
fn slide_off(bx: f64, by: f64, scan: &minav_core::Scan, near: f64) -> (f64, f64) {
    let (i, r) = scan
        .ranges_m
        .iter()
        .enumerate()
        .filter(|(_, r)| !r.is_nan())
        .fold((0, f32::INFINITY), |best, (i, &r)| if r < best.1 { (i, r) } else { best });
    if f64::from(r) >= near {
        return (bx, by);
    }
    let a = f64::from(scan.angle(i));
    let (ox, oy) = (a.cos(), a.sin());
    let n = bx.hypot(by).max(1e-9);
    let toward = (bx * ox + by * oy) / n;
    if toward <= 0.5 {
        return (bx, by);
    }
    let (ux, uy) = (bx / n - toward * ox - 0.5 * ox, by / n - toward * oy - 0.5 * oy);
    (ux * n, uy * n)
}

/// A checkpoint's actor, overruled by its critic: of the actor's action and 16 full-speed
/// headings (each with the actor's turn rate), the one with the highest Q.
struct QChoice<'a> {
    actor: &'a dyn OfflineAgent,
    critic: minav_rl::nn::Mlp,
    normalizer: minav_rl::Normalizer,
}

impl OfflineAgent for QChoice<'_> {
    fn update(&mut self, _: &minav_core::Batch, _: &mut dyn rand::Rng) -> minav_core::Result<minav_core::Metrics> {
        Err(minav_core::Error::config("agent", "q-choice", "the Q-choice wrapper does not train"))
    }
    fn act(&self, state: &[f32], goal: &[f32]) -> minav_core::Result<Action> {
        let pi = self.actor.act(state, goal)?;
        let mut candidates = vec![pi.to_array()];
        for h in 0..16 {
            let a = f64::from(h) * std::f64::consts::TAU / 16.0;
            let (c, s) = (a.cos(), a.sin());
            let k = 1.0 / c.abs().max(s.abs());
            candidates.push([(c * k) as f32, (s * k) as f32, pi.wz()]);
        }
        let (mut sn, mut gn) = (state.to_vec(), goal.to_vec());
        self.normalizer.apply(&mut sn);
        self.normalizer.apply(&mut gn);
        let mut x = Vec::new();
        for a in &candidates {
            x.extend_from_slice(&sn);
            x.extend_from_slice(&gn);
            x.extend_from_slice(a);
        }
        let q = self.critic.infer(&x, candidates.len(), faer::Par::Seq);
        let best = (0..q.len()).fold(0, |b, i| if q[i] > q[b] { i } else { b });
        let [vx, vy, wz] = candidates[best];
        Action::clamped(vx, vy, wz)
    }
    fn save(&self, _: &std::path::Path) -> minav_core::Result<()> {
        Err(minav_core::Error::config("agent", "q-choice", "the Q-choice wrapper has nothing to save"))
    }
    fn load(&mut self, _: &std::path::Path) -> minav_core::Result<()> {
        Err(minav_core::Error::config("agent", "q-choice", "the Q-choice wrapper has nothing to load"))
    }
    fn steps(&self) -> u64 {
        self.actor.steps()
    }
}

/// What the critic and actor make of goals at known distances, per metre bin (0-1, 1-2, ... 6+).
#[derive(Debug, Serialize)]
struct Probe {
    pairs_by_metre: Vec<usize>,
    /// Mean Q1(s, pi(s, g), g) (TD3+BC) or V(s, g) (GCIVL).
    q_by_metre: Vec<f64>,
    /// Mean cosine between the actor's translation and the body-frame goal direction.
    actor_cos_by_metre: Vec<f64>,
    /// Mean cosine between the best of 16 full-speed headings by Q1 and the goal direction
    /// (TD3+BC only).
    critic_argmax_cos_by_metre: Option<Vec<f64>>,
    /// Mean max - min of Q1 over those 16 headings (TD3+BC only).
    critic_spread_by_metre: Option<Vec<f64>>,
}

/// The probed value of the state at transition `i` for the goal at frame `j`.
type ValueFn<'a> = dyn Fn(usize, usize) -> minav_core::Result<f32> + 'a;

/// The agent's value function `f(states, goals)` as a [`ValueFn`] on the frames of `batches`.
fn value_at<'a>(
    batches: &'a BatchSampler<'a>,
    f: impl Fn(ndarray::ArrayView2<'_, f32>, ndarray::ArrayView2<'_, f32>) -> minav_core::Result<Vec<f32>> + 'a,
) -> impl Fn(usize, usize) -> minav_core::Result<f32> + 'a {
    move |i, j| {
        let state = batches.state(i);
        let s = ndarray::ArrayView2::from_shape((1, state.len()), &state).expect("one row");
        let g = batches.data().embeddings.slice(ndarray::s![j..j + 1, ..]);
        Ok(f(s, g)?[0])
    }
}

fn probe(
    agent: &dyn OfflineAgent,
    value: &ValueFn<'_>,
    critic: Option<&Td3Bc>,
    batches: &BatchSampler,
    pose: &dyn Fn(usize) -> Pose2,
    n: usize,
    seed: u64,
) -> Result<Probe> {
    use rand::RngExt;
    const BINS: usize = 7;
    let data = batches.data();
    let transitions = batches.transitions();
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
    let mut acc = [[0.0f64; 4]; BINS];
    let mut count = [0usize; BINS];
    for _ in 0..n {
        let i = transitions[rng.random_range(0..transitions.len())];
        let j = rng.random_range(0..data.len());
        let (pi, pj) = (pose(i), pose(j));
        let bin = (pi.distance(&pj) as usize).min(BINS - 1);
        let state = batches.state(i);
        let goal = data.embeddings.row(j).to_vec();
        let heading = (pj.y - pi.y).atan2(pj.x - pi.x) - pi.yaw;
        let a = agent.act(&state, &goal)?;
        let (vx, vy) = (f64::from(a.vx()), f64::from(a.vy()));
        let norm = vx.hypot(vy).max(1e-9);
        let q = value(i, j)?;
        let row = &mut acc[bin];
        row[0] += f64::from(q);
        row[1] += (vx * heading.cos() + vy * heading.sin()) / norm;
        count[bin] += 1;
        let Some(critic) = critic else { continue };
        let nz = critic.normalizer();
        let (mut sn, mut gn) = (state, goal);
        nz.apply(&mut sn);
        nz.apply(&mut gn);
        sn.extend_from_slice(&gn);
        let (mut best, mut best_angle, mut worst) = (f32::MIN, 0.0f64, f32::MAX);
        for h in 0..16 {
            let angle = f64::from(h) * std::f64::consts::TAU / 16.0;
            let mut x = sn.clone();
            x.extend_from_slice(&[angle.cos() as f32, angle.sin() as f32, 0.0]);
            let qa = critic.state().critic1.infer(&x, 1, faer::Par::Seq)[0];
            if qa > best {
                (best, best_angle) = (qa, angle);
            }
            worst = worst.min(qa);
        }
        row[2] += (best_angle - heading).cos();
        row[3] += f64::from(best - worst);
    }
    let mean = |c: usize| -> Vec<f64> { (0..BINS).map(|b| acc[b][c] / count[b].max(1) as f64).collect() };
    Ok(Probe {
        pairs_by_metre: count.to_vec(),
        q_by_metre: mean(0),
        actor_cos_by_metre: mean(1),
        critic_argmax_cos_by_metre: critic.map(|_| mean(2)),
        critic_spread_by_metre: critic.map(|_| mean(3)),
    })
}
