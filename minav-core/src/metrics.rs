//! Evaluation metrics: coverage entropy, success, false arrivals, completion time, STL and
//! Spearman rank correlation (the paper's evaluation, and FQE's ranking).

use std::collections::HashMap;

use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Equal-width bins over `[low, high]` for one variable. Values below `low` fall in the first bin
/// and values above `high` in the last, so every finite sample is counted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinSpec {
    /// Lower edge of the first bin.
    pub low: f64,
    /// Upper edge of the last bin.
    pub high: f64,
    /// Number of bins, at least 1.
    pub bins: usize,
}

impl BinSpec {
    /// Validated bins.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] unless `low < high`, both finite, and `bins >= 1`.
    pub fn new(low: f64, high: f64, bins: usize) -> Result<Self> {
        let b = Self { low, high, bins };
        b.validate()?;
        Ok(b)
    }

    fn validate(&self) -> Result<()> {
        if !(self.low.is_finite() && self.high.is_finite() && self.low < self.high) {
            return Err(Error::config("low/high", (self.low, self.high), "need finite low < high"));
        }
        if self.bins == 0 {
            return Err(Error::config("bins", self.bins, "must be >= 1"));
        }
        Ok(())
    }

    /// The bin holding `v`.
    pub fn bin(&self, v: f64) -> usize {
        let t = (v - self.low) / (self.high - self.low) * self.bins as f64;
        if t <= 0.0 { 0 } else { (t as usize).min(self.bins - 1) }
    }
}

/// The entropy of a histogram, with what it was measured against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EntropyReport {
    /// H = -sum p ln p over occupied bins, nats.
    pub entropy_nats: f64,
    /// ln B, B the total number of bins (the product over variables).
    pub max_entropy_nats: f64,
    /// H / ln B in [0, 1] (0 when B = 1).
    pub normalized: f64,
    /// Bins with at least one sample.
    pub occupied_bins: u64,
    /// B.
    pub total_bins: f64,
    /// Samples counted.
    pub samples: u64,
}

impl EntropyReport {
    /// The most [`normalized`](Self::normalized) can be with this many samples: N samples occupy
    /// at most min(N, B) bins, so H <= ln min(N, B) and H / ln B <= ln min(N, B) / ln B (0 when
    /// B = 1, where `normalized` is 0 too).
    ///
    /// A histogram near its limit is sample-limited: almost every sample sits in a bin of its
    /// own, and the entropy counts distinct bins rather than how evenly the space is covered, so
    /// samples that change slowly (pink noise, a robot held at a wall) score lower than
    /// independent ones whatever they cover. The joint state-action histogram of an hour's
    /// recording is one: 18,000 samples over 4.8 million bins reach at most 0.637.
    pub fn sample_limit(&self) -> f64 {
        if self.max_entropy_nats <= 0.0 {
            return 0.0;
        }
        ((self.samples as f64).min(self.total_bins).ln() / self.max_entropy_nats).min(1.0)
    }
}

