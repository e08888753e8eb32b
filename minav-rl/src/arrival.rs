//! A learned arrival test: a classifier on (state, goal) embeddings, trained offline on the
//! recorded poses to say "the robot is within `radius_m` of where the goal photo was taken,
//! facing within `yaw_tolerance_rad` of it".
//!
//! The method declares arrival when the stacked frames' mean cosine with the goal reaches
//! `delta_done` ([`minav_core::SimilarityArrival`]). On weight-free features most of that test's
//! false arrivals are near misses, views 0.5 to 1.5 m short of the goal that already look like it
//! (docs/results.md). Every recorded frame has its odometry pose, so the question "is this view
//! within 0.5 m of that one?" has a label for any two frames of the dataset, and a small MLP can
//! learn it from the embeddings alone. At deployment the head sees only images, like the actor.
//!
//! Training draws (anchor, goal) pairs from three sources, so that the rare positives and the
//! informative near negatives are not drowned by far pairs: a goal near the anchor (within
//! `radius_m`, any heading: most are positives), a goal within `near_m` (mostly the near misses),
//! and a uniformly drawn goal (mostly far). The label always comes from the poses, never from the
//! source. Whole episodes are held out to report precision and recall on views not trained on.
//!
//! ```
//! use minav_core::ArrivalTest;
//! use minav_rl::arrival::{ArrivalHead, ArrivalHeadConfig};
//! # let data = minav_rl::testing_data::line_dataset(12, 40, 8);
//! let config = ArrivalHeadConfig { steps: 200, hidden: 32, ..ArrivalHeadConfig::default() };
//! let head = ArrivalHead::train(&data, &config, &mut |_| {})?;
//! let state = data.embeddings.row(3).to_vec().repeat(4); // standing still at frame 3
//! let p = head.probability(&state, data.embeddings.row(3).as_slice().unwrap())?;
//! assert!((0.0..=1.0).contains(&p));
//! let _at_goal: bool = head.arrived(&state, data.embeddings.row(3).as_slice().unwrap())?;
//! # Ok::<(), minav_core::Error>(())
//! ```

use std::collections::HashMap;
use std::path::Path;

use faer::Par;
use minav_core::files::write_json;
use minav_core::frame_stack::stack_indices;
use minav_core::processed::ProcessedDataset;
use minav_core::{ArrivalTest, DatasetIndex, Error, Result, STACK_LEN};
use ndarray::ArrayView2;
use rand::seq::SliceRandom;
use rand::{Rng, RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::checkpoint::{named_tensors, normalizer_of, read_tensors, restore, write_tensors};
use crate::nn::{Adam, AdamConfig, Cache, Mlp, Output};
use crate::normalizer::Normalizer;
use crate::td3bc::{check_adam, par_for};

/// The `schema` of `arrival.json`.
pub const ARRIVAL_SCHEMA: &str = "minav.arrival";
/// The arrival head's format version.
pub const ARRIVAL_VERSION: u32 = 1;

/// How an arrival head is trained and when it says "arrived".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArrivalHeadConfig {
    /// A view is at the goal within this distance of the goal photo's position, metres.
    /// Default 0.5 (the evaluation's success radius).
    pub radius_m: f32,
    /// ... and facing within this angle of its heading, radians. Default pi/4.
    pub yaw_tolerance_rad: f32,
    /// Near goals are drawn within this distance of the anchor, metres. Default 2.
    pub near_m: f32,
    /// Fraction of pairs whose goal is drawn within `radius_m` of the anchor. Default 0.4.
    pub close_fraction: f32,
    /// Fraction drawn within `near_m`. Default 0.3 (the rest uniformly over the goals).
    pub near_fraction: f32,
    /// Hidden width of the two hidden layers. Default 256.
    pub hidden: usize,
    /// Updates. Default 20,000.
    pub steps: u64,
    /// Pairs per update. Default 256.
    pub batch_size: usize,
    /// Adam (learning rate 3e-4 by default).
    pub optim: AdamConfig,
    /// "Arrived" at or above this probability. Default 0.95: a false arrival ends an episode,
    /// and the navigate loop asks at every step, so the head must be sure (on 8 h of `simple`,
    /// 0.5 let policies stop 1 to 2 m short in half of the episodes; docs/results.md).
    pub threshold: f32,
    /// Fraction of episodes held out to report precision and recall. Default 0.1 (0: none).
    pub holdout: f32,
    /// Held-out pairs scored (drawn once, with the training mixture). Default 8,192.
    pub validation_pairs: usize,
    /// Seed of the initialisation, the split and every draw. Default 0.
    pub seed: u64,
    /// Threads of the matrix products (0: every core). Default 0.
    pub threads: usize,
}

