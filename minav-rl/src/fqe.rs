//! Fitted Q-evaluation: fit Q for a fixed policy on relabelled transitions, score it at start
//! states, and rank checkpoints by the score (d3rlpy's FQE; Le et al. 2019; Paine et al. 2020).
//!
//! Q(s, a, g) is a critic of TD3+BC's shape trained on (Q - (r + gamma (1 - terminated)
//! Q'(s', pi(s', g), g)))^2 with a target network hard-copied every `target_update_interval`
//! steps. Note `pi(s', g)`: the policy acts at the **next** state (d3rlpy once used the current
//! one, d3rlpy#93; `tests/fqe.rs` pins this). The score is the mean of Q(s0, pi(s0, g), g) over a
//! fixed, seeded set of (episode start, valid goal) pairs.

use std::path::{Path, PathBuf};

use faer::Par;
use minav_core::{Batch, ComputeDevice, Error, OfflineAgent, Result};
use ndarray::Array2;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::batch::{BatchSampler, check_same_frames};
use crate::burn_agent::{DAdam, DMlp, DNormalizer, scalar, upload};
use crate::nn::{Adam, AdamConfig, Cache, Mlp, MlpGrad, Output};
use crate::normalizer::Normalizer;
use crate::td3bc::{check_adam, check_target_range, flat, par_for, td_target};

/// FQE's hyperparameters; the defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FqeConfig {
    /// Hidden width of the critic (TD3+BC's shape: three hidden layers). Default 512.
    pub hidden: usize,
    /// Discount. Default 0.99.
    pub gamma: f32,
    /// Adam. Default lr 1e-4.
    pub optim: AdamConfig,
    /// Batch size. Default 256.
    pub batch_size: usize,
    /// Gradient steps per policy. Default 20,000.
    pub steps: u64,
    /// The target network is a copy of the critic refreshed every this many steps. Default 100.
    pub target_update_interval: u64,
    /// The TD target is clipped to `[lo, hi]`, the range of returns. Default `[0, 1]`, as
    /// [`Td3BcConfig::target_range`](crate::Td3BcConfig::target_range).
    pub target_range: [f32; 2],
    /// (start state, goal) pairs the score averages over. Default 256.
    pub eval_pairs: usize,
    /// Seed of the critic's weights, the batches and the evaluation pairs. Default 0.
    pub seed: u64,
    /// Threads for matrix products; 0 uses every core. Default 0.
    pub threads: usize,
    /// Independent fits per checkpoint, the `r`-th with seed `seed + r` for its critic and
    /// batches (the evaluation pairs stay those of `seed`): a checkpoint's score is their mean,
    /// and their spread says which checkpoints FQE cannot tell from its choice
    /// ([`Ranking::leads`]). Each fit costs `steps` updates. Default 1 (the method's single
    /// fit; the first repeat is that fit).
    pub repeats: usize,
    /// Where [`Fqe::fit`]'s updates run: `cpu` (the faer path, default; left out of files),
    /// `burn-cpu`, `wgpu` or `cuda:N` (the GPUs with this crate's features). The same fit on
    /// every device, to float rounding.
    #[serde(skip_serializing_if = "is_cpu")]
    pub device: ComputeDevice,
}

fn is_cpu(d: &ComputeDevice) -> bool {
    *d == ComputeDevice::Cpu
}

impl Default for FqeConfig {
    fn default() -> Self {
        Self {
            hidden: 512,
            gamma: 0.99,
            optim: AdamConfig { lr: 1e-4, ..AdamConfig::default() },
            batch_size: 256,
            steps: 20_000,
            target_update_interval: 100,
            target_range: [0.0, 1.0],
            eval_pairs: 256,
            seed: 0,
            threads: 0,
            repeats: 1,
            device: ComputeDevice::Cpu,
        }
    }
}

