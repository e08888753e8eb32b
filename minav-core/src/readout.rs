//! How much an encoder's features tell of where a goal is: the goal's pose relative to the
//! robot read out of the two views' embeddings by nearest neighbours, against recorded poses,
//! with no training.
//!
//! A goal-conditioned policy sees the current view's embedding and the goal's, and near the goal
//! it has to know where the goal is from them alone: ahead or behind, left or right, which way
//! it faces. [`alias_probe`](crate::aliasing::alias_probe) asks whether the arrival test can
//! tell the goal's view from others; [`pose_readout`] asks how much of the relative pose the
//! pair of embeddings determines. It draws seeded (frame, goal) pairs whose recorded positions
//! lie within `within_m` of each other, and for each pair drawn from held-out stretches of the
//! recording averages the relative poses of the `neighbours` reference pairs (drawn from the
//! rest) whose concatenated embeddings `[frame, goal]` are nearest in Euclidean distance. The
//! share of each quantity's variance that this predicts (R²: 1 when the read-out is exact, 0
//! when it does no better than the mean) says how much of the pose nearby embeddings share.
//!
//! It is one read-out, not the information in the features: it is limited by how densely the
//! reference pairs cover the space of pairs (more references read any encoder out better, and
//! the poses themselves as features reach about 0.8 at the defaults on the simulator's 1 h
//! recording), and by the Euclidean geometry of the embedding (many dimensions of little
//! meaning dilute the near ones). Compare encoders on the same recording at the same settings.

use ndarray::{Array2, ArrayView2, Axis};
use rand::rngs::ChaCha8Rng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::processed::ProcessedDataset;
use crate::types::wrap_angle;

/// What [`pose_readout`] draws, and how it reads out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReadoutConfig {
    /// Reference pairs (their relative poses are what the read-out averages). Default 20,000.
    pub references: usize,
    /// Held-out pairs read out. Default 2,000.
    pub queries: usize,
    /// Pairs are drawn with the goal's recorded position within this of the frame's, metres.
    /// Default 1.0: the last metre, where the image policies fail.
    pub within_m: f64,
    /// Nearest reference pairs averaged per query. Default 10.
    pub neighbours: usize,
    /// Consecutive records per block; a seeded share of the blocks (queries over all pairs) is
    /// held out for the queries. Default 50 (10 s at 5 Hz).
    pub block: usize,
    /// Seed of the draw. Default 1.
    pub seed: u64,
}

impl Default for ReadoutConfig {
    fn default() -> Self {
        Self { references: 20_000, queries: 2_000, within_m: 1.0, neighbours: 10, block: 50, seed: 1 }
    }
}

impl ReadoutConfig {
    /// Checks the fields.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.queries < 2 {
            return Err(Error::config("queries", self.queries, "must be at least 2"));
        }
        if self.neighbours == 0 {
            return Err(Error::config("neighbours", self.neighbours, "must be at least 1"));
        }
        if self.block == 0 {
            return Err(Error::config("block", self.block, "must be at least 1"));
        }
        if self.references < self.neighbours {
            return Err(Error::config("references", self.references, "must be at least neighbours"));
        }
        if !(self.within_m.is_finite() && self.within_m > 0.0) {
            return Err(Error::config("within_m", self.within_m, "must be finite and positive"));
        }
        Ok(())
    }
}

/// What [`pose_readout`] found: per quantity of the goal's pose in the robot's frame, the share
/// of its variance over the held-out pairs that the read-out predicts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReadoutReport {
    /// The config it ran with.
    pub config: ReadoutConfig,
    /// R² of the goal's distance ahead of the robot (metres, negative behind).
    pub r2_forward: f64,
    /// R² of the goal's distance to the robot's left.
    pub r2_left: f64,
    /// R² of the goal's heading relative to the robot's, as its cosine and sine (averaged).
    pub r2_heading: f64,
    /// Root mean square error of the read-out's goal position, metres.
    pub rms_position_m: f64,
    /// The same for a read-out that knows nothing (the held-out pairs' mean position).
    pub rms_position_blind_m: f64,
}

