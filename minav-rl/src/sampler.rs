//! [`HindsightGoalSampler`]: hindsight goals from the agent's own trajectories.

use minav_core::{DatasetIndex, Error, GoalRole, GoalSampler, Result};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// How far ahead a future goal lies on its trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FutureOffset {
    /// k ~ Geometric(p = 1 - gamma) on {1, 2, ...} (mean 1/(1 - gamma)), clipped at the
    /// trajectory's last frame: mostly near goals. OGBench's critic goals.
    #[default]
    Geometric,
    /// Uniform over the rest of the trajectory, `(i, final]`: as many far goals as near ones.
    /// OGBench's actor goals. (On the simulator's `simple` layout with pose features it did not
    /// raise success over geometric actor goals; see docs/results.md.)
    Uniform,
}

/// Probabilities of the three goal strategies for one role; they must sum to 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalMixture {
    /// g = o'_{i+1}, the next frame.
    pub current: f64,
    /// g = o'_{i+k}, k drawn by `offset`, on the same trajectory.
    pub future: f64,
    /// A uniform valid goal from the whole dataset.
    pub random: f64,
    /// How the future offset k is drawn (default geometric when a file leaves it out).
    #[serde(default)]
    pub offset: FutureOffset,
}

impl GoalMixture {
    fn validate(&self, field: &'static str) -> Result<()> {
        let parts = [self.current, self.future, self.random];
        if parts.iter().any(|p| !p.is_finite() || *p < 0.0) || (parts.iter().sum::<f64>() - 1.0).abs() > 1e-9 {
            return Err(Error::config(field, self, "current, future and random must be >= 0 and sum to 1"));
        }
        Ok(())
    }
}

/// Configuration of [`HindsightGoalSampler`] (the paper's relabelling; OGBench's defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HindsightConfig {
    /// Critic goals. Default current 0.2, future 0.5 (geometric offsets), random 0.3.
    pub critic: GoalMixture,
    /// Actor goals. Default future 1.0 (geometric offsets, as the method gives; OGBench draws
    /// its actor goals uniformly, [`FutureOffset::Uniform`]).
    pub actor: GoalMixture,
    /// The discount; future offsets are Geometric(p = 1 - gamma), mean 1/(1 - gamma). Default 0.99.
    pub gamma: f64,
}

impl Default for HindsightConfig {
    fn default() -> Self {
        Self {
            critic: GoalMixture { current: 0.2, future: 0.5, random: 0.3, offset: FutureOffset::Geometric },
            actor: GoalMixture { current: 0.0, future: 1.0, random: 0.0, offset: FutureOffset::Geometric },
            gamma: 0.99,
        }
    }
}

impl HindsightConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        self.critic.validate("critic")?;
        self.actor.validate("actor")?;
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(Error::config("gamma", self.gamma, "must be in (0, 1)"));
        }
        Ok(())
    }
}

/// A Geometric(p) draw on {1, 2, ...} by inversion: ceil(ln(1 - u) / ln(1 - p)).
pub fn geometric(rng: &mut dyn Rng, p: f64) -> u64 {
    let u: f64 = rng.random();
    let k = ((1.0 - u).ln() / (1.0 - p).ln()).ceil();
    if k.is_finite() && k >= 1.0 { k.min(1e12) as u64 } else { 1 }
}

/// Hindsight goals: current, future (a geometric offset clipped at the trajectory's end, or a
/// uniform one over the rest of the trajectory) or random, per role, always a valid goal.
///
/// The invalid-goal rule (the paper's): a trajectory goal that falls on an invalid frame
/// moves to the next valid frame of the trajectory, or else the last valid one after the
/// transition; if the rest of the trajectory has none, the goal is redrawn as random.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HindsightGoalSampler {
    config: HindsightConfig,
}

impl HindsightGoalSampler {
    /// A sampler with a validated config.
    ///
    /// # Errors
    ///
    /// As [`HindsightConfig::validate`].
    pub fn new(config: HindsightConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self { config })
    }

    /// The configuration.
    pub fn config(&self) -> &HindsightConfig {
        &self.config
    }

    /// The valid goal nearest to `j` within `(i, last]`: the first valid at or after `j`, else the
    /// last valid before it.
    fn valid_in_trajectory(data: &DatasetIndex, i: usize, j: usize, last: usize) -> Option<usize> {
        (j..=last).find(|&k| data.is_valid_goal(k)).or_else(|| (i + 1..j).rev().find(|&k| data.is_valid_goal(k)))
    }
}

impl GoalSampler for HindsightGoalSampler {
    fn sample_goal(&self, index: usize, role: GoalRole, data: &DatasetIndex, rng: &mut dyn Rng) -> Result<usize> {
        let valid = data.valid_goals();
        if valid.is_empty() {
            return Err(Error::Inconsistent {
                path: "<dataset>".into(),
                field: "valid_goal".into(),
                reason: "no frame is a valid goal".into(),
            });
        }
        if !data.has_successor(index) {
            return Err(Error::shape("sample_goal index", "a frame with a successor in its episode", index));
        }
        let mix = match role {
            GoalRole::Critic => self.config.critic,
            GoalRole::Actor => self.config.actor,
        };
        let random = |rng: &mut dyn Rng| valid[rng.random_range(0..valid.len())];
        let u: f64 = rng.random();
        let last = data.episode_bounds(index).end - 1;
        let candidate = if u < mix.current {
            index + 1
        } else if u < mix.current + mix.future {
            match mix.offset {
                FutureOffset::Geometric => {
                    let k = geometric(rng, 1.0 - self.config.gamma);
                    index.saturating_add(k as usize).min(last)
                }
                FutureOffset::Uniform => rng.random_range(index + 1..=last),
            }
        } else {
            return Ok(random(rng));
        };
        Ok(match Self::valid_in_trajectory(data, index, candidate, last) {
            Some(g) => g,
            None => random(rng),
        })
    }
}
