//! [`Gcivl`]: goal-conditioned implicit V-learning (OGBench's GCIVL, Park et al. 2024, after
//! IQL, Kostrikov et al. 2022), on the same faer networks as [`Td3Bc`](crate::Td3Bc).
//!
//! TD3+BC learns Q of its own actor, so every backup asks the critic about actions the data
//! never took; with the sparse goal reward those values shrink along the path (see
//! docs/results.md). GCIVL learns values only from the data's own transitions:
//!
//! - two value networks `V_k([s, g])`, fitted by expectile regression (expectile tau > 0.5
//!   leans towards the best outcomes the data shows, so V approaches the optimal value
//!   in-sample) to `y_k = r + gamma (1 - terminated) V'_k(s', g)`, each weighted by
//!   `|tau - 1(A < 0)|` with the shared advantage `A = r + gamma (1 - terminated) c(V'_1(s', g),
//!   V'_2(s', g)) - (V'_1(s, g) + V'_2(s, g)) / 2` (`c` the [`TwinTarget`]), targets clipped to
//!   the range of returns, Polyak targets every step;
//! - a deterministic tanh actor on the actor goals, fitted one of two ways ([`Extraction`]):
//!   - **AWR** (GCIVL's): minimise `mean_b w_b mean_j (pi_j(s_b, g_b) - a_bj)^2` with
//!     `w = min(exp(beta A_pi), w_max)` and `A_pi = V(s', g) - V(s, g)` (`V` the mean of the two
//!     online networks). This is OGBench's Gaussian actor with a fixed standard deviation, whose
//!     log-likelihood is this squared error.
//!   - **DDPG+BC**: a critic `Q([s, g, a])` regressed onto the in-sample target
//!     `r + gamma (1 - terminated) c(V'_1(s', g), V'_2(s', g))`, and TD3+BC's actor loss on it,
//!     `-lambda mean Q(s, pi(s, g), g) + mean (pi - a)^2` with `lambda = alpha / mean |Q|`.
//!
//! With a privileged critic ([`Gcivl::with_privileged_critic`], [`Gcivl::step_privileged`]) the
//! value networks and the critic take their states, goals, rewards and terminations from a
//! second batch of the same transitions in another space (the recorded poses' features at
//! training time), and DDPG+BC's actor, fed the embeddings, follows that critic's action
//! gradient; AWR's advantage comes from those values likewise.
//!
//! OGBench's reward is -1 per step and 0 at the goal; minav's is 1 at the goal and 0 before, so
//! that values lie in [0, 1] and one step of progress is worth about `1 - gamma` of value. AWR's
//! advantage is therefore divided by `1 - gamma` before the temperature applies, and `beta`
//! keeps OGBench's meaning: per step of progress. (Expectile regression, the clip and DDPG+BC's
//! `lambda` do not depend on that affine change of reward.)

use std::path::Path;

use faer::Par;
use minav_core::{Action, Batch, Error, Metrics, OfflineAgent, Result, STACK_LEN};
use ndarray::{Array2, ArrayView2};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::nn::{Adam, AdamConfig, Cache, Mlp, MlpGrad, Output};
use crate::normalizer::Normalizer;
use crate::td3bc::{
    TwinTarget, both, check_adam, check_shared, check_target_range, concat_rows, concat_rows_append, concat_rows_into,
    critic_step, flat, par_for, td_target, zeroed,
};

/// How GCIVL's actor is fitted to the learned values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Extraction {
    /// Advantage-weighted regression onto the data's actions with weights
    /// `min(exp(beta (V(s', g) - V(s, g)) / (1 - gamma)), w_max)` (GCIVL's; no Q network).
    #[default]
    Awr,
    /// DDPG+BC (TD3+BC's actor loss) on a critic `Q([s, g, a])` fitted by regression to the
    /// in-sample target `r + gamma (1 - terminated) c(V'_1(s', g), V'_2(s', g))`: the values stay
    /// in-sample, and the actor follows Q's action gradient (Park et al. 2024 found this
    /// extraction stronger than AWR). Adds one critic network.
    DdpgBc,
}

/// GCIVL's hyperparameters. Defaults are OGBench's `gcivl` (expectile 0.9, temperature 10,
/// weights clipped at 100, Polyak 0.005 every step, lr 3e-4) at the widths of the method's
/// TD3+BC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GcivlConfig {
    /// Hidden width of the actor (two hidden layers) and the value networks (three). Default 512.
    pub hidden: usize,
    /// Hidden width of the actor alone (the network that acts), where it should differ from
    /// `hidden`: an actor on image features beside values (and a teacher) on pose features has
    /// the harder function to fit. Default: `hidden`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actor_hidden: Option<usize>,
    /// Discount. Default 0.99.
    pub gamma: f32,
    /// Polyak rate of the target value networks, applied every update. Default 0.005.
    pub tau: f32,
    /// The expectile tau of the value loss, in (0, 1); 0.5 is plain regression (the data's own
    /// value), larger leans towards the best the data shows. Default 0.9.
    pub expectile: f32,
    /// How the actor is fitted. Default [`Extraction::Awr`] (GCIVL's).
    pub extraction: Extraction,
    /// AWR's temperature beta, per step of progress (see the module docs). Default 10.
    pub temperature: f32,
    /// AWR's largest weight exp(beta A). Default 100.
    pub max_weight: f32,
    /// DDPG+BC's RL weight alpha in lambda = alpha / mean |Q|, as TD3+BC's. Default 2.5.
    pub alpha: f32,
    /// How the two target values combine in the shared advantage. Default
    /// [`TwinTarget::Min`] (OGBench's).
    pub twin_target: TwinTarget,
    /// TD targets are clipped to `[lo, hi]`. Default `[0, 1]`, as
    /// [`Td3BcConfig::target_range`](crate::Td3BcConfig::target_range).
    pub target_range: [f32; 2],
    /// The actor's Adam. Default lr 3e-4.
    pub actor_optim: AdamConfig,
    /// The value networks' Adam. Default lr 3e-4.
    pub value_optim: AdamConfig,
    /// Threads for matrix products; 0 uses every core. Default 0.
    pub threads: usize,
    /// Seed of the initial weights. Default 0.
    pub seed: u64,
    /// A privileged teacher for DDPG+BC's actor ([`TeacherConfig`]); needs a privileged critic
    /// ([`Gcivl::with_privileged_critic`]) and [`Extraction::DdpgBc`]. Default none. In TOML,
    /// an empty `[train.gcivl.teacher]` table selects the defaults and `teacher = false` (in
    /// `[train.gcivl]`) switches it off ([`minav_core::switch`]).
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "minav_core::switch::table")]
    pub teacher: Option<TeacherConfig>,
}

