//! [`Td3Bc`]: goal-conditioned TD3+BC with hand-written gradients on faer matrix products.
//!
//! The update follows sfujim/TD3_BC (and CORL, d3rlpy) exactly, with goals concatenated to the
//! inputs: actor `[s, g] -> 512 -> 512 -> 3` with tanh, two critics `[s, g, a] -> 512 -> 512 ->
//! 512 -> 1`, targets as deep copies, target actions smoothed with clipped Gaussian noise and
//! clipped to [-1, 1], the critic loss the sum of the two MSEs to
//! y = r + gamma (1 - terminated) min(Q1', Q2'), the actor updated every `policy_freq` steps
//! (the step counter incremented first) on -lambda mean Q1(s, pi(s)) + mean (pi(s) - a)^2 with
//! lambda = alpha / mean |Q1| detached, and Polyak updates of all three targets inside that
//! delayed branch.

use std::path::Path;

use faer::Par;
use minav_core::{Action, Batch, Error, Metrics, OfflineAgent, Result};
use ndarray::{Array2, ArrayView2};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::checkpoint;
use crate::nn::{Adam, AdamConfig, Cache, Mlp, Output};
use crate::normalizer::Normalizer;

/// How the TD target combines the two target critics' values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TwinTarget {
    /// min(Q1', Q2'): TD3's clipped double Q, against overestimation. With a sparse reward and
    /// gamma = 0.99 it underestimates: each backup takes the lower of two noisy values, and the
    /// shortfall adds up along the path, so values of goals a few metres away vanish (measured
    /// in docs/results.md).
    #[default]
    Min,
    /// (Q1' + Q2') / 2: no per-step bias from the pair, so values propagate over long paths.
    Mean,
}

impl TwinTarget {
    /// The combined target value.
    pub fn combine(self, q1: f32, q2: f32) -> f32 {
        match self {
            Self::Min => q1.min(q2),
            Self::Mean => 0.5 * (q1 + q2),
        }
    }
}

/// TD3+BC's hyperparameters; the defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Td3BcConfig {
    /// Hidden width of the actor and the critics. Default 512.
    pub hidden: usize,
    /// Discount. Default 0.99.
    pub gamma: f32,
    /// Polyak rate of the targets. Default 0.005.
    pub tau: f32,
    /// Std of the target-action smoothing noise. Default 0.2.
    pub policy_noise: f32,
    /// Clip of that noise. Default 0.5.
    pub noise_clip: f32,
    /// The actor and targets update every this many steps. Default 2.
    pub policy_freq: u64,
    /// The RL weight alpha in lambda = alpha / mean |Q|. Default 2.5 (sparse goal tasks may need more).
    pub alpha: f32,
    /// The TD target y is clipped to `[lo, hi]`, the range every return lies in. Default
    /// `[0, 1]`: the sparse reward is 0 or 1 and a 1 ends the episode. Without the clip, the
    /// minimum of two noisy critics biases each target low and the bias compounds over the
    /// 1 / (1 - gamma) steps of the horizon until values of far goals fall below zero (measured
    /// in docs/results.md); HER clips the same way for its -1/0 reward. `[-inf, inf]` turns it off.
    pub target_range: [f32; 2],
    /// How the two target critics combine in y. Default [`TwinTarget::Min`] (TD3's clipped
    /// double Q, the method's form).
    pub twin_target: TwinTarget,
    /// The actor's Adam. Default lr 3e-4, betas (0.9, 0.999).
    pub actor_optim: AdamConfig,
    /// The critics' Adam. Default lr 3e-4, betas (0.9, 0.999).
    pub critic_optim: AdamConfig,
    /// Threads for matrix products; 0 uses every core. Default 0.
    pub threads: usize,
    /// Seed of the initial weights. Default 0.
    pub seed: u64,
}

impl Default for Td3BcConfig {
    fn default() -> Self {
        Self {
            hidden: 512,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_freq: 2,
            alpha: 2.5,
            target_range: [0.0, 1.0],
            twin_target: TwinTarget::Min,
            actor_optim: AdamConfig::default(),
            critic_optim: AdamConfig::default(),
            threads: 0,
            seed: 0,
        }
    }
}