/// The normalised entropy of the joint histogram of the columns of `samples` (one row per
/// sample, one column per variable, `bins[j]` for column j).
///
/// # Errors
///
/// [`Error::Shape`] if `bins.len()` differs from the column count or there are no samples;
/// [`Error::InvalidConfig`] for bad bins; [`Error::NonFinite`] for a NaN or infinite sample.
pub fn histogram_entropy(samples: ArrayView2<'_, f64>, bins: &[BinSpec]) -> Result<EntropyReport> {
    let (n, k) = samples.dim();
    if bins.len() != k || k == 0 {
        return Err(Error::shape("histogram bins", format!("one BinSpec per column ({k})"), bins.len()));
    }
    if n == 0 {
        return Err(Error::shape("histogram samples", "at least one row", 0));
    }
    for b in bins {
        b.validate()?;
    }
    let mut counts: HashMap<Vec<usize>, u64> = HashMap::new();
    for (r, row) in samples.rows().into_iter().enumerate() {
        let mut key = Vec::with_capacity(k);
        for (j, (&v, b)) in row.iter().zip(bins).enumerate() {
            if !v.is_finite() {
                return Err(Error::NonFinite { what: "histogram samples".into(), index: r * k + j });
            }
            key.push(b.bin(v));
        }
        *counts.entry(key).or_insert(0) += 1;
    }
    let total = n as f64;
    // Summed in a fixed order (the map's iteration order differs between processes), so the
    // same samples give the same bits.
    let mut sorted: Vec<u64> = counts.values().copied().collect();
    sorted.sort_unstable();
    let entropy: f64 = sorted
        .iter()
        .map(|&c| {
            let p = c as f64 / total;
            -p * p.ln()
        })
        .sum();
    let total_bins: f64 = bins.iter().map(|b| b.bins as f64).product();
    let max = total_bins.ln();
    Ok(EntropyReport {
        entropy_nats: entropy,
        max_entropy_nats: max,
        normalized: if max > 0.0 { entropy / max } else { 0.0 },
        occupied_bins: counts.len() as u64,
        total_bins,
        samples: n as u64,
    })
}

/// One evaluation episode, as the metrics see it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// S_i: the agent declared arrival within the success radius of the goal.
    pub success: bool,
    /// The agent declared arrival (S >= delta_done), near the goal or not.
    pub declared_arrival: bool,
    /// T_i: completion time, seconds, already capped at the time limit on failure
    /// (see [`completion_time_s`]).
    pub time_s: f64,
    /// T*_i: the shortest-path length divided by the robot's top speed, seconds.
    pub shortest_time_s: f64,
}

/// T_i: `steps / action_rate_hz` on success, the limit `limit_steps / action_rate_hz` on failure.
pub fn completion_time_s(steps: u64, success: bool, limit_steps: u64, action_rate_hz: f64) -> f64 {
    let s = if success { steps.min(limit_steps) } else { limit_steps };
    s as f64 / action_rate_hz
}

/// The success rate (1/N) sum S_i; 0 for no episodes.
pub fn success_rate(episodes: &[EpisodeOutcome]) -> f64 {
    mean(episodes.iter().map(|e| f64::from(u8::from(e.success))))
}

/// The false-arrival rate: the fraction of episodes where the agent declared arrival away from
/// the goal; 0 for no episodes.
pub fn false_arrival_rate(episodes: &[EpisodeOutcome]) -> f64 {
    mean(episodes.iter().map(|e| f64::from(u8::from(e.declared_arrival && !e.success))))
}

/// The mean completion time (1/N) sum T_i, seconds; 0 for no episodes.
pub fn mean_time_s(episodes: &[EpisodeOutcome]) -> f64 {
    mean(episodes.iter().map(|e| e.time_s))
}

/// STL, success weighted by time: (1/N) sum_i S_i T*_i / max(T_i, T*_i).
///
/// minav's definition: the source names the metric without a formula; this is the SCT metric
/// of Yokoyama et al. (2021) with T*_i = shortest-path length / top speed. 0 for no episodes.
pub fn stl(episodes: &[EpisodeOutcome]) -> f64 {
    mean(episodes.iter().map(|e| {
        if !e.success {
            return 0.0;
        }
        let denom = e.time_s.max(e.shortest_time_s);
        if denom > 0.0 { e.shortest_time_s / denom } else { 1.0 }
    }))
}

fn mean(it: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { s / n as f64 }
}

/// How far and how fast a recording travelled ([`travel`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Travel {
    /// Records apart that the displacement is measured over.
    pub lag: usize,
    /// Pairs of records `lag` apart within one episode.
    pub pairs: usize,
    /// Median straight-line distance between the two poses of a pair, metres.
    pub median_m: f64,
    /// Mean of that distance, metres.
    pub mean_m: f64,
    /// The path's length (each step's straight-line length, within episodes) over the time it
    /// took, m/s; a step with no elapsed time (a repeated or earlier timestamp) adds neither.
    pub speed_m_s: f64,
}

