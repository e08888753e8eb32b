//! [`ColoredNoise`]: 1/f^beta Gaussian noise made in the frequency domain, with a Gaussian or an
//! uniform marginal per dimension (exact up to the CDF's 6e-8).

use std::sync::Arc;

use minav_core::{Error, NoiseProcess, Result};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use realfft::num_complex::Complex;
use realfft::{ComplexToReal, RealFftPlanner};
use serde::{Deserialize, Serialize};

use crate::spectrum::{amplitude_scale, exact_marginal_std, normal_cdf_fast, normal_cdf_slice};

/// The closed range of one dimension.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DimRange {
    /// Lowest value.
    pub low: f32,
    /// Highest value.
    pub high: f32,
}

impl DimRange {
    /// [-1, 1].
    pub const UNIT: DimRange = DimRange { low: -1.0, high: 1.0 };

    /// `n` copies of [-1, 1].
    pub fn unit(n: usize) -> Vec<DimRange> {
        vec![Self::UNIT; n]
    }

    /// The midpoint.
    pub fn mid(&self) -> f32 {
        0.5 * (self.low + self.high)
    }

    /// Half the width.
    pub fn half_width(&self) -> f32 {
        0.5 * (self.high - self.low)
    }
}

/// Checks a list of ranges: at least one, each finite with `low < high`.
pub(crate) fn validate_ranges(ranges: &[DimRange]) -> Result<()> {
    if ranges.is_empty() {
        return Err(Error::config("ranges", ranges, "need at least one dimension"));
    }
    for r in ranges {
        if !(r.low.is_finite() && r.high.is_finite() && r.low < r.high) {
            return Err(Error::config("ranges", r, "each range needs finite low < high"));
        }
    }
    Ok(())
}

/// How each N(0, 1) sample is mapped into its dimension's range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Marginal {
    /// u = Phi(x), then `low + (high - low) u`: uniform on the range (Phi to within 6e-8, below
    /// the f32 output's resolution; see [`normal_cdf_fast`](crate::spectrum::normal_cdf_fast)).
    Uniform,
    /// `mid + sigma * half_width * x`, clipped to the range.
    Gaussian {
        /// Standard deviation as a fraction of the half-width. The presets use 1/sqrt(3), the
        /// standard deviation of the uniform marginal, so an ablation compares shapes at equal
        /// amplitude.
        sigma: f32,
    },
}

/// The standard deviation of U(-1, 1), used by the Gaussian presets.
pub const UNIFORM_STD: f32 = 0.577_350_26;

/// Configuration of [`ColoredNoise`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ColoredNoiseConfig {
    /// The exponent: PSD proportional to 1/f^beta (0 white, 1 pink, 2 red). Default 1.
    pub beta: f64,
    /// Samples per sequence: one sequence per episode. Default 2048 (the default episode).
    pub seq_len: usize,
    /// The low-frequency cutoff in cycles per sample, in [0, 0.5]; raised to 1/seq_len when
    /// smaller. Default 0 (so 1/seq_len). 0.5 gives white noise.
    pub fmin: f64,
    /// The marginal transform. Default uniform.
    pub marginal: Marginal,
    /// One range per dimension. Default three times [-1, 1] (vx, vy, wz).
    pub ranges: Vec<DimRange>,
}

impl Default for ColoredNoiseConfig {
    fn default() -> Self {
        Self { beta: 1.0, seq_len: 2048, fmin: 0.0, marginal: Marginal::Uniform, ranges: DimRange::unit(3) }
    }
}

impl ColoredNoiseConfig {
    /// Pink (beta 1), uniform marginals: the method's exploration noise.
    pub fn pink_uniform(ranges: Vec<DimRange>, seq_len: usize) -> Self {
        Self { beta: 1.0, seq_len, fmin: 0.0, marginal: Marginal::Uniform, ranges }
    }

    /// Pink, Gaussian marginals with sigma = 1/sqrt(3) of the half-width, clipped.
    pub fn pink_gaussian(ranges: Vec<DimRange>, seq_len: usize) -> Self {
        Self { marginal: Marginal::Gaussian { sigma: UNIFORM_STD }, ..Self::pink_uniform(ranges, seq_len) }
    }