impl Td3BcConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        check_shared(self.hidden, self.gamma, self.tau)?;
        for (f, v) in [("policy_noise", self.policy_noise), ("noise_clip", self.noise_clip), ("alpha", self.alpha)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::config(f, v, "must be finite and >= 0"));
            }
        }
        check_target_range(self.target_range)?;
        if self.policy_freq == 0 {
            return Err(Error::config("policy_freq", self.policy_freq, "must be >= 1"));
        }
        check_adam("actor_optim", self.actor_optim)?;
        check_adam("critic_optim", self.critic_optim)?;
        Ok(())
    }

    pub(crate) fn par(&self) -> Par {
        par_for(self.threads)
    }
}

/// The checks every agent config shares: `hidden >= 1`, `gamma` in (0, 1), `tau` in (0, 1].
pub(crate) fn check_shared(hidden: usize, gamma: f32, tau: f32) -> Result<()> {
    if hidden == 0 {
        return Err(Error::config("hidden", hidden, "must be >= 1"));
    }
    if !(gamma > 0.0 && gamma < 1.0) {
        return Err(Error::config("gamma", gamma, "must be in (0, 1)"));
    }
    if !(tau > 0.0 && tau <= 1.0) {
        return Err(Error::config("tau", tau, "must be in (0, 1]"));
    }
    Ok(())
}

/// An Adam config must have lr > 0, betas in [0, 1) and eps > 0.
pub(crate) fn check_adam(field: &'static str, o: AdamConfig) -> Result<()> {
    if !(o.lr.is_finite()
        && o.lr > 0.0
        && (0.0..1.0).contains(&o.beta1)
        && (0.0..1.0).contains(&o.beta2)
        && o.eps > 0.0)
    {
        return Err(Error::config(field, o, "need lr > 0, betas in [0, 1), eps > 0"));
    }
    if let Some(c) = o.cosine
        && (c.steps == 0 || !(c.final_lr.is_finite() && (0.0..=o.lr).contains(&c.final_lr)))
    {
        return Err(Error::config(field, o, "need cosine.steps >= 1 and cosine.final_lr in [0, lr]"));
    }
    Ok(())
}

/// The matrix products' parallelism for a thread count (0: every core).
pub(crate) fn par_for(threads: usize) -> Par {
    let n = if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
    if n <= 1 { Par::Seq } else { Par::rayon(n) }
}

/// The networks and optimiser state of a TD3+BC agent.
#[derive(Debug, Clone, PartialEq)]
pub struct Td3BcState {
    /// pi.
    pub actor: Mlp,
    /// pi'.
    pub actor_target: Mlp,
    /// Q1.
    pub critic1: Mlp,
    /// Q2.
    pub critic2: Mlp,
    /// Q1'.
    pub critic1_target: Mlp,
    /// Q2'.
    pub critic2_target: Mlp,
    /// The actor's Adam.
    pub actor_opt: Adam,
    /// Q1's Adam.
    pub critic1_opt: Adam,
    /// Q2's Adam.
    pub critic2_opt: Adam,
    /// Updates applied.
    pub total_it: u64,
}

