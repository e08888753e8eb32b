//! The quickstart's configuration: the library's recipe on the simulator, with the world it
//! runs in and how it is evaluated, read from TOML; and the report it writes.
//!
//! The defaults ([`QuickstartConfig`]'s `Default`) are the configuration measured best within
//! 15 minutes on a 2-core CPU, `minav_rl::recipe::Recipe::quickstart`: 4 simulated hours of
//! pink-uniform noise, strip colour histograms, every view looked up among the recorded frames
//! (`minav_core::localize`, the dataset in `localized/`, so that the policy and the arrival test
//! work on where each view was taken), and GCIVL with a critic on the recorded poses
//! (`minav_rl::gcivl`; the deployed actor sees only the features); the evaluation guides the
//! policy along the exploration's routes to a far goal (`[eval.waypoints]`,
//! `minav_core::waypoints`; `navigate --waypoints` does the same on a robot). `--recipe method`
//! starts from the paper's TD3+BC on 1 h of the histograms as encoded instead
//! (`Recipe::method`, the same as `examples/configs/quickstart-1h-td3bc.toml`).
//!
//! `--config FILE` reads any fields of [`QuickstartConfig`] from TOML, merged over the defaults
//! table by table (given again, the files are merged in order); an optional table is switched
//! off with `false` (`localize = false`, `[train] pose_critic = false`: `minav_core::switch`).
//! An `[arrival]` table also trains a learned arrival test on the recorded poses
//! (`minav_rl::arrival`) into `run/arrival/` and declares arrival by it when evaluating.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Parser;
use minav_core::aliasing::{AliasProbeConfig, AliasReport, alias_probe_dataset};
use minav_core::localize::{LocalizationReport, LocalizeConfig};
use minav_core::metrics::Coverage;
use minav_core::posegraph::PoseGraphConfig;
use minav_core::process::ProcessConfig;
use minav_core::processed::ProcessedDataset;
use minav_core::readout::{ReadoutConfig, ReadoutReport, pose_readout_dataset};
use minav_encoders::{EncoderSpec, HistogramEncoderConfig, PixelEncoderConfig, WhiteningConfig};
use minav_noise::NoiseKind;
use minav_rl::FqeConfig;
use minav_rl::arrival::{ArrivalHead, ArrivalHeadConfig};
use minav_rl::recipe::Recipe;
use minav_rl::sim::RankingEvaluation;
use minav_rl::train::TrainConfig;
use minav_robots::safety::SafetyConfig;
use minav_robots::sim::CameraConfig;
use minav_robots::sim::eval::{EvalConfig, EvalSummary};
use serde::{Deserialize, Serialize};