/// A teacher actor for an agent with a privileged critic ("learning by cheating", Chen et al.
/// 2019, offline): a second actor that sees the critic's inputs (the recorded poses' features)
/// and is fitted by DDPG+BC through the same critic, while the student, the actor on the
/// embeddings that is deployed, regresses onto the teacher's actions as well as (or instead of)
/// the data's and follows the critic's action gradient. Where the critic's space makes the task
/// easy (the pose features tell every place apart), the teacher's action is a direct,
/// goal-directed target for the student, where the data's own actions are exploration noise.
///
/// The student's loss is `-lambda_s mean Q(s_c, pi(s, g), g_c) + mean (pi - t)^2` with
/// `t = (1 - blend) a + blend pi_T(s_c, g_c)` (`pi_T` before its own update, held constant) and
/// `lambda_s = student_alpha / mean |Q|`; the teacher's is DDPG+BC's with the agent's `alpha`.
/// Only the student is saved as the policy that acts; the teacher is kept in checkpoints (as
/// `teacher.*`) so that training resumes exactly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeacherConfig {
    /// The teacher's share of the student's regression target, in [0, 1]: 0 is DDPG+BC's own
    /// target (the data's actions; the teacher then only trains), 1 the teacher's action alone.
    /// Default 1.
    pub blend: f32,
    /// The student's RL weight alpha (as DDPG+BC's); 0 makes the student pure distillation of
    /// the teacher. Default: the agent's `alpha`.
    pub student_alpha: Option<f32>,
}

impl Default for TeacherConfig {
    fn default() -> Self {
        Self { blend: 1.0, student_alpha: None }
    }
}

impl TeacherConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.blend) {
            return Err(Error::config("teacher.blend", self.blend, "must be in [0, 1]"));
        }
        if let Some(a) = self.student_alpha
            && !(a.is_finite() && a >= 0.0)
        {
            return Err(Error::config("teacher.student_alpha", a, "must be finite and >= 0"));
        }
        Ok(())
    }
}

impl Default for GcivlConfig {
    fn default() -> Self {
        Self {
            hidden: 512,
            actor_hidden: None,
            gamma: 0.99,
            tau: 0.005,
            expectile: 0.9,
            extraction: Extraction::Awr,
            temperature: 10.0,
            max_weight: 100.0,
            alpha: 2.5,
            twin_target: TwinTarget::Min,
            target_range: [0.0, 1.0],
            actor_optim: AdamConfig::default(),
            value_optim: AdamConfig::default(),
            threads: 0,
            seed: 0,
            teacher: None,
        }
    }
}

impl GcivlConfig {
    /// The actor's hidden width: `actor_hidden`, else `hidden`.
    pub fn actor_width(&self) -> usize {
        self.actor_hidden.unwrap_or(self.hidden)
    }

    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        check_shared(self.hidden, self.gamma, self.tau)?;
        if self.actor_hidden == Some(0) {
            return Err(Error::config("actor_hidden", 0, "must be >= 1"));
        }
        if !(self.expectile > 0.0 && self.expectile < 1.0) {
            return Err(Error::config("expectile", self.expectile, "must be in (0, 1)"));
        }
        if !(self.temperature.is_finite() && self.temperature >= 0.0) {
            return Err(Error::config("temperature", self.temperature, "must be finite and >= 0"));
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return Err(Error::config("alpha", self.alpha, "must be finite and >= 0"));
        }
        if !(self.max_weight.is_finite() && self.max_weight > 0.0) {
            return Err(Error::config("max_weight", self.max_weight, "must be finite and > 0"));
        }
        check_target_range(self.target_range)?;
        check_adam("actor_optim", self.actor_optim)?;
        check_adam("value_optim", self.value_optim)?;
        if let Some(t) = &self.teacher {
            t.validate()?;
            if self.extraction != Extraction::DdpgBc {
                return Err(Error::config(
                    "teacher",
                    "set",
                    "a teacher needs extraction = \"ddpg-bc\" (it learns through the critic Q)",
                ));
            }
        }
        Ok(())
    }

    fn par(&self) -> Par {
        par_for(self.threads)
    }
}