impl Td3BcState {
    /// The six networks by their checkpoint prefixes (`actor`, `actor_target`, `critic1`,
    /// `critic2`, `critic1_target`, `critic2_target`).
    pub fn nets(&self) -> [(&'static str, &Mlp); 6] {
        [
            ("actor", &self.actor),
            ("actor_target", &self.actor_target),
            ("critic1", &self.critic1),
            ("critic2", &self.critic2),
            ("critic1_target", &self.critic1_target),
            ("critic2_target", &self.critic2_target),
        ]
    }

    /// [`nets`](Self::nets), mutably.
    pub fn nets_mut(&mut self) -> [(&'static str, &mut Mlp); 6] {
        [
            ("actor", &mut self.actor),
            ("actor_target", &mut self.actor_target),
            ("critic1", &mut self.critic1),
            ("critic2", &mut self.critic2),
            ("critic1_target", &mut self.critic1_target),
            ("critic2_target", &mut self.critic2_target),
        ]
    }
}

/// Goal-conditioned TD3+BC.
#[derive(Debug, Clone)]
pub struct Td3Bc {
    config: Td3BcConfig,
    normalizer: Normalizer,
    state: Td3BcState,
    par: Par,
    ws: Workspace,
}

/// Buffers reused across updates (allocated once: per-update allocations of this size cost more
/// in page faults than the products themselves).
#[derive(Debug, Clone, Default)]
struct Workspace {
    s: Vec<f32>,
    s2: Vec<f32>,
    gc: Vec<f32>,
    ga: Vec<f32>,
    a: Vec<f32>,
    x_actor_target: Vec<f32>,
    x_critic_target: Vec<f32>,
    x_critic: Vec<f32>,
    x_actor: Vec<f32>,
    x_q: Vec<f32>,
    a2: Vec<f32>,
    y: Vec<f32>,
    dq: Vec<f32>,
    dq2: Vec<f32>,
    dpi: Vec<f32>,
    cache_actor_target: Cache,
    cache_critic1_target: Cache,
    cache_critic2_target: Cache,
    cache_critic1: Cache,
    cache_critic2: Cache,
    cache_actor: Cache,
    cache_q: Cache,
    grad_actor: Option<crate::nn::MlpGrad>,
    grad_critic1: Option<crate::nn::MlpGrad>,
    grad_critic2: Option<crate::nn::MlpGrad>,
}

/// Row-wise concatenation of `[B, w_k]` matrices into `out` (its allocation is reused).
pub(crate) fn concat_rows_into(out: &mut Vec<f32>, parts: &[(&[f32], usize)], batch: usize) {
    out.clear();
    concat_rows_append(out, parts, batch);
}

/// As [`concat_rows_into`], appending `B` more rows after what `out` holds.
pub(crate) fn concat_rows_append(out: &mut Vec<f32>, parts: &[(&[f32], usize)], batch: usize) {
    for r in 0..batch {
        for (data, w) in parts {
            out.extend_from_slice(&data[r * w..(r + 1) * w]);
        }
    }
}

/// Row-wise concatenation into a new vector.
pub(crate) fn concat_rows(parts: &[(&[f32], usize)], batch: usize) -> Vec<f32> {
    let mut out = Vec::new();
    concat_rows_into(&mut out, parts, batch);
    out
}

/// A target range must have lo < hi (infinite bounds allowed, no NaN).
pub(crate) fn check_target_range(range: [f32; 2]) -> Result<()> {
    let [lo, hi] = range;
    if lo.is_nan() || hi.is_nan() || lo >= hi {
        return Err(Error::config("target_range", format!("[{lo}, {hi}]"), "needs lo < hi (and no NaN)"));
    }
    Ok(())
}

/// The TD target r + gamma (1 - terminated) q', clipped to `range` (the returns the reward can
/// give). TD3+BC and FQE share it.
pub fn td_target(reward: f32, terminated: f32, gamma: f32, next_q: f32, range: [f32; 2]) -> f32 {
    (reward + gamma * (1.0 - terminated) * next_q).clamp(range[0], range[1])
}

/// Runs `a` and `b`, on two threads when `parallel`.
pub(crate) fn both<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if parallel { rayon::join(a, b) } else { (a(), b()) }
}

/// One critic's MSE step towards `y`: forward, backward, Adam. Returns (loss, mean Q).
#[allow(clippy::too_many_arguments)]
pub(crate) fn critic_step(
    net: &mut Mlp,
    opt: &mut Adam,
    cache: &mut Cache,
    slot: &mut Option<crate::nn::MlpGrad>,
    dq: &mut Vec<f32>,
    x: &[f32],
    y: &[f32],
    b: usize,
    par: Par,
) -> (f64, f64) {
    net.forward(x, b, cache, par);
    let q = cache.output();
    dq.clear();
    dq.extend(q.iter().zip(y).map(|(q, y)| 2.0 * (q - y) / b as f32));
    let loss = q.iter().zip(y).map(|(q, y)| f64::from(q - y).powi(2)).sum::<f64>() / b as f64;
    let mean_q = q.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
    let grad = zeroed(slot, net);
    net.backward(cache, dq, Some(&mut *grad), false, par);
    opt.step(net, grad);
    (loss, mean_q)
}

/// A gradient buffer shaped like `net`, zeroed (allocated on first use only).
pub(crate) fn zeroed<'g>(slot: &'g mut Option<crate::nn::MlpGrad>, net: &Mlp) -> &'g mut crate::nn::MlpGrad {
    let g = slot.get_or_insert_with(|| net.zero_grad());
    g.zero();
    g
}

/// The values of a matrix, row-major.
pub(crate) fn flat(a: &Array2<f32>) -> Vec<f32> {
    a.as_standard_layout().iter().copied().collect()
}

