//! The training loop: batches, updates, a JSON Lines metrics log, periodic checkpoints, a clean
//! stop when asked, and exact resume.
//!
//! Every step's randomness (its batch, goals and target noise) comes from an RNG seeded by
//! `(seed, step)` alone ([`step_seed`]), so a run resumed from a checkpoint at step N gives the
//! same bytes as one that never stopped.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use minav_core::files::{read_json, write_json};
use minav_core::processed::ProcessedDataset;
use minav_core::{Batch, ComputeDevice, Error, GoalSampler, Metrics, OfflineAgent, Result, RewardConfig};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::batch::BatchSampler;
use crate::burn_agent::{BurnTd3Bc, burn_device};
use crate::burn_gcivl::BurnGcivl;
use crate::gcivl::{Gcivl, GcivlConfig};
use crate::normalizer::Normalizer;
use crate::pose_features::{PoseFeatureConfig, PoseFeatures};
use crate::sampler::{HindsightConfig, HindsightGoalSampler};
use crate::td3bc::{Td3Bc, Td3BcConfig};

/// The seed of step `step` of a run seeded with `seed` (splitmix64 of the pair).
pub fn step_seed(seed: u64, step: u64) -> u64 {
    let mut z = seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Which offline agent a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// The method's goal-conditioned TD3+BC ([`Td3Bc`], configured by `agent`). The default.
    #[default]
    Td3bc,
    /// Goal-conditioned implicit V-learning, its actor fitted by AWR or DDPG+BC ([`Gcivl`],
    /// configured by `gcivl`; the faer CPU path only).
    Gcivl,
}

/// What a privileged critic's rewards and terminations are judged on
/// ([`TrainConfig::critic_reward`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CriticReward {
    /// The pose features' cosine (`S(pose(s'), pose(g)) >= delta_done`). The default.
    #[default]
    Poses,
    /// The embeddings' similarity of the same frames, the test a deployed policy's arrival
    /// uses: the critic's inputs stay pose features, but its goal is reached where the view
    /// matches, which asks for the goal's heading as well as its position.
    Embeddings,
}

impl CriticReward {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// What a training run does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Updates in total. Default 100,000.
    pub steps: u64,
    /// Transitions per batch. Default 256.
    pub batch_size: usize,
    /// A checkpoint every this many steps (and at the end). Default 10,000.
    pub checkpoint_every: u64,
    /// A metrics line every this many steps. Default 100.
    pub log_every: u64,
    /// Seed of every step's randomness (the agent's initial weights use `agent.seed`). Default 1.
    pub seed: u64,
    /// Which agent to train. Default [`Algorithm::Td3bc`].
    pub algorithm: Algorithm,
    /// The TD3+BC agent (used when `algorithm` is `td3bc`).
    pub agent: Td3BcConfig,
    /// The GCIVL agent (used when `algorithm` is `gcivl`).
    pub gcivl: GcivlConfig,
    /// A privileged critic (GCIVL only): when set, GCIVL's values and critic learn on
    /// [`PoseFeatures`] of the dataset's recorded poses (`poses.npy`) with these settings, rewards
    /// and terminations included (arrival where the pose features' cosine reaches the reward's
    /// `delta_done`), while the actor, the only network used to act, still sees the embeddings.
    /// Deployment needs no poses. In TOML, an empty `[train.pose_critic]` table selects the
    /// defaults and `pose_critic = false` (in `[train]`) switches it off
    /// ([`minav_core::switch`]). Default: none (the values see the embeddings).
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "minav_core::switch::table")]
    pub pose_critic: Option<PoseFeatureConfig>,
    /// What the privileged critic's rewards and terminations are judged on (with
    /// `pose_critic` only). Default [`CriticReward::Poses`] (left out of `train.json`).
    #[serde(skip_serializing_if = "CriticReward::is_default")]
    pub critic_reward: CriticReward,
    /// The goal relabelling.
    pub hindsight: HindsightConfig,
    /// The sparse reward.
    pub reward: RewardConfig,
    /// Where the updates run: `cpu` (the faer path, default), `burn-cpu`, `wgpu` or `cuda:N`
    /// (the GPUs with this crate's features). Checkpoints are the same files on every device,
    /// and a run may resume on another device.
    pub device: ComputeDevice,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 100_000,
            batch_size: 256,
            checkpoint_every: 10_000,
            log_every: 100,
            seed: 1,
            algorithm: Algorithm::Td3bc,
            agent: Td3BcConfig::default(),
            gcivl: GcivlConfig::default(),
            pose_critic: None,
            critic_reward: CriticReward::Poses,
            hindsight: HindsightConfig::default(),
            reward: RewardConfig::default(),
            device: ComputeDevice::Cpu,
        }
    }
}