/// The expectile weight `|tau - 1(adv < 0)|`: tau where the advantage is >= 0, else 1 - tau.
pub fn expectile_weight(adv: f32, expectile: f32) -> f32 {
    if adv >= 0.0 { expectile } else { 1.0 - expectile }
}

/// The actor's weight for a value advantage `adv` (in value units): `min(exp(beta adv / (1 -
/// gamma)), max_weight)`.
pub fn awr_weight(adv: f32, gamma: f32, temperature: f32, max_weight: f32) -> f32 {
    (temperature * adv / (1.0 - gamma)).exp().min(max_weight)
}

/// The networks and optimiser state of a GCIVL agent.
#[derive(Debug, Clone, PartialEq)]
pub struct GcivlState {
    /// pi.
    pub actor: Mlp,
    /// V1.
    pub value1: Mlp,
    /// V2.
    pub value2: Mlp,
    /// V1'.
    pub value1_target: Mlp,
    /// V2'.
    pub value2_target: Mlp,
    /// The actor's Adam.
    pub actor_opt: Adam,
    /// V1's Adam.
    pub value1_opt: Adam,
    /// V2's Adam.
    pub value2_opt: Adam,
    /// Q and its Adam ([`Extraction::DdpgBc`] only).
    pub critic: Option<(Mlp, Adam)>,
    /// The teacher actor on the critic's inputs and its Adam ([`GcivlConfig::teacher`] only).
    pub teacher: Option<(Mlp, Adam)>,
    /// Updates applied.
    pub total_it: u64,
}

impl GcivlState {
    /// The networks by their checkpoint prefixes (`actor`, `value1`, `value2`,
    /// `value1_target`, `value2_target`, `critic` with DDPG+BC, and `teacher` with one).
    pub fn nets(&self) -> Vec<(&'static str, &Mlp)> {
        let mut out = vec![
            ("actor", &self.actor),
            ("value1", &self.value1),
            ("value2", &self.value2),
            ("value1_target", &self.value1_target),
            ("value2_target", &self.value2_target),
        ];
        out.extend(self.critic.as_ref().map(|(q, _)| ("critic", q)));
        out.extend(self.teacher.as_ref().map(|(t, _)| ("teacher", t)));
        out
    }

    /// [`nets`](Self::nets), mutably.
    pub fn nets_mut(&mut self) -> Vec<(&'static str, &mut Mlp)> {
        let mut out = vec![
            ("actor", &mut self.actor),
            ("value1", &mut self.value1),
            ("value2", &mut self.value2),
            ("value1_target", &mut self.value1_target),
            ("value2_target", &mut self.value2_target),
        ];
        out.extend(self.critic.as_mut().map(|(q, _)| ("critic", q)));
        out.extend(self.teacher.as_mut().map(|(t, _)| ("teacher", t)));
        out
    }

    /// The optimisers with their networks' prefixes.
    pub fn opts(&self) -> Vec<(&'static str, &Adam, &Mlp)> {
        let mut out = vec![
            ("actor", &self.actor_opt, &self.actor),
            ("value1", &self.value1_opt, &self.value1),
            ("value2", &self.value2_opt, &self.value2),
        ];
        out.extend(self.critic.as_ref().map(|(q, o)| ("critic", o, q)));
        out.extend(self.teacher.as_ref().map(|(t, o)| ("teacher", o, t)));
        out
    }

    /// The optimisers with their networks' prefixes, mutably.
    pub fn opts_mut(&mut self) -> Vec<(&'static str, &mut Adam, &Mlp)> {
        let mut out = vec![
            ("actor", &mut self.actor_opt, &self.actor),
            ("value1", &mut self.value1_opt, &self.value1),
            ("value2", &mut self.value2_opt, &self.value2),
        ];
        out.extend(self.critic.as_mut().map(|(q, o)| ("critic", o, &*q)));
        out.extend(self.teacher.as_mut().map(|(t, o)| ("teacher", o, &*t)));
        out
    }
}

#[derive(Debug, Clone, Default)]
struct Workspace {
    /// The actor's state and goal.
    s: Vec<f32>,
    ga: Vec<f32>,
    /// The values' inputs: s, s', the critic goal and the actor goal, in the critic's space
    /// (`cs` and `cga` filled only for a privileged critic; otherwise `s` and `ga` serve).
    cs: Vec<f32>,
    s2: Vec<f32>,
    gc: Vec<f32>,
    cga: Vec<f32>,
    /// `[[s2, gc]; [s, gc]]`: the target networks' inputs, 2B rows.
    x_target: Vec<f32>,
    /// `[s, ga]`, the actor's input.
    x_actor: Vec<f32>,
    /// With AWR, `[[s, ga]; [s2, ga]]` in the critic's space (the advantage's inputs).
    x_adv: Vec<f32>,
    a: Vec<f32>,
    y1: Vec<f32>,
    y2: Vec<f32>,
    w: Vec<f32>,
    dv1: Vec<f32>,
    dv2: Vec<f32>,
    dpi: Vec<f32>,
    x_q: Vec<f32>,
    yq: Vec<f32>,
    dq: Vec<f32>,
    cache_q: Cache,
    grad_q: Option<MlpGrad>,
    /// The teacher's input `[cs, cga]`, the student's regression target and the teacher's
    /// output gradient (with a teacher only).
    x_teacher: Vec<f32>,
    bc_target: Vec<f32>,
    dpt: Vec<f32>,
    cache_teacher: Cache,
    grad_teacher: Option<MlpGrad>,
    cache_t1: Cache,
    cache_t2: Cache,
    cache_v1: Cache,
    cache_v2: Cache,
    cache_actor: Cache,
    grad_actor: Option<MlpGrad>,
    grad_v1: Option<MlpGrad>,
    grad_v2: Option<MlpGrad>,
}