impl Td3Bc {
    /// A fresh agent for embeddings of dimension `normalizer.dim()`, weights seeded by
    /// `config.seed`, initialised like PyTorch.
    ///
    /// # Errors
    ///
    /// As [`Td3BcConfig::validate`]; [`Error::Shape`] for an empty normaliser.
    pub fn new(config: Td3BcConfig, normalizer: Normalizer) -> Result<Self> {
        config.validate()?;
        let d = normalizer.dim();
        if d == 0 {
            return Err(Error::shape("normaliser dimension", "> 0", 0));
        }
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed);
        let h = config.hidden;
        let actor = Mlp::new(&[5 * d, h, h, 3], Output::Tanh, &mut rng);
        let critic1 = Mlp::new(&[5 * d + 3, h, h, h, 1], Output::Identity, &mut rng);
        let critic2 = Mlp::new(&[5 * d + 3, h, h, h, 1], Output::Identity, &mut rng);
        let state = Td3BcState {
            actor_opt: Adam::new(&actor, config.actor_optim),
            critic1_opt: Adam::new(&critic1, config.critic_optim),
            critic2_opt: Adam::new(&critic2, config.critic_optim),
            actor_target: actor.clone(),
            critic1_target: critic1.clone(),
            critic2_target: critic2.clone(),
            actor,
            critic1,
            critic2,
            total_it: 0,
        };
        Ok(Self { par: config.par(), config, normalizer, state, ws: Workspace::default() })
    }

    /// The configuration.
    pub fn config(&self) -> &Td3BcConfig {
        &self.config
    }

    /// The input normaliser.
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// The networks and optimiser state.
    pub fn state(&self) -> &Td3BcState {
        &self.state
    }

    /// Replaces the networks and optimiser state (shapes must match).
    pub fn state_mut(&mut self) -> &mut Td3BcState {
        &mut self.state
    }

    /// The embedding dimension d.
    pub fn dim(&self) -> usize {
        self.normalizer.dim()
    }

    fn normalize_into(normalizer: &Normalizer, a: &Array2<f32>, out: &mut Vec<f32>) {
        out.clear();
        out.extend(a.iter().copied());
        normalizer.apply(out);
    }

    fn check_batch(&self, batch: &Batch) -> Result<()> {
        batch.validate()?;
        let d = self.dim();
        if batch.goal_dim() != d || batch.state_dim() != minav_core::STACK_LEN * d {
            return Err(Error::shape(
                "Td3Bc batch",
                format!("states of {} and goals of {d} values", minav_core::STACK_LEN * d),
                format!("{} and {}", batch.state_dim(), batch.goal_dim()),
            ));
        }
        Ok(())
    }

    /// One update with the given target-smoothing noise (`[B, 3]` standard normal draws, scaled
    /// by `policy_noise` and clipped here), so that tests can fix the noise.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a batch or noise of the wrong dimensions.
    pub fn update_with_noise(&mut self, batch: &Batch, noise: &[f32]) -> Result<Metrics> {
        self.check_batch(batch)?;
        let b = batch.len();
        if noise.len() != b * 3 {
            return Err(Error::shape("target noise", b * 3, noise.len()));
        }
        let (d, par, c) = (self.dim(), self.par, self.config);
        let sd = minav_core::STACK_LEN * d;
        let ws = &mut self.ws;
        let st = &mut self.state;
        Self::normalize_into(&self.normalizer, &batch.states, &mut ws.s);
        Self::normalize_into(&self.normalizer, &batch.next_states, &mut ws.s2);
        Self::normalize_into(&self.normalizer, &batch.goals, &mut ws.gc);
        Self::normalize_into(&self.normalizer, &batch.actor_goals, &mut ws.ga);
        ws.a.clear();
        ws.a.extend(batch.actions.iter().copied());

        // The twin critics, and the two actor forward passes, are independent: on two or more
        // threads each runs on its own thread with single-threaded products, which keeps both
        // cores busy without synchronisation.
        let twin = !matches!(par, Par::Seq);
        let inner = if twin { Par::Seq } else { par };
        let actor_step = (st.total_it + 1).is_multiple_of(c.policy_freq);

        // Target: y = r + gamma (1 - terminated) min(Q1', Q2') (or their mean) at the smoothed
        // target action, clipped to the range of returns.
        // On actor steps the actor's own forward pass (it does not depend on the critics) runs
        // beside the target actor's.
        concat_rows_into(&mut ws.x_actor_target, &[(&ws.s2, sd), (&ws.gc, d)], b);
        if actor_step {
            concat_rows_into(&mut ws.x_actor, &[(&ws.s, sd), (&ws.ga, d)], b);
            let (xt, ct, xa, ca) = (&ws.x_actor_target, &mut ws.cache_actor_target, &ws.x_actor, &mut ws.cache_actor);
            let (nt, na) = (&st.actor_target, &st.actor);
            both(twin, || nt.forward(xt, b, ct, inner), || na.forward(xa, b, ca, inner));
        } else {
            st.actor_target.forward(&ws.x_actor_target, b, &mut ws.cache_actor_target, par);
        }
        ws.a2.clear();
        ws.a2.extend(
            ws.cache_actor_target
                .output()
                .iter()
                .zip(noise)
                .map(|(&p, &z)| (p + (z * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)).clamp(-1.0, 1.0)),
        );
        concat_rows_into(&mut ws.x_critic_target, &[(&ws.s2, sd), (&ws.gc, d), (&ws.a2, 3)], b);
        {
            let (x2, c1t, c2t) = (&ws.x_critic_target, &mut ws.cache_critic1_target, &mut ws.cache_critic2_target);
            let (n1, n2) = (&st.critic1_target, &st.critic2_target);
            both(twin, || n1.forward(x2, b, c1t, inner), || n2.forward(x2, b, c2t, inner));
        }
        let (q1t, q2t) = (ws.cache_critic1_target.output(), ws.cache_critic2_target.output());
        ws.y.clear();
        ws.y.extend((0..b).map(|i| {
            td_target(
                batch.rewards[i],
                batch.terminated[i],
                c.gamma,
                c.twin_target.combine(q1t[i], q2t[i]),
                c.target_range,
            )
        }));

        // Critics: the sum of the two MSEs.
        concat_rows_into(&mut ws.x_critic, &[(&ws.s, sd), (&ws.gc, d), (&ws.a, 3)], b);
        let mut metrics = Metrics::new();
        let (x, y) = (&ws.x_critic, &ws.y);
        let (n1, o1, c1, g1, d1) =
            (&mut st.critic1, &mut st.critic1_opt, &mut ws.cache_critic1, &mut ws.grad_critic1, &mut ws.dq);
        let (n2, o2, c2, g2, d2) =
            (&mut st.critic2, &mut st.critic2_opt, &mut ws.cache_critic2, &mut ws.grad_critic2, &mut ws.dq2);
        let ((loss1, mean_q), (loss2, _)) = both(
            twin,
            || critic_step(n1, o1, c1, g1, d1, x, y, b, inner),
            || critic_step(n2, o2, c2, g2, d2, x, y, b, inner),
        );
        let critic_loss = loss1 + loss2;
        metrics.insert("critic_loss".into(), critic_loss);
        metrics.insert("mean_q".into(), mean_q);
        metrics.insert("target_q".into(), ws.y.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64);
        metrics.insert("reward".into(), batch.rewards.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64);

        st.total_it += 1;
        if actor_step {
            let pi = ws.cache_actor.output();
            concat_rows_into(&mut ws.x_q, &[(&ws.s, sd), (&ws.ga, d), (pi, 3)], b);
            st.critic1.forward(&ws.x_q, b, &mut ws.cache_q, par);
            let q = ws.cache_q.output();
            let mean_abs = q.iter().map(|v| f64::from(v.abs())).sum::<f64>() / b as f64;
            let lambda = (f64::from(c.alpha) / mean_abs) as f32;
            let mean_qpi = q.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
            let bc = pi.iter().zip(&ws.a).map(|(p, a)| f64::from(p - a).powi(2)).sum::<f64>() / (b * 3) as f64;
            // dL/dQ = -lambda / B per row; back through Q1 to its action input.
            ws.dq.clear();
            ws.dq.resize(b, -lambda / b as f32);
            // Only the action columns of the critic's input gradient are needed.
            let dq_dpi = st
                .critic1
                .backward_cols(&mut ws.cache_q, &ws.dq, None, Some(sd + d..sd + d + 3), par)
                .expect("input gradient requested");
            let pi = ws.cache_actor.output();
            ws.dpi.clear();
            ws.dpi.extend((0..b * 3).map(|k| dq_dpi[k] + 2.0 * (pi[k] - ws.a[k]) / (b * 3) as f32));
            let grad = zeroed(&mut ws.grad_actor, &st.actor);
            st.actor.backward(&mut ws.cache_actor, &ws.dpi, Some(&mut *grad), false, par);
            st.actor_opt.step(&mut st.actor, grad);
            st.critic1_target.polyak(&st.critic1, c.tau);
            st.critic2_target.polyak(&st.critic2, c.tau);
            st.actor_target.polyak(&st.actor, c.tau);
            metrics.insert("actor_loss".into(), -f64::from(lambda) * mean_qpi + bc);
            metrics.insert("lambda".into(), f64::from(lambda));
            metrics.insert("bc_mse".into(), bc);
        }
        Ok(metrics)
    }

    fn check_input(&self, state: &[f32], goal: &[f32]) -> Result<()> {
        let d = self.dim();
        if state.len() != minav_core::STACK_LEN * d {
            return Err(Error::shape("Td3Bc::act state", minav_core::STACK_LEN * d, state.len()));
        }
        if goal.len() != d {
            return Err(Error::shape("Td3Bc::act goal", d, goal.len()));
        }
        minav_core::error::ensure_finite("Td3Bc::act state", state)?;
        minav_core::error::ensure_finite("Td3Bc::act goal", goal)
    }

    fn actor_input(&self, states: &[f32], goals: &[f32], b: usize) -> Vec<f32> {
        let d = self.dim();
        let (mut s, mut g) = (states.to_vec(), goals.to_vec());
        self.normalizer.apply(&mut s);
        self.normalizer.apply(&mut g);
        concat_rows(&[(&s, minav_core::STACK_LEN * d), (&g, d)], b)
    }

    /// Q1(s, pi(s, g), g) for a batch: the critic's value of the policy's own action.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for inputs of the wrong sizes.
    pub fn q_of_policy(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Vec<f32>> {
        let b = states.nrows();
        let d = self.dim();
        let sd = minav_core::STACK_LEN * d;
        if states.ncols() != sd || goals.dim() != (b, d) {
            return Err(Error::shape(
                "q_of_policy inputs",
                format!("[B, {sd}] and [B, {d}]"),
                format!("{:?} and {:?}", states.dim(), goals.dim()),
            ));
        }
        let (s, g) = (flat(&states.to_owned()), flat(&goals.to_owned()));
        let pi = self.state.actor.infer(&self.actor_input(&s, &g, b), b, self.par);
        let (mut sn, mut gn) = (s, g);
        self.normalizer.apply(&mut sn);
        self.normalizer.apply(&mut gn);
        Ok(self.state.critic1.infer(&concat_rows(&[(&sn, sd), (&gn, d), (&pi, 3)], b), b, self.par))
    }
}

