//! The [`NoiseProcess`] trait: the exploration policy that the robot executes while collecting.

use rand::Rng;

use crate::error::Result;

/// A multi-dimensional exploration noise, one sample per action step.
///
/// Contract (checked by `minav_core::testing::check_noise`): [`sample`](NoiseProcess::sample)
/// fills exactly [`dims`](NoiseProcess::dims) finite values, each inside its dimension's
/// [`bounds`](NoiseProcess::bounds); all randomness comes from the RNG passed in, so the same RNG
/// state gives the same samples; [`reset`](NoiseProcess::reset) starts a fresh episode.
///
/// Randomness is passed as `&mut dyn Rng` (rand 0.10's name for the object-safe core RNG trait,
/// `RngCore` in earlier releases), which keeps the trait usable as `Box<dyn NoiseProcess>`.
pub trait NoiseProcess {
    /// The number of dimensions (3 for `[vx, vy, wz]`).
    fn dims(&self) -> usize;

    /// Writes the next sample, one value per dimension, into `out`.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`](crate::Error::Shape) if `out.len() != dims()`, or the implementation's
    /// own failure.
    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()>;

    /// Starts a new episode. The default does nothing.
    ///
    /// # Errors
    ///
    /// The implementation's own failure.
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<()> {
        let _ = rng;
        Ok(())
    }

    /// The closed range `(low, high)` of each dimension. Default: `(-1, 1)` for every dimension.
    fn bounds(&self) -> Vec<(f32, f32)> {
        vec![(-1.0, 1.0); self.dims()]
    }

    /// A short name recorded in metadata. Default `"noise"`.
    fn name(&self) -> String {
        "noise".into()
    }
}

impl<N: NoiseProcess + ?Sized> NoiseProcess for &mut N {
    fn dims(&self) -> usize {
        (**self).dims()
    }
    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        (**self).sample(rng, out)
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<()> {
        (**self).reset(rng)
    }
    fn bounds(&self) -> Vec<(f32, f32)> {
        (**self).bounds()
    }
    fn name(&self) -> String {
        (**self).name()
    }
}

impl<N: NoiseProcess + ?Sized> NoiseProcess for Box<N> {
    fn dims(&self) -> usize {
        (**self).dims()
    }
    fn sample(&mut self, rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        (**self).sample(rng, out)
    }
    fn reset(&mut self, rng: &mut dyn Rng) -> Result<()> {
        (**self).reset(rng)
    }
    fn bounds(&self) -> Vec<(f32, f32)> {
        (**self).bounds()
    }
    fn name(&self) -> String {
        (**self).name()
    }
}