/// The quickstart's command line.
#[derive(Parser, Debug)]
#[command(about = "The whole minav pipeline on the simulator, with a report")]
pub struct QuickstartArgs {
    /// Simulator layout: simple, standard, complex, random:rooms:SEED, random:maze:SEED (a
    /// generated one, optionally :ROWSxCOLS) or a layout file [default: simple, or the
    /// config's].
    #[arg(long)]
    pub layout: Option<String>,
    /// Simulated collection time, minutes [default: 240, or the config's].
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Seed of everything (collection, training, evaluation pairs) [default: 1, or the config's].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory.
    #[arg(long, default_value = "quickstart")]
    pub out: PathBuf,
    /// The recipe the config starts from: quickstart (the defaults), method (the paper's
    /// TD3+BC on the features as encoded, 1 h), or a TOML file of recipe fields.
    #[command(flatten)]
    pub recipe: crate::RecipeArgs,
    /// A TOML file with any fields of the quickstart config, over the recipe's; given again,
    /// the files are merged in order (a later one wins; command-line options win over all).
    #[arg(long)]
    pub config: Vec<PathBuf>,
    /// Use DINOv3 instead of the weight-free encoder (`encoder`, strip colour histograms by
    /// default): its config.json ...
    #[arg(long, requires = "dinov3_weights")]
    pub dinov3_config: Option<PathBuf>,
    /// ... and its model.safetensors.
    #[arg(long, requires = "dinov3_config")]
    pub dinov3_weights: Option<PathBuf>,
    /// Episodes evaluated at once, each thread with its own encoder and policy (0: one per
    /// core). The reports are the same at any count.
    #[arg(long, default_value_t = 0)]
    pub eval_threads: usize,
    /// Where training, FQE and DINOv3 run: cpu (the fastest on a CPU), burn-cpu, or wgpu /
    /// cuda:N with the examples' `wgpu` / `cuda` feature [default: cpu, or the config's].
    #[arg(long)]
    pub device: Option<minav_core::ComputeDevice>,
    /// How the simulated robot's odometry errs, in the recording and in the evaluation's
    /// episodes: exact (the truth), go2 (legged odometry, about 2.2 m off after a 120 m loop),
    /// limo (wheel odometry, about 5 m), harsh (twice go2), or a TOML file of
    /// `minav_robots::sim::OdometryModel` fields [default: exact].
    #[arg(long)]
    pub odometry: Option<String>,
}

/// Every setting of the quickstart, with its defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuickstartConfig {
    /// The simulator layout: `simple`, `standard`, `complex` or a layout file.
    pub layout: String,
    /// Simulated exploration time, minutes.
    pub minutes: f64,
    /// The seed of everything: the world, the exploration, training, FQE, the evaluation pairs.
    pub seed: u64,
    /// The exploration's noise.
    pub noise: NoiseKind,
    /// Actions per exploration episode.
    pub steps_per_episode: u32,
    /// The simulated camera.
    pub camera: CameraConfig,
    /// The weight-free encoder used when DINOv3 is not given: `pixel` or `histogram`.
    pub encoder: SimEncoder,
    /// The pixel encoder's grid (with `encoder = "pixel"`).
    pub pixel: PixelEncoderConfig,
    /// The histogram encoder's bins (with `encoder = "histogram"`).
    pub histogram: HistogramEncoderConfig,
    /// Frames the encoder's mean (and whitening) is fitted on (0: no fit, raw embeddings).
    pub fit_frames: usize,
    /// PCA-whiten the fitted embeddings (`minav_encoders::WhitenedEncoder`); false: only centre.
    pub whiten: bool,
    /// How to whiten.
    pub whitening: WhiteningConfig,
    /// Processing: chunk size, and which action of each record to train on.
    pub process: ProcessConfig,
    /// Look every view up in the exploration (`[localize]`, `minav_core::localize::LocalizeConfig`;
    /// an empty table takes its defaults): the policy, the reward and the arrival test then work
    /// on the pose features of where each view was estimated to be taken, the dataset in
    /// `localized/`. Default: on, at its defaults; `localize = false` uses the features as
    /// encoded.
    #[serde(deserialize_with = "minav_core::switch::table")]
    pub localize: Option<LocalizeConfig>,
    /// Correct the recorded poses by pose-graph optimisation over the odometry and loop
    /// closures (`[pose_graph]`, `minav_core::posegraph::PoseGraphConfig`; an empty table takes
    /// its defaults) before the lookup, the critic and the waypoints read them, when the
    /// simulator's odometry drifts (`--odometry`); exact poses are used as they are. Default:
    /// on; `pose_graph = false` uses the drifting poses as recorded.
    #[serde(deserialize_with = "minav_core::switch::table")]
    pub pose_graph: Option<PoseGraphConfig>,
    /// Training.
    pub train: TrainConfig,
    /// Checkpoint selection by FQE.
    pub fqe: FqeConfig,
    /// The evaluation: pairs, navigation, safety layer, waypoints.
    pub eval: EvalConfig,
    /// A learned arrival test (`[arrival]`, `minav_rl::arrival::ArrivalHeadConfig`; an empty
    /// table takes its defaults), trained on the recorded poses into `run/arrival/` and used in
    /// place of the similarity threshold when evaluating. Default: none (`arrival = false`).
    #[serde(deserialize_with = "minav_core::switch::table")]
    pub arrival: Option<ArrivalHeadConfig>,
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
    pub fn of_recipe(recipe: Recipe) -> Result<Self> {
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
            pose_graph: recipe.pose_graph,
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
pub enum SimEncoder {
    /// `minav_encoders::PixelEncoder`.
    Pixel,
    /// `minav_encoders::HistogramEncoder`.
    Histogram,
}

impl QuickstartConfig {
    /// The library recipe this config runs (settled: one seed, one threshold), with `dinov3`
    /// as its encoder when given, else the configured weight-free one.
    ///
    /// # Errors
    ///
    /// [`Recipe::settled`]'s.
    pub fn recipe(&self, dinov3: Option<EncoderSpec>) -> Result<Recipe> {
        let encoder = dinov3.unwrap_or(match self.encoder {
            SimEncoder::Pixel => EncoderSpec::Pixel(self.pixel),
            SimEncoder::Histogram => EncoderSpec::Histogram(self.histogram),
        });
        let recipe = Recipe {
            minutes: self.minutes,
            seed: self.seed,
            noise: self.noise,
            steps_per_episode: self.steps_per_episode,
            encoder,
            fit_frames: self.fit_frames,
            whitening: self.whiten.then_some(self.whitening),
            process: self.process,
            pose_graph: self.pose_graph.clone(),
            localize: self.localize,
            train: self.train,
            fqe: self.fqe,
            navigate: self.eval.navigate,
            waypoints: self.eval.waypoints,
        };
        Ok(recipe.settled()?)
    }
}

/// What the command line sets over the config files.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// The layout.
    pub layout: Option<String>,
    /// The budget, minutes.
    pub minutes: Option<f64>,
    /// The seed of everything.
    pub seed: Option<u64>,
}

/// The config the run uses: the command line's options over the file's, one seed for
/// everything, one similarity threshold for the training reward and the arrival test, and
/// every part checked before any work.
pub fn settle(mut cfg: QuickstartConfig, args: &Overrides) -> Result<QuickstartConfig> {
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

/// The features' aliasing (the recording's poses say where each frame was), printed and
/// returned for the report.
///
/// # Errors
///
/// [`alias_probe_dataset`]'s.
pub fn probe_features(ds: &ProcessedDataset, config: &AliasProbeConfig) -> Result<AliasReport> {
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
pub fn read_out_poses(ds: &ProcessedDataset) -> Option<ReadoutReport> {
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

/// What the quickstart measured besides the chosen checkpoint's episodes, for its report.
pub struct Findings<'a> {
    /// The collection's coverage.
    pub coverage: Coverage,
    /// The features' aliasing, and the probe's settings.
    pub aliasing: (AliasReport, AliasProbeConfig),
    /// The features' pose read-out, if it ran.
    pub readout: Option<ReadoutReport>,
    /// The pose graph's report, with the recorded and corrected poses' distance from the truth.
    pub pose_graph: Option<serde_json::Value>,
    /// The lookup's settings and self-consistency, with the localized dataset's directory.
    pub localized: Option<(LocalizeConfig, LocalizationReport, PathBuf)>,
    /// Every checkpoint's evaluation.
    pub evaluation: &'a RankingEvaluation,
    /// The arrival test's description.
    pub arrival: String,
    /// The arrival head's directory and held-out scores, if one was trained.
    pub arrival_head: Option<serde_json::Value>,
    /// FQE's rank correlation with true success.
    pub spearman: Option<f64>,
}

/// The keys the quickstart adds to `report.json`, and the sections it adds to `report.md`.
pub fn report(
    cfg: &QuickstartConfig,
    ds: &ProcessedDataset,
    ranking: &minav_rl::Ranking,
    f: &Findings<'_>,
    timings: serde_json::Map<String, serde_json::Value>,
) -> (serde_json::Value, String) {
    let rows = &f.evaluation.checkpoints;
    let (aliasing, probe) = &f.aliasing;
    let extra = serde_json::json!({
        "encoder": ds.meta.encoder,
        "checkpoint": ranking.ranking[0].checkpoint,
        "fqe_spearman": f.spearman,
        "fqe_privileged_critic": ranking.privileged_critic,
        "fqe_leads": ranking.leads(),
        "arrival_test": f.arrival,
        "arrival_head": f.arrival_head,
        "noise": cfg.noise.as_str(),
        "minutes": cfg.minutes,
        "coverage": f.coverage,
        "aliasing": aliasing,
        "readout": f.readout,
        "pose_graph": f.pose_graph,
        "localized": f.localized.as_ref().map(|(config, report, dir)| serde_json::json!({
            "dir": dir, "config": config, "report": report,
        })),
        "checkpoints": rows.iter().map(|c| { let (r, s) = (&c.ranked, &c.summary); serde_json::json!({
            "checkpoint": r.checkpoint, "policy_steps": r.policy_steps, "fqe_score": r.score, "fqe_scores": r.scores,
            "success_rate": s.success_rate, "false_arrival_rate": s.false_arrival_rate, "stl": s.stl,
            "timeouts": s.timeouts,
        })}).collect::<Vec<_>>(),
        "timings": timings,
    });
    let mut md = String::from(
        "\n## Checkpoints (FQE's ranking, best first)\n\n| checkpoint | steps | FQE score | success rate |\n|---|---:|---:|---:|\n",
    );
    for c in rows {
        md.push_str(&format!(
            "| {} | {} | {:.4} | {:.1}% |\n",
            c.ranked.checkpoint.display(),
            c.ranked.policy_steps,
            c.ranked.score,
            100.0 * c.summary.success_rate
        ));
    }
    md.push_str(&format!(
        "\nCollection coverage, normalised entropy H / ln B ({}): {}.\n",
        f.coverage.bins(),
        f.coverage.summary()
    ));
    md.push_str(&format!(
        "\nThe features' aliasing at the arrival threshold ({} goal frames against all {} frames; \
         `minav_core::aliasing`): {:.1}% of views within {} m and {} rad of a goal reach it, {:.3}% of views \
         farther than {} m do; {:.1}% of matches lie within {} m.\n",
        aliasing.goals,
        aliasing.frames,
        100.0 * aliasing.near_match_rate,
        probe.near_m,
        probe.near_rad,
        100.0 * aliasing.far_match_rate,
        probe.far_m,
        100.0 * aliasing.match_precision.unwrap_or(0.0),
        probe.near_m,
    ));
    if let Some((config, report, _)) = &f.localized {
        md.push_str(&format!(
            "\nEvery view looked up among the recorded frames (`minav_core::localize`, the dataset in \
             `localized/`). How far each recorded frame, looked up among the frames over {} records away, was \
             placed from where it was recorded: {}. The probes below are of these features.\n",
            config.exclude_records,
            report.summary()
        ));
    }
    if let Some(r) = &f.readout {
        md.push_str(&format!(
            "\nHow much of a goal's pose within {} m the two views' embeddings tell (`minav_core::readout`, a \
             nearest-neighbour read-out): {}.\n",
            r.config.within_m,
            r.summary()
        ));
    }
    md.push_str(&format!("\nArrival declared by: {}.\n", f.arrival));
    md.push_str(&format!(
        "\nFQE's Spearman rank correlation with true success: {}\n",
        f.spearman.map_or("undefined (constant scores or success)".into(), |v| format!("{v:.3}"))
    ));
    if let Some(line) = crate::describe_lead(ranking) {
        md.push_str(&format!("\n{line}.\n"));
    }
    md.push_str(
        "\n![Success and false arrivals per checkpoint](checkpoints.png)\n\n![FQE score against success](fqe.png)\n",
    );
    (extra, md)
}

/// The learned arrival test `config` asks for, kept in `run/arrival` while it is of this config
/// and the dataset's encoder, else trained there again (with a progress line).
///
/// # Errors
///
/// Training's errors, and if the head cannot be saved.
pub fn arrival_head(ds: &ProcessedDataset, config: &ArrivalHeadConfig, run: &Path) -> Result<ArrivalHead> {
    let dir = run.join("arrival");
    let head = match ArrivalHead::load_for(&dir, &ds.meta) {
        Ok(h) if h.meta().config == *config => h,
        _ => {
            let h = crate::train_arrival(ds, config)?;
            h.save(&dir)?;
            h
        }
    };
    if let Some(v) = head.meta().validation {
        println!("arrival head: held-out episodes at p >= {}: {v}", head.threshold());
    }
    Ok(head)
}

/// The quickstart's closing table: the chosen checkpoint's evaluation on `layout`.
pub fn print_table(layout: &str, s: &EvalSummary, spearman: Option<f64>) {
    println!("| layout | episodes | success | false arrivals | mean time (s) | STL | FQE Spearman |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let (success, false_arrivals) = (100.0 * s.success_rate, 100.0 * s.false_arrival_rate);
    let spearman = spearman.map_or("n/a".into(), |v| format!("{v:.2}"));
    let (n, time, stl) = (s.episodes, s.mean_time_s, s.stl);
    println!("| {layout} | {n} | {success:.1}% | {false_arrivals:.1}% | {time:.1} | {stl:.3} | {spearman} |");
    println!("of the {n} episodes, {}", s.timeouts);
}

#[cfg(test)]
mod tests {
    use super::*;
    use minav_core::waypoints::WaypointConfig;
    use minav_rl::TeacherConfig;
    use minav_rl::train::Algorithm;
    use minav_robots::sim::eval::LiveImages;
    use std::path::Path;

    fn args(extra: &[&str]) -> Overrides {
        let mut o = Overrides::default();
        for pair in extra.chunks(2) {
            match pair[0] {
                "--minutes" => o.minutes = Some(pair[1].parse().unwrap()),
                "--seed" => o.seed = Some(pair[1].parse().unwrap()),
                "--layout" => o.layout = Some(pair[1].into()),
                other => panic!("{other}"),
            }
        }
        o
    }

    fn load(path: &Path) -> Result<QuickstartConfig> {
        crate::load_config(Some(path))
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
        let eval: EvalConfig = crate::load_config(Some(&path)).unwrap();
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
        let both = |paths: &[&PathBuf]| crate::load_configs_over(QuickstartConfig::default(), paths);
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
    }

    /// `--recipe method` is the committed 1 h TD3+BC config in everything a recipe holds (the
    /// file also evaluates the views as rendered, without sliding off walls).
    #[test]
    fn the_method_recipe_is_the_committed_1h_td3bc_config() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quickstart-1h-td3bc.toml");
        let file = settle(load(&path).unwrap(), &args(&[])).unwrap();
        let method = QuickstartConfig::of_recipe(Recipe::method());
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

    /// The defaults `--help` names for the options that override the config are the config's.
    #[test]
    fn the_help_names_the_configs_defaults() {
        let help = <QuickstartArgs as clap::CommandFactory>::command().render_long_help().to_string();
        let d = QuickstartConfig::default();
        for named in [&d.layout, &d.minutes.to_string(), &d.seed.to_string()] {
            assert!(help.contains(&format!("[default: {named},")), "{named}: {help}");
        }
    }

    /// `--config` may be given again, in order.
    #[test]
    fn config_files_are_taken_in_order() {
        let a = <QuickstartArgs as clap::Parser>::try_parse_from([
            "quickstart",
            "--config",
            "a.toml",
            "--config",
            "b.toml",
        ])
        .unwrap();
        assert_eq!(a.config, [PathBuf::from("a.toml"), PathBuf::from("b.toml")]);
    }
}
