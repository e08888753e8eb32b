//! # minav-noise
//!
//! Exploration noise for minav: the robot collects its whole dataset by executing noise, so the
//! noise decides what the dataset covers. The method's default is **pink uniform** noise:
//! Gaussian 1/f noise made in the frequency domain, normalised by its exact marginal standard
//! deviation and mapped through the normal CDF so that every dimension is uniform on its
//! range while the temporal correlation is kept.
//!
//! - [`ColoredNoise`] with [`ColoredNoiseConfig`]: any exponent beta >= 0, a low-frequency
//!   cutoff, Gaussian or uniform [`Marginal`]s, one [`DimRange`] per dimension. Presets:
//!   [`ColoredNoiseConfig::pink_uniform`] (the default), `pink_gaussian`, `white_uniform`,
//!   `white_gaussian`.
//! - [`OrnsteinUhlenbeck`], the DDPG baseline, with its effective amplitude documented.
//! - [`NoiseKind`]: the five kinds by name (`pink-uniform`, ...), for command lines and configs.
//! - [`spectrum`]: the mathematics as plain functions.
//!
//! ## Example: explore with a narrower yaw rate than forward speed
//!
//! ```
//! use minav_core::NoiseProcess;
//! use minav_noise::{ColoredNoise, ColoredNoiseConfig, DimRange};
//! use rand::SeedableRng;
//!
//! let ranges = vec![
//!     DimRange { low: -1.0, high: 1.0 },  // vx
//!     DimRange { low: -0.5, high: 0.5 },  // vy
//!     DimRange { low: -0.3, high: 0.3 },  // wz
//! ];
//! let mut noise: Box<dyn NoiseProcess> = Box::new(ColoredNoise::new(ColoredNoiseConfig::pink_uniform(ranges, 2048))?);
//! let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(7);
//! noise.reset(&mut rng)?;
//! let mut a = [0f32; 3];
//! for _ in 0..5000 {
//!     noise.sample(&mut rng, &mut a)?; // past 2048 steps a fresh sequence starts
//!     assert!(a[2].abs() <= 0.3);
//! }
//! # Ok::<(), minav_core::Error>(())
//! ```
//!
//! ## Swapping in your own noise
//!
//! Implement [`minav_core::NoiseProcess`] (three methods) and pass it wherever a
//! `&mut dyn NoiseProcess` is taken; `minav_core::testing::check_noise` checks it against the
//! same contract the built-in processes pass.
//!
//! ## Errors
//!
//! Every failure here is a configuration or shape error, reported as [`minav_core::Error`]
//! (`InvalidConfig` naming the field, or `Shape`); the crate has no error type of its own.

mod colored;
mod ou;
pub mod spectrum;

use std::fmt;
use std::str::FromStr;

pub use colored::{ColoredNoise, ColoredNoiseConfig, DimRange, Marginal, UNIFORM_STD, map_marginal};
use minav_core::{Error, NoiseProcess, Result};
pub use ou::{OrnsteinUhlenbeck, OrnsteinUhlenbeckConfig};
use serde::{Deserialize, Serialize};

/// The built-in noise kinds, by the names the examples and configs use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseKind {
    /// Pink (1/f), uniform marginals: the method's default.
    #[default]
    PinkUniform,
    /// Pink, Gaussian marginals (sigma 1/sqrt 3 of the half-width, clipped).
    PinkGaussian,
    /// White, uniform marginals.
    WhiteUniform,
    /// White, Gaussian marginals (sigma 1/sqrt 3 of the half-width, clipped).
    WhiteGaussian,
    /// Ornstein-Uhlenbeck with its usual defaults.
    Ou,
}

impl NoiseKind {
    /// Every kind, in the order the ablation reports them.
    pub const ALL: [NoiseKind; 5] = [
        NoiseKind::PinkUniform,
        NoiseKind::PinkGaussian,
        NoiseKind::WhiteUniform,
        NoiseKind::WhiteGaussian,
        NoiseKind::Ou,
    ];

    /// The kind's name (`pink-uniform`, ...).
    pub fn as_str(&self) -> &'static str {
        match self {
            NoiseKind::PinkUniform => "pink-uniform",
            NoiseKind::PinkGaussian => "pink-gaussian",
            NoiseKind::WhiteUniform => "white-uniform",
            NoiseKind::WhiteGaussian => "white-gaussian",
            NoiseKind::Ou => "ou",
        }
    }

    /// A process of this kind over `ranges`, one sequence of `seq_len` per episode (ignored by OU).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for bad ranges or a `seq_len` below 2.
    pub fn build(&self, ranges: Vec<DimRange>, seq_len: usize) -> Result<Box<dyn NoiseProcess + Send>> {
        Ok(match self {
            NoiseKind::PinkUniform => Box::new(ColoredNoise::new(ColoredNoiseConfig::pink_uniform(ranges, seq_len))?),
            NoiseKind::PinkGaussian => Box::new(ColoredNoise::new(ColoredNoiseConfig::pink_gaussian(ranges, seq_len))?),
            NoiseKind::WhiteUniform => Box::new(ColoredNoise::new(ColoredNoiseConfig::white_uniform(ranges, seq_len))?),
            NoiseKind::WhiteGaussian => {
                Box::new(ColoredNoise::new(ColoredNoiseConfig::white_gaussian(ranges, seq_len))?)
            }
            NoiseKind::Ou => {
                Box::new(OrnsteinUhlenbeck::new(OrnsteinUhlenbeckConfig { ranges, ..Default::default() })?)
            }
        })
    }
}

impl fmt::Display for NoiseKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for NoiseKind {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        NoiseKind::ALL.into_iter().find(|k| k.as_str() == s).ok_or_else(|| {
            let names: Vec<&str> = NoiseKind::ALL.iter().map(|k| k.as_str()).collect();
            Error::config("noise", s, format!("unknown noise kind; expected one of {}", names.join(", ")))
        })
    }
}

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