/// Goal-conditioned implicit V-learning with an advantage-weighted deterministic actor.
#[derive(Debug, Clone)]
pub struct Gcivl {
    config: GcivlConfig,
    normalizer: Normalizer,
    /// The privileged critic's own normaliser (and so its input dimension), if any.
    critic_normalizer: Option<Normalizer>,
    state: GcivlState,
    par: Par,
    ws: Workspace,
}

/// One value network's expectile step towards `y` with weights `|tau - 1(adv < 0)|` given per
/// row in `w`. Returns (loss, mean V).
#[allow(clippy::too_many_arguments)]
fn value_step(
    net: &mut Mlp,
    opt: &mut Adam,
    cache: &mut Cache,
    slot: &mut Option<MlpGrad>,
    dv: &mut Vec<f32>,
    x: &[f32],
    y: &[f32],
    w: &[f32],
    b: usize,
    par: Par,
) -> (f64, f64) {
    net.forward(x, b, cache, par);
    let v = cache.output();
    dv.clear();
    dv.extend((0..b).map(|i| 2.0 * w[i] * (v[i] - y[i]) / b as f32));
    let loss = (0..b).map(|i| f64::from(w[i]) * f64::from(v[i] - y[i]).powi(2)).sum::<f64>() / b as f64;
    let mean_v = v.iter().map(|&x| f64::from(x)).sum::<f64>() / b as f64;
    let grad = zeroed(slot, net);
    net.backward(cache, dv, Some(&mut *grad), false, par);
    opt.step(net, grad);
    (loss, mean_v)
}

/// DDPG+BC's action gradient: Q at the rows of `x` (whose last 3 columns, from `a_col`, are the
/// actions), then `d(-lambda mean Q)/da` with `lambda = alpha / mean |Q|` (0 when alpha is 0).
/// Returns the gradient, `[B, 3]` row-major, lambda and mean Q.
#[allow(clippy::too_many_arguments)]
fn q_action_gradient<'c>(
    q: &Mlp,
    cache: &'c mut Cache,
    dq: &mut Vec<f32>,
    x: &[f32],
    alpha: f32,
    b: usize,
    a_col: usize,
    par: Par,
) -> (&'c [f32], f32, f64) {
    q.forward(x, b, cache, par);
    let qpi = cache.output();
    let mean_q = qpi.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64;
    let lambda = if alpha == 0.0 {
        0.0
    } else {
        (f64::from(alpha) / (qpi.iter().map(|v| f64::from(v.abs())).sum::<f64>() / b as f64)) as f32
    };
    dq.clear();
    dq.resize(b, -lambda / b as f32);
    let grad = q.backward_cols(cache, dq, None, Some(a_col..a_col + 3), par).expect("input gradient requested");
    (grad, lambda, mean_q)
}

/// `a`'s values, normalised, into `out`.
fn normalized(normalizer: &Normalizer, a: &Array2<f32>, out: &mut Vec<f32>) {
    out.clear();
    out.extend(a.iter().copied());
    normalizer.apply(out);
}

/// Checks a batch for an agent on embeddings of dimension `d`.
pub(crate) fn check_batch(what: &str, batch: &Batch, d: usize) -> Result<()> {
    batch.validate()?;
    let sd = STACK_LEN * d;
    if batch.goal_dim() != d || batch.state_dim() != sd {
        return Err(Error::shape(
            what,
            format!("states of {sd} and goals of {d} values"),
            format!("{} and {}", batch.state_dim(), batch.goal_dim()),
        ));
    }
    Ok(())
}

/// Checks an agent's inputs: states `[B, STACK_LEN d]` and goals `[B, d]`, all finite.
pub(crate) fn check_pair(what: &str, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>, d: usize) -> Result<()> {
    let b = states.nrows();
    if states.ncols() != STACK_LEN * d || goals.dim() != (b, d) {
        return Err(Error::shape(
            what,
            format!("[B, {}] and [B, {d}]", STACK_LEN * d),
            format!("{:?} and {:?}", states.dim(), goals.dim()),
        ));
    }
    for (part, a) in [("states", states), ("goals", goals)] {
        // The index counts row-major, whatever the view's layout.
        if let Some(index) = a.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: format!("{what}: {part}"), index });
        }
    }
    Ok(())
}

/// Checks the batch of a plain update (`agent` names the type in errors): the agent has no
/// privileged critic, and the batch fits the dimension `d`.
pub(crate) fn check_plain(agent: &str, privileged: bool, batch: &Batch, d: usize) -> Result<()> {
    if privileged {
        return Err(Error::config(
            "critic",
            "privileged",
            format!(
                "this agent's values learn on other inputs than its actor's: update it with \
                 {agent}::step_privileged (or train::train with `pose_critic`)"
            ),
        ));
    }
    check_batch(&format!("{agent} batch"), batch, d)
}

