//! A recipe: every setting from exploration to navigation that does not depend on the robot,
//! as one value that can be named, written to TOML and read back.
//!
//! Two presets come with the crate:
//!
//! - [`Recipe::quickstart`]: the configuration that reaches 83.5-90.5% success on the
//!   simulator's `simple` layout within 15 minutes on a 2-core CPU. Four hours of pink-uniform
//!   exploration; strip colour histograms, centred and PCA-whitened onto 64 components; a
//!   robot's drifting odometry made one map by pose-graph optimisation with loop closures
//!   ([`minav_core::posegraph`], [`Recipe::correct_poses`]); every
//!   view looked up among the recorded frames ([`minav_core::localize`]), so that the policy,
//!   the reward and the arrival test work on where a view was taken; GCIVL with DDPG+BC
//!   extraction and a critic on the recorded poses, 40,000 updates; FQE's pick of four
//!   checkpoints; waypoints along the exploration's routes when driving.
//! - [`Recipe::method`]: the paper's method at a laptop's budget: one hour of pink-uniform
//!   exploration, the same histograms as encoded (no lookup), TD3+BC at 256 units for 20,000
//!   updates, no pose graph, no waypoints (2.5% on `simple`). The paper trains 100,000 updates at 512 units
//!   ([`TrainConfig::default`]) on DINOv3 features: swap the encoder with
//!   [`Recipe::with_encoder`].
//!
//! A recipe is robot-independent: the robot's own settings (its driver, its camera, its safety
//! layer) come from the robot, and the budget in minutes becomes steps at its action rate
//! ([`Recipe::collect_config`]).
//!
//! ```
//! use minav_rl::recipe::Recipe;
//!
//! let recipe = Recipe::named("quickstart").unwrap();
//! assert_eq!(recipe, Recipe::quickstart());
//! // A file need only say what differs; the rest is the preset's.
//! let shorter = Recipe::quickstart().merged_toml("minutes = 60.0\n[train]\nsteps = 10000\n").unwrap();
//! assert_eq!((shorter.minutes, shorter.train.steps), (60.0, 10_000));
//! assert_eq!(shorter.fqe, recipe.fqe);
//! // Written out whole, it reads back the same.
//! assert_eq!(Recipe::from_toml(&recipe.to_toml().unwrap()).unwrap(), recipe);
//! ```

use std::ops::ControlFlow;
use std::path::Path;

use minav_core::localize::LocalizeConfig;
use minav_core::loops::{CollectConfig, CollectSummary, NavigateConfig, Progress, collect_recording};
use minav_core::posegraph::{self, PoseGraphConfig, PoseGraphReport};
use minav_core::process::{ProcessConfig, Processed, process_recording};
use minav_core::processed::ProcessedDataset;
use minav_core::waypoints::WaypointConfig;
use minav_core::{
    Encoder, Error, GoalFilter, GoalFilterConfig, NoiseProcess, PatchGoalFilter, PixelGoalFilter, Result, Robot,
};
use minav_encoders::stack::{self, EncoderSpec};
use minav_encoders::{HistogramEncoderConfig, WhiteningConfig};
use minav_noise::{DimRange, NoiseKind};
use serde::{Deserialize, Serialize};

use crate::gcivl::{Extraction, GcivlConfig};
use crate::nn::AdamConfig;
use crate::train::{Algorithm, TrainConfig};
use crate::{FqeConfig, PoseFeatureConfig, Td3BcConfig};

/// The presets [`Recipe::named`] knows.
pub const PRESETS: [&str; 2] = ["quickstart", "method"];