impl TrainConfig {
    /// Checks every field (and the agent's, relabelling's and reward's).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        for (f, v) in
            [("steps", self.steps), ("checkpoint_every", self.checkpoint_every), ("log_every", self.log_every)]
        {
            if v == 0 {
                return Err(Error::config(f, v, "must be >= 1"));
            }
        }
        if self.batch_size == 0 {
            return Err(Error::config("batch_size", self.batch_size, "must be >= 1"));
        }
        self.agent.validate()?;
        self.gcivl.validate()?;
        if let Some(pose) = &self.pose_critic {
            if self.algorithm != Algorithm::Gcivl {
                return Err(Error::config(
                    "pose_critic",
                    "set",
                    "a privileged pose critic needs `algorithm = \"gcivl\"`",
                ));
            }
            pose.validate()?;
        } else if self.critic_reward != CriticReward::Poses {
            return Err(Error::config(
                "critic_reward",
                "embeddings",
                "is the privileged critic's reward: it needs `[train.pose_critic]`",
            ));
        }
        self.hindsight.validate()?;
        self.reward.validate()
    }
}

/// Where training is, for the progress callback.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainProgress {
    /// Steps done (including those before a resume).
    pub step: u64,
    /// Steps in total.
    pub total: u64,
    /// Updates per second since this run started.
    pub steps_per_s: f64,
    /// The latest metrics.
    pub metrics: minav_core::Metrics,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    /// Steps done in total.
    pub steps: u64,
    /// The step this run resumed from (0 for a fresh run).
    pub resumed_from: u64,
    /// Checkpoint directories written, in order.
    pub checkpoints: Vec<PathBuf>,
    /// True if the callback asked to stop before `steps`.
    pub stopped_early: bool,
    /// The training-curve plots written (`run/plots/<metric>.png`, see [`crate::plot`]).
    pub plots: Vec<PathBuf>,
}

/// The checkpoint directory of step `step` under a run directory.
pub fn checkpoint_dir(run: &Path, step: u64) -> PathBuf {
    run.join("checkpoints").join(format!("step-{step:07}"))
}

/// What marks a checkpoint of an agent other than the built-in ones complete (written by
/// [`train_agent`] after the agent's own `save`); the built-in agents' is their `agent.json`.
pub const CHECKPOINT_DONE: &str = "checkpoint.json";