    /// White (beta 0), uniform marginals.
    pub fn white_uniform(ranges: Vec<DimRange>, seq_len: usize) -> Self {
        Self { beta: 0.0, ..Self::pink_uniform(ranges, seq_len) }
    }

    /// White, Gaussian marginals with sigma = 1/sqrt(3) of the half-width, clipped.
    pub fn white_gaussian(ranges: Vec<DimRange>, seq_len: usize) -> Self {
        Self { beta: 0.0, ..Self::pink_gaussian(ranges, seq_len) }
    }

    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field and its value.
    pub fn validate(&self) -> Result<()> {
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(Error::config("beta", self.beta, "must be finite and >= 0"));
        }
        if self.seq_len < 2 {
            return Err(Error::config("seq_len", self.seq_len, "must be >= 2"));
        }
        if !(0.0..=0.5).contains(&self.fmin) {
            return Err(Error::config("fmin", self.fmin, "must be in [0, 0.5] cycles per sample"));
        }
        if let Marginal::Gaussian { sigma } = self.marginal
            && !(sigma.is_finite() && sigma > 0.0)
        {
            return Err(Error::config("marginal.sigma", sigma, "must be finite and > 0"));
        }
        validate_ranges(&self.ranges)
    }
}

/// Temporally correlated Gaussian noise with power spectral density 1/f^beta, one independent
/// sequence of `seq_len` samples per episode and per dimension, normalised by the exact marginal
/// standard deviation (see [`crate::spectrum`]), then mapped by the [`Marginal`].
///
/// A sequence is drawn at [`reset`](NoiseProcess::reset), from the RNG given. Past its end, a
/// fresh independent sequence is drawn from the RNG given to [`sample`](NoiseProcess::sample):
/// the noise never repeats and never stops, but its spectrum is only 1/f^beta within a sequence,
/// so set `seq_len` to the episode length. Before the first reset, the first sample draws one.
pub struct ColoredNoise {
    config: ColoredNoiseConfig,
    scale: Vec<f64>,
    norm: f64,
    fft: Arc<dyn ComplexToReal<f64>>,
    spectrum: Vec<Complex<f64>>,
    time: Vec<f64>,
    scratch: Vec<Complex<f64>>,
    /// `dims * seq_len` mapped values, dimension-major.
    buffer: Vec<f32>,
    pos: usize,
}

impl std::fmt::Debug for ColoredNoise {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ColoredNoise").field("config", &self.config).field("pos", &self.pos).finish_non_exhaustive()
    }
}

impl ColoredNoise {
    /// A process from a validated config. No sequence is drawn until the first reset or sample.
    ///
    /// # Errors
    ///
    /// As [`ColoredNoiseConfig::validate`].
    pub fn new(config: ColoredNoiseConfig) -> Result<Self> {
        config.validate()?;
        let n = config.seq_len;
        let scale = amplitude_scale(n, config.beta, config.fmin);
        let norm = exact_marginal_std(&scale, n);
        let fft = RealFftPlanner::<f64>::new().plan_fft_inverse(n);
        let spectrum = fft.make_input_vec();
        let time = fft.make_output_vec();
        let scratch = fft.make_scratch_vec();
        Ok(Self { config, scale, norm, fft, spectrum, time, scratch, buffer: Vec::new(), pos: 0 })
    }

    /// The configuration.
    pub fn config(&self) -> &ColoredNoiseConfig {
        &self.config
    }