impl OfflineAgent for Td3Bc {
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics> {
        let noise: Vec<f32> = (0..batch.len() * 3).map(|_| StandardNormal.sample(rng)).collect();
        self.update_with_noise(batch, &noise)
    }

    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        self.check_input(state, goal)?;
        let out = self.state.actor.infer(&self.actor_input(state, goal, 1), 1, Par::Seq);
        Action::clamped(out[0], out[1], out[2])
    }

    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        let b = states.nrows();
        if goals.nrows() != b {
            return Err(Error::shape("act_batch goals rows", b, goals.nrows()));
        }
        let (s, g) = (flat(&states.to_owned()), flat(&goals.to_owned()));
        for r in 0..b {
            self.check_input(
                &s[r * states.ncols()..(r + 1) * states.ncols()],
                &g[r * goals.ncols()..(r + 1) * goals.ncols()],
            )?;
        }
        let out = self.state.actor.infer(&self.actor_input(&s, &g, b), b, self.par);
        Ok(Array2::from_shape_vec((b, 3), out.into_iter().map(|v| v.clamp(-1.0, 1.0)).collect()).expect("3 per row"))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        checkpoint::save(self, dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        let loaded = checkpoint::load(dir, Some(self.config.threads))?;
        checkpoint::check_fits(dir, (self.dim(), self.config.hidden), (loaded.dim(), loaded.config.hidden))?;
        *self = loaded;
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.state.total_it
    }

    fn name(&self) -> String {
        "td3bc".into()
    }
}

impl Td3Bc {
    pub(crate) fn from_parts(config: Td3BcConfig, normalizer: Normalizer, state: Td3BcState) -> Self {
        Self { par: config.par(), config, normalizer, state, ws: Workspace::default() }
    }
}