/// Every complete checkpoint of a run (`checkpoints/step-N/` holding `agent.json` or
/// [`CHECKPOINT_DONE`]), ascending by step.
///
/// # Errors
///
/// [`Error::Io`] if the directory cannot be read.
pub fn list_checkpoints(run: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let dir = run.join("checkpoints");
    if !dir.exists() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
        let e = e.map_err(|e| Error::io(&dir, e))?;
        if let Some(step) =
            e.file_name().to_str().and_then(|n| n.strip_prefix("step-")).and_then(|n| n.parse::<u64>().ok())
            && (e.path().join("agent.json").exists() || e.path().join(CHECKPOINT_DONE).exists())
        {
            out.push((step, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// What a run directory records of the dataset it was trained on (`dataset.json`), so that
/// resuming on another dataset (other frames, actions, episodes or goal marks) is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetStamp {
    /// Frames N.
    pub frames: usize,
    /// Embedding dimension d.
    pub dim: usize,
    /// FNV-1a (64-bit, hex) over the embeddings, actions, episode starts, terminal, truncation
    /// and valid-goal marks.
    pub fingerprint: String,
}

impl DatasetStamp {
    /// The stamp of `data`.
    pub fn of(data: &ProcessedDataset) -> Self {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for v in data.embeddings.iter().chain(data.actions.iter()) {
            eat(&v.to_le_bytes());
        }
        for &s in &data.episode_starts {
            eat(&(s as u64).to_le_bytes());
        }
        for marks in [&data.terminals, &data.truncations, &data.valid_goal] {
            eat(&marks.iter().map(|&m| u8::from(m)).collect::<Vec<u8>>());
        }
        Self { frames: data.len(), dim: data.dim(), fingerprint: format!("{h:016x}") }
    }
}

/// The file in a run directory that holds the config it was trained with ([`TrainConfig`]).
pub const TRAIN_CONFIG: &str = "train.json";

/// The config the run directory `run` was trained with (its [`TRAIN_CONFIG`]), for a stage
/// that reads a run's checkpoints with the run's own hindsight and reward settings.
///
/// # Errors
///
/// [`Error::Io`] or [`Error::Json`] naming the file.
pub fn run_config(run: &Path) -> Result<TrainConfig> {
    read_json(&run.join(TRAIN_CONFIG))
}

/// The file in a run directory that records its dataset ([`DatasetStamp`]).
pub const DATASET_STAMP: &str = "dataset.json";

/// Checks that `data` is the dataset the run directory `run` was trained on, when the run says
/// (its [`DATASET_STAMP`]; a run without one, new or from before it existed, passes), and
/// returns `data`'s stamp. `train` checks it before resuming; a stage that reads a run's
/// checkpoints with a dataset (FQE's `select`) checks it too.
///
/// # Errors
///
/// [`Error::InvalidConfig`] naming the stamp file and both datasets when they differ;
/// [`Error::Io`] or [`Error::Json`] for a stamp that cannot be read.
pub fn check_dataset(run: &Path, data: &ProcessedDataset) -> Result<DatasetStamp> {
    let stamp = DatasetStamp::of(data);
    let stamp_path = run.join(DATASET_STAMP);
    if stamp_path.exists() {
        let old: DatasetStamp = read_json(&stamp_path)?;
        if old != stamp {
            return Err(Error::config(
                "dataset",
                stamp_path.display().to_string(),
                format!(
                    "the run directory was trained on another dataset ({} frames, d = {}, fingerprint {}; this one: {} \
                     frames, d = {}, fingerprint {}); use that dataset, or a new directory",
                    old.frames, old.dim, old.fingerprint, stamp.frames, stamp.dim, stamp.fingerprint
                ),
            ));
        }
    }
    Ok(stamp)
}

/// Trains the configured agent (TD3+BC by default, or GCIVL) on `data` into the run directory
/// `run`: `metrics.jsonl`, `checkpoints/step-N/`, `train.json` ([`TRAIN_CONFIG`]), `dataset.json`
/// ([`DatasetStamp`]) and, at the end, `plots/<metric>.png` of every curve in the log. If `run`
/// holds checkpoints, training resumes from the last one (the config and the dataset must
/// match; a run from before `dataset.json` existed is resumed and stamped). `progress` is called every `log_every` steps;
/// returning [`ControlFlow::Break`] stops with a final checkpoint.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad config or one that differs from the run's, or another
/// dataset than the run's, the dataset's
/// and the agent's errors, and [`Error::Io`] naming the file that could not be written.
pub fn train(
    data: &ProcessedDataset,
    run: &Path,
    config: &TrainConfig,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainSummary> {
    config.validate()?;
    let critic_data = config.pose_critic.map(|pose| pose_dataset(data, &pose)).transpose()?;
    std::fs::create_dir_all(run).map_err(|e| Error::io(run, e))?;
    let cfg_path = run.join(TRAIN_CONFIG);
    if cfg_path.exists() {
        let old = run_config(run)?;
        let comparable = |c: &TrainConfig| TrainConfig {
            steps: 0,
            agent: Td3BcConfig { threads: 0, ..c.agent },
            gcivl: GcivlConfig { threads: 0, ..c.gcivl },
            device: ComputeDevice::Cpu,
            ..*c
        };
        if comparable(&old) != comparable(config) {
            return Err(Error::config(
                "config",
                cfg_path.display().to_string(),
                "the run directory was trained with another config (apart from `steps`); use a new directory",
            ));
        }
    }
    let stamp = check_dataset(run, data)?;
    write_json(&cfg_path, config)?;
    write_json(&run.join(DATASET_STAMP), &stamp)?;

    let sampler = HindsightGoalSampler::new(config.hindsight)?;
    let batches = BatchSampler::new(data, &sampler, config.reward)?;
    let critic_batches = critic_data.as_ref().map(|cd| critic_sampler(data, cd, &sampler, config)).transpose()?;
    let last = list_checkpoints(run)?.last().map(|(_, dir)| dir.clone());
    let fits = |dim: usize| {
        if dim == data.dim() {
            Ok(())
        } else {
            Err(Error::shape("dataset embeddings vs the run's checkpoint", dim, data.dim()))
        }
    };
    let mut agent = match config.algorithm {
        Algorithm::Td3bc => {
            let agent = match &last {
                Some(dir) => crate::checkpoint::load(dir, Some(config.agent.threads))?,
                None => Td3Bc::new(config.agent, Normalizer::fit(data.embeddings.view())?)?,
            };
            fits(agent.dim())?;
            Built::Plain(match burn_device(config.device)? {
                None => Box::new(agent),
                Some(device) => Box::new(BurnTd3Bc::from_cpu(&agent, &device)),
            })
        }
        Algorithm::Gcivl => {
            let agent = match (&last, &critic_data) {
                (Some(dir), _) => crate::checkpoint::load_gcivl(dir, Some(config.gcivl.threads))?,
                (None, None) => Gcivl::new(config.gcivl, Normalizer::fit(data.embeddings.view())?)?,
                (None, Some(cd)) => Gcivl::with_privileged_critic(
                    config.gcivl,
                    Normalizer::fit(data.embeddings.view())?,
                    Normalizer::fit(cd.embeddings.view())?,
                )?,
            };
            fits(agent.dim())?;
            let (ours, theirs) =
                (critic_data.as_ref().map(ProcessedDataset::dim), agent.critic_normalizer().map(Normalizer::dim));
            if ours != theirs {
                return Err(Error::shape(
                    "the run's checkpoint's critic inputs vs `pose_critic`",
                    format!("{ours:?}"),
                    format!("{theirs:?}"),
                ));
            }
            match (critic_batches.is_some(), burn_device(config.device)?) {
                (true, None) => Built::Privileged(Box::new(agent)),
                (true, Some(device)) => Built::Privileged(Box::new(BurnGcivl::from_cpu(&agent, &device))),
                (false, None) => Built::Plain(Box::new(agent)),
                (false, Some(device)) => Built::Plain(Box::new(BurnGcivl::from_cpu(&agent, &device))),
            }
        }
    };
    run_steps(agent.as_learner(), &batches, critic_batches.as_ref(), run, config, progress)
}

/// Trains your own agent (any [`OfflineAgent`]) on `data` into the run directory `run`,
/// exactly as [`train`] trains the built-in ones: batches of `sampler`'s goals, judged by
/// `config.reward`, drawn one step ahead on a thread of their own from per-step seeds (the
/// same bytes at any speed); `metrics.jsonl`, `checkpoints/step-N/` (through
/// [`OfflineAgent::save`]) every `checkpoint_every` steps and at the end, `dataset.json`
/// ([`DatasetStamp`]) and `plots/<metric>.png`. Only `config`'s `steps`, `batch_size`,
/// `checkpoint_every`, `log_every`, `seed` and `reward` are read.
///
/// If `run` holds checkpoints, `agent` is loaded from the last one ([`OfflineAgent::load`])
/// and training resumes from its step count; `progress` is called every `log_every` steps, and
/// returning [`ControlFlow::Break`] stops with a final checkpoint (run again to resume).
///
/// ```
/// use std::ops::ControlFlow;
/// use minav_rl::train::{TrainConfig, train_agent};
/// use minav_rl::{HindsightConfig, HindsightGoalSampler, Normalizer, Td3Bc, Td3BcConfig};
/// # let data = minav_rl::testing_data::line_dataset(4, 30, 8);
/// # let dir = tempfile::tempdir().unwrap();
/// # let run = dir.path();
/// let sampler = HindsightGoalSampler::new(HindsightConfig::default())?;
/// // Any OfflineAgent: here a small TD3+BC built by hand.
/// let mut agent = Td3Bc::new(Td3BcConfig { hidden: 16, ..Default::default() }, Normalizer::fit(data.embeddings.view())?)?;
/// let config = TrainConfig { steps: 20, batch_size: 16, checkpoint_every: 10, log_every: 5, ..TrainConfig::default() };
/// let summary = train_agent(&data, &sampler, &mut agent, run, &config, &mut |_| ControlFlow::Continue(()))?;
/// assert_eq!((summary.steps, summary.checkpoints.len()), (20, 2));
/// # Ok::<(), minav_core::Error>(())
/// ```
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad loop setting or another dataset than the run's; the
/// sampler's (no valid goals); the agent's own errors from `update`, `save` and `load`;
/// [`Error::Io`] naming a file of the run that cannot be written.
pub fn train_agent(
    data: &ProcessedDataset,
    sampler: &(dyn GoalSampler + Sync),
    agent: &mut dyn OfflineAgent,
    run: &Path,
    config: &TrainConfig,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainSummary> {
    validate_loop(config)?;
    std::fs::create_dir_all(run).map_err(|e| Error::io(run, e))?;
    let stamp = check_dataset(run, data)?;
    write_json(&run.join(DATASET_STAMP), &stamp)?;
    let batches = BatchSampler::new(data, sampler, config.reward)?;
    if let Some((_, last)) = list_checkpoints(run)?.last() {
        agent.load(last)?;
    }
    run_steps(Learner::Plain(agent), &batches, None, run, config, progress)
}

/// The loop settings [`train_agent`] reads, checked as [`TrainConfig::validate`] checks them.
fn validate_loop(config: &TrainConfig) -> Result<()> {
    TrainConfig {
        steps: config.steps,
        batch_size: config.batch_size,
        checkpoint_every: config.checkpoint_every,
        log_every: config.log_every,
        seed: config.seed,
        reward: config.reward,
        ..TrainConfig::default()
    }
    .validate()
}

/// The steps from the learner's own count to `config.steps`, with the log, the checkpoints and
/// the plots: the loop [`train`] and [`train_agent`] share.
fn run_steps(
    mut agent: Learner<'_>,
    batches: &BatchSampler<'_>,
    critic: Option<&BatchSampler<'_>>,
    run: &Path,
    config: &TrainConfig,
    progress: &mut dyn FnMut(&TrainProgress) -> ControlFlow<()>,
) -> Result<TrainSummary> {
    let resumed_from = agent.steps();
    let log_path = run.join("metrics.jsonl");
    let mut log =
        std::fs::OpenOptions::new().create(true).append(true).open(&log_path).map_err(|e| Error::io(&log_path, e))?;
    let started = Instant::now();
    let mut summary = TrainSummary {
        steps: resumed_from,
        resumed_from,
        checkpoints: Vec::new(),
        stopped_early: false,
        plots: Vec::new(),
    };
    let save = |agent: &dyn OfflineAgent, summary: &mut TrainSummary| -> Result<()> {
        let dir = checkpoint_dir(run, agent.steps());
        agent.save(&dir)?;
        if !dir.join("agent.json").exists() {
            // Another agent than the built-in ones: mark the checkpoint complete once saved.
            write_json(&dir.join(CHECKPOINT_DONE), &serde_json::json!({"step": agent.steps()}))?;
        }
        summary.checkpoints.push(dir);
        Ok(())
    };
    each_step_drawn(batches, critic, config.batch_size, config.seed, resumed_from..config.steps, &mut |draws| {
        debug_assert_eq!(draws.step, agent.steps(), "the draws are the next step's");
        let metrics = agent.update(draws)?;
        let done = agent.steps();
        if done.is_multiple_of(config.log_every) || done == config.steps {
            let rate = (done - resumed_from) as f64 / started.elapsed().as_secs_f64().max(1e-9);
            let mut line = serde_json::Map::new();
            line.insert("step".into(), done.into());
            for (k, v) in &metrics {
                line.insert(k.clone(), serde_json::Value::from(*v));
            }
            line.insert("steps_per_s".into(), serde_json::Value::from(rate));
            writeln!(log, "{}", serde_json::Value::Object(line)).map_err(|e| Error::io(&log_path, e))?;
            let p = TrainProgress { step: done, total: config.steps, steps_per_s: rate, metrics };
            if progress(&p).is_break() {
                summary.stopped_early = done < config.steps;
                save(agent.agent(), &mut summary)?;
                return Ok(ControlFlow::Break(()));
            }
        }
        if done.is_multiple_of(config.checkpoint_every) || done == config.steps {
            save(agent.agent(), &mut summary)?;
        }
        Ok(ControlFlow::Continue(()))
    })?;
    log.sync_data().map_err(|e| Error::io(&log_path, e))?;
    drop(log);
    summary.plots = crate::plot::write_curves(run)?;
    summary.steps = agent.steps();
    Ok(summary)
}

/// The agent [`train`] builds: any agent on the dataset's batches, or GCIVL with a privileged
/// critic on its own batches of the same transitions.
enum Built {
    Plain(Box<dyn OfflineAgent>),
    Privileged(Box<dyn PrivilegedAgent>),
}

/// An agent whose values and critic learn on a second batch in the privileged critic's space.
trait PrivilegedAgent: OfflineAgent {
    fn step_privileged(&mut self, batch: &Batch, critic_batch: &Batch) -> Result<Metrics>;
}

impl PrivilegedAgent for Gcivl {
    fn step_privileged(&mut self, batch: &Batch, critic_batch: &Batch) -> Result<Metrics> {
        Gcivl::step_privileged(self, batch, critic_batch)
    }
}

impl PrivilegedAgent for BurnGcivl {
    fn step_privileged(&mut self, batch: &Batch, critic_batch: &Batch) -> Result<Metrics> {
        BurnGcivl::step_privileged(self, batch, critic_batch)
    }
}

impl Built {
    fn as_learner(&mut self) -> Learner<'_> {
        match self {
            Built::Plain(agent) => Learner::Plain(&mut **agent),
            Built::Privileged(agent) => Learner::Privileged(&mut **agent),
        }
    }
}

/// What the training loop updates.
enum Learner<'a> {
    Plain(&'a mut dyn OfflineAgent),
    Privileged(&'a mut dyn PrivilegedAgent),
}

impl Learner<'_> {
    fn agent(&self) -> &dyn OfflineAgent {
        match self {
            Learner::Plain(agent) => &**agent,
            Learner::Privileged(agent) => &**agent,
        }
    }

    fn steps(&self) -> u64 {
        self.agent().steps()
    }

    /// One update on a step's draws (the privileged critic's batch with a privileged learner).
    fn update(&mut self, draws: Draws) -> Result<Metrics> {
        let Draws { batch, critic, mut rng, .. } = draws;
        match (self, critic) {
            (Learner::Plain(agent), None) => agent.update(&batch, &mut rng),
            (Learner::Privileged(agent), Some(critic_batch)) => agent.step_privileged(&batch, &critic_batch),
            (_, critic) => Err(Error::config(
                "pose_critic",
                critic.is_some(),
                "the draws and the learner disagree on whether the critic is privileged",
            )),
        }
    }
}

/// One step's draws, all from the RNG seeded by [`step_seed`]: `size` transitions with their
/// goals (and, with a privileged critic, its batch of the same transitions and goals, both from
/// one seed taken from the RNG), and the RNG as drawing left it, from which TD3+BC draws its
/// target noise.
pub(crate) struct Draws {
    pub(crate) step: u64,
    pub(crate) batch: Batch,
    pub(crate) critic: Option<Batch>,
    pub(crate) rng: rand::rngs::ChaCha8Rng,
}

/// Calls `each` on the draws of every step in `steps`, in order, until it breaks or fails.
/// Each step's batches come from its own seed ([`draw`]), so the next step's are drawn on a
/// thread of their own while `each` works on this step's (one step ahead): the same bytes as
/// drawing them in turn, with less time waiting.
pub(crate) fn each_step_drawn(
    batches: &BatchSampler<'_>,
    critic: Option<&BatchSampler<'_>>,
    size: usize,
    seed: u64,
    steps: std::ops::Range<u64>,
    each: &mut dyn FnMut(Draws) -> Result<ControlFlow<()>>,
) -> Result<()> {
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Draws>>(1);
        let ahead = steps.clone();
        scope.spawn(move || {
            for step in ahead {
                let draws = draw(batches, critic, size, seed, step);
                let failed = draws.is_err();
                if tx.send(draws).is_err() || failed {
                    break;
                }
            }
        });
        for step in steps {
            let draws = rx.recv().map_err(|_| {
                Error::config("step", step, "the thread drawing the batches stopped before this step")
            })??;
            if each(draws)?.is_break() {
                break;
            }
        }
        Ok(())
    })
}

fn draw(
    batches: &BatchSampler<'_>,
    critic: Option<&BatchSampler<'_>>,
    size: usize,
    seed: u64,
    step: u64,
) -> Result<Draws> {
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(step_seed(seed, step));
    let (batch, critic) = match critic {
        None => (batches.sample(size, &mut rng)?, None),
        Some(critic) => {
            let (batch, critic_batch) = batches.sample_paired(critic, size, &mut rng)?;
            (batch, Some(critic_batch))
        }
    };
    Ok(Draws { step, batch, critic, rng })
}

/// The privileged critic's batch sampler for a run trained with `config` on `data`: over
/// `critic_data` (from [`pose_dataset`]), its rewards judged as `config.critic_reward` says.
/// Training, FQE and diagnostics build it alike, so that each judges arrival as the run did.
///
/// # Errors
///
/// As [`BatchSampler::new`] and [`BatchSampler::rewarded_on`].
pub fn critic_sampler<'a>(
    data: &'a ProcessedDataset,
    critic_data: &'a ProcessedDataset,
    sampler: &'a (dyn GoalSampler + Sync),
    config: &TrainConfig,
) -> Result<BatchSampler<'a>> {
    let batches = BatchSampler::new(critic_data, sampler, config.reward)?;
    match config.critic_reward {
        CriticReward::Poses => Ok(batches),
        CriticReward::Embeddings => batches.rewarded_on(data),
    }
}

