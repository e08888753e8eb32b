//! Batch assembly from a processed dataset: frame-stacked states, hindsight goals, sparse rewards.

use minav_core::frame_stack::stack_indices;
use minav_core::processed::ProcessedDataset;
use minav_core::{Batch, DatasetIndex, Error, GoalRole, GoalSampler, Result, RewardConfig, STACK_LEN};
use ndarray::{Array1, Array2};
use rand::{Rng, RngExt, SeedableRng};

/// Draws batches of relabelled transitions from a dataset.
///
/// For a transition i (a frame with a successor in its episode): s = the stack at i, s' = the
/// stack at i + 1 (both padded with the episode's first frame, never crossing an episode
/// boundary), a = the executed action at i, g = a critic goal and an actor goal from the
/// [`GoalSampler`], r = R(s', g) and terminated = (r = 1) with [`RewardConfig`]. Time-limit
/// truncations are never terminations: the last frame of an episode is simply not a transition.
/// With [`rewarded_on`](Self::rewarded_on), `r` and `terminated` are judged on another dataset's
/// embeddings of the same frames while the batch's states and goals stay this dataset's.
pub struct BatchSampler<'a> {
    data: &'a ProcessedDataset,
    index: DatasetIndex,
    transitions: Vec<usize>,
    sampler: &'a (dyn GoalSampler + Sync),
    reward: RewardConfig,
    reward_data: Option<&'a ProcessedDataset>,
}

impl<'a> BatchSampler<'a> {
    /// A batch sampler over `data`. The goal sampler is `Sync` so that the sampler can draw
    /// from another thread ([`train`](crate::train::train) draws the next step's batch while
    /// the current one updates).
    ///
    /// # Errors
    ///
    /// [`Error::Inconsistent`] if the dataset has no transition or no valid goal.
    pub fn new(
        data: &'a ProcessedDataset,
        sampler: &'a (dyn GoalSampler + Sync),
        reward: RewardConfig,
    ) -> Result<Self> {
        reward.validate()?;
        let index = data.index()?;
        let transitions = index.transitions();
        if transitions.is_empty() {
            return Err(Error::Inconsistent {
                path: "<dataset>".into(),
                field: "episode_starts".into(),
                reason: "no episode has two frames, so there is no transition".into(),
            });
        }
        if index.valid_goals().is_empty() {
            return Err(Error::Inconsistent {
                path: "<dataset>".into(),
                field: "valid_goal".into(),
                reason: "no frame is a valid goal".into(),
            });
        }
        Ok(Self { data, index, transitions, sampler, reward, reward_data: None })
    }

    /// This sampler with its rewards and terminations judged on `other`'s embeddings of the
    /// same frames (`R(s', g)` of `other`'s stack at `i + 1` and `other`'s goal frame), e.g. a
    /// privileged critic's pose features rewarded by the images' similarity, as the deployed
    /// arrival test judges. The states, next states and goals stay this dataset's.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] unless `other` has the same frames in the same episodes.
    pub fn rewarded_on(mut self, other: &'a ProcessedDataset) -> Result<Self> {
        check_same_frames("the reward's dataset", self.data, other)?;
        self.reward_data = Some(other);
        Ok(self)
    }

    /// The dataset.
    pub fn data(&self) -> &ProcessedDataset {
        self.data
    }

    /// The dataset's index.
    pub fn index(&self) -> &DatasetIndex {
        &self.index
    }

    /// The transition indices.
    pub fn transitions(&self) -> &[usize] {
        &self.transitions
    }

    /// The flat stacked state at frame `t` (`STACK_LEN * d` values).
    pub fn state(&self, t: usize) -> Vec<f32> {
        stacked(self.data, &self.index, t)
    }