/// How far a recording's robot got in `lag` records, and how fast it drove: the straight-line
/// distance between the positions `lag` records apart within each episode (`episode_starts`,
/// the index of each episode's first record, the first 0), and the mean speed. Exploration
/// that drives fast but back and forth (white noise) shows a high speed and a short
/// displacement; noise that holds its direction (pink) a long one.
///
/// # Errors
///
/// [`Error::Shape`] if `timestamps` is not one per position or `episode_starts` does not start
/// at 0 and increase within the positions; [`Error::NonFinite`] for a position or timestamp that
/// is not finite; [`Error::InvalidConfig`] for `lag` 0, or a lag no episode is longer than.
pub fn travel(positions: &[[f64; 2]], timestamps: &[f64], episode_starts: &[usize], lag: usize) -> Result<Travel> {
    let n = positions.len();
    if timestamps.len() != n {
        return Err(Error::shape("travel timestamps", n, timestamps.len()));
    }
    let ordered = episode_starts.first() == Some(&0)
        && episode_starts.windows(2).all(|w| w[0] < w[1])
        && episode_starts.last().is_some_and(|&l| l < n);
    if !ordered {
        return Err(Error::shape(
            "travel episode_starts",
            format!("0, then increasing below {n}"),
            format!("{episode_starts:?}"),
        ));
    }
    if let Some(index) = positions.iter().position(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(Error::NonFinite { what: "travel positions".into(), index });
    }
    if let Some(index) = timestamps.iter().position(|t| !t.is_finite()) {
        return Err(Error::NonFinite { what: "travel timestamps".into(), index });
    }
    if lag == 0 {
        return Err(Error::config("lag", lag, "must be >= 1"));
    }
    let distance = |a: usize, b: usize| (positions[b][0] - positions[a][0]).hypot(positions[b][1] - positions[a][1]);
    let ends = episode_starts.iter().skip(1).copied().chain([n]);
    let (mut displacement, mut path, mut time) = (Vec::new(), 0.0, 0.0);
    for (start, end) in episode_starts.iter().copied().zip(ends) {
        displacement.extend((start..end.saturating_sub(lag)).map(|i| distance(i, i + lag)));
        for i in start + 1..end {
            let dt = timestamps[i] - timestamps[i - 1];
            if dt > 0.0 {
                path += distance(i - 1, i);
                time += dt;
            }
        }
    }
    if displacement.is_empty() {
        return Err(Error::config("lag", lag, format!("no episode is longer than {lag} records")));
    }
    displacement.sort_by(f64::total_cmp);
    let k = displacement.len();
    let median = if k % 2 == 1 { displacement[k / 2] } else { 0.5 * (displacement[k / 2 - 1] + displacement[k / 2]) };
    Ok(Travel {
        lag,
        pairs: k,
        median_m: median,
        mean_m: mean(displacement.iter().copied()),
        speed_m_s: if time > 0.0 { path / time } else { 0.0 },
    })
}

/// Ranks from 1, ties given the average of the ranks they span (scipy's `rankdata(method="average")`).
pub fn average_ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; values.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && values[order[j + 1]] == values[order[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &o in &order[i..=j] {
            ranks[o] = avg;
        }
        i = j + 1;
    }
    ranks
}