/// Every robot-independent setting of the pipeline: collect, process, localize, train, select,
/// navigate. See the [module docs](self) for the presets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Recipe {
    /// Exploration time, minutes of the robot's clock.
    pub minutes: f64,
    /// The seed of everything random: the exploration's noise, training, FQE.
    pub seed: u64,
    /// The exploration's noise.
    pub noise: NoiseKind,
    /// Actions per exploration episode (the noise's sequence length).
    pub steps_per_episode: u32,
    /// The base encoder.
    pub encoder: EncoderSpec,
    /// Frames, evenly spaced over the recording, the encoder's mean (and whitening) is fitted
    /// on; 0 uses the base encoder's embeddings as they come.
    pub fit_frames: usize,
    /// PCA-whitening of the centred embeddings (`false`: centre only).
    #[serde(deserialize_with = "minav_core::switch::table", serialize_with = "minav_core::switch::write")]
    pub whitening: Option<WhiteningConfig>,
    /// Processing: chunk size, and which action of each record to train on.
    pub process: ProcessConfig,
    /// The recorded poses made one map before anything reads them: pose-graph optimisation
    /// over the odometry and the loop closures the embeddings show
    /// ([`minav_core::posegraph`]; `false`: the poses as recorded). For a robot's odometry,
    /// which drifts; [`correct_poses`](Self::correct_poses) applies it.
    #[serde(deserialize_with = "minav_core::switch::table", serialize_with = "minav_core::switch::write")]
    pub pose_graph: Option<PoseGraphConfig>,
    /// Every view looked up among the recorded frames (`false`: the features as encoded).
    #[serde(deserialize_with = "minav_core::switch::table", serialize_with = "minav_core::switch::write")]
    pub localize: Option<LocalizeConfig>,
    /// Training. Its `seed` is the recipe's and its `reward` is `navigate.reward` (one arrival
    /// threshold for learning and for driving): see [`Recipe::settled`].
    pub train: TrainConfig,
    /// Checkpoint selection.
    pub fqe: FqeConfig,
    /// Driving to a goal.
    pub navigate: NavigateConfig,
    /// Waypoints along the exploration's routes when driving (needs `localize`).
    #[serde(deserialize_with = "minav_core::switch::table", serialize_with = "minav_core::switch::write")]
    pub waypoints: Option<WaypointConfig>,
}

impl Default for Recipe {
    /// [`Recipe::quickstart`].
    fn default() -> Self {
        Self::quickstart()
    }
}

impl Recipe {
    /// The configuration measured best within 15 minutes on a 2-core CPU (see the
    /// [module docs](self)).
    pub fn quickstart() -> Self {
        let fast = AdamConfig { lr: 1e-3, ..AdamConfig::default() };
        Self {
            minutes: 240.0,
            seed: 1,
            noise: NoiseKind::PinkUniform,
            steps_per_episode: 2048,
            // Strip colour histograms whitened onto 64 components: of the weight-free features
            // measured, the fewest views far from a goal that match it, at a dimension that
            // trains as fast as 8x8 pixels.
            encoder: EncoderSpec::Histogram(HistogramEncoderConfig::default()),
            fit_frames: 2000,
            whitening: Some(WhiteningConfig { components: 64, ..WhiteningConfig::default() }),
            process: ProcessConfig::default(),
            pose_graph: Some(PoseGraphConfig::default()),
            localize: Some(LocalizeConfig::default()),
            train: TrainConfig {
                algorithm: Algorithm::Gcivl,
                steps: 40_000,
                checkpoint_every: 10_000,
                agent: Td3BcConfig { hidden: 256, ..Td3BcConfig::default() },
                gcivl: GcivlConfig {
                    hidden: 256,
                    expectile: 0.7,
                    extraction: Extraction::DdpgBc,
                    alpha: 30.0,
                    // A target network four times as fast as OGBench's.
                    tau: 0.02,
                    actor_optim: fast,
                    value_optim: fast,
                    // Two threads: the products are exact at any count (the same weights), and
                    // two run 1.2 to 1.5 times as fast as one on a 2-core CPU.
                    threads: 2,
                    // No teacher: at this budget the student learns as well without one, and
                    // the updates cost a sixth less.
                    teacher: None,
                    ..GcivlConfig::default()
                },
                pose_critic: Some(PoseFeatureConfig::default()),
                ..TrainConfig::default()
            },
            fqe: FqeConfig { hidden: 256, steps: 2_000, ..FqeConfig::default() },
            navigate: NavigateConfig::default(),
            waypoints: Some(WaypointConfig::default()),
        }
    }