    /// The batch for the given transitions, with goals drawn from `rng`.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if an index is not a transition; the goal sampler's errors.
    pub fn batch_for(&self, transitions: &[usize], rng: &mut dyn Rng) -> Result<Batch> {
        let b = transitions.len();
        let d = self.data.dim();
        let sd = STACK_LEN * d;
        let mut states = Array2::zeros((b, sd));
        let mut next_states = Array2::zeros((b, sd));
        let mut goals = Array2::zeros((b, d));
        let mut actor_goals = Array2::zeros((b, d));
        let mut actions = Array2::zeros((b, 3));
        let mut rewards = Array1::zeros(b);
        let mut terminated = Array1::zeros(b);
        for (row, &i) in transitions.iter().enumerate() {
            if !self.index.has_successor(i) {
                return Err(Error::shape("batch transition", "a frame with a successor in its episode", i));
            }
            let s = self.state(i);
            let s2 = self.state(i + 1);
            let gc = self.sampler.sample_goal(i, GoalRole::Critic, &self.index, rng)?;
            let ga = self.sampler.sample_goal(i, GoalRole::Actor, &self.index, rng)?;
            let goal = self.data.embeddings.row(gc);
            let (r, term) = match self.reward_data {
                None => self.reward.reward(&s2, goal.as_slice().expect("standard layout"))?,
                Some(other) => self.reward.reward(
                    &stacked(other, &self.index, i + 1),
                    other.embeddings.row(gc).as_slice().expect("standard layout"),
                )?,
            };
            states.row_mut(row).assign(&ndarray::ArrayView1::from(&s));
            next_states.row_mut(row).assign(&ndarray::ArrayView1::from(&s2));
            goals.row_mut(row).assign(&goal);
            actor_goals.row_mut(row).assign(&self.data.embeddings.row(ga));
            actions.row_mut(row).assign(&self.data.actions.row(i));
            rewards[row] = r;
            terminated[row] = if term { 1.0 } else { 0.0 };
        }
        Ok(Batch { states, actions, rewards, next_states, terminated, goals, actor_goals })
    }

    /// A batch of `size` uniformly drawn transitions.
    ///
    /// # Errors
    ///
    /// As [`batch_for`](Self::batch_for).
    pub fn sample(&self, size: usize, rng: &mut dyn Rng) -> Result<Batch> {
        let picks = self.draw(size, rng);
        self.batch_for(&picks, rng)
    }

    /// `size` uniformly drawn transitions: [`sample`](Self::sample)'s first draws. (Two
    /// samplers over datasets with the same episodes, goal flags and actions give the same
    /// transitions and goals from the same RNG state, whatever their embeddings.)
    pub fn draw(&self, size: usize, rng: &mut dyn Rng) -> Vec<usize> {
        (0..size).map(|_| self.transitions[rng.random_range(0..self.transitions.len())]).collect()
    }

    /// A batch of `size` drawn transitions and the batch of the same transitions and goals from
    /// `other` (a sampler over the same frames with other embeddings, e.g. a privileged critic's
    /// pose features): the transitions come from `rng`, the goals of both from one seed taken
    /// from it.
    ///
    /// # Errors
    ///
    /// As [`batch_for`](Self::batch_for), for either sampler.
    pub fn sample_paired(&self, other: &BatchSampler<'_>, size: usize, rng: &mut dyn Rng) -> Result<(Batch, Batch)> {
        let picks = self.draw(size, rng);
        let goal_seed: u64 = rng.random();
        let goal_rng = || rand::rngs::ChaCha8Rng::seed_from_u64(goal_seed);
        Ok((self.batch_for(&picks, &mut goal_rng())?, other.batch_for(&picks, &mut goal_rng())?))
    }
}

/// [`Error::Shape`] naming `what` unless `other` holds as many frames as `data` in the same
/// episodes (two embeddings of one recording, e.g. images and pose features): otherwise the
/// same draws would not be the same transitions.
pub(crate) fn check_same_frames(what: &str, data: &ProcessedDataset, other: &ProcessedDataset) -> Result<()> {
    if other.embeddings.nrows() != data.embeddings.nrows() || other.episode_starts != data.episode_starts {
        return Err(Error::shape(
            what,
            format!("{} frames in {} episodes", data.embeddings.nrows(), data.episode_starts.len()),
            format!("{} frames in {} episodes", other.embeddings.nrows(), other.episode_starts.len()),
        ));
    }
    Ok(())
}

/// The flat stacked state of `data` at frame `t` (`STACK_LEN * d` values) under `index`.
fn stacked(data: &ProcessedDataset, index: &DatasetIndex, t: usize) -> Vec<f32> {
    let start = index.episode_bounds(t).start;
    let mut out = Vec::with_capacity(STACK_LEN * data.dim());
    for k in stack_indices(t, start, STACK_LEN) {
        out.extend(data.embeddings.row(k).iter());
    }
    out
}
