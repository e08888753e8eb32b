//! Similarity between a frame stack and a goal, and the sparse goal reward of the paper's
//! problem statement.
//!
//! S(s_t, g) = (1/K) sum over the K stacked embeddings of cos(o'_k, g); R(s, g) = 1 if
//! S >= delta_done, else 0, and reaching the goal terminates the episode.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Cosine similarity of two vectors of the same length, accumulated in f64.
///
/// A zero vector has no direction: its cosine with anything is defined as 0.
///
/// # Panics
///
/// If the lengths differ (a programming error; the checked entry points validate first).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "cosine of vectors of different lengths");
    let (mut dot, mut na, mut nb) = (0.0f64, 0.0f64, 0.0f64);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (f64::from(x), f64::from(y));
        dot += x * y;
        na += x * x;
        nb += y * y;
    }
    if na == 0.0 || nb == 0.0 {
        return 0.0;
    }
    (dot / (na.sqrt() * nb.sqrt())).clamp(-1.0, 1.0) as f32
}

/// S(s, g): the mean cosine similarity between each embedding of a flat stacked state
/// (`[o'_{t-K+1}, ..., o'_t]`, each of length `goal.len()`) and the goal.
///
/// # Errors
///
/// [`Error::Shape`] if the goal is empty or the state's length is not a positive multiple
/// of the goal's.
pub fn similarity(state: &[f32], goal: &[f32]) -> Result<f32> {
    let d = goal.len();
    if d == 0 || state.is_empty() || !state.len().is_multiple_of(d) {
        return Err(Error::shape(
            "similarity state",
            format!("a positive multiple of the goal dimension {d}"),
            state.len(),
        ));
    }
    let k = state.len() / d;
    let sum: f64 = state.chunks_exact(d).map(|frame| f64::from(cosine(frame, goal))).sum();
    Ok((sum / k as f64) as f32)
}

/// The sparse reward: 1 when `similarity >= delta_done`, else 0.
pub fn sparse_reward(similarity: f32, delta_done: f32) -> f32 {
    if similarity >= delta_done { 1.0 } else { 0.0 }
}

/// The reward's one parameter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Similarity at or above which the goal counts as reached. Default 0.8 (given).
    pub delta_done: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self { delta_done: 0.8 }
    }
}

impl RewardConfig {
    /// Checks that `delta_done` is in (-1, 1].
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming `delta_done`.
    pub fn validate(&self) -> Result<()> {
        if !(self.delta_done > -1.0 && self.delta_done <= 1.0) {
            return Err(Error::config("delta_done", self.delta_done, "must be in (-1, 1]"));
        }
        Ok(())
    }

    /// `(reward, terminated)` for a stacked state and goal: the reward is 1 and the episode
    /// terminates when S(state, goal) >= delta_done.
    ///
    /// # Errors
    ///
    /// As [`similarity`].
    pub fn reward(&self, state: &[f32], goal: &[f32]) -> Result<(f32, bool)> {
        let r = sparse_reward(similarity(state, goal)?, self.delta_done);
        Ok((r, r > 0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn hand_computed_cosines() {
        assert!((cosine(&[1.0, 0.0], &[0.0, 1.0])).abs() < 1e-7);
        assert!((cosine(&[1.0, 1.0], &[1.0, 0.0]) - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        assert!((cosine(&[2.0, 0.0], &[-3.0, 0.0]) + 1.0).abs() < 1e-7);
        assert_eq!(cosine(&[0.0, 0.0], &[1.0, 0.0]), 0.0);
    }

    #[test]
    fn similarity_averages_the_stack() {
        // Frames: along the goal (cos 1), orthogonal (0), opposite (-1), at 60 degrees (0.5).
        let goal = [1.0, 0.0];
        let s3 = 3f32.sqrt() / 2.0;
        let state = [1.0, 0.0, 0.0, 5.0, -2.0, 0.0, 0.5, s3];
        let s = similarity(&state, &goal).unwrap();
        assert!((s - (1.0 + 0.0 - 1.0 + 0.5) / 4.0).abs() < 1e-6, "{s}");
    }

    #[test]
    fn reward_threshold_is_inclusive() {
        assert_eq!(sparse_reward(0.8, 0.8), 1.0);
        assert_eq!(sparse_reward(0.799_999, 0.8), 0.0);
        let cfg = RewardConfig::default();
        let goal = [0.0, 1.0, 0.0];
        let at_goal: Vec<f32> = goal.repeat(4);
        assert_eq!(cfg.reward(&at_goal, &goal).unwrap(), (1.0, true));
        let away: Vec<f32> = [1.0, 0.0, 0.0].repeat(4);
        assert_eq!(cfg.reward(&away, &goal).unwrap(), (0.0, false));
    }

    #[test]
    fn shape_errors() {
        assert!(similarity(&[1.0, 2.0, 3.0], &[1.0, 2.0]).is_err());
        assert!(similarity(&[], &[1.0]).is_err());
        assert!(similarity(&[1.0], &[]).is_err());
        assert!(RewardConfig { delta_done: 1.5 }.validate().is_err());
        assert!(RewardConfig { delta_done: f32::NAN }.validate().is_err());
    }

    proptest! {
        #[test]
        fn similarity_is_bounded_scale_invariant_and_one_at_the_goal(
            goal in proptest::collection::vec(-10.0f32..10.0, 1..16),
            frames in proptest::collection::vec(proptest::collection::vec(-10.0f32..10.0, 16), 1..6),
            scale in 0.01f32..100.0,
        ) {
            let d = goal.len();
            let state: Vec<f32> = frames.iter().flat_map(|f| f[..d].to_vec()).collect();
            let s = similarity(&state, &goal).unwrap();
            prop_assert!((-1.0..=1.0).contains(&s));
            let scaled: Vec<f32> = state.iter().map(|v| v * scale).collect();
            prop_assert!((similarity(&scaled, &goal).unwrap() - s).abs() < 1e-4);
            if goal.iter().any(|&v| v != 0.0) {
                let at_goal = goal.repeat(frames.len());
                prop_assert!((similarity(&at_goal, &goal).unwrap() - 1.0).abs() < 1e-5);
            }
        }

        #[test]
        fn cosine_is_symmetric(a in proptest::collection::vec(-5.0f32..5.0, 8), b in proptest::collection::vec(-5.0f32..5.0, 8)) {
            prop_assert!((cosine(&a, &b) - cosine(&b, &a)).abs() < 1e-6);
        }
    }
}
