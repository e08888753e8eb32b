//! How well an encoder's similarity tells places apart: the arrival test's hits and misses
//! measured against recorded poses, with no training.
//!
//! The sparse reward and the arrival test declare a goal reached when the cosine similarity of
//! the embeddings reaches `delta_done` ([`crate::reward`]). That is only as good as the features:
//! if a view 3 m away looks like the goal, a policy learns to drive there and declares a false
//! arrival; if views 20 cm from the goal do not reach the threshold, it never declares arrival
//! at all. [`alias_probe`] measures both on a dataset with poses (every simulator recording has
//! them): it takes seeded goal frames and compares each with every frame of the dataset.
//!
//! The probe compares single frames; the arrival test averages the cosine over the frame stack,
//! which for a robot at rest is the same number.

use ndarray::ArrayView2;
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use rand::seq::index::sample;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::processed::ProcessedDataset;
use crate::reward::cosine;
use crate::types::wrap_angle;

/// What [`alias_probe`] counts, and where.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AliasProbeConfig {
    /// Goal frames drawn (without replacement) from the candidates. Default 200.
    pub goals: usize,
    /// Seed of the draw. Default 1.
    pub seed: u64,
    /// The similarity at which arrival is declared (the reward's `delta_done`). Default 0.8.
    pub threshold: f32,
    /// A frame this near the goal (metres) ... Default 0.5, the evaluation's success radius.
    pub near_m: f64,
    /// ... and facing within this of the goal's heading (radians) should match. Default 0.3.
    pub near_rad: f64,
    /// A frame farther than this from the goal (metres) must not match. Default 1.0.
    pub far_m: f64,
    /// The similarity profile counts frames facing within this of the goal's heading (radians).
    /// Default pi/4.
    pub profile_rad: f64,
    /// Width of the profile's distance bins, metres. Default 0.5.
    pub profile_bin_m: f64,
    /// Number of profile bins (the last also holds everything beyond). Default 12 (to 6 m).
    pub profile_bins: usize,
}

impl Default for AliasProbeConfig {
    fn default() -> Self {
        Self {
            goals: 200,
            seed: 1,
            threshold: 0.8,
            near_m: 0.5,
            near_rad: 0.3,
            far_m: 1.0,
            profile_rad: std::f64::consts::FRAC_PI_4,
            profile_bin_m: 0.5,
            profile_bins: 12,
        }
    }
}

impl AliasProbeConfig {
    /// Checks the fields.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.goals == 0 {
            return Err(Error::config("goals", self.goals, "must be at least 1"));
        }
        if !(self.threshold > -1.0 && self.threshold <= 1.0) {
            return Err(Error::config("threshold", self.threshold, "must be in (-1, 1]"));
        }
        for (field, v) in [("near_m", self.near_m), ("near_rad", self.near_rad), ("profile_rad", self.profile_rad)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::config(field, v, "must be finite and non-negative"));
            }
        }
        if !(self.far_m.is_finite() && self.far_m >= self.near_m) {
            return Err(Error::config("far_m", self.far_m, "must be finite and at least near_m"));
        }
        if !(self.profile_bin_m.is_finite() && self.profile_bin_m > 0.0) {
            return Err(Error::config("profile_bin_m", self.profile_bin_m, "must be finite and positive"));
        }
        if self.profile_bins == 0 {
            return Err(Error::config("profile_bins", self.profile_bins, "must be at least 1"));
        }
        Ok(())
    }
}

/// One distance bin of the similarity profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProfileBin {
    /// Lower edge, metres.
    pub from_m: f64,
    /// Upper edge, metres (infinite for the last bin).
    pub to_m: f64,
    /// (goal, frame) pairs in the bin.
    pub pairs: u64,
    /// Their mean cosine similarity (0 when empty).
    pub mean_similarity: f64,
    /// The fraction of them at or above the threshold (0 when empty).
    pub match_rate: f64,
}

/// What [`alias_probe`] found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AliasReport {
    /// Goals compared.
    pub goals: usize,
    /// Frames each goal was compared with.
    pub frames: usize,
    /// Of the frames near a goal (within `near_m` and `near_rad`, the goal frame itself left
    /// out), the fraction whose similarity reaches the threshold: how often arriving is seen.
    pub near_match_rate: f64,
    /// Near (goal, frame) pairs counted.
    pub near_pairs: u64,
    /// Of the frames farther than `far_m` from a goal, the fraction whose similarity reaches the
    /// threshold: the false arrivals waiting to be found.
    pub far_match_rate: f64,
    /// Far (goal, frame) pairs counted.
    pub far_pairs: u64,
    /// The fraction of goals with at least one far frame at or above the threshold.
    pub aliased_goal_rate: f64,
    /// Of all frames at or above the threshold (the goal frame left out), the fraction within
    /// `near_m` of the goal, whatever their heading: the precision of a declared arrival
    /// (`None` when nothing matched).
    pub match_precision: Option<f64>,
    /// Mean similarity and match rate by distance, for frames facing within `profile_rad` of the
    /// goal's heading.
    pub profile: Vec<ProfileBin>,
}

