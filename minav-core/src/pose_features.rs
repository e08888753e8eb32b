//! Pose features: a fixed embedding of a planar pose `(x, y, yaw)` whose cosine similarity falls
//! with distance and heading difference, for a critic that learns on the recorded poses while
//! the actor sees only images (`minav_rl::TrainConfig::pose_critic`), for an encoder that reads
//! poses out of images ([`localize`](crate::localize)),
//! and for diagnostics that replace image features by ground truth.
//!
//! `frequencies` random 2-D frequencies `k ~ N(0, sigma^2 I)` (rad/m), drawn from `seed`, give
//! `cos(k . p)` and `sin(k . p)` scaled so that the position part has norm 1 (random Fourier
//! features of a Gaussian kernel); the heading adds `sqrt(heading_weight) (cos yaw, sin yaw)`.
//! The cosine of two such vectors is about `(exp(-sigma^2 |dp|^2 / 2) + w cos(dyaw)) / (1 + w)`.
//! With `position_inputs`, `x` and `y` are appended at a scale (1e-4) too small to change any
//! cosine; an agent's per-dimension normaliser makes them unit-variance inputs, so its networks
//! see the position linearly too.

use crate::{Error, Pose2, Result};
use ndarray::{Array2, ArrayView2};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// How poses become feature vectors. The defaults put the position part's cosine at 0.8 about
/// 0.3 m away (sigma 2.2 rad/m), with headings weighted half as much as positions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseFeatureConfig {
    /// Random frequencies; the features have `2 * frequencies + 2` values (plus 2 with
    /// `position_inputs`). Default 16.
    pub frequencies: usize,
    /// Standard deviation of the frequencies, rad/m: larger tells nearer poses apart. Default 2.2.
    pub sigma_rad_per_m: f64,
    /// Weight of the heading against the position in the cosine. Default 0.5.
    pub heading_weight: f64,
    /// Append `1e-4 x` and `1e-4 y`. Default false.
    pub position_inputs: bool,
    /// Seed of the frequencies. Default 0.
    pub seed: u64,
}

impl Default for PoseFeatureConfig {
    fn default() -> Self {
        Self { frequencies: 16, sigma_rad_per_m: 2.2, heading_weight: 0.5, position_inputs: false, seed: 0 }
    }
}

impl PoseFeatureConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.frequencies == 0 {
            return Err(Error::config("frequencies", self.frequencies, "must be >= 1"));
        }
        if !(self.sigma_rad_per_m.is_finite() && self.sigma_rad_per_m > 0.0) {
            return Err(Error::config("sigma_rad_per_m", self.sigma_rad_per_m, "must be finite and > 0"));
        }
        if !(self.heading_weight.is_finite() && self.heading_weight >= 0.0) {
            return Err(Error::config("heading_weight", self.heading_weight, "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// The drawn frequencies of a [`PoseFeatureConfig`].
#[derive(Debug, Clone, PartialEq)]
pub struct PoseFeatures {
    k: Vec<(f64, f64)>,
    heading_weight: f64,
    position_inputs: bool,
}

impl PoseFeatures {
    /// Draws the frequencies.
    ///
    /// # Errors
    ///
    /// As [`PoseFeatureConfig::validate`].
    pub fn new(config: &PoseFeatureConfig) -> Result<Self> {
        config.validate()?;
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let sigma = config.sigma_rad_per_m;
        let k = (0..config.frequencies).map(|_| (sigma * n(), sigma * n())).collect();
        Ok(Self { k, heading_weight: config.heading_weight, position_inputs: config.position_inputs })
    }

    /// The feature dimension.
    pub fn dim(&self) -> usize {
        2 * self.k.len() + 2 + if self.position_inputs { 2 } else { 0 }
    }

    /// The features of one pose ([`dim`](Self::dim) values).
    pub fn of(&self, p: &Pose2) -> Vec<f32> {
        let scale = 1.0 / (self.k.len() as f64).sqrt();
        let mut v = Vec::with_capacity(self.dim());
        for (kx, ky) in &self.k {
            let phase = kx * p.x + ky * p.y;
            v.extend([(scale * phase.cos()) as f32, (scale * phase.sin()) as f32]);
        }
        let h = self.heading_weight.sqrt();
        v.extend([(h * p.yaw.cos()) as f32, (h * p.yaw.sin()) as f32]);
        if self.position_inputs {
            v.extend([(1e-4 * p.x) as f32, (1e-4 * p.y) as f32]);
        }
        v
    }

    /// The features of every row `[x, y, yaw]` of `poses` (a processed dataset's `poses.npy`).
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] unless `poses` has 3 columns; [`Error::NonFinite`] naming the first
    /// non-finite value.
    pub fn embed(&self, poses: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        if poses.ncols() != 3 {
            return Err(Error::shape("poses", "[N, 3] (x, y, yaw)", format!("{:?}", poses.dim())));
        }
        if let Some(index) = poses.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "poses".into(), index });
        }
        let poses: Vec<Pose2> = poses
            .rows()
            .into_iter()
            .map(|row| Pose2 { x: f64::from(row[0]), y: f64::from(row[1]), yaw: f64::from(row[2]) })
            .collect();
        Ok(self.of_each(&poses))
    }

    /// The features of every pose, one row each.
    pub fn of_each(&self, poses: &[Pose2]) -> Array2<f32> {
        let mut out = Array2::zeros((poses.len(), self.dim()));
        for (mut row, p) in out.rows_mut().into_iter().zip(poses) {
            row.assign(&ndarray::ArrayView1::from(&self.of(p)));
        }
        out
    }
}