impl FqeConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.hidden == 0 || self.batch_size == 0 || self.eval_pairs == 0 || self.repeats == 0 {
            return Err(Error::config(
                "hidden/batch_size/eval_pairs/repeats",
                (self.hidden, self.batch_size, self.eval_pairs, self.repeats),
                "must be >= 1",
            ));
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(Error::config("gamma", self.gamma, "must be in (0, 1)"));
        }
        check_target_range(self.target_range)?;
        if self.target_update_interval == 0 {
            return Err(Error::config("target_update_interval", self.target_update_interval, "must be >= 1"));
        }
        check_adam("optim", self.optim)
    }

    /// The updates [`select`] makes per checkpoint, `steps` for each of the `repeats` fits: the
    /// span of the update counts its `progress` reports for one checkpoint.
    pub fn updates_per_checkpoint(&self) -> u64 {
        self.steps * self.repeats as u64
    }

    fn par(&self) -> Par {
        par_for(self.threads)
    }
}

/// A fitted Q-function for one policy.
#[derive(Debug, Clone)]
pub struct Fqe {
    config: FqeConfig,
    normalizer: Normalizer,
    critic: Mlp,
    target: Mlp,
    opt: Adam,
    steps: u64,
    par: Par,
    cache: Cache,
    grad: Option<MlpGrad>,
    /// Buffers reused by every update, so a long fit does not allocate per step.
    scratch: Scratch,
}

/// Per-step buffers of [`Fqe::update_with`].
#[derive(Debug, Clone, Default)]
struct Scratch {
    x: Vec<f32>,
    x_next: Vec<f32>,
    y: Vec<f32>,
    dq: Vec<f32>,
    target_cache: Cache,
}

