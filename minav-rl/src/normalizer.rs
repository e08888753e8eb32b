//! Per-dimension input normalisation, computed once over the dataset and saved with the policy.

use minav_core::{Error, Result};
use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

/// `(x - mean) / std` per embedding dimension, with std = population std + 1e-3
/// (the TD3+BC reference's `normalize_states`). The same statistics apply to every stacked frame
/// and to goals (they are all embeddings).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Per-dimension mean.
    pub mean: Vec<f32>,
    /// Per-dimension std + 1e-3.
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Statistics of the rows of `embeddings` (`[N, d]`), accumulated in f64.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if there are no rows or columns.
    pub fn fit(embeddings: ArrayView2<'_, f32>) -> Result<Self> {
        let (n, d) = embeddings.dim();
        if n == 0 || d == 0 {
            return Err(Error::shape("normaliser input", "[N > 0, d > 0]", format!("[{n}, {d}]")));
        }
        let mut sum = vec![0.0f64; d];
        let mut sq = vec![0.0f64; d];
        for row in embeddings.rows() {
            for (j, &v) in row.iter().enumerate() {
                sum[j] += f64::from(v);
                sq[j] += f64::from(v) * f64::from(v);
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        let std = sq.iter().zip(&mean).map(|(s, m)| ((s / n as f64 - m * m).max(0.0).sqrt() + 1e-3) as f32).collect();
        Ok(Self { mean: mean.into_iter().map(|m| m as f32).collect(), std })
    }

    /// The identity normaliser for dimension `d` (mean 0, std 1).
    pub fn identity(d: usize) -> Self {
        Self { mean: vec![0.0; d], std: vec![1.0; d] }
    }

    /// The embedding dimension d.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Normalises a flat vector whose length is a multiple of d, in place.
    pub fn apply(&self, x: &mut [f32]) {
        let d = self.dim();
        for chunk in x.chunks_exact_mut(d) {
            for ((v, m), s) in chunk.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }
}