/// Checks the two batches of a privileged update (`agent` names the type in errors): the agent
/// has a privileged critic, the batches fit the actor's dimension `d` and the critic's `p`, and
/// they hold the same transitions (sizes and actions).
pub(crate) fn check_privileged(
    agent: &str,
    privileged: bool,
    batch: &Batch,
    critic_batch: &Batch,
    d: usize,
    p: usize,
) -> Result<()> {
    if !privileged {
        return Err(Error::config(
            "critic",
            "symmetric",
            format!("this agent has no privileged critic: update it with {agent}::step"),
        ));
    }
    check_batch(&format!("{agent} batch"), batch, d)?;
    check_batch(&format!("{agent} critic batch"), critic_batch, p)?;
    if critic_batch.len() != batch.len() || critic_batch.actions != batch.actions {
        return Err(Error::shape(
            format!("{agent} critic batch"),
            format!("the batch's {} transitions and actions", batch.len()),
            format!("{} transitions, other actions", critic_batch.len()),
        ));
    }
    Ok(())
}

impl Gcivl {
    /// A fresh agent for embeddings of dimension `normalizer.dim()`, weights seeded by
    /// `config.seed`, initialised like PyTorch.
    ///
    /// # Errors
    ///
    /// As [`GcivlConfig::validate`]; [`Error::Shape`] for an empty normaliser.
    pub fn new(config: GcivlConfig, normalizer: Normalizer) -> Result<Self> {
        Self::build(config, normalizer, None)
    }

    /// A fresh agent with a privileged critic (asymmetric actor-critic, Pinto et al. 2018): the
    /// value networks and DDPG+BC's critic see states and goals in another space than the
    /// actor's, of dimension `critic_normalizer.dim()` (e.g. [`PoseFeatures`](crate::PoseFeatures)
    /// of the recorded poses), while the actor, the only network used to act, sees the
    /// embeddings (`normalizer.dim()`). Train it with [`step_privileged`](Self::step_privileged).
    ///
    /// # Errors
    ///
    /// As [`new`](Self::new), and [`Error::Shape`] for an empty critic normaliser.
    pub fn with_privileged_critic(
        config: GcivlConfig,
        normalizer: Normalizer,
        critic_normalizer: Normalizer,
    ) -> Result<Self> {
        if critic_normalizer.dim() == 0 {
            return Err(Error::shape("critic normaliser dimension", "> 0", 0));
        }
        Self::build(config, normalizer, Some(critic_normalizer))
    }