/// `data` with [`PoseFeatures`] of its recorded poses for embeddings (the privileged critic's
/// dataset: the same episodes, actions and goal flags).
///
/// # Errors
///
/// [`Error::Inconsistent`] for a dataset without poses; [`PoseFeatures::embed`]'s errors.
pub fn pose_dataset(data: &ProcessedDataset, pose: &PoseFeatureConfig) -> Result<ProcessedDataset> {
    let poses = data.poses.as_ref().ok_or_else(|| Error::Inconsistent {
        path: "<dataset>".into(),
        field: "poses".into(),
        reason: "a privileged pose critic (`pose_critic`) needs the recorded poses (poses.npy), which this \
                 dataset lacks"
            .into(),
    })?;
    let features = PoseFeatures::new(pose)?;
    let embeddings = features.embed(poses.view())?;
    let mut meta = data.meta.clone();
    meta.dim = features.dim();
    meta.encoder = format!("pose-features({})", meta.encoder);
    Ok(ProcessedDataset {
        embeddings,
        actions: data.actions.clone(),
        episode_starts: data.episode_starts.clone(),
        terminals: data.terminals.clone(),
        truncations: data.truncations.clone(),
        ssd: data.ssd.clone(),
        valid_goal: data.valid_goal.clone(),
        timestamps: data.timestamps.clone(),
        poses: data.poses.clone(),
        meta,
    })
}