/// Spearman's rank correlation: the Pearson correlation of average ranks.
///
/// Returns `None` where it is undefined: fewer than two pairs, or one series constant
/// (scipy returns NaN there).
///
/// # Errors
///
/// [`Error::Shape`] if the lengths differ; [`Error::NonFinite`] for NaN or infinite values.
pub fn spearman(x: &[f64], y: &[f64]) -> Result<Option<f64>> {
    if x.len() != y.len() {
        return Err(Error::shape("spearman y", x.len(), y.len()));
    }
    for (what, v) in [("spearman x", x), ("spearman y", y)] {
        if let Some(index) = v.iter().position(|a| !a.is_finite()) {
            return Err(Error::NonFinite { what: what.into(), index });
        }
    }
    if x.len() < 2 {
        return Ok(None);
    }
    let (rx, ry) = (average_ranks(x), average_ranks(y));
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        return Ok(None);
    }
    Ok(Some((sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0)))
}
/// Normalised coverage entropies of an exploration: of the visited states (x, y, yaw), the
/// executed actions (v_x, v_y, omega_z), and the joint state-action histogram. How evenly a
/// recording covers its world and its action box, and what [`recording_coverage`] measures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// State bins per metre in x and y.
    pub bins_per_m: f64,
    /// Over (x, y, yaw): `bins_per_m` bins per metre in x and y over the world's extent,
    /// [`COVERAGE_YAW_BINS`] in yaw.
    pub state: EntropyReport,
    /// Over (v_x, v_y, omega_z): [`COVERAGE_ACTION_BINS`] bins each over [-1, 1].
    pub action: EntropyReport,
    /// Over the six together.
    pub joint: EntropyReport,
}