impl Default for ArrivalHeadConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.5,
            yaw_tolerance_rad: std::f32::consts::FRAC_PI_4,
            near_m: 2.0,
            close_fraction: 0.4,
            near_fraction: 0.3,
            hidden: 256,
            steps: 20_000,
            batch_size: 256,
            optim: AdamConfig::default(),
            threshold: 0.95,
            holdout: 0.1,
            validation_pairs: 8_192,
            seed: 0,
            threads: 0,
        }
    }
}

impl ArrivalHeadConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        let positive = |v: f32| v.is_finite() && v > 0.0;
        if !positive(self.radius_m) {
            return Err(Error::config("radius_m", self.radius_m, "must be finite and > 0"));
        }
        if !(self.yaw_tolerance_rad.is_finite() && self.yaw_tolerance_rad >= 0.0) {
            return Err(Error::config("yaw_tolerance_rad", self.yaw_tolerance_rad, "must be finite and >= 0"));
        }
        if !(self.near_m.is_finite() && self.near_m > self.radius_m) {
            return Err(Error::config("near_m", self.near_m, "must be finite and > radius_m"));
        }
        let fraction = |v: f32| (0.0..=1.0).contains(&v);
        if !fraction(self.close_fraction) {
            return Err(Error::config("close_fraction", self.close_fraction, "must be in [0, 1]"));
        }
        if !fraction(self.near_fraction) || self.close_fraction + self.near_fraction > 1.0 {
            return Err(Error::config("near_fraction", self.near_fraction, "must be in [0, 1 - close_fraction]"));
        }
        if self.hidden == 0 {
            return Err(Error::config("hidden", self.hidden, "must be >= 1"));
        }
        if self.steps == 0 {
            return Err(Error::config("steps", self.steps, "must be >= 1"));
        }
        if self.batch_size == 0 {
            return Err(Error::config("batch_size", self.batch_size, "must be >= 1"));
        }
        check_adam("optim", self.optim)?;
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return Err(Error::config("threshold", self.threshold, "must be in (0, 1)"));
        }
        if !(0.0..1.0).contains(&self.holdout) {
            return Err(Error::config("holdout", self.holdout, "must be in [0, 1)"));
        }
        if self.holdout > 0.0 && self.validation_pairs == 0 {
            return Err(Error::config("validation_pairs", self.validation_pairs, "must be >= 1 with a holdout"));
        }
        Ok(())
    }
}

/// Whether a view taken at `pose` (x, y, yaw) is at the goal photo's `goal` pose: within
/// `radius_m` and facing within `yaw_tolerance_rad` (the angle wrapped to [-pi, pi]).
pub fn at_goal(pose: [f32; 3], goal: [f32; 3], radius_m: f32, yaw_tolerance_rad: f32) -> bool {
    let (dx, dy) = (pose[0] - goal[0], pose[1] - goal[1]);
    let dyaw = (pose[2] - goal[2]).sin().atan2((pose[2] - goal[2]).cos());
    (dx * dx + dy * dy).sqrt() <= radius_m && dyaw.abs() <= yaw_tolerance_rad
}