/// Compares `config.goals` seeded goal frames, drawn from `candidates` (row indices, e.g. the
/// dataset's valid goals), with every row of `embeddings`, and counts the arrival test's hits by
/// the distance between the recorded poses (`poses`: one `x, y, yaw` row per embedding).
///
/// Deterministic: the same inputs and seed give the same report.
///
/// # Errors
///
/// [`Error::Shape`] if the row counts differ, `poses` is not three wide or a candidate is out of
/// range; [`Error::NonFinite`] for a NaN or infinite embedding or pose;
/// [`Error::InvalidConfig`] for a bad config or no candidates.
pub fn alias_probe(
    embeddings: ArrayView2<'_, f32>,
    poses: ArrayView2<'_, f32>,
    candidates: &[usize],
    config: &AliasProbeConfig,
) -> Result<AliasReport> {
    config.validate()?;
    check_probe_inputs("alias probe", embeddings, poses, candidates)?;
    let n = embeddings.nrows();
    let rows = embeddings.as_standard_layout();
    let row = |i: usize| rows.row(i).to_slice().expect("standard layout");
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut goals: Vec<usize> = sample(&mut rng, candidates.len(), config.goals.min(candidates.len()))
        .into_iter()
        .map(|i| candidates[i])
        .collect();
    goals.sort_unstable();

    let bins = config.profile_bins;
    let (mut bin_pairs, mut bin_sum, mut bin_hits) = (vec![0u64; bins], vec![0.0f64; bins], vec![0u64; bins]);
    let (mut near_pairs, mut near_hits, mut far_pairs, mut far_hits) = (0u64, 0u64, 0u64, 0u64);
    let (mut hits, mut hits_near, mut aliased) = (0u64, 0u64, 0usize);
    for &g in &goals {
        let goal = row(g);
        let (gx, gy, gyaw) = (f64::from(poses[[g, 0]]), f64::from(poses[[g, 1]]), f64::from(poses[[g, 2]]));
        let mut goal_aliased = false;
        for i in (0..n).filter(|&i| i != g) {
            // The arrival test's own similarity, compared as it compares it.
            let similarity = cosine(goal, row(i));
            let hit = similarity >= config.threshold;
            let s = f64::from(similarity);
            let dist = (f64::from(poses[[i, 0]]) - gx).hypot(f64::from(poses[[i, 1]]) - gy);
            let turn = wrap_angle(f64::from(poses[[i, 2]]) - gyaw).abs();
            if hit {
                hits += 1;
                hits_near += u64::from(dist <= config.near_m);
            }
            if dist <= config.near_m && turn <= config.near_rad {
                near_pairs += 1;
                near_hits += u64::from(hit);
            }
            if dist > config.far_m {
                far_pairs += 1;
                far_hits += u64::from(hit);
                goal_aliased |= hit;
            }
            if turn <= config.profile_rad {
                let b = ((dist / config.profile_bin_m) as usize).min(bins - 1);
                bin_pairs[b] += 1;
                bin_sum[b] += s;
                bin_hits[b] += u64::from(hit);
            }
        }
        aliased += usize::from(goal_aliased);
    }
    let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let profile = (0..bins)
        .map(|b| ProfileBin {
            from_m: b as f64 * config.profile_bin_m,
            to_m: if b + 1 == bins { f64::INFINITY } else { (b + 1) as f64 * config.profile_bin_m },
            pairs: bin_pairs[b],
            mean_similarity: if bin_pairs[b] == 0 { 0.0 } else { bin_sum[b] / bin_pairs[b] as f64 },
            match_rate: ratio(bin_hits[b], bin_pairs[b]),
        })
        .collect();
    Ok(AliasReport {
        goals: goals.len(),
        frames: n,
        near_match_rate: ratio(near_hits, near_pairs),
        near_pairs,
        far_match_rate: ratio(far_hits, far_pairs),
        far_pairs,
        aliased_goal_rate: aliased as f64 / goals.len() as f64,
        match_precision: (hits > 0).then(|| ratio(hits_near, hits)),
        profile,
    })
}

/// The checks every probe of embeddings against recorded poses makes, its errors named after
/// `probe`: one pose row per embedding, three wide; candidates that exist; finite numbers.
pub(crate) fn check_probe_inputs(
    probe: &str,
    embeddings: ArrayView2<'_, f32>,
    poses: ArrayView2<'_, f32>,
    candidates: &[usize],
) -> Result<()> {
    let n = embeddings.nrows();
    if poses.nrows() != n {
        return Err(Error::shape(format!("{probe} poses (rows)"), n, poses.nrows()));
    }
    if poses.ncols() != 3 {
        return Err(Error::shape(format!("{probe} poses (columns: x, y, yaw)"), 3, poses.ncols()));
    }
    if candidates.is_empty() {
        return Err(Error::config("candidates", 0, "need at least one goal frame"));
    }
    if let Some(&bad) = candidates.iter().find(|&&c| c >= n) {
        return Err(Error::shape(format!("{probe} candidate row"), format!("< {n}"), bad));
    }
    for (what, rows) in [("embeddings", embeddings), ("poses", poses)] {
        if let Some(index) = rows.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: format!("{probe} {what}"), index });
        }
    }
    Ok(())
}

/// [`alias_probe`] on a processed dataset: its embeddings against its recorded poses, with goal
/// frames drawn from its valid goals.
///
/// # Errors
///
/// [`Error::Shape`] naming `poses.npy` when the dataset has no poses, and [`alias_probe`]'s
/// errors.
pub fn alias_probe_dataset(ds: &ProcessedDataset, config: &AliasProbeConfig) -> Result<AliasReport> {
    let poses = ds.poses.as_ref().ok_or_else(|| Error::shape("alias probe poses.npy", "recorded poses", "none"))?;
    let goals: Vec<usize> = (0..ds.len()).filter(|&i| ds.valid_goal[i]).collect();
    alias_probe(ds.embeddings.view(), poses.view(), &goals, config)
}
