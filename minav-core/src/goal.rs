//! The [`GoalSampler`] trait and [`DatasetIndex`], the view of a dataset it samples from.

use rand::Rng;

use crate::error::{Error, Result};

/// Which loss a goal is drawn for: TD3+BC's critic and actor use different goal mixtures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalRole {
    /// Goals for the critic's TD target.
    Critic,
    /// Goals for the actor's loss.
    Actor,
}

/// Episode boundaries and the goal mask of a dataset of `len` frames: what a goal sampler needs.
///
/// Frames are stored flat; episode `e` covers `starts[e]..starts[e + 1]` (the last one ends at
/// `len`). A frame is a valid goal when the goal filter accepted it.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetIndex {
    len: usize,
    starts: Vec<usize>,
    valid_goal: Vec<bool>,
    valid_goals: Vec<usize>,
}

impl DatasetIndex {
    /// An index over `len` frames.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if `valid_goal.len() != len`; [`Error::Inconsistent`] if `starts` is
    /// empty while `len > 0`, does not begin at 0, is not strictly increasing, or points past
    /// the end.
    pub fn new(len: usize, starts: Vec<usize>, valid_goal: Vec<bool>) -> Result<Self> {
        let bad =
            |reason: String| Error::Inconsistent { path: "<memory>".into(), field: "episode_starts".into(), reason };
        if valid_goal.len() != len {
            return Err(Error::shape("valid_goal", len, valid_goal.len()));
        }
        if len > 0 && starts.first() != Some(&0) {
            return Err(bad(format!("must begin with 0, found {:?}", starts.first())));
        }
        for (e, w) in starts.windows(2).enumerate() {
            if w[1] <= w[0] {
                return Err(bad(format!("not strictly increasing at episode {}: {} then {}", e + 1, w[0], w[1])));
            }
        }
        if let Some(&last) = starts.last()
            && last >= len
        {
            return Err(bad(format!("last start {last} is not below the frame count {len}")));
        }
        let valid_goals = valid_goal.iter().enumerate().filter_map(|(i, &v)| v.then_some(i)).collect();
        Ok(Self { len, starts, valid_goal, valid_goals })
    }

    /// An index with every frame a valid goal.
    ///
    /// # Errors
    ///
    /// As [`DatasetIndex::new`].
    pub fn all_valid(len: usize, starts: Vec<usize>) -> Result<Self> {
        Self::new(len, starts, vec![true; len])
    }

    /// The number of frames.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The number of episodes.
    pub fn episode_count(&self) -> usize {
        self.starts.len()
    }

    /// The first frame of each episode.
    pub fn episode_starts(&self) -> &[usize] {
        &self.starts
    }

    /// The episode number holding frame `i`.
    ///
    /// # Panics
    ///
    /// If `i >= len()`.
    pub fn episode_of(&self, i: usize) -> usize {
        assert!(i < self.len, "frame {i} outside a dataset of {}", self.len);
        self.starts.partition_point(|&s| s <= i) - 1
    }

    /// The frame range of episode `e`.
    ///
    /// # Panics
    ///
    /// If `e >= episode_count()`.
    pub fn episode_range(&self, e: usize) -> std::ops::Range<usize> {
        let end = self.starts.get(e + 1).copied().unwrap_or(self.len);
        self.starts[e]..end
    }

    /// The frame range of the episode holding frame `i`.
    ///
    /// # Panics
    ///
    /// If `i >= len()`.
    pub fn episode_bounds(&self, i: usize) -> std::ops::Range<usize> {
        self.episode_range(self.episode_of(i))
    }

    /// True when frame `i` has a next frame in the same episode, i.e. `(i, i + 1)` is a transition.
    pub fn has_successor(&self, i: usize) -> bool {
        i + 1 < self.len && self.episode_bounds(i).end > i + 1
    }

    /// True when frame `i` is a valid goal.
    pub fn is_valid_goal(&self, i: usize) -> bool {
        self.valid_goal.get(i).copied().unwrap_or(false)
    }

    /// The goal mask.
    pub fn valid_goal_mask(&self) -> &[bool] {
        &self.valid_goal
    }

    /// The valid goal frames, ascending.
    pub fn valid_goals(&self) -> &[usize] {
        &self.valid_goals
    }

    /// The transition indices: every frame that has a successor in its episode, ascending.
    pub fn transitions(&self) -> Vec<usize> {
        (0..self.len).filter(|&i| self.has_successor(i)).collect()
    }
}

/// Chooses a hindsight goal for a transition.
///
/// Contract (checked by `minav_core::testing::check_goal_sampler`): the returned index is a
/// valid goal of `data`; with the same RNG state the same index comes back.
pub trait GoalSampler {
    /// A goal frame for transition `index` (a frame with a successor), drawn for `role`.
    ///
    /// # Errors
    ///
    /// [`Error::Inconsistent`] if the dataset has no valid goal, or the implementation's own
    /// failure.
    fn sample_goal(&self, index: usize, role: GoalRole, data: &DatasetIndex, rng: &mut dyn Rng) -> Result<usize>;
}

impl<G: GoalSampler + ?Sized> GoalSampler for &G {
    fn sample_goal(&self, index: usize, role: GoalRole, data: &DatasetIndex, rng: &mut dyn Rng) -> Result<usize> {
        (**self).sample_goal(index, role, data, rng)
    }
}

impl<G: GoalSampler + ?Sized> GoalSampler for &mut G {
    fn sample_goal(&self, index: usize, role: GoalRole, data: &DatasetIndex, rng: &mut dyn Rng) -> Result<usize> {
        (**self).sample_goal(index, role, data, rng)
    }
}

impl<G: GoalSampler + ?Sized> GoalSampler for Box<G> {
    fn sample_goal(&self, index: usize, role: GoalRole, data: &DatasetIndex, rng: &mut dyn Rng) -> Result<usize> {
        (**self).sample_goal(index, role, data, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn bad_indices_are_rejected() {
        assert!(DatasetIndex::all_valid(10, vec![1, 5]).is_err());
        assert!(DatasetIndex::all_valid(10, vec![0, 5, 5]).is_err());
        assert!(DatasetIndex::all_valid(10, vec![0, 10]).is_err());
        assert!(DatasetIndex::all_valid(10, vec![]).is_err());
        assert!(DatasetIndex::new(10, vec![0], vec![true; 9]).is_err());
        assert!(DatasetIndex::all_valid(0, vec![]).is_ok());
    }

    proptest! {
        #[test]
        fn episodes_partition_the_frames(lens in proptest::collection::vec(1usize..20, 1..10)) {
            let mut starts = vec![];
            let mut n = 0;
            for l in &lens {
                starts.push(n);
                n += l;
            }
            let idx = DatasetIndex::all_valid(n, starts.clone()).unwrap();
            prop_assert_eq!(idx.episode_count(), lens.len());
            for i in 0..n {
                let e = idx.episode_of(i);
                let r = idx.episode_range(e);
                prop_assert!(r.contains(&i));
                prop_assert_eq!(idx.has_successor(i), i + 1 < r.end);
            }
            prop_assert_eq!(idx.transitions().len(), n - lens.len());
        }
    }
}