/// The head's input for a state (`K * d` values, oldest frame first) and a goal (`d` values),
/// appended to `out`: with n(.) the normaliser, `[n(o_t), n(g), n(o_t) * n(g), |n(o_t) - n(g)|,
/// cos(o_1, g) .. cos(o_K, g)]` (the newest frame against the goal, elementwise, and every
/// stacked frame's cosine with it, the ingredients of the similarity test). `4 d + K` values.
///
/// # Errors
///
/// [`Error::Shape`] if `goal` does not have the normaliser's dimension or `state` is not `K`
/// frames of it.
pub fn head_input(state: &[f32], goal: &[f32], normalizer: &Normalizer, k: usize, out: &mut Vec<f32>) -> Result<()> {
    let d = normalizer.dim();
    if goal.len() != d {
        return Err(Error::shape("arrival head goal", d, goal.len()));
    }
    if state.len() != k * d {
        return Err(Error::shape("arrival head state", format!("{k} x {d}"), state.len()));
    }
    let latest = &state[(k - 1) * d..];
    let start = out.len();
    out.extend_from_slice(latest);
    out.extend_from_slice(goal);
    normalizer.apply(&mut out[start..]);
    for j in 0..d {
        let (a, b) = (out[start + j], out[start + d + j]);
        out.push(a * b);
    }
    for j in 0..d {
        let (a, b) = (out[start + j], out[start + d + j]);
        out.push((a - b).abs());
    }
    out.extend(state.chunks_exact(d).map(|frame| minav_core::reward::cosine(frame, goal)));
    Ok(())
}

/// Precision and recall of a head on labelled pairs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ArrivalScores {
    /// Pairs at the goal.
    pub positives: usize,
    /// Pairs not at it.
    pub negatives: usize,
    /// Of the pairs called "arrived", the fraction at the goal (1 when none is called).
    pub precision: f64,
    /// Of the pairs at the goal, the fraction called "arrived" (0 when there are none).
    pub recall: f64,
    /// Of the negatives within `near_m`, the fraction called "arrived".
    pub near_false_positive_rate: f64,
    /// Of the negatives beyond `near_m`, the fraction called "arrived".
    pub far_false_positive_rate: f64,
}

impl ArrivalScores {
    /// The scores of decisions `called` on pairs with labels `positive` and anchor-goal
    /// distances `distance_m`, with `near_m` the near/far boundary.
    pub fn of(called: &[bool], positive: &[bool], distance_m: &[f32], near_m: f32) -> Self {
        let mut s = Self::default();
        let (mut tp, mut fp, mut near_neg, mut near_fp, mut far_neg, mut far_fp) = (0, 0, 0, 0, 0, 0);
        for ((&c, &p), &dist) in called.iter().zip(positive).zip(distance_m) {
            if p {
                s.positives += 1;
                tp += usize::from(c);
            } else {
                s.negatives += 1;
                fp += usize::from(c);
                if dist <= near_m {
                    near_neg += 1;
                    near_fp += usize::from(c);
                } else {
                    far_neg += 1;
                    far_fp += usize::from(c);
                }
            }
        }
        let ratio = |a: usize, b: usize, empty: f64| if b == 0 { empty } else { a as f64 / b as f64 };
        s.precision = ratio(tp, tp + fp, 1.0);
        s.recall = ratio(tp, s.positives, 0.0);
        s.near_false_positive_rate = ratio(near_fp, near_neg, 0.0);
        s.far_false_positive_rate = ratio(far_fp, far_neg, 0.0);
        s
    }
}

impl std::fmt::Display for ArrivalScores {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "precision {:.3}, recall {:.3}, false positives {:.2}% near / {:.3}% far ({} positives, {} negatives)",
            self.precision,
            self.recall,
            100.0 * self.near_false_positive_rate,
            100.0 * self.far_false_positive_rate,
            self.positives,
            self.negatives
        )
    }
}

/// Progress of [`ArrivalHead::train`], reported every `steps / 20` updates and at the end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArrivalProgress {
    /// Updates done.
    pub step: u64,
    /// Updates in all.
    pub steps: u64,
    /// Mean binary cross-entropy of the updates since the last report.
    pub loss: f64,
    /// On the held-out episodes (none without a holdout).
    pub validation: Option<ArrivalScores>,
}

/// `arrival.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArrivalMeta {
    /// [`ARRIVAL_SCHEMA`].
    pub schema: String,
    /// [`ARRIVAL_VERSION`].
    pub version: u32,
    /// The minav version that wrote it.
    pub library_version: String,
    /// Embedding dimension d.
    pub dim: usize,
    /// Frames per state K.
    pub stack_len: usize,
    /// How it was trained.
    pub config: ArrivalHeadConfig,
    /// The encoder of the dataset it was trained on (as in its `dataset.json`).
    pub encoder: String,
    /// Its scores on the held-out episodes at the end of training, at `config.threshold`.
    pub validation: Option<ArrivalScores>,
    /// ... and at each of [`SWEEP_THRESHOLDS`], to choose a test-time threshold from.
    #[serde(default)]
    pub validation_sweep: Vec<(f32, ArrivalScores)>,
}