impl ReadoutReport {
    /// One line: the three R² and the position's error against knowing nothing.
    pub fn summary(&self) -> String {
        format!(
            "R2 {:.3} ahead, {:.3} to the left, {:.3} heading; position error {:.3} m rms ({:.3} m knowing nothing)",
            self.r2_forward, self.r2_left, self.r2_heading, self.rms_position_m, self.rms_position_blind_m
        )
    }
}

/// The goal's pose in the frame of the robot at `from` (both `x, y, yaw`): ahead, to the left,
/// and the cosine and sine of the heading difference.
pub fn relative_goal(from: [f64; 3], goal: [f64; 3]) -> [f64; 4] {
    let (dx, dy) = (goal[0] - from[0], goal[1] - from[1]);
    let (c, s) = (from[2].cos(), from[2].sin());
    let turn = wrap_angle(goal[2] - from[2]);
    [c * dx + s * dy, -s * dx + c * dy, turn.cos(), turn.sin()]
}

/// The share of the variance of `truth` (per column) that `predicted` explains: `1 - mean
/// squared error / variance`; 0 for a column without variance that is predicted exactly, and
/// negative when the prediction does worse than the mean.
pub fn r_squared(truth: ArrayView2<'_, f64>, predicted: ArrayView2<'_, f64>) -> Vec<f64> {
    let n = truth.nrows().max(1) as f64;
    truth
        .axis_iter(Axis(1))
        .zip(predicted.axis_iter(Axis(1)))
        .map(|(t, p)| {
            let mean = t.sum() / n;
            let var = t.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            let mse = t.iter().zip(p).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / n;
            if var > 0.0 {
                1.0 - mse / var
            } else if mse == 0.0 {
                0.0
            } else {
                f64::NEG_INFINITY
            }
        })
        .collect()
}