    fn build(config: GcivlConfig, normalizer: Normalizer, critic_normalizer: Option<Normalizer>) -> Result<Self> {
        config.validate()?;
        if config.teacher.is_some() && critic_normalizer.is_none() {
            return Err(Error::config(
                "teacher",
                "set",
                "a teacher needs a privileged critic (Gcivl::with_privileged_critic; `[train.pose_critic]`): \
                 on the actor's own inputs it would be a second copy of the actor",
            ));
        }
        let d = normalizer.dim();
        if d == 0 {
            return Err(Error::shape("normaliser dimension", "> 0", 0));
        }
        let p = critic_normalizer.as_ref().map_or(d, Normalizer::dim);
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed);
        let h = config.hidden;
        let a = config.actor_width();
        let actor = Mlp::new(&[5 * d, a, a, 3], Output::Tanh, &mut rng);
        let value1 = Mlp::new(&[5 * p, h, h, h, 1], Output::Identity, &mut rng);
        let value2 = Mlp::new(&[5 * p, h, h, h, 1], Output::Identity, &mut rng);
        let critic = (config.extraction == Extraction::DdpgBc).then(|| {
            let q = Mlp::new(&[5 * p + 3, h, h, h, 1], Output::Identity, &mut rng);
            let opt = Adam::new(&q, config.value_optim);
            (q, opt)
        });
        // Drawn after every other network, so that an agent without one starts the same.
        let teacher = config.teacher.map(|_| {
            let t = Mlp::new(&[5 * p, h, h, 3], Output::Tanh, &mut rng);
            let opt = Adam::new(&t, config.actor_optim);
            (t, opt)
        });
        let state = GcivlState {
            critic,
            teacher,
            actor_opt: Adam::new(&actor, config.actor_optim),
            value1_opt: Adam::new(&value1, config.value_optim),
            value2_opt: Adam::new(&value2, config.value_optim),
            value1_target: value1.clone(),
            value2_target: value2.clone(),
            actor,
            value1,
            value2,
            total_it: 0,
        };
        Ok(Self::from_parts(config, normalizer, critic_normalizer, state))
    }

    pub(crate) fn from_parts(
        config: GcivlConfig,
        normalizer: Normalizer,
        critic_normalizer: Option<Normalizer>,
        state: GcivlState,
    ) -> Self {
        Self { par: config.par(), config, normalizer, critic_normalizer, state, ws: Workspace::default() }
    }

    /// The configuration.
    pub fn config(&self) -> &GcivlConfig {
        &self.config
    }

    /// The input normaliser.
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// The networks and optimiser state.
    pub fn state(&self) -> &GcivlState {
        &self.state
    }

    /// The networks and optimiser state, mutably (shapes must stay).
    pub fn state_mut(&mut self) -> &mut GcivlState {
        &mut self.state
    }

    /// The privileged critic's normaliser, if the values learn on other inputs than the actor's.
    pub fn critic_normalizer(&self) -> Option<&Normalizer> {
        self.critic_normalizer.as_ref()
    }

    /// The teacher as an agent of its own, if this one has one ([`GcivlConfig::teacher`]): a
    /// GCIVL agent on the critic's inputs (of dimension [`critic_dim`](Self::critic_dim), with
    /// the critic's normaliser) whose actor is the teacher and whose values and critic are this
    /// agent's. It acts on the privileged inputs (pose features), so it measures what the
    /// student is taught; it does not deploy on images.
    pub fn teacher_agent(&self) -> Option<Gcivl> {
        let ((teacher, teacher_opt), critic_normalizer) =
            (self.state.teacher.as_ref()?, self.critic_normalizer.as_ref()?);
        let state =
            GcivlState { actor: teacher.clone(), actor_opt: teacher_opt.clone(), teacher: None, ..self.state.clone() };
        let config = GcivlConfig { teacher: None, actor_hidden: None, ..self.config };
        Some(Self::from_parts(config, critic_normalizer.clone(), None, state))
    }

    /// The embedding dimension d (the actor's inputs).
    pub fn dim(&self) -> usize {
        self.normalizer.dim()
    }

    /// The dimension of the values' inputs: the privileged critic's, else [`dim`](Self::dim).
    pub fn critic_dim(&self) -> usize {
        self.critic_normalizer.as_ref().map_or(self.dim(), Normalizer::dim)
    }

    fn value_normalizer(&self) -> &Normalizer {
        self.critic_normalizer.as_ref().unwrap_or(&self.normalizer)
    }

    fn input(normalizer: &Normalizer, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Vec<f32> {
        let b = states.nrows();
        let d = normalizer.dim();
        let (mut s, mut g) = (flat(&states.to_owned()), flat(&goals.to_owned()));
        normalizer.apply(&mut s);
        normalizer.apply(&mut g);
        concat_rows(&[(&s, STACK_LEN * d), (&g, d)], b)
    }

    /// V(s, g), the mean of the two online value networks, for a batch (in the critic's space:
    /// of dimension [`critic_dim`](Self::critic_dim)).
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for inputs of the wrong sizes, [`Error::NonFinite`](minav_core::Error)
    /// for NaN or infinite inputs.
    pub fn value(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Vec<f32>> {
        check_pair("Gcivl::value inputs", states, goals, self.critic_dim())?;
        let (b, x) = (states.nrows(), Self::input(self.value_normalizer(), states, goals));
        let v1 = self.state.value1.infer(&x, b, self.par);
        let v2 = self.state.value2.infer(&x, b, self.par);
        Ok(v1.iter().zip(&v2).map(|(a, b)| 0.5 * (a + b)).collect())
    }

    /// One update.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a batch of the wrong dimensions; [`Error::InvalidConfig`] for an
    /// agent with a privileged critic (it needs [`step_privileged`](Self::step_privileged)).
    pub fn step(&mut self, batch: &Batch) -> Result<Metrics> {
        check_plain("Gcivl", self.critic_normalizer.is_some(), batch, self.dim())?;
        self.update(batch, batch)
    }

    /// One update of an agent made by [`with_privileged_critic`](Self::with_privileged_critic):
    /// the actor learns on `batch` (its states, actor goals and actions), the values and the
    /// critic on `critic_batch`, the same transitions and goals in the critic's space (its
    /// states, next states, goals, actor goals, rewards and terminations).
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for batches of the wrong dimensions or sizes, or whose actions differ
    /// (they are not the same transitions); [`Error::InvalidConfig`] for an agent without a
    /// privileged critic.
    pub fn step_privileged(&mut self, batch: &Batch, critic_batch: &Batch) -> Result<Metrics> {
        check_privileged(
            "Gcivl",
            self.critic_normalizer.is_some(),
            batch,
            critic_batch,
            self.dim(),
            self.critic_dim(),
        )?;
        self.update(batch, critic_batch)
    }

    fn update(&mut self, batch: &Batch, critic_batch: &Batch) -> Result<Metrics> {
        let (d, p) = (self.dim(), self.critic_dim());
        let (sd, sp) = (STACK_LEN * d, STACK_LEN * p);
        let (b, c, par) = (batch.len(), self.config, self.par);
        let twin = !matches!(par, Par::Seq);
        let inner = if twin { Par::Seq } else { par };
        let mut ws = std::mem::take(&mut self.ws);
        normalized(&self.normalizer, &batch.states, &mut ws.s);
        normalized(&self.normalizer, &batch.actor_goals, &mut ws.ga);
        let vn = self.value_normalizer();
        normalized(vn, &critic_batch.next_states, &mut ws.s2);
        normalized(vn, &critic_batch.goals, &mut ws.gc);
        // The critic's s and actor goal: the actor's own unless the critic is privileged.
        let privileged = self.critic_normalizer.is_some();
        if privileged {
            normalized(vn, &critic_batch.states, &mut ws.cs);
            normalized(vn, &critic_batch.actor_goals, &mut ws.cga);
        }
        let (cs, cga) = if privileged { (&ws.cs, &ws.cga) } else { (&ws.s, &ws.ga) };
        let st = &mut self.state;

        // Targets at s' and s (one 2B-row pass per target network). The second half, [s, gc],
        // is also the online values' input.
        concat_rows_into(&mut ws.x_target, &[(&ws.s2, sp), (&ws.gc, p)], b);
        concat_rows_append(&mut ws.x_target, &[(cs, sp), (&ws.gc, p)], b);
        {
            let (x, c1, c2) = (&ws.x_target, &mut ws.cache_t1, &mut ws.cache_t2);
            let (n1, n2) = (&st.value1_target, &st.value2_target);
            both(twin, || n1.forward(x, 2 * b, c1, inner), || n2.forward(x, 2 * b, c2, inner));
        }
        let (t1, t2) = (ws.cache_t1.output(), ws.cache_t2.output());
        let (r, term) = (&critic_batch.rewards, &critic_batch.terminated);
        let target = |i: usize, v: f32| td_target(r[i], term[i], c.gamma, v, c.target_range);
        ws.y1.clear();
        ws.y1.extend((0..b).map(|i| target(i, t1[i])));
        ws.y2.clear();
        ws.y2.extend((0..b).map(|i| target(i, t2[i])));
        ws.w.clear();
        ws.w.extend((0..b).map(|i| {
            let adv = target(i, c.twin_target.combine(t1[i], t2[i])) - 0.5 * (t1[b + i] + t2[b + i]);
            expectile_weight(adv, c.expectile)
        }));

        // DDPG+BC's critic target: one step on the data, then the target values.
        ws.yq.clear();
        ws.yq.extend((0..b).map(|i| target(i, c.twin_target.combine(t1[i], t2[i]))));

        // The actor's input [s, ga]; for AWR, the advantage V(s', g) - V(s, g) at [s, ga] and
        // [s2, ga] in the critic's space comes from the online networks before this update
        // (OGBench differentiates both losses at the same parameters).
        concat_rows_into(&mut ws.x_actor, &[(&ws.s, sd), (&ws.ga, d)], b);
        let awr = if c.extraction == Extraction::Awr {
            concat_rows_into(&mut ws.x_adv, &[(cs, sp), (cga, p)], b);
            concat_rows_append(&mut ws.x_adv, &[(&ws.s2, sp), (cga, p)], b);
            let (x, c1, c2) = (&ws.x_adv, &mut ws.cache_v1, &mut ws.cache_v2);
            let (n1, n2) = (&st.value1, &st.value2);
            both(twin, || n1.forward(x, 2 * b, c1, inner), || n2.forward(x, 2 * b, c2, inner));
            let (a1, a2) = (ws.cache_v1.output(), ws.cache_v2.output());
            let v = |i: usize| 0.5 * (a1[i] + a2[i]);
            let adv: Vec<f32> = (0..b).map(|i| v(b + i) - v(i)).collect();
            let weights: Vec<f32> = adv.iter().map(|&a| awr_weight(a, c.gamma, c.temperature, c.max_weight)).collect();
            Some((adv, weights))
        } else {
            None
        };

        // Values: expectile regression.
        let (xv, y1, y2, w) = (&ws.x_target[b * (sp + p)..], &ws.y1, &ws.y2, &ws.w);
        let (n1, o1, c1, g1, d1) = (&mut st.value1, &mut st.value1_opt, &mut ws.cache_v1, &mut ws.grad_v1, &mut ws.dv1);
        let (n2, o2, c2, g2, d2) = (&mut st.value2, &mut st.value2_opt, &mut ws.cache_v2, &mut ws.grad_v2, &mut ws.dv2);
        let ((loss1, mean_v), (loss2, _)) = both(
            twin,
            || value_step(n1, o1, c1, g1, d1, xv, y1, w, b, inner),
            || value_step(n2, o2, c2, g2, d2, xv, y2, w, b, inner),
        );

        let mut metrics = Metrics::new();
        let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64;
        st.actor.forward(&ws.x_actor, b, &mut ws.cache_actor, par);
        ws.a.clear();
        ws.a.extend(batch.actions.iter().copied());
        let actions = &ws.a[..];
        let n = (b * 3) as f32;
        match (&awr, &mut st.critic) {
            (Some((adv, weights)), _) => {
                // Advantage-weighted regression onto the data's actions.
                let pi = ws.cache_actor.output();
                ws.dpi.clear();
                ws.dpi.extend((0..b * 3).map(|k| 2.0 * weights[k / 3] * (pi[k] - actions[k]) / n));
                let sq = |k: usize| f64::from(pi[k] - actions[k]).powi(2);
                let loss = (0..b * 3).map(|k| f64::from(weights[k / 3]) * sq(k)).sum::<f64>() / f64::from(n);
                metrics.insert("actor_loss".into(), loss);
                metrics.insert("bc_mse".into(), (0..b * 3).map(sq).sum::<f64>() / f64::from(n));
                metrics.insert("actor_adv".into(), mean(adv));
                metrics.insert("actor_weight".into(), mean(weights));
            }
            (None, Some((q, q_opt))) => {
                // The critic on the data's actions, then DDPG+BC through it.
                concat_rows_into(&mut ws.x_q, &[(cs, sp), (&ws.gc, p), (actions, 3)], b);
                let (loss, mean_q) =
                    critic_step(q, q_opt, &mut ws.cache_q, &mut ws.grad_q, &mut ws.dq, &ws.x_q, &ws.yq, b, par);
                // With a teacher: its action (before its own DDPG+BC step) blends into the
                // student's regression target.
                let (target, alpha) = match (&mut st.teacher, c.teacher) {
                    (Some((t, t_opt)), Some(tc)) => {
                        concat_rows_into(&mut ws.x_teacher, &[(cs, sp), (cga, p)], b);
                        t.forward(&ws.x_teacher, b, &mut ws.cache_teacher, par);
                        let pt = ws.cache_teacher.output();
                        ws.bc_target.clear();
                        ws.bc_target.extend((0..b * 3).map(|k| (1.0 - tc.blend) * actions[k] + tc.blend * pt[k]));
                        concat_rows_into(&mut ws.x_q, &[(cs, sp), (cga, p), (pt, 3)], b);
                        let (dq_dpt, lambda_t, _) =
                            q_action_gradient(q, &mut ws.cache_q, &mut ws.dq, &ws.x_q, c.alpha, b, sp + p, par);
                        let pt = ws.cache_teacher.output();
                        ws.dpt.clear();
                        ws.dpt.extend((0..b * 3).map(|k| dq_dpt[k] + 2.0 * (pt[k] - actions[k]) / n));
                        let bc_t =
                            (0..b * 3).map(|k| f64::from(pt[k] - actions[k]).powi(2)).sum::<f64>() / f64::from(n);
                        let grad = zeroed(&mut ws.grad_teacher, t);
                        t.backward(&mut ws.cache_teacher, &ws.dpt, Some(&mut *grad), false, par);
                        t_opt.step(t, grad);
                        metrics.insert("teacher_bc_mse".into(), bc_t);
                        metrics.insert("teacher_lambda".into(), f64::from(lambda_t));
                        (&ws.bc_target[..], tc.student_alpha.unwrap_or(c.alpha))
                    }
                    _ => (actions, c.alpha),
                };
                let pi = ws.cache_actor.output();
                concat_rows_into(&mut ws.x_q, &[(cs, sp), (cga, p), (pi, 3)], b);
                let (dq_dpi, lambda, mean_qpi) =
                    q_action_gradient(q, &mut ws.cache_q, &mut ws.dq, &ws.x_q, alpha, b, sp + p, par);
                let pi = ws.cache_actor.output();
                ws.dpi.clear();
                ws.dpi.extend((0..b * 3).map(|k| dq_dpi[k] + 2.0 * (pi[k] - target[k]) / n));
                let mse = |t: &[f32]| (0..b * 3).map(|k| f64::from(pi[k] - t[k]).powi(2)).sum::<f64>() / f64::from(n);
                let (bc, fit) = (mse(actions), mse(target));
                metrics.insert("critic_loss".into(), loss);
                metrics.insert("mean_q".into(), mean_q);
                metrics.insert("lambda".into(), f64::from(lambda));
                metrics.insert("actor_loss".into(), -f64::from(lambda) * mean_qpi + fit);
                metrics.insert("bc_mse".into(), bc);
                if st.teacher.is_some() {
                    metrics.insert("distill_mse".into(), fit);
                }
            }
            (None, None) => {
                return Err(Error::config(
                    "extraction",
                    "ddpg-bc",
                    "the agent's state has no critic network (was it replaced through state_mut?)",
                ));
            }
        }
        let grad = zeroed(&mut ws.grad_actor, &st.actor);
        st.actor.backward(&mut ws.cache_actor, &ws.dpi, Some(&mut *grad), false, par);
        st.actor_opt.step(&mut st.actor, grad);
        st.value1_target.polyak(&st.value1, c.tau);
        st.value2_target.polyak(&st.value2, c.tau);
        st.total_it += 1;

        metrics.insert("value_loss".into(), loss1 + loss2);
        metrics.insert("mean_v".into(), mean_v);
        metrics.insert("target_v".into(), mean(&ws.y1));
        metrics.insert("reward".into(), critic_batch.rewards.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64);
        self.ws = ws;
        Ok(metrics)
    }
}

impl OfflineAgent for Gcivl {
    fn update(&mut self, batch: &Batch, _rng: &mut dyn Rng) -> Result<Metrics> {
        self.step(batch)
    }

    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        let d = self.dim();
        if state.len() != STACK_LEN * d {
            return Err(Error::shape("Gcivl::act state", STACK_LEN * d, state.len()));
        }
        if goal.len() != d {
            return Err(Error::shape("Gcivl::act goal", d, goal.len()));
        }
        let s = ArrayView2::from_shape((1, state.len()), state).expect("one row");
        let g = ArrayView2::from_shape((1, d), goal).expect("one row");
        let a = self.act_batch(s, g)?;
        Action::clamped(a[[0, 0]], a[[0, 1]], a[[0, 2]])
    }

    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        check_pair("Gcivl::act_batch inputs", states, goals, self.dim())?;
        let b = states.nrows();
        let par = if b == 1 { Par::Seq } else { self.par };
        let out = self.state.actor.infer(&Self::input(&self.normalizer, states, goals), b, par);
        Ok(Array2::from_shape_vec((b, 3), out.into_iter().map(|v| v.clamp(-1.0, 1.0)).collect()).expect("3 per row"))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        crate::checkpoint::save_gcivl(self, dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        let loaded = crate::checkpoint::load_gcivl(dir, Some(self.config.threads))?;
        crate::checkpoint::check_fits(dir, (self.dim(), self.config.hidden), (loaded.dim(), loaded.config.hidden))?;
        if self.config.actor_width() != loaded.config.actor_width() {
            return Err(Error::shape(
                format!("checkpoint {} actor", dir.display()),
                format!("actor_hidden = {}", self.config.actor_width()),
                format!("actor_hidden = {}", loaded.config.actor_width()),
            ));
        }
        if loaded.critic_normalizer.as_ref().map(Normalizer::dim)
            != self.critic_normalizer.as_ref().map(Normalizer::dim)
        {
            return Err(Error::shape(
                format!("checkpoint {} critic", dir.display()),
                format!("{:?}", self.critic_normalizer.as_ref().map(Normalizer::dim)),
                format!("{:?}", loaded.critic_normalizer.as_ref().map(Normalizer::dim)),
            ));
        }
        *self = loaded;
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.state.total_it
    }

    fn name(&self) -> String {
        "gcivl".into()
    }
}