    /// The paper's method at a laptop's budget (see the [module docs](self)).
    pub fn method() -> Self {
        let quickstart = Self::quickstart();
        Self {
            minutes: 60.0,
            pose_graph: None,
            localize: None,
            train: TrainConfig {
                steps: 20_000,
                checkpoint_every: 2_000,
                agent: Td3BcConfig { hidden: 256, ..Td3BcConfig::default() },
                ..TrainConfig::default()
            },
            waypoints: None,
            ..quickstart
        }
    }

    /// The preset called `name` ([`PRESETS`]).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] (`recipe`) naming the presets for any other name.
    pub fn named(name: &str) -> Result<Self> {
        match name {
            "quickstart" => Ok(Self::quickstart()),
            "method" => Ok(Self::method()),
            other => {
                Err(Error::config("recipe", other, format!("unknown preset; the presets are {}", PRESETS.join(", "))))
            }
        }
    }

    /// This recipe with another base encoder (a DINOv3 checkpoint on a robot, say).
    #[must_use]
    pub fn with_encoder(mut self, encoder: EncoderSpec) -> Self {
        self.encoder = encoder;
        self
    }

    /// Reads a whole recipe from TOML; missing fields take [`Recipe::quickstart`]'s.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] (`recipe`) for text that is not a recipe: an unknown field, a
    /// wrong type.
    pub fn from_toml(text: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| Error::config("recipe", "TOML", e.to_string()))
    }

    /// This recipe with the fields `text` (TOML) sets changed, table by table: `[train]
    /// steps = 10000` changes only the training steps; an optional table is switched off with
    /// `false` (`localize = false`).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] (`recipe`) for text that is not TOML or names a field no
    /// recipe has.
    pub fn merged_toml(&self, text: &str) -> Result<Self> {
        let over: toml::Table = toml::from_str(text).map_err(|e| Error::config("recipe", "TOML", e.to_string()))?;
        let mut base = toml::Table::try_from(self).map_err(|e| Error::config("recipe", "TOML", e.to_string()))?;
        merge(&mut base, over);
        base.try_into().map_err(|e: toml::de::Error| Error::config("recipe", "TOML", e.to_string()))
    }

    /// [`merged_toml`](Self::merged_toml) with the file at `path`.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming a file that cannot be read; [`Error::InvalidConfig`] naming it for
    /// one that is not a recipe.
    pub fn merged_file(&self, path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        self.merged_toml(&text).map_err(|e| match e {
            Error::InvalidConfig { reason, .. } => Error::config("recipe", path.display(), reason),
            other => other,
        })
    }

    /// The whole recipe as TOML, every field written.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if a field cannot be written as TOML (a non-finite number).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::config("recipe", "TOML", e.to_string()))
    }

    /// The recipe as the stages use it, checked: the training seed is the recipe's, and the
    /// training reward is `navigate.reward`, so that the policy learns to arrive where
    /// navigation declares arrival.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field: a non-positive budget, a
    /// `train.reward` set apart from `navigate.reward`, waypoints without the lookup they read
    /// places from, or any stage's own check.
    pub fn settled(mut self) -> Result<Self> {
        if !(self.minutes.is_finite() && self.minutes > 0.0) {
            return Err(Error::config("minutes", self.minutes, "must be finite and > 0"));
        }
        if self.steps_per_episode < 2 {
            return Err(Error::config("steps_per_episode", self.steps_per_episode, "must be >= 2"));
        }
        let default_reward = TrainConfig::default().reward;
        if self.train.reward != default_reward && self.train.reward != self.navigate.reward {
            return Err(Error::config(
                "train.reward",
                self.train.reward.delta_done,
                format!(
                    "differs from navigate.reward.delta_done = {}: one threshold serves learning and driving; set \
                     it in [navigate.reward]",
                    self.navigate.reward.delta_done
                ),
            ));
        }
        self.train.reward = self.navigate.reward;
        self.train.seed = self.seed;
        if self.waypoints.is_some() && self.localize.is_none() {
            return Err(Error::config(
                "waypoints",
                "on",
                "waypoints read places out of the looked-up views' pose features; with localize = false set \
                 waypoints = false",
            ));
        }
        if let Some(w) = &self.whitening {
            w.validate()?;
        }
        if let Some(l) = &self.localize {
            l.validate()?;
        }
        if let Some(p) = &self.pose_graph {
            p.validate()?;
        }
        if let Some(w) = &self.waypoints {
            w.validate()?;
        }
        self.train.validate()?;
        self.fqe.validate()?;
        self.navigate.validate()?;
        Ok(self)
    }

    /// Exploration steps at `action_rate_hz`: the budget in minutes, rounded.
    pub fn collect_steps(&self, action_rate_hz: f64) -> u64 {
        (self.minutes * 60.0 * action_rate_hz).round() as u64
    }

    /// What [`collect`](minav_core::loops::collect) is given for a robot acting at
    /// `action_rate_hz`.
    pub fn collect_config(&self, action_rate_hz: f64) -> CollectConfig {
        CollectConfig {
            total_steps: self.collect_steps(action_rate_hz),
            steps_per_episode: self.steps_per_episode,
            action_rate_hz,
            ..CollectConfig::default()
        }
    }

    /// The exploration's noise process, over the unit action box.
    ///
    /// # Errors
    ///
    /// The noise's own (a sequence shorter than 2).
    pub fn noise_process(&self) -> Result<Box<dyn NoiseProcess + Send>> {
        self.noise.build(DimRange::unit(3), self.steps_per_episode.max(2) as usize)
    }

    /// Explores with the recipe's noise for its budget at `action_rate_hz` ([`collect_config`](Self::collect_config))
    /// into the recording `dir`, seeded with the recipe's seed, the exploration's settings
    /// ([`exploration_json`](Self::exploration_json)) recorded in the recording's `meta.json`
    /// ([`collect_recording`]: a complete recording of that length already there is kept, and
    /// `None` returned). Put `robot` behind a safety layer. Two recipes that explore alike
    /// record the same bytes on the same (simulated) robot, whatever else they hold.
    ///
    /// # Errors
    ///
    /// [`collect_recording`]'s: the robot's, the recording's, one of another length or other
    /// settings in `dir`.
    pub fn collect(
        &self,
        robot: &mut dyn Robot,
        dir: &Path,
        action_rate_hz: f64,
        progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
    ) -> Result<Option<CollectSummary>> {
        self.collect_on(robot, serde_json::Value::Null, dir, action_rate_hz, progress)
    }

    /// As [`collect`](Self::collect), with `robot_settings` (the robot's own settings that
    /// change what it records, such as a simulator's odometry model; `null` for none) recorded
    /// beside the exploration's under `robot`, so that a recording made with other settings is
    /// not kept in their place.
    ///
    /// # Errors
    ///
    /// As [`collect`](Self::collect).
    pub fn collect_on(
        &self,
        robot: &mut dyn Robot,
        robot_settings: serde_json::Value,
        dir: &Path,
        action_rate_hz: f64,
        progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
    ) -> Result<Option<CollectSummary>> {
        let config = self.collect_config(action_rate_hz);
        let mut noise = self.noise_process()?;
        let mut made = self.exploration_json();
        if !robot_settings.is_null() {
            made["robot"] = robot_settings;
        }
        collect_recording(robot, &mut *noise, self.noise.as_str(), dir, &config, self.seed, made, progress)
    }

    /// Processes the recording in `recording` into `processed` with the recipe's fitted encoder
    /// ([`fitted_encoder`](Self::fitted_encoder)) and the goal filter at its defaults (on patch
    /// tokens when the encoder gives them, as the `process` stage's `auto`, else pixels):
    /// [`process_with`](Self::process_with) that filter.
    ///
    /// # Errors
    ///
    /// [`process_with`](Self::process_with)'s.
    pub fn process(
        &self,
        recording: &Path,
        processed: &Path,
        progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
    ) -> Result<Processed> {
        let filter: Box<dyn GoalFilter> = if self.encoder.gives_patches() {
            Box::new(PatchGoalFilter::new(GoalFilterConfig::default())?)
        } else {
            Box::new(PixelGoalFilter::new(GoalFilterConfig::default())?)
        };
        self.process_with(recording, processed, &*filter, progress)
    }

    /// Processes the recording in `recording` into `processed` with the recipe's fitted encoder
    /// and `filter`, the processing settings ([`processing_json`](Self::processing_json))
    /// recorded in the dataset's `meta.json` ([`process_recording`]: a finished dataset of the
    /// same inputs is kept, an interrupted one resumed). Two recipes that process alike give
    /// the same bytes, whatever else they hold.
    ///
    /// # Errors
    ///
    /// [`fitted_encoder`](Self::fitted_encoder)'s and [`process_recording`]'s.
    pub fn process_with(
        &self,
        recording: &Path,
        processed: &Path,
        filter: &dyn GoalFilter,
        progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
    ) -> Result<Processed> {
        let mut encoder = self.fitted_encoder(recording, processed)?;
        process_recording(recording, &mut *encoder, filter, processed, &self.process, self.processing_json(), progress)
    }

    /// `dataset` (the processed dataset in `dir`) with its recorded poses corrected by the
    /// recipe's pose graph ([`posegraph::correct_into`]: the corrected poses are kept in `dir`
    /// beside the recorded ones, and read back when made from the same inputs), and how it
    /// went; the dataset as it is, and `None`, without a pose graph.
    ///
    /// # Errors
    ///
    /// [`posegraph::correct_into`]'s: no recorded poses, a file that cannot be written.
    pub fn correct_poses(
        &self,
        dataset: ProcessedDataset,
        dir: &Path,
    ) -> Result<(ProcessedDataset, Option<(PoseGraphReport, bool)>)> {
        match &self.pose_graph {
            None => Ok((dataset, None)),
            Some(config) => {
                let c = posegraph::correct_into(&dataset, dir, config)?;
                Ok((c.dataset, Some((c.report, c.kept))))
            }
        }
    }

    /// The settings exploration depends on (minutes, seed, noise, steps per episode), as
    /// [`collect`](Self::collect) records them.
    pub fn exploration_json(&self) -> serde_json::Value {
        serde_json::json!({
            "minutes": self.minutes, "seed": self.seed, "noise": self.noise,
            "steps_per_episode": self.steps_per_episode,
        })
    }

    /// The settings processing depends on (the encoder, its fit, chunking and actions), as
    /// [`process_with`](Self::process_with) records them.
    pub fn processing_json(&self) -> serde_json::Value {
        serde_json::json!({
            "encoder": self.encoder, "fit_frames": self.fit_frames, "whitening": self.whitening,
            "process": self.process,
        })
    }

    /// The base encoder fitted to the recording in `recording`, as processing into `processed`
    /// uses it ([`stack::fit_encoder`]: the fit is saved there, or read back when it is
    /// already there); the base as it comes with `fit_frames` 0.
    ///
    /// # Errors
    ///
    /// The encoder's build errors (missing weights), and [`stack::fit_encoder`]'s.
    pub fn fitted_encoder(&self, recording: &Path, processed: &Path) -> Result<Box<dyn Encoder>> {
        let base = self.encoder.build()?;
        if self.fit_frames == 0 {
            return Ok(base);
        }
        stack::fit_encoder(base, recording, processed, self.fit_frames, self.whitening.as_ref())
    }
}