/// Reads the relative goal pose of `config.queries` held-out pairs out of `embeddings` by
/// nearest neighbours among `config.references` reference pairs (module docs). Pairs are drawn
/// uniformly among the frames (the robot) and `candidates` (the goal, e.g. the dataset's valid
/// goals) with the two recorded positions (`poses`: one `x, y, yaw` row per embedding, in
/// recorded order) within `within_m`, a frame never its own goal; the queries' frames and goals
/// from held-out blocks of `config.block` records, the references' from the others.
///
/// Deterministic: the same inputs and seed give the same report (ties between neighbours go to
/// the earlier reference pair).
///
/// # Errors
///
/// [`Error::Shape`] if the row counts differ, `poses` is not three wide or a candidate is out of
/// range; [`Error::NonFinite`] for a NaN or infinite embedding or pose; [`Error::InvalidConfig`]
/// for a bad config, no candidates, or too few pairs within `within_m` on either side (fewer
/// than one in 2,000 draws, or a side without frames or goals).
pub fn pose_readout(
    embeddings: ArrayView2<'_, f32>,
    poses: ArrayView2<'_, f32>,
    candidates: &[usize],
    config: &ReadoutConfig,
) -> Result<ReadoutReport> {
    config.validate()?;
    crate::aliasing::check_probe_inputs("pose read-out", embeddings, poses, candidates)?;
    let n = embeddings.nrows();
    let pose = |i: usize| [f64::from(poses[[i, 0]]), f64::from(poses[[i, 1]]), f64::from(poses[[i, 2]])];

    // The records split into blocks of `block` consecutive rows, a seeded share of them held
    // out: query pairs are drawn within the held-out blocks and reference pairs within the
    // others, so that no query is read out by its own neighbours in time (the same view a fifth
    // of a second later), only by other passes through the same places.
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let share = config.queries as f64 / (config.queries + config.references) as f64;
    let blocks = n.div_ceil(config.block);
    let mut held_out: Vec<bool> = (0..blocks).map(|_| rng.random_range(0.0..1.0) < share).collect();
    if blocks >= 2 && held_out.iter().all(|&h| h == held_out[0]) {
        // Both sides need frames: the first block goes to the other side.
        held_out[0] = !held_out[0];
    }
    let side = |i: usize| held_out[i / config.block];
    let mut draw = |held: bool, wanted: usize| -> Result<Vec<(usize, usize)>> {
        let frames: Vec<usize> = (0..n).filter(|&i| side(i) == held).collect();
        let goals: Vec<usize> = candidates.iter().copied().filter(|&g| side(g) == held).collect();
        let max_draws = wanted.saturating_mul(2_000);
        let mut pairs = Vec::with_capacity(wanted);
        let mut draws = 0usize;
        while pairs.len() < wanted {
            if frames.is_empty() || goals.is_empty() || draws == max_draws {
                let what = if held { "held-out" } else { "reference" };
                return Err(Error::config(
                    "within_m",
                    config.within_m,
                    format!("only {} of {wanted} {what} pairs within reach in {draws} draws", pairs.len()),
                ));
            }
            draws += 1;
            let (i, g) = (frames[rng.random_range(0..frames.len())], goals[rng.random_range(0..goals.len())]);
            let (a, b) = (pose(i), pose(g));
            if i != g && (b[0] - a[0]).hypot(b[1] - a[1]) <= config.within_m {
                pairs.push((i, g));
            }
        }
        Ok(pairs)
    };
    let reference = draw(false, config.references)?;
    let query = draw(true, config.queries)?;
    let d = embeddings.ncols();
    let features = |set: &[(usize, usize)]| {
        let mut x = Array2::<f32>::zeros((set.len(), 2 * d));
        for (mut row, &(i, g)) in x.rows_mut().into_iter().zip(set) {
            row.slice_mut(ndarray::s![..d]).assign(&embeddings.row(i));
            row.slice_mut(ndarray::s![d..]).assign(&embeddings.row(g));
        }
        x
    };
    let targets = |set: &[(usize, usize)]| {
        Array2::from_shape_vec((set.len(), 4), set.iter().flat_map(|&(i, g)| relative_goal(pose(i), pose(g))).collect())
            .expect("four per pair")
    };
    let (xr, xq, yr, yq) = (features(&reference), features(&query), targets(&reference), targets(&query));
    let predicted = nearest_mean(xr.view(), yr.view(), xq.view(), config.neighbours);

    let r2 = r_squared(yq.view(), predicted.view());
    let rms = |p: &dyn Fn(usize) -> (f64, f64)| {
        let sq: f64 = (0..yq.nrows()).map(|k| (yq[[k, 0]] - p(k).0).powi(2) + (yq[[k, 1]] - p(k).1).powi(2)).sum();
        (sq / yq.nrows() as f64).sqrt()
    };
    let mean = yq.mean_axis(Axis(0)).expect("at least two queries");
    Ok(ReadoutReport {
        config: *config,
        r2_forward: r2[0],
        r2_left: r2[1],
        r2_heading: (r2[2] + r2[3]) / 2.0,
        rms_position_m: rms(&|k| (predicted[[k, 0]], predicted[[k, 1]])),
        rms_position_blind_m: rms(&|_| (mean[0], mean[1])),
    })
}

/// Per row of `queries`, the mean of the `k` rows of `targets` whose `references` rows are
/// nearest to it in Euclidean distance (ties to the earlier reference; `k` at most the
/// references' count, and at least 1).
///
/// # Panics
///
/// If there are no references, `targets` has another row count than `references`, or the
/// queries' width differs from the references'.
pub fn nearest_mean(
    references: ArrayView2<'_, f32>,
    targets: ArrayView2<'_, f64>,
    queries: ArrayView2<'_, f32>,
    k: usize,
) -> Array2<f64> {
    assert!(references.nrows() > 0, "nearest_mean needs at least one reference");
    assert_eq!(references.nrows(), targets.nrows(), "nearest_mean: one target row per reference");
    assert_eq!(references.ncols(), queries.ncols(), "nearest_mean: queries as wide as the references");
    let k = k.min(references.nrows()).max(1);
    let norms: Vec<f32> = references.rows().into_iter().map(|r| r.dot(&r)).collect();
    let mut out = Array2::<f64>::zeros((queries.nrows(), targets.ncols()));
    let mut order: Vec<(f32, usize)> = Vec::with_capacity(references.nrows());
    // Chunks of queries against all references: one matrix product each.
    for (chunk, mut rows) in queries.axis_chunks_iter(Axis(0), 256).zip(out.axis_chunks_iter_mut(Axis(0), 256)) {
        let dots = chunk.dot(&references.t());
        for (q, (dot, mut row)) in dots.rows().into_iter().zip(rows.rows_mut()).enumerate() {
            let own = chunk.row(q).dot(&chunk.row(q));
            order.clear();
            order.extend(dot.iter().zip(&norms).enumerate().map(|(r, (&p, &nr))| (own + nr - 2.0 * p, r)));
            order.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for &(_, r) in &order[..k] {
                row += &targets.row(r);
            }
            row /= k as f64;
        }
    }
    out
}