impl Fqe {
    /// A fresh critic for embeddings of `normalizer.dim()` (use the dataset's normaliser).
    ///
    /// # Errors
    ///
    /// As [`FqeConfig::validate`].
    pub fn new(config: FqeConfig, normalizer: Normalizer) -> Result<Self> {
        config.validate()?;
        let d = normalizer.dim();
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed ^ 0xF0E1);
        let h = config.hidden;
        let critic = Mlp::new(&[5 * d + 3, h, h, h, 1], Output::Identity, &mut rng);
        Ok(Self {
            opt: Adam::new(&critic, config.optim),
            target: critic.clone(),
            critic,
            par: config.par(),
            config,
            normalizer,
            steps: 0,
            cache: Cache::default(),
            grad: None,
            scratch: Scratch::default(),
        })
    }

    /// The critic (for tests and inspection).
    pub fn critic(&self) -> &Mlp {
        &self.critic
    }

    /// The critic, mutably (to load weights).
    pub fn critic_mut(&mut self) -> &mut Mlp {
        &mut self.critic
    }

    /// The target network, mutably.
    pub fn target_mut(&mut self) -> &mut Mlp {
        &mut self.target
    }

    /// Gradient steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    fn input(&self, states: &[f32], goals: &[f32], actions: &[f32], b: usize) -> Vec<f32> {
        let mut out = Vec::new();
        input_into(&self.normalizer, states, goals, actions, b, &mut out);
        out
    }

    /// Q(s, a, g) for a batch.
    pub fn q(&self, states: &[f32], goals: &[f32], actions: &[f32], b: usize) -> Vec<f32> {
        self.critic.infer(&self.input(states, goals, actions, b), b, self.par)
    }

    /// One step on `batch`, given the policy's actions at the **next** states, `[B, 3]`.
    /// Returns the loss.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for inputs of the wrong sizes.
    pub fn update_with(&mut self, batch: &Batch, next_actions: &[f32]) -> Result<f64> {
        batch.validate()?;
        let b = batch.len();
        if next_actions.len() != b * 3 {
            return Err(Error::shape("FQE next actions", b * 3, next_actions.len()));
        }
        let sc = &mut self.scratch;
        let (states, next_states, goals, actions) = (
            contiguous(&batch.states),
            contiguous(&batch.next_states),
            contiguous(&batch.goals),
            contiguous(&batch.actions),
        );
        input_into(&self.normalizer, &next_states, &goals, next_actions, b, &mut sc.x_next);
        self.target.forward(&sc.x_next, b, &mut sc.target_cache, self.par);
        let qt = sc.target_cache.output();
        sc.y.clear();
        let (gamma, range) = (self.config.gamma, self.config.target_range);
        sc.y.extend((0..b).map(|i| td_target(batch.rewards[i], batch.terminated[i], gamma, qt[i], range)));
        input_into(&self.normalizer, &states, &goals, &actions, b, &mut sc.x);
        self.critic.forward(&sc.x, b, &mut self.cache, self.par);
        let q = self.cache.output();
        let loss = q.iter().zip(&sc.y).map(|(q, y)| f64::from(q - y).powi(2)).sum::<f64>() / b as f64;
        sc.dq.clear();
        sc.dq.extend(q.iter().zip(&sc.y).map(|(q, y)| 2.0 * (q - y) / b as f32));
        let grad = self.grad.get_or_insert_with(|| self.critic.zero_grad());
        grad.zero();
        self.critic.backward(&mut self.cache, &sc.dq, Some(&mut *grad), false, self.par);
        self.opt.step(&mut self.critic, grad);
        self.steps += 1;
        if self.steps.is_multiple_of(self.config.target_update_interval) {
            self.target = self.critic.clone();
        }
        Ok(loss)
    }

    /// Fits Q for `policy`: `config.steps` steps on batches from `batches` (critic goal mixture),
    /// with the policy's deterministic actions at the next states, on `config.device`.
    /// `progress` gets the step and the loss every 100 steps.
    ///
    /// # Errors
    ///
    /// The batch sampler's or the policy's errors.
    pub fn fit(
        &mut self,
        policy: &dyn OfflineAgent,
        batches: &BatchSampler<'_>,
        progress: &mut dyn FnMut(u64, f64),
    ) -> Result<f64> {
        self.fit_with_critic(policy, batches, None, progress)
    }

    /// As [`fit`](Self::fit), with the critic learning on `critic_batches` (the same dataset with
    /// other embeddings, e.g. [`pose_dataset`](crate::train::pose_dataset)'s pose features, with
    /// its rewards) when given: each step draws the same transitions and goals from both, the
    /// policy acts on `batches`' states and goals (what it sees), and Q learns on the critic's.
    /// This critic's normaliser must be of the critic dataset's dimension.
    ///
    /// # Errors
    ///
    /// As [`fit`](Self::fit), and [`Error::Shape`] if the two samplers' datasets differ in
    /// length.
    pub fn fit_with_critic(
        &mut self,
        policy: &dyn OfflineAgent,
        batches: &BatchSampler<'_>,
        critic_batches: Option<&BatchSampler<'_>>,
        progress: &mut dyn FnMut(u64, f64),
    ) -> Result<f64> {
        if let Some(c) = critic_batches {
            check_same_frames("FQE critic dataset", batches.data(), c.data())?;
        }
        let mut last = f64::NAN;
        let (size, seed) = (self.config.batch_size, self.config.seed);
        // On a burn device the critic moves there for the fit and back after it.
        let mut on_device = crate::burn_agent::burn_device(self.config.device)?.map(|d| DeviceCritic::upload(self, &d));
        crate::train::each_step_drawn(batches, critic_batches, size, seed, 0..self.config.steps, &mut |draws| {
            let next = policy.act_batch(draws.batch.next_states.view(), draws.batch.goals.view())?;
            // The critic learns on its own batch of the same transitions where it has one.
            let batch = draws.critic.as_ref().unwrap_or(&draws.batch);
            last = match &mut on_device {
                Some(critic) => critic.update(batch, &flat(&next), &self.config, &mut self.steps)?,
                None => self.update_with(batch, &flat(&next))?,
            };
            if draws.step % 100 == 0 {
                progress(draws.step, last);
            }
            Ok(std::ops::ControlFlow::Continue(()))
        })?;
        if let Some(critic) = on_device {
            critic.download_into(self)?;
        }
        Ok(last)
    }

    /// The mean of Q(s0, pi(s0, g), g) over the pairs.
    ///
    /// # Errors
    ///
    /// The policy's errors.
    pub fn score(&self, policy: &dyn OfflineAgent, pairs: &EvalPairs) -> Result<f64> {
        self.score_with_critic(policy, pairs, None)
    }

    /// As [`score`](Self::score), with Q evaluated at `critic_pairs` (the same pairs in the
    /// critic's embeddings) when given, the policy acting on `pairs`.
    ///
    /// # Errors
    ///
    /// The policy's errors; [`Error::Shape`] if the two sets differ in size.
    pub fn score_with_critic(
        &self,
        policy: &dyn OfflineAgent,
        pairs: &EvalPairs,
        critic_pairs: Option<&EvalPairs>,
    ) -> Result<f64> {
        let a = policy.act_batch(pairs.states.view(), pairs.goals.view())?;
        let at = critic_pairs.unwrap_or(pairs);
        if at.states.nrows() != pairs.states.nrows() {
            return Err(Error::shape("FQE critic pairs", pairs.states.nrows(), at.states.nrows()));
        }
        let q = self.q(&flat(&at.states), &flat(&at.goals), &flat(&a), at.states.nrows());
        Ok(q.iter().map(|&v| f64::from(v)).sum::<f64>() / q.len() as f64)
    }
}

