//! [`OrnsteinUhlenbeck`] noise, the classic DDPG exploration noise, as a baseline.

use minav_core::{Error, NoiseProcess, Result};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::colored::{DimRange, validate_ranges};

/// Configuration of [`OrnsteinUhlenbeck`]; defaults from stable-baselines3 / openai baselines.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrnsteinUhlenbeckConfig {
    /// Mean reversion rate. Default 0.15.
    pub theta: f64,
    /// Diffusion. Default 0.2.
    pub sigma: f64,
    /// Time step. Default 0.01.
    pub dt: f64,
    /// Long-run mean. Default 0.
    pub mu: f64,
    /// Start value at every reset. Default 0.
    pub x0: f64,
    /// One range per dimension; the output is `mid + half_width * x`, clipped. Default three
    /// times [-1, 1].
    pub ranges: Vec<DimRange>,
}

impl Default for OrnsteinUhlenbeckConfig {
    fn default() -> Self {
        Self { theta: 0.15, sigma: 0.2, dt: 1e-2, mu: 0.0, x0: 0.0, ranges: DimRange::unit(3) }
    }
}

impl OrnsteinUhlenbeckConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [("theta", self.theta), ("sigma", self.sigma), ("dt", self.dt)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, v, "must be finite and > 0"));
            }
        }
        if self.theta * self.dt >= 1.0 {
            return Err(Error::config("theta", self.theta, "theta * dt must be < 1 for a stable Euler step"));
        }
        for (field, v) in [("mu", self.mu), ("x0", self.x0)] {
            if !v.is_finite() {
                return Err(Error::config(field, v, "must be finite"));
            }
        }
        validate_ranges(&self.ranges)
    }

    /// The stationary standard deviation sigma / sqrt(2 theta) (0.365 with the defaults), in
    /// units of the half-width.
    pub fn stationary_std(&self) -> f64 {
        self.sigma / (2.0 * self.theta).sqrt()
    }

    /// The standard deviation after `k` steps from x0 = mu: the exact discrete-time value
    /// sigma sqrt(dt) sqrt((1 - a^(2k)) / (1 - a^2)) with a = 1 - theta dt. With the defaults the
    /// relaxation time 1/(theta dt) is about 667 steps, so for most of an episode OU behaves like
    /// a random walk: 0.063 after 10 steps, 0.19 after 100, 0.36 after 1000 (x half-width).
    pub fn std_after(&self, k: u32) -> f64 {
        let a = 1.0 - self.theta * self.dt;
        let var = self.sigma * self.sigma * self.dt * (1.0 - a.powi(2 * k as i32)) / (1.0 - a * a);
        var.sqrt()
    }
}

/// x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1) per dimension (Euler-Maruyama), reset to
/// x0 at every episode; the output is `mid + half_width * x`, clipped to the range.
///
/// Its effective amplitude is much smaller than the pink presets' for most of an episode: see
/// [`OrnsteinUhlenbeckConfig::std_after`]. Compare at equal budgets with that in mind.
#[derive(Debug, Clone)]
pub struct OrnsteinUhlenbeck {
    config: OrnsteinUhlenbeckConfig,
    x: Vec<f64>,
}

impl OrnsteinUhlenbeck {
    /// A process from a validated config, starting at x0.
    ///
    /// # Errors
    ///
    /// As [`OrnsteinUhlenbeckConfig::validate`].
    pub fn new(config: OrnsteinUhlenbeckConfig) -> Result<Self> {
        config.validate()?;
        let x = vec![config.x0; config.ranges.len()];
        Ok(Self { config, x })
    }

    /// The configuration.
    pub fn config(&self) -> &OrnsteinUhlenbeckConfig {
        &self.config
    }
}

impl NoiseProcess for OrnsteinUhlenbeck {
    fn dims(&self) -> usize {
        self.config.ranges.len()
    }

    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        if out.len() != self.dims() {
            return Err(Error::shape("OrnsteinUhlenbeck::sample output", self.dims(), out.len()));
        }
        let c = &self.config;
        let diffusion = c.sigma * c.dt.sqrt();
        for ((x, o), r) in self.x.iter_mut().zip(out.iter_mut()).zip(&c.ranges) {
            let z: f64 = StandardNormal.sample(rng);
            *x += c.theta * (c.mu - *x) * c.dt + diffusion * z;
            *o = ((f64::from(r.mid()) + f64::from(r.half_width()) * *x) as f32).clamp(r.low, r.high);
        }
        Ok(())
    }

    fn reset(&mut self, _rng: &mut dyn Rng) -> Result<()> {
        self.x.iter_mut().for_each(|x| *x = self.config.x0);
        Ok(())
    }

    fn bounds(&self) -> Vec<(f32, f32)> {
        self.config.ranges.iter().map(|r| (r.low, r.high)).collect()
    }

    fn name(&self) -> String {
        "ou".into()
    }
}