/// State bins per metre in x and y that coverage is reported with by default.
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
    /// sample limit ([`EntropyReport::sample_limit`]) of any histogram with more bins than
    /// samples, which it cannot exceed: the joint one of an hour's recording reaches at most
    /// 0.637.
    pub fn summary(&self) -> String {
        let one = |name: &str, r: &EntropyReport| {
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

/// The [`Coverage`] of the recording in `recording`, made in a world `extent_m` (width,
/// height) metres from the origin, with `bins_per_m` state bins per metre
/// ([`COVERAGE_BINS_PER_M`] is the reports' default). Where a record carries the true pose
/// beside its odometry (a drifting simulator), the state is the true pose: coverage measures
/// where the robot went, not where its odometry says it went.
///
/// # Errors
///
/// The recording's read errors; [`Error::Inconsistent`] for a record without a pose or a
/// recording without records; [`histogram_entropy`]'s for bad bins or a non-finite value.
pub fn recording_coverage(recording: &std::path::Path, extent_m: (f64, f64), bins_per_m: f64) -> Result<Coverage> {
    let inconsistent = |reason: &str| Error::Inconsistent {
        path: recording.to_path_buf(),
        field: "pose".into(),
        reason: format!("{reason}: coverage is measured over the recorded poses"),
    };
    let mut rows = Vec::new();
    for record in crate::recording::RecordingReader::open(recording)?.records() {
        let r = record?;
        let Some(p) = r.true_pose.or(r.pose) else { return Err(inconsistent("a record without a pose")) };
        let a = r.executed.to_array();
        rows.extend([p.x, p.y, p.yaw, f64::from(a[0]), f64::from(a[1]), f64::from(a[2])]);
    }
    let n = rows.len() / 6;
    if n == 0 {
        return Err(inconsistent("no records"));
    }
    let all =
        ndarray::Array2::from_shape_vec((n, 6), rows).map_err(|e| Error::shape("coverage samples", "(n, 6)", e))?;
    let pi = std::f64::consts::PI;
    let cells = |extent: f64| (extent * bins_per_m).ceil().max(1.0) as usize;
    let bins = [
        BinSpec::new(0.0, extent_m.0, cells(extent_m.0))?,
        BinSpec::new(0.0, extent_m.1, cells(extent_m.1))?,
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

/// How far a recording's poses lie from the truth ([`trajectory_errors`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryError {
    /// Records compared (those that carry a true pose).
    pub records: usize,
    /// Root mean square of the position error, metres, in the frames as they are.
    pub rms_m: f64,
    /// The same after the rigid motion (rotation and translation) that best lays the poses
    /// onto the truth: the map's own error, not where it was anchored. A map rotated about its
    /// start is as good to navigate by, since every view is placed in it.
    pub aligned_rms_m: f64,
}

/// How far each of `poses` (each `[N, 3]`, one row per record of the recording in `recording`,
/// in recorded order: the recorded poses, a correction of them) lies from the true poses the
/// recording keeps beside its odometry, over the records that carry a true pose, in the order
/// given; `None` when no record carries one (a robot's recording). The recording is read once.
///
/// # Errors
///
/// The recording's read errors; [`Error::Shape`] when one of `poses` has another number of
/// rows than the recording has records.
pub fn trajectory_errors(
    recording: &std::path::Path,
    poses: &[ArrayView2<'_, f32>],
) -> Result<Option<Vec<TrajectoryError>>> {
    let mut truth = Vec::new();
    for record in crate::recording::RecordingReader::open(recording)?.records() {
        truth.push(record?.true_pose.map(|t| [t.x, t.y]));
    }
    if let Some(p) = poses.iter().find(|p| p.nrows() != truth.len()) {
        let expected = format!("{} rows, one per record", truth.len());
        return Err(Error::shape("trajectory error poses", expected, p.nrows()));
    }
    let known: Vec<(usize, [f64; 2])> = truth.iter().enumerate().filter_map(|(i, t)| Some((i, (*t)?))).collect();
    if known.is_empty() {
        return Ok(None);
    }
    let true_positions: Vec<[f64; 2]> = known.iter().map(|(_, t)| *t).collect();
    let errors = poses
        .iter()
        .map(|p| {
            let estimates: Vec<[f64; 2]> =
                known.iter().map(|&(i, _)| [f64::from(p[[i, 0]]), f64::from(p[[i, 1]])]).collect();
            let (rms_m, aligned_rms_m) = position_errors(&estimates, &true_positions);
            TrajectoryError { records: known.len(), rms_m, aligned_rms_m }
        })
        .collect();
    Ok(Some(errors))
}

/// The root mean square distance between `estimates` and `truth` (paired in order, metres):
/// as they are, and after the rotation and translation that best lays the estimates onto the
/// truth (the 2-D Kabsch solution).
///
/// ```
/// use minav_core::metrics::position_errors;
///
/// let truth = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
/// // The same points turned a quarter about the origin and moved 2 m along x.
/// let moved = [[2.0, 0.0], [2.0, 1.0], [1.0, 1.0]];
/// let (raw, aligned) = position_errors(&moved, &truth);
/// assert!(raw > 1.0 && aligned < 1e-12);
/// ```
///
/// # Panics
///
/// If the two have different lengths.
pub fn position_errors(estimates: &[[f64; 2]], truth: &[[f64; 2]]) -> (f64, f64) {
    assert_eq!(estimates.len(), truth.len(), "position_errors: one estimate per true position");
    let n = truth.len().max(1) as f64;
    let mean = |v: &[[f64; 2]]| {
        let (x, y) = v.iter().fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
        [x / n, y / n]
    };
    let (ce, ct) = (mean(estimates), mean(truth));
    let (mut dot, mut cross) = (0.0, 0.0);
    for (e, t) in estimates.iter().zip(truth) {
        let (a, b) = ([e[0] - ce[0], e[1] - ce[1]], [t[0] - ct[0], t[1] - ct[1]]);
        dot += a[0] * b[0] + a[1] * b[1];
        cross += a[0] * b[1] - a[1] * b[0];
    }
    let (s, c) = cross.atan2(dot).sin_cos();
    let rms = |f: &dyn Fn(&[f64; 2]) -> [f64; 2]| {
        let sq: f64 = estimates
            .iter()
            .zip(truth)
            .map(|(e, t)| {
                let q = f(e);
                (q[0] - t[0]).powi(2) + (q[1] - t[1]).powi(2)
            })
            .sum();
        (sq / n).sqrt()
    };
    let aligned = |e: &[f64; 2]| {
        let a = [e[0] - ce[0], e[1] - ce[1]];
        [c * a[0] - s * a[1] + ct[0], s * a[0] + c * a[1] + ct[1]]
    };
    (rms(&|e| *e), rms(&aligned))
}
