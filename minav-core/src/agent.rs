//! The [`OfflineAgent`] trait and the [`Batch`] it learns from.

use std::collections::BTreeMap;
use std::path::Path;

use ndarray::{Array1, Array2, ArrayView2};
use rand::Rng;

use crate::error::{Error, Result};
use crate::types::Action;

/// Named scalar metrics from one update (`critic_loss`, `actor_loss`, `mean_q`, ...), ordered by name.
pub type Metrics = BTreeMap<String, f64>;

/// A batch of relabelled transitions `(s, a, r, s', terminated, g)`.
///
/// States are flat frame stacks (`K * d` values per row), goals are single embeddings (`d`).
/// `terminated` is 1 where the relabelled goal was reached at `s'` (the bootstrap is cut there);
/// a time-limit truncation never appears here as a termination.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// `[B, K*d]` stacked states s.
    pub states: Array2<f32>,
    /// `[B, 3]` executed actions a, in [-1, 1].
    pub actions: Array2<f32>,
    /// `[B]` rewards r = R(s', g_critic).
    pub rewards: Array1<f32>,
    /// `[B, K*d]` stacked next states s'.
    pub next_states: Array2<f32>,
    /// `[B]` 1.0 where the episode terminated at s' (goal reached), else 0.0.
    pub terminated: Array1<f32>,
    /// `[B, d]` critic goals.
    pub goals: Array2<f32>,
    /// `[B, d]` actor goals (TD3+BC's actor draws its own goal mixture).
    pub actor_goals: Array2<f32>,
}

impl Batch {
    /// The number of transitions.
    pub fn len(&self) -> usize {
        self.states.nrows()
    }

    /// True when the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The goal (embedding) dimension d.
    pub fn goal_dim(&self) -> usize {
        self.goals.ncols()
    }

    /// The state dimension K * d.
    pub fn state_dim(&self) -> usize {
        self.states.ncols()
    }

    /// Checks that every array agrees on the batch size and dimensions, that the state is a
    /// multiple of the goal dimension, that actions lie in [-1, 1], that `terminated` is 0 or 1,
    /// and that every value is finite.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] or [`Error::NonFinite`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let b = self.len();
        let (sd, d) = (self.state_dim(), self.goal_dim());
        if d == 0 || sd == 0 || sd % d != 0 {
            return Err(Error::shape("Batch.states", format!("a positive multiple of the goal dimension {d}"), sd));
        }
        let check2 = |name: &str, a: &Array2<f32>, cols: usize| {
            if a.dim() != (b, cols) {
                return Err(Error::shape(format!("Batch.{name}"), format!("[{b}, {cols}]"), format!("{:?}", a.dim())));
            }
            match a.iter().position(|v| !v.is_finite()) {
                Some(index) => Err(Error::NonFinite { what: format!("Batch.{name}"), index }),
                None => Ok(()),
            }
        };
        check2("states", &self.states, sd)?;
        check2("next_states", &self.next_states, sd)?;
        check2("goals", &self.goals, d)?;
        check2("actor_goals", &self.actor_goals, d)?;
        check2("actions", &self.actions, 3)?;
        if let Some((i, v)) = self.actions.iter().enumerate().find(|(_, v)| v.abs() > 1.0) {
            return Err(Error::shape("Batch.actions", "values in [-1, 1]", format!("{v} at flat index {i}")));
        }
        for (name, a) in [("rewards", &self.rewards), ("terminated", &self.terminated)] {
            if a.len() != b {
                return Err(Error::shape(format!("Batch.{name}"), b, a.len()));
            }
            if let Some(index) = a.iter().position(|v| !v.is_finite()) {
                return Err(Error::NonFinite { what: format!("Batch.{name}"), index });
            }
        }
        if let Some(i) = self.terminated.iter().position(|&t| t != 0.0 && t != 1.0) {
            return Err(Error::shape("Batch.terminated", "0.0 or 1.0", format!("{} at {i}", self.terminated[i])));
        }
        Ok(())
    }
}

/// A goal-conditioned agent trained offline from batches.
///
/// Contract (checked by `minav_core::testing::check_agent`): `update` returns finite metrics and
/// increments [`steps`](OfflineAgent::steps) by one; `act` returns a valid [`Action`] for any
/// finite state and goal of the right sizes; `save` then `load` into a fresh agent gives the
/// same actions and the same step count; with the same RNG state, updates are reproducible.
pub trait OfflineAgent {
    /// One gradient step on `batch`, returning named metrics.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a batch of the wrong dimensions, or the implementation's failure.
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics>;

    /// The deterministic action for a flat stacked `state` (`K * d`) and a `goal` (`d`).
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] or [`Error::NonFinite`] for bad inputs.
    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action>;

    /// Writes everything needed to act and to resume training into `dir` (created if missing).
    ///
    /// # Errors
    ///
    /// [`Error::Io`] and the implementation's failures.
    fn save(&self, dir: &Path) -> Result<()>;

    /// Replaces this agent's state with the one saved in `dir`.
    ///
    /// # Errors
    ///
    /// [`Error::Io`], [`Error::Corrupt`] or [`Error::Shape`] naming the file that does not fit.
    fn load(&mut self, dir: &Path) -> Result<()>;

    /// The number of updates applied so far.
    fn steps(&self) -> u64;

    /// Actions for a batch of states and goals, `[B, 3]`. The default calls
    /// [`act`](OfflineAgent::act) row by row; agents with a batched forward pass override it.
    ///
    /// # Errors
    ///
    /// As [`act`](OfflineAgent::act), and [`Error::Shape`] if the row counts differ.
    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        if states.nrows() != goals.nrows() {
            return Err(Error::shape("act_batch goals rows", states.nrows(), goals.nrows()));
        }
        let mut out = Array2::zeros((states.nrows(), 3));
        for (i, (s, g)) in states.rows().into_iter().zip(goals.rows()).enumerate() {
            let a = self.act(&s.to_vec(), &g.to_vec())?;
            out.row_mut(i).assign(&ndarray::arr1(&a.to_array()));
        }
        Ok(out)
    }

    /// A short name recorded in metadata. Default `"agent"`.
    fn name(&self) -> String {
        "agent".into()
    }
}

impl<A: OfflineAgent + ?Sized> OfflineAgent for &mut A {
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics> {
        (**self).update(batch, rng)
    }
    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        (**self).act(state, goal)
    }
    fn save(&self, dir: &Path) -> Result<()> {
        (**self).save(dir)
    }
    fn load(&mut self, dir: &Path) -> Result<()> {
        (**self).load(dir)
    }
    fn steps(&self) -> u64 {
        (**self).steps()
    }
    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        (**self).act_batch(states, goals)
    }
    fn name(&self) -> String {
        (**self).name()
    }
}

impl<A: OfflineAgent + ?Sized> OfflineAgent for Box<A> {
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics> {
        (**self).update(batch, rng)
    }
    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        (**self).act(state, goal)
    }
    fn save(&self, dir: &Path) -> Result<()> {
        (**self).save(dir)
    }
    fn load(&mut self, dir: &Path) -> Result<()> {
        (**self).load(dir)
    }
    fn steps(&self) -> u64 {
        (**self).steps()
    }
    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        (**self).act_batch(states, goals)
    }
    fn name(&self) -> String {
        (**self).name()
    }
}