/// The thresholds [`ArrivalMeta::validation_sweep`] scores.
pub const SWEEP_THRESHOLDS: [f32; 7] = [0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995];

/// A trained arrival head: an MLP on [`head_input`] with one logit out.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrivalHead {
    net: Mlp,
    normalizer: Normalizer,
    meta: ArrivalMeta,
}

/// The poses of the frames of one side of the split, with the goals binned on a grid.
struct PairSource<'a> {
    poses: ArrayView2<'a, f32>,
    anchors: Vec<usize>,
    goals: Vec<usize>,
    cell_m: f32,
    grid: HashMap<(i32, i32), Vec<usize>>,
    /// Cells (of `radius_m`) around the anchor's that hold every goal within `near_m`.
    near: i32,
}

impl<'a> PairSource<'a> {
    fn new(poses: ArrayView2<'a, f32>, anchors: Vec<usize>, goals: Vec<usize>, config: &ArrivalHeadConfig) -> Self {
        let cell_m = config.radius_m;
        let mut grid: HashMap<(i32, i32), Vec<usize>> = HashMap::new();
        for &j in &goals {
            grid.entry(Self::cell_of(poses, j, cell_m)).or_default().push(j);
        }
        let near = (config.near_m / cell_m).ceil() as i32;
        Self { poses, anchors, goals, cell_m, grid, near }
    }

    fn cell_of(poses: ArrayView2<'_, f32>, i: usize, cell_m: f32) -> (i32, i32) {
        ((poses[[i, 0]] / cell_m).floor() as i32, (poses[[i, 1]] / cell_m).floor() as i32)
    }

    fn pose(&self, i: usize) -> [f32; 3] {
        [self.poses[[i, 0]], self.poses[[i, 1]], self.poses[[i, 2]]]
    }

    fn distance(&self, i: usize, j: usize) -> f32 {
        let (a, b) = (self.pose(i), self.pose(j));
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
    }

    /// A goal in the cells within `reach` of the anchor's, within `max_m` of it, by rejection
    /// (up to 16 tries; then a uniform goal).
    fn around(&self, i: usize, reach: i32, max_m: f32, rng: &mut dyn Rng) -> usize {
        let (cx, cy) = Self::cell_of(self.poses, i, self.cell_m);
        let cells: Vec<&Vec<usize>> = (-reach..=reach)
            .flat_map(|dx| (-reach..=reach).map(move |dy| (cx + dx, cy + dy)))
            .filter_map(|c| self.grid.get(&c))
            .collect();
        let total: usize = cells.iter().map(|c| c.len()).sum();
        if total > 0 {
            for _ in 0..16 {
                let mut k = rng.random_range(0..total);
                for c in &cells {
                    if k < c.len() {
                        let j = c[k];
                        if self.distance(i, j) <= max_m {
                            return j;
                        }
                        break;
                    }
                    k -= c.len();
                }
            }
        }
        self.goals[rng.random_range(0..self.goals.len())]
    }

    /// One (anchor, goal) pair of the training mixture.
    fn draw(&self, config: &ArrivalHeadConfig, rng: &mut dyn Rng) -> (usize, usize) {
        let i = self.anchors[rng.random_range(0..self.anchors.len())];
        let u: f32 = rng.random();
        let j = if u < config.close_fraction {
            // The cells are radius_m wide: the neighbouring ones hold every goal within it.
            self.around(i, 1, config.radius_m, rng)
        } else if u < config.close_fraction + config.near_fraction {
            self.around(i, self.near, config.near_m, rng)
        } else {
            self.goals[rng.random_range(0..self.goals.len())]
        };
        (i, j)
    }

    fn label(&self, i: usize, j: usize, config: &ArrivalHeadConfig) -> bool {
        at_goal(self.pose(i), self.pose(j), config.radius_m, config.yaw_tolerance_rad)
    }
}

/// The frames (anchors: all; goals: the valid goals) of the episodes in `episodes`.
fn frames_of(index: &DatasetIndex, episodes: &[usize], valid_goal: &[bool]) -> (Vec<usize>, Vec<usize>) {
    let anchors: Vec<usize> = episodes.iter().flat_map(|&e| index.episode_range(e)).collect();
    let goals = anchors.iter().copied().filter(|&i| valid_goal[i]).collect();
    (anchors, goals)
}