/// [`pose_readout`] on a processed dataset: its embeddings against its recorded poses, with the
/// goals drawn from its valid goals.
///
/// # Errors
///
/// [`Error::Shape`] naming `poses.npy` when the dataset has no poses, and [`pose_readout`]'s
/// errors.
pub fn pose_readout_dataset(ds: &ProcessedDataset, config: &ReadoutConfig) -> Result<ReadoutReport> {
    let poses = ds.poses.as_ref().ok_or_else(|| Error::shape("pose read-out poses.npy", "recorded poses", "none"))?;
    let goals: Vec<usize> = (0..ds.len()).filter(|&i| ds.valid_goal[i]).collect();
    pose_readout(ds.embeddings.view(), poses.view(), &goals, config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;
    use proptest::prelude::*;

    #[test]
    fn the_relative_goal_is_in_the_robots_frame() {
        let close = |a: [f64; 4], b: [f64; 4]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12);
        // Facing +y, a goal 1 m along +y is 1 m ahead; one along -x is 1 m to the left.
        let from = [1.0, 1.0, std::f64::consts::FRAC_PI_2];
        assert!(close(relative_goal(from, [1.0, 2.0, from[2]]), [1.0, 0.0, 1.0, 0.0]));
        assert!(close(relative_goal(from, [0.0, 1.0, 0.0]), [0.0, 1.0, 0.0, -1.0]), "turned right by 90 degrees");
    }

    #[test]
    fn the_summary_names_every_number() {
        let r = ReadoutReport {
            config: ReadoutConfig::default(),
            r2_forward: 0.3321,
            r2_left: 0.25,
            r2_heading: 0.831,
            rms_position_m: 0.4571,
            rms_position_blind_m: 0.5432,
        };
        assert_eq!(
            r.summary(),
            "R2 0.332 ahead, 0.250 to the left, 0.831 heading; position error 0.457 m rms (0.543 m knowing nothing)"
        );
    }

    #[test]
    fn r_squared_is_one_for_the_truth_zero_for_the_mean_and_negative_for_worse() {
        let t = array![[1.0, 5.0], [2.0, 5.0], [3.0, 5.0]];
        assert_eq!(r_squared(t.view(), t.view()), vec![1.0, 0.0]);
        let mean = array![[2.0, 5.0], [2.0, 5.0], [2.0, 5.0]];
        assert_eq!(r_squared(t.view(), mean.view())[0], 0.0);
        let flipped = array![[3.0, 5.0], [2.0, 5.0], [1.0, 5.0]];
        assert_eq!(r_squared(t.view(), flipped.view())[0], -3.0);
    }

    #[test]
    fn nearest_mean_averages_the_nearest_references_and_breaks_ties_to_the_earlier() {
        let refs = array![[0.0f32], [1.0], [1.0], [10.0]];
        let targets = array![[0.0], [1.0], [2.0], [3.0]];
        let queries = array![[0.9f32], [9.0]];
        let one = nearest_mean(refs.view(), targets.view(), queries.view(), 1);
        assert_eq!(one, array![[1.0], [3.0]], "the tie between references 1 and 2 goes to 1");
        // 9.0's second nearest is 1.0, twice: the earlier (target 1) joins 10.0's 3.
        let two = nearest_mean(refs.view(), targets.view(), queries.view(), 2);
        assert_eq!(two, array![[1.5], [2.0]]);
    }

    /// Poses 1 cm apart along a 4 m line, driven again every 400 records, facing +x; two-column
    /// embeddings: the position and a little noise (when `tell`), or noise only.
    fn line(n: usize, tell: bool) -> (Array2<f32>, Array2<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let at = |i: usize| (i % 400) as f32 * 0.01;
        let poses = Array2::from_shape_fn((n, 3), |(i, c)| if c == 0 { at(i) } else { 0.0 });
        let emb = Array2::from_shape_fn((n, 2), |(i, c)| match (c, tell) {
            (0, true) => at(i),
            (_, true) => rng.random_range(-0.05f32..0.05),
            _ => rng.random_range(-1.0f32..1.0),
        });
        (emb, poses)
    }

    #[test]
    fn features_that_hold_the_position_read_it_out_and_noise_does_not() {
        let config = ReadoutConfig { references: 4000, queries: 500, ..ReadoutConfig::default() };
        let all: Vec<usize> = (0..2000).collect();
        let (emb, poses) = line(2000, true);
        let told = pose_readout(emb.view(), poses.view(), &all, &config).unwrap();
        let (emb, poses) = line(2000, false);
        let blind = pose_readout(emb.view(), poses.view(), &all, &config).unwrap();
        assert!(told.r2_forward > 0.7, "{told:?}");
        assert!(blind.r2_forward < 0.2, "{blind:?}");
        assert!(told.rms_position_m < 0.5 * told.rms_position_blind_m, "{told:?}");
        // All on one line facing one way: nothing to the left, no turn, exactly predicted.
        assert_eq!((told.r2_left, told.r2_heading), (0.0, 0.0));
        // Deterministic.
        assert_eq!(pose_readout(emb.view(), poses.view(), &all, &config).unwrap(), blind);
    }

    #[test]
    fn bad_inputs_are_named() {
        let (emb, poses) = line(100, true);
        let all: Vec<usize> = (0..100).collect();
        let small = ReadoutConfig { references: 50, queries: 10, ..ReadoutConfig::default() };
        let err = |e: Error| e.to_string();
        let e = pose_readout(emb.view(), poses.slice(ndarray::s![..50, ..]), &all, &small).unwrap_err();
        assert!(err(e).contains("poses (rows)"));
        assert!(err(pose_readout(emb.view(), poses.view(), &[100], &small).unwrap_err()).contains("candidate"));
        assert!(err(pose_readout(emb.view(), poses.view(), &[], &small).unwrap_err()).contains("candidates"));
        let mut nan = emb.clone();
        nan[[3, 1]] = f32::NAN;
        assert!(matches!(pose_readout(nan.view(), poses.view(), &all, &small), Err(Error::NonFinite { .. })));
        // Frames 5 m apart: no pair within 1 m but a frame with itself, which is not drawn.
        let far = Array2::from_shape_fn((100, 3), |(i, c)| if c == 0 { i as f32 * 5.0 } else { 0.0 });
        let e = err(pose_readout(emb.view(), far.view(), &all, &small).unwrap_err());
        assert!(e.contains("within_m") && e.contains("pairs within reach"), "{e}");
        for bad in [
            ReadoutConfig { queries: 1, ..small },
            ReadoutConfig { neighbours: 0, ..small },
            ReadoutConfig { references: 5, neighbours: 6, ..small },
            ReadoutConfig { within_m: f64::NAN, ..small },
        ] {
            assert!(matches!(bad.validate(), Err(Error::InvalidConfig { .. })), "{bad:?}");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// With one neighbour, a query equal to a reference reads out that reference's target
        /// (the first of equal ones); any k reads out a mean that lies within the targets' range.
        #[test]
        fn nearest_mean_reads_out_an_exact_match_and_stays_in_range(
            quarters in proptest::collection::vec(-12i32..12, 2..40), pick in 0usize..40, k in 1usize..8,
        ) {
            // Quarters, whose squares and products are exact in f32, so equal values tie exactly.
            let refs: Vec<f32> = quarters.iter().map(|&q| q as f32 / 4.0).collect();
            let n = refs.len();
            let r = Array2::from_shape_vec((n, 1), refs.clone()).unwrap();
            let t = Array2::from_shape_fn((n, 1), |(i, _)| i as f64);
            let q = Array2::from_shape_vec((1, 1), vec![refs[pick % n]]).unwrap();
            let first = refs.iter().position(|&v| v == refs[pick % n]).unwrap() as f64;
            prop_assert_eq!(nearest_mean(r.view(), t.view(), q.view(), 1)[[0, 0]], first);
            let m = nearest_mean(r.view(), t.view(), q.view(), k)[[0, 0]];
            prop_assert!((0.0..=(n - 1) as f64).contains(&m));
        }
    }
}