/// [`Fqe`]'s critic, target and Adam on a burn device, for the updates of a fit.
struct DeviceCritic {
    critic: DMlp,
    target: DMlp,
    opt: DAdam,
    norm: DNormalizer,
    device: burn::tensor::Device,
}

impl DeviceCritic {
    fn upload(fqe: &Fqe, device: &burn::tensor::Device) -> Self {
        Self {
            critic: DMlp::upload(&fqe.critic, device),
            target: DMlp::upload(&fqe.target, device),
            opt: DAdam::upload(&fqe.opt, &fqe.critic, device),
            norm: DNormalizer::upload(&fqe.normalizer, device),
            device: device.clone(),
        }
    }

    /// [`Fqe::update_with`] on the device; `steps` is the fit's step count.
    fn update(&mut self, batch: &Batch, next_actions: &[f32], config: &FqeConfig, steps: &mut u64) -> Result<f64> {
        use burn::tensor::Tensor;
        batch.validate()?;
        let b = batch.len();
        if next_actions.len() != b * 3 {
            return Err(Error::shape("FQE next actions", b * 3, next_actions.len()));
        }
        let dev = &self.device;
        let rows = |a: &Array2<f32>, w: usize| upload(contiguous(a).into_owned(), [b, w], dev);
        let (s, s2, g) = (
            self.norm.apply(batch.states.view()),
            self.norm.apply(batch.next_states.view()),
            self.norm.apply(batch.goals.view()),
        );
        let (r, term) = (upload(batch.rewards.to_vec(), [b, 1], dev), upload(batch.terminated.to_vec(), [b, 1], dev));
        let a2 = upload(next_actions.to_vec(), [b, 3], dev);
        let qt = self.target.forward(Tensor::cat(vec![s2, g.clone(), a2], 1)).out;
        let y = (r + (term.neg().add_scalar(1.0) * qt).mul_scalar(config.gamma))
            .clamp(config.target_range[0], config.target_range[1]);
        let trace = self.critic.forward(Tensor::cat(vec![s, g, rows(&batch.actions, 3)], 1));
        let diff = trace.out.clone() - y;
        let loss = scalar(diff.clone() * diff.clone())? / b as f64;
        let (grads, _) = self.critic.backward(&trace, diff.mul_scalar(2.0 / b as f32), true, false);
        self.opt.step(&mut self.critic, grads);
        *steps += 1;
        if steps.is_multiple_of(config.target_update_interval) {
            self.target = self.critic.clone();
        }
        Ok(loss)
    }

    /// Back into `fqe`: critic, target and Adam.
    fn download_into(self, fqe: &mut Fqe) -> Result<()> {
        fqe.critic = self.critic.download()?;
        fqe.target = self.target.download()?;
        fqe.opt = self.opt.download()?;
        Ok(())
    }
}