/// Pairs turned into inputs and labels.
struct Examples {
    x: Vec<f32>,
    y: Vec<f32>,
    distance_m: Vec<f32>,
}

fn examples(
    data: &ProcessedDataset,
    index: &DatasetIndex,
    source: &PairSource<'_>,
    pairs: &[(usize, usize)],
    normalizer: &Normalizer,
    config: &ArrivalHeadConfig,
    ex: &mut Examples,
) -> Result<()> {
    let d = data.embeddings.ncols();
    ex.x.clear();
    ex.y.clear();
    ex.distance_m.clear();
    let mut state = Vec::with_capacity(STACK_LEN * d);
    for &(i, j) in pairs {
        state.clear();
        let start = index.episode_bounds(i).start;
        for t in stack_indices(i, start, STACK_LEN) {
            state.extend(data.embeddings.row(t).iter());
        }
        let goal: Vec<f32> = data.embeddings.row(j).to_vec();
        head_input(&state, &goal, normalizer, STACK_LEN, &mut ex.x)?;
        ex.y.push(if source.label(i, j, config) { 1.0 } else { 0.0 });
        ex.distance_m.push(source.distance(i, j));
    }
    Ok(())
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// Binary cross-entropy of logit `z` against label `y`, computed stably.
fn bce(z: f32, y: f32) -> f64 {
    f64::from(z.max(0.0) - z * y + (-z.abs()).exp().ln_1p())
}

impl ArrivalHead {
    /// Trains a head on `data` (which must have its poses) with `config`, calling `progress`
    /// about twenty times.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a bad config or a holdout that leaves no training episode;
    /// [`Error::Inconsistent`] for a dataset without poses, with too few episodes for the
    /// holdout, or without valid goals; [`Error::NonFinite`] if the poses are not finite.
    pub fn train(
        data: &ProcessedDataset,
        config: &ArrivalHeadConfig,
        progress: &mut dyn FnMut(&ArrivalProgress),
    ) -> Result<Self> {
        config.validate()?;
        let inconsistent =
            |field: &str, reason: String| Error::Inconsistent { path: "<dataset>".into(), field: field.into(), reason };
        let poses = data.poses.as_ref().ok_or_else(|| {
            inconsistent(
                "poses",
                "an arrival head learns from the recorded poses (poses.npy), which this dataset lacks".into(),
            )
        })?;
        if let Some(index) = poses.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "dataset poses (poses.npy)".into(), index });
        }
        let index = DatasetIndex::new(data.embeddings.nrows(), data.episode_starts.clone(), data.valid_goal.clone())?;
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed);
        let mut episodes: Vec<usize> = (0..index.episode_count()).collect();
        episodes.shuffle(&mut rng);
        let held =
            if config.holdout > 0.0 { ((config.holdout * episodes.len() as f32).round() as usize).max(1) } else { 0 };
        if held >= episodes.len() {
            return Err(inconsistent(
                "episode_starts",
                format!(
                    "a holdout of {} leaves no training episode of {}; set holdout = 0 or record more episodes",
                    config.holdout,
                    episodes.len()
                ),
            ));
        }
        let (held_out, trained_on) = episodes.split_at(held);
        let (anchors, goals) = frames_of(&index, trained_on, &data.valid_goal);
        if goals.is_empty() {
            return Err(inconsistent("valid_goal", "no valid goal in the training episodes".into()));
        }
        let train_source = PairSource::new(poses.view(), anchors, goals, config);
        let normalizer = Normalizer::fit(data.embeddings.view())?;
        let d = data.embeddings.ncols();
        let width = 4 * d + STACK_LEN;
        let mut net = Mlp::new(&[width, config.hidden, config.hidden, 1], Output::Identity, &mut rng);
        let mut opt = Adam::new(&net, config.optim);
        let par = par_for(config.threads);

        // The validation pairs, drawn once from the held-out episodes with their own stream.
        let mut validation = None;
        if !held_out.is_empty() {
            let (anchors, goals) = frames_of(&index, held_out, &data.valid_goal);
            if !goals.is_empty() {
                let source = PairSource::new(poses.view(), anchors, goals, config);
                let mut vrng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed ^ 0x5EED_A11A_u64);
                let pairs: Vec<(usize, usize)> =
                    (0..config.validation_pairs).map(|_| source.draw(config, &mut vrng)).collect();
                let mut ex = Examples { x: vec![], y: vec![], distance_m: vec![] };
                examples(data, &index, &source, &pairs, &normalizer, config, &mut ex)?;
                validation = Some(ex);
            }
        }
        let score = |net: &Mlp, ex: &Examples, thresholds: &[f32]| {
            let p: Vec<f32> = net.infer(&ex.x, ex.y.len(), par).into_iter().map(sigmoid).collect();
            let positive: Vec<bool> = ex.y.iter().map(|&y| y > 0.5).collect();
            let at = |t: f32| {
                let called: Vec<bool> = p.iter().map(|&p| p >= t).collect();
                ArrivalScores::of(&called, &positive, &ex.distance_m, config.near_m)
            };
            thresholds.iter().map(|&t| (t, at(t))).collect::<Vec<_>>()
        };

        let every = (config.steps / 20).max(1);
        let mut ex = Examples { x: vec![], y: vec![], distance_m: vec![] };
        let mut cache = Cache::default();
        let mut grad = net.zero_grad();
        let mut dz = vec![0.0f32; config.batch_size];
        let (mut loss_sum, mut loss_n) = (0.0f64, 0usize);
        let mut last_scores = None;
        for step in 1..=config.steps {
            let pairs: Vec<(usize, usize)> =
                (0..config.batch_size).map(|_| train_source.draw(config, &mut rng)).collect();
            examples(data, &index, &train_source, &pairs, &normalizer, config, &mut ex)?;
            net.forward(&ex.x, config.batch_size, &mut cache, par);
            let b = config.batch_size as f32;
            for ((g, &z), &y) in dz.iter_mut().zip(cache.output()).zip(&ex.y) {
                *g = (sigmoid(z) - y) / b;
                loss_sum += bce(z, y);
            }
            loss_n += config.batch_size;
            grad.zero();
            net.backward(&mut cache, &dz, Some(&mut grad), false, par);
            opt.step(&mut net, &grad);
            if step % every == 0 || step == config.steps {
                last_scores = validation.as_ref().map(|v| score(&net, v, &[config.threshold])[0].1);
                progress(&ArrivalProgress {
                    step,
                    steps: config.steps,
                    loss: loss_sum / loss_n as f64,
                    validation: last_scores,
                });
                (loss_sum, loss_n) = (0.0, 0);
            }
        }
        let validation_sweep = validation.as_ref().map(|v| score(&net, v, &SWEEP_THRESHOLDS)).unwrap_or_default();
        let meta = ArrivalMeta {
            schema: ARRIVAL_SCHEMA.into(),
            version: ARRIVAL_VERSION,
            library_version: env!("CARGO_PKG_VERSION").into(),
            dim: d,
            stack_len: STACK_LEN,
            config: *config,
            encoder: data.meta.encoder.clone(),
            validation: last_scores,
            validation_sweep,
        };
        Ok(Self { net, normalizer, meta })
    }

    /// The embedding dimension d.
    pub fn dim(&self) -> usize {
        self.meta.dim
    }

    /// Its metadata: config, encoder, held-out scores.
    pub fn meta(&self) -> &ArrivalMeta {
        &self.meta
    }

    /// The decision threshold.
    pub fn threshold(&self) -> f32 {
        self.meta.config.threshold
    }

    /// The same head deciding at another probability (a test-time setting).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] unless `threshold` is in (0, 1).
    pub fn with_threshold(mut self, threshold: f32) -> Result<Self> {
        if !(threshold > 0.0 && threshold < 1.0) {
            return Err(Error::config("threshold", threshold, "must be in (0, 1)"));
        }
        self.meta.config.threshold = threshold;
        Ok(self)
    }

    /// The probability that `state` (K frames of d values, oldest first) is at `goal`.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for other lengths, [`Error::NonFinite`] for NaN or infinite inputs.
    pub fn probability(&self, state: &[f32], goal: &[f32]) -> Result<f32> {
        minav_core::error::ensure_finite("arrival head state", state)?;
        minav_core::error::ensure_finite("arrival head goal", goal)?;
        let mut x = Vec::with_capacity(4 * self.dim() + self.meta.stack_len);
        head_input(state, goal, &self.normalizer, self.meta.stack_len, &mut x)?;
        Ok(sigmoid(self.net.infer(&x, 1, Par::Seq)[0]))
    }

    /// Writes `dir/model.safetensors` (`head.0.weight`, ..., `normalizer.mean`,
    /// `normalizer.std`) and `dir/arrival.json` (`dir` created if missing).
    ///
    /// # Errors
    ///
    /// [`Error::Io`] naming the file.
    pub fn save(&self, dir: &Path) -> Result<()> {
        write_tensors(dir, self.tensors())?;
        write_json(&dir.join("arrival.json"), &self.meta)
    }

    fn tensors(&self) -> Vec<(String, Vec<f32>, Vec<usize>)> {
        named_tensors([("head", &self.net)], [], &self.normalizer)
    }

    /// Reads a head written by [`save`](Self::save).
    ///
    /// # Errors
    ///
    /// [`Error::Io`] for a missing file, [`Error::Json`] or [`Error::Schema`] for a bad
    /// `arrival.json`, [`Error::Corrupt`] or [`Error::Shape`] for a model file that does not
    /// fit it.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("arrival.json");
        let text = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let value: serde_json::Value =
            serde_json::from_slice(&text).map_err(|reason| Error::Json { path: path.clone(), reason })?;
        let found = format!(
            "{} v{}",
            value.get("schema").and_then(|s| s.as_str()).unwrap_or("(none)"),
            value.get("version").and_then(serde_json::Value::as_u64).unwrap_or(0)
        );
        let expected = format!("{ARRIVAL_SCHEMA} v{ARRIVAL_VERSION}");
        if found != expected {
            return Err(Error::Schema { path, found, expected });
        }
        let meta: ArrivalMeta =
            serde_json::from_slice(&text).map_err(|reason| Error::Json { path: path.clone(), reason })?;
        meta.config.validate()?;
        if meta.dim == 0 || meta.stack_len == 0 {
            return Err(Error::shape(format!("{} dim and stack_len", path.display()), ">= 1", "0"));
        }
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
        let width = 4 * meta.dim + meta.stack_len;
        let net = Mlp::new(&[width, meta.config.hidden, meta.config.hidden, 1], Output::Identity, &mut rng);
        let mut head = Self { net, normalizer: Normalizer::identity(meta.dim), meta };
        let values = read_tensors(dir, &head.tensors(), "arrival head")?;
        restore(&values, [("head", &mut head.net)]);
        head.normalizer = normalizer_of(&values);
        if head.normalizer.std.iter().any(|&s| s <= 0.0) {
            return Err(Error::Corrupt {
                path: dir.join("model.safetensors"),
                offset: 0,
                reason: "normalizer.std holds a value <= 0".into(),
            });
        }
        Ok(head)
    }

    /// Reads the head in `dir` ([`load`](Self::load)) and checks that it was trained on the
    /// embeddings of the dataset `meta` describes (the same encoder and dimension), so that it
    /// is never asked about features it has not seen.
    ///
    /// # Errors
    ///
    /// [`load`](Self::load)'s, and [`Error::Inconsistent`] for a head of another encoder.
    pub fn load_for(dir: &Path, meta: &minav_core::processed::ProcessedMeta) -> Result<Self> {
        let head = Self::load(dir)?;
        if head.meta.encoder != meta.encoder || head.dim() != meta.dim {
            return Err(Error::Inconsistent {
                path: dir.join("arrival.json"),
                field: "encoder".into(),
                reason: format!(
                    "the arrival head was trained on {} embeddings (d = {}), but the dataset is {} (d = {})",
                    head.meta.encoder,
                    head.dim(),
                    meta.encoder,
                    meta.dim
                ),
            });
        }
        Ok(head)
    }
}

impl ArrivalTest for ArrivalHead {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        Ok(self.probability(state, goal)? >= self.threshold())
    }

    fn describe(&self) -> String {
        format!(
            "learned arrival head (p >= {}, trained on poses within {} m)",
            self.threshold(),
            self.meta.config.radius_m
        )
    }
}