    /// Draws one N(0, 1)-marginal sequence of `seq_len` samples into `out`.
    fn gaussian_sequence(&mut self, rng: &mut Xoshiro256PlusPlus, out: &mut [f64]) {
        let n = self.config.seq_len;
        let last = self.scale.len() - 1;
        let even = n.is_multiple_of(2);
        for (k, (c, &s)) in self.spectrum.iter_mut().zip(&self.scale).enumerate() {
            let re: f64 = StandardNormal.sample(rng);
            if k == 0 || (even && k == last) {
                *c = Complex::new(re * s * std::f64::consts::SQRT_2, 0.0);
            } else {
                let im: f64 = StandardNormal.sample(rng);
                *c = Complex::new(re * s, im * s);
            }
        }
        self.fft
            .process_with_scratch(&mut self.spectrum, &mut self.time, &mut self.scratch)
            .expect("buffers come from the plan and the DC/Nyquist bins are real");
        let inv = 1.0 / self.norm;
        for (o, &t) in out.iter_mut().zip(&self.time) {
            *o = t * inv;
        }
    }

    /// Draws a fresh sequence for every dimension. The caller's RNG gives a 256-bit seed and the
    /// normals come from a Xoshiro256++ stream on it: one call through `&mut dyn Rng` per
    /// sequence instead of one per normal.
    fn refill(&mut self, rng: &mut dyn Rng) {
        let n = self.config.seq_len;
        let dims = self.config.ranges.len();
        self.buffer.resize(n * dims, 0.0);
        let mut local = Xoshiro256PlusPlus::from_rng(rng);
        let mut seq = vec![0.0f64; n];
        let mut u = vec![0.0f64; n];
        for d in 0..dims {
            self.gaussian_sequence(&mut local, &mut seq);
            let r = self.config.ranges[d];
            let out = &mut self.buffer[d * n..(d + 1) * n];
            match self.config.marginal {
                Marginal::Uniform => {
                    // The CDF over the whole sequence at once, vectorised.
                    normal_cdf_slice(&seq, &mut u);
                    for (o, &p) in out.iter_mut().zip(&u) {
                        *o = uniform_at(p, r);
                    }
                }
                marginal @ Marginal::Gaussian { .. } => {
                    for (o, &x) in out.iter_mut().zip(&seq) {
                        *o = map_marginal(x, marginal, r);
                    }
                }
            }
        }
        self.pos = 0;
    }
}

/// The point at probability `p` of the uniform distribution on `range`.
#[inline]
fn uniform_at(p: f64, range: DimRange) -> f32 {
    ((f64::from(range.low) + f64::from(range.high - range.low) * p) as f32).clamp(range.low, range.high)
}

/// Maps one N(0, 1) value through the marginal into `range`, exactly as the process's own
/// samples are mapped.
#[inline]
pub fn map_marginal(x: f64, marginal: Marginal, range: DimRange) -> f32 {
    match marginal {
        Marginal::Uniform => uniform_at(normal_cdf_fast(x), range),
        Marginal::Gaussian { sigma } => {
            ((f64::from(range.mid()) + f64::from(sigma * range.half_width()) * x) as f32).clamp(range.low, range.high)
        }
    }
}

impl NoiseProcess for ColoredNoise {
    fn dims(&self) -> usize {
        self.config.ranges.len()
    }

    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        let dims = self.dims();
        if out.len() != dims {
            return Err(Error::shape("ColoredNoise::sample output", dims, out.len()));
        }
        if self.buffer.is_empty() || self.pos == self.config.seq_len {
            self.refill(rng);
        }
        let n = self.config.seq_len;
        for (d, o) in out.iter_mut().enumerate() {
            *o = self.buffer[d * n + self.pos];
        }
        self.pos += 1;
        Ok(())
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> Result<()> {
        self.refill(rng);
        Ok(())
    }

    fn bounds(&self) -> Vec<(f32, f32)> {
        self.config.ranges.iter().map(|r| (r.low, r.high)).collect()
    }

    fn name(&self) -> String {
        let beta = self.config.beta;
        let colour = if beta == 0.0 {
            "white".to_string()
        } else if beta == 1.0 {
            "pink".to_string()
        } else if beta == 2.0 {
            "red".to_string()
        } else {
            format!("beta{beta}")
        };
        let marginal = match self.config.marginal {
            Marginal::Uniform => "uniform",
            Marginal::Gaussian { .. } => "gaussian",
        };
        format!("{colour}-{marginal}")
    }
}