/// A standard-layout array's values, borrowed when already contiguous.
fn contiguous(a: &Array2<f32>) -> std::borrow::Cow<'_, [f32]> {
    match a.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(flat(a)),
    }
}

/// The critic's input rows `[normalised state | normalised goal | action]` into `out`.
fn input_into(norm: &Normalizer, states: &[f32], goals: &[f32], actions: &[f32], b: usize, out: &mut Vec<f32>) {
    let d = norm.dim();
    let sw = minav_core::STACK_LEN * d;
    out.clear();
    out.reserve(b * (sw + d + 3));
    for r in 0..b {
        let start = out.len();
        out.extend_from_slice(&states[r * sw..(r + 1) * sw]);
        out.extend_from_slice(&goals[r * d..(r + 1) * d]);
        norm.apply(&mut out[start..]);
        out.extend_from_slice(&actions[r * 3..(r + 1) * 3]);
    }
}

/// A fixed set of (start state, goal) pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPairs {
    /// `[P, 4d]` stacked start states (an episode's first frame, padded).
    pub states: Array2<f32>,
    /// `[P, d]` valid goals.
    pub goals: Array2<f32>,
}

impl EvalPairs {
    /// `count` pairs drawn with `seed`: a uniform episode's start state and a uniform valid goal
    /// from another frame of the dataset.
    pub fn draw(batches: &BatchSampler<'_>, embeddings: &Array2<f32>, count: usize, seed: u64) -> Self {
        let idx = batches.index();
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed ^ 0xE7A1);
        let d = embeddings.ncols();
        let mut states = Array2::zeros((count, minav_core::STACK_LEN * d));
        let mut goals = Array2::zeros((count, d));
        for p in 0..count {
            let start = idx.episode_starts()[rng.random_range(0..idx.episode_count())];
            let g = idx.valid_goals()[rng.random_range(0..idx.valid_goals().len())];
            states.row_mut(p).assign(&ndarray::ArrayView1::from(&batches.state(start)));
            goals.row_mut(p).assign(&embeddings.row(g));
        }
        Self { states, goals }
    }
}

/// One checkpoint's FQE result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ranked {
    /// The checkpoint directory.
    pub checkpoint: PathBuf,
    /// The policy's training steps.
    pub policy_steps: u64,
    /// Mean Q(s0, pi(s0, g), g), averaged over the repeated fits.
    pub score: f64,
    /// Each fit's score, in seed order (`FqeConfig::repeats` of them; empty in rankings written
    /// before repeats existed, which made one fit).
    #[serde(default)]
    pub scores: Vec<f64>,
    /// The last FQE training loss (the mean over the repeated fits).
    pub final_loss: f64,
    /// The SHA-256 of the checkpoint directory's files when it was ranked
    /// ([`minav_core::files::sha256_of_dir`]); `None` for a checkpoint that is not a directory,
    /// or in rankings written before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_sha256: Option<String>,
}

/// How far a ranking's best checkpoint lies ahead of another ([`Ranking::leads`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lead {
    /// The other checkpoint's directory.
    pub over: PathBuf,
    /// The best score minus the other's.
    pub margin: f64,
    /// The standard error of that margin over the repeated fits; `None` with one fit.
    pub se: Option<f64>,
}

impl Lead {
    /// Whether the margin exceeds twice its standard error, a rough test (with a few fits the
    /// error is itself uncertain); `None` when there is no error to compare with (one fit).
    pub fn resolved(&self) -> Option<bool> {
        self.se.map(|se| self.margin > 2.0 * se)
    }
}