/// `over`'s keys into `base`, table by table: a table over a table merges, unless it names
/// another `kind` (another encoder), which replaces the table; anything else replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        let merges = matches!(
            (base.get(&key), &value),
            (Some(toml::Value::Table(b)), toml::Value::Table(o))
                if o.get("kind").is_none_or(|kind| b.get("kind") == Some(kind))
        );
        if !merges {
            base.insert(key, value);
        } else if let Some(toml::Value::Table(b)) = base.get_mut(&key)
            && let toml::Value::Table(o) = value
        {
            merge(b, o);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_settles_and_reads_back_from_its_toml() {
        for name in PRESETS {
            let recipe = Recipe::named(name).unwrap();
            let settled = recipe.clone().settled().unwrap();
            assert_eq!(settled.train.seed, recipe.seed);
            let text = recipe.to_toml().unwrap();
            assert_eq!(Recipe::from_toml(&text).unwrap(), recipe, "{name}:\n{text}");
        }
        let e = Recipe::named("fast").unwrap_err().to_string();
        assert!(e.contains("fast") && e.contains("quickstart") && e.contains("method"), "{e}");
    }

    #[test]
    fn the_method_is_td3bc_on_the_features_as_encoded() {
        let m = Recipe::method();
        assert_eq!(m.train.algorithm, Algorithm::Td3bc);
        assert_eq!((m.localize, m.waypoints, m.train.pose_critic), (None, None, None));
        assert_eq!(m.pose_graph, None, "the method reads no poses");
        assert_eq!((m.minutes, m.train.steps), (60.0, 20_000));
        let q = Recipe::quickstart();
        assert_eq!((q.train.algorithm, q.minutes), (Algorithm::Gcivl, 240.0));
        assert!(q.localize.is_some() && q.waypoints.is_some() && q.train.pose_critic.is_some());
        assert_eq!(q.pose_graph, Some(PoseGraphConfig::default()));
        assert_eq!((m.encoder, m.whitening), (q.encoder, q.whitening), "the same features");
    }

    #[test]
    fn a_file_changes_only_what_it_names_and_switches_tables_off() {
        let q = Recipe::quickstart();
        let r = q.merged_toml("localize = false\nwaypoints = false\n[train.gcivl]\nhidden = 64\n").unwrap();
        assert_eq!((r.localize, r.waypoints), (None, None));
        assert_eq!(r.train.gcivl.hidden, 64);
        assert_eq!(r.train.gcivl.expectile, q.train.gcivl.expectile);
        assert_eq!(r.fqe, q.fqe);
        // Another kind of encoder replaces the table: none of the histogram's fields are left.
        let r = Recipe::method().merged_toml("[encoder]\nkind = \"pixel\"\nwidth = 4\n").unwrap();
        let pixel = minav_encoders::PixelEncoderConfig { width: 4, ..Default::default() };
        assert_eq!(r.encoder, EncoderSpec::Pixel(pixel));
        let r = q.merged_toml("[encoder]\nstrips = 8\n").unwrap();
        assert_eq!(r.encoder, EncoderSpec::Histogram(HistogramEncoderConfig { strips: 8, ..Default::default() }));
        let e = q.merged_toml("[train]\nstep = 3\n").unwrap_err().to_string();
        assert!(e.contains("step"), "{e}");
    }

    #[test]
    fn settling_refuses_what_cannot_run_and_shares_one_threshold() {
        let bad = |f: &dyn Fn(&mut Recipe)| {
            let mut r = Recipe::quickstart();
            f(&mut r);
            r.settled().unwrap_err().to_string()
        };
        assert!(bad(&|r| r.minutes = 0.0).contains("minutes"));
        assert!(bad(&|r| r.localize = None).contains("waypoints"));
        assert!(bad(&|r| r.train.reward.delta_done = 0.5).contains("navigate.reward"));
        assert!(bad(&|r| r.train.steps = 0).contains("steps"));
        let mut r = Recipe::quickstart();
        r.navigate.reward.delta_done = 0.9;
        r.seed = 7;
        let s = r.settled().unwrap();
        assert_eq!((s.train.reward.delta_done, s.train.seed), (0.9, 7));
    }

    #[test]
    fn the_budget_becomes_steps_at_the_robots_rate() {
        let q = Recipe::quickstart();
        assert_eq!(q.collect_steps(5.0), 72_000);
        let c = q.collect_config(10.0);
        assert_eq!((c.total_steps, c.steps_per_episode, c.action_rate_hz), (144_000, 2048, 10.0));
        c.validate().unwrap();
    }
}