/// The mean of the paired differences `a[r] - b[r]` and its standard error (sample standard
/// deviation over sqrt(n)); the error is `None` for fewer than two pairs.
///
/// # Errors
///
/// [`Error::Shape`] if the two lengths differ or are zero.
pub fn paired_difference(a: &[f64], b: &[f64]) -> Result<(f64, Option<f64>)> {
    if a.len() != b.len() || a.is_empty() {
        return Err(Error::shape("paired scores", a.len().max(1), b.len()));
    }
    let n = a.len() as f64;
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let mean = d.iter().sum::<f64>() / n;
    let se = (d.len() > 1).then(|| (d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt());
    Ok((mean, se))
}

/// `ranking.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ranking {
    /// `minav.ranking`.
    pub schema: String,
    /// The FQE configuration.
    pub config: FqeConfig,
    /// The critic learned on other embeddings than the policies' (the pose features of a
    /// privileged run; [`select_with_critic`]).
    #[serde(default)]
    pub privileged_critic: bool,
    /// Best first.
    pub ranking: Vec<Ranked>,
}

impl Ranking {
    /// Whether this ranking was made with `config` (its thread count and device aside) for
    /// exactly these checkpoints (in any order), with a privileged critic or without as asked.
    /// FQE is seeded and independent of the thread count (and of the device, to float
    /// rounding), so for the same run and dataset fitting it again gives the same scores: a
    /// caller holding such a ranking may reuse it.
    pub fn ranks(&self, checkpoints: &[PathBuf], config: &FqeConfig, privileged_critic: bool) -> bool {
        let mut mine: Vec<&PathBuf> = self.ranking.iter().map(|r| &r.checkpoint).collect();
        let mut asked: Vec<&PathBuf> = checkpoints.iter().collect();
        mine.sort();
        asked.sort();
        let any_threads = |c: &FqeConfig| FqeConfig { threads: 0, device: ComputeDevice::Cpu, ..*c };
        any_threads(&self.config) == any_threads(config) && self.privileged_critic == privileged_critic && mine == asked
    }

    /// Whether every ranked checkpoint still holds what it held when it was ranked: its
    /// directory's digest is the one kept in [`Ranked::checkpoint_sha256`]. False when a digest
    /// is missing (a ranking written before digests were kept) or differs (a checkpoint
    /// replaced under the same name), so a caller reusing a ranking fits again.
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming a checkpoint directory or file that cannot be read.
    pub fn same_content(&self) -> Result<bool> {
        for r in &self.ranking {
            let Some(kept) = &r.checkpoint_sha256 else { return Ok(false) };
            if *kept != minav_core::files::sha256_of_dir(&r.checkpoint)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// This ranking with each checkpoint's path replaced by the one in `checkpoints` of the same
    /// file name (`step-N`): the ranking of a run directory that was moved or copied, or is
    /// reached by another path. `None` unless the names match one to one (every ranked
    /// checkpoint has exactly one of its name in `checkpoints`, and `checkpoints` holds no
    /// other); the result then [`ranks`](Self::ranks) `checkpoints` if this one was made with
    /// the same config.
    #[must_use]
    pub fn relocated(&self, checkpoints: &[PathBuf]) -> Option<Ranking> {
        if checkpoints.len() != self.ranking.len() {
            return None;
        }
        let mut moved = self.clone();
        for r in &mut moved.ranking {
            let name = r.checkpoint.file_name()?;
            let mut same = checkpoints.iter().filter(|c| c.file_name() == Some(name));
            match (same.next(), same.next()) {
                (Some(here), None) => r.checkpoint.clone_from(here),
                _ => return None,
            }
        }
        let mut names: Vec<_> = moved.ranking.iter().map(|r| r.checkpoint.file_name()).collect();
        names.sort();
        names.dedup();
        (names.len() == checkpoints.len()).then_some(moved)
    }

    /// The best checkpoint's lead over each other one, in ranking order, paired fit by fit
    /// (fit `r` of every checkpoint used the same seed, batches and pairs). Empty with fewer than
    /// two checkpoints, or for a ranking written before repeats existed.
    pub fn leads(&self) -> Vec<Lead> {
        let Some((best, rest)) = self.ranking.split_first() else { return Vec::new() };
        rest.iter()
            .filter_map(|other| {
                let (margin, se) = paired_difference(&best.scores, &other.scores).ok()?;
                Some(Lead { over: other.checkpoint.clone(), margin, se })
            })
            .collect()
    }
}

/// Fits FQE for each checkpoint (loaded by `load`; `config.repeats` fits each, see
/// [`FqeConfig::repeats`]), scores it on one shared set of evaluation pairs, ranks best first,
/// and writes `ranking.json` to `out` if given. The critic's inputs are normalised with the
/// dataset's statistics (the same ones the policies were trained with). `progress` gets the
/// checkpoint's index, its update count so far (up to
/// [`FqeConfig::updates_per_checkpoint`]) and the loss.
///
/// # Errors
///
/// The first error loading, fitting or scoring a checkpoint, or writing the ranking.
pub fn select(
    checkpoints: &[PathBuf],
    load: &mut dyn FnMut(&Path) -> Result<Box<dyn OfflineAgent>>,
    batches: &BatchSampler<'_>,
    config: &FqeConfig,
    out: Option<&Path>,
    progress: &mut dyn FnMut(usize, u64, f64),
) -> Result<Ranking> {
    select_with_critic(checkpoints, load, batches, None, config, out, progress)
}

/// As [`select`], with every FQE critic learning on `critic_batches` when given (see
/// [`Fqe::fit_with_critic`]): for policies trained with a privileged critic
/// (`TrainConfig::pose_critic`), whose values were learned on pose features, FQE fits its Q on
/// the same features, rewards and terminations, while the policies act on their own inputs.
///
/// # Errors
///
/// As [`select`], and [`Error::Shape`] if the critic's dataset has other frames.
pub fn select_with_critic(
    checkpoints: &[PathBuf],
    load: &mut dyn FnMut(&Path) -> Result<Box<dyn OfflineAgent>>,
    batches: &BatchSampler<'_>,
    critic_batches: Option<&BatchSampler<'_>>,
    config: &FqeConfig,
    out: Option<&Path>,
    progress: &mut dyn FnMut(usize, u64, f64),
) -> Result<Ranking> {
    config.validate()?;
    if let Some(c) = critic_batches {
        check_same_frames("FQE critic dataset", batches.data(), c.data())?;
    }
    let embeddings = &batches.data().embeddings;
    let pairs = EvalPairs::draw(batches, embeddings, config.eval_pairs, config.seed);
    // The critic's side: its own normaliser and the same pairs in its embeddings (drawn with
    // the same seed over the same episodes and goals, so the same frames).
    let critic_pairs = critic_batches.map(|c| EvalPairs::draw(c, &c.data().embeddings, config.eval_pairs, config.seed));
    let critic_embeddings = critic_batches.map_or(embeddings, |c| &c.data().embeddings);
    let normalizer = &Normalizer::fit(critic_embeddings.view())?;
    let mut ranked = Vec::new();
    for (k, dir) in checkpoints.iter().enumerate() {
        let policy = load(dir)?;
        let (mut scores, mut losses) = (Vec::new(), Vec::new());
        for r in 0..config.repeats {
            let fit_config = FqeConfig { seed: config.seed.wrapping_add(r as u64), ..*config };
            let mut fqe = Fqe::new(fit_config, normalizer.clone())?;
            let done = r as u64 * config.steps;
            losses.push(fqe.fit_with_critic(&*policy, batches, critic_batches, &mut |t, l| progress(k, done + t, l))?);
            scores.push(fqe.score_with_critic(&*policy, &pairs, critic_pairs.as_ref())?);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        ranked.push(Ranked {
            checkpoint: dir.clone(),
            policy_steps: policy.steps(),
            score: mean(&scores),
            final_loss: mean(&losses),
            scores,
            checkpoint_sha256: dir.is_dir().then(|| minav_core::files::sha256_of_dir(dir)).transpose()?,
        });
    }
    ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
    let ranking = Ranking {
        schema: "minav.ranking".into(),
        config: *config,
        privileged_critic: critic_batches.is_some(),
        ranking: ranked,
    };
    if let Some(path) = out {
        minav_core::files::write_json(path, &ranking)?;
    }
    Ok(ranking)
}
