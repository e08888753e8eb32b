//! GCIVL on a burn device: the same update as [`Gcivl`], step for step (both extractions, the
//! privileged critic and the teacher), with the same hand-written gradients and Adam, on burn
//! tensors, so it runs on burn's CPU backend (`flex`, always built) and on a GPU with this
//! crate's `wgpu` or `cuda` feature.
//!
//! [`BurnGcivl`] converts to and from [`Gcivl`] (weights, Adam moments, step count), so
//! checkpoints are the same files whichever device trained them. On the CPU the faer path is
//! faster; this one is for GPUs. Results agree with the CPU path to float rounding (checked in
//! `tests/burn_gcivl.rs`), not bit for bit.

use std::path::Path;

use burn::tensor::{Device, Tensor};
use minav_core::{Action, Batch, Error, Metrics, OfflineAgent, Result, STACK_LEN};
use ndarray::{Array2, ArrayView2};
use rand::Rng;

use crate::burn_agent::{DAdam, DMlp, DNormalizer, Trace, download, scalar, upload};
use crate::gcivl::{Extraction, Gcivl, GcivlConfig, GcivlState, check_pair, check_plain, check_privileged};
use crate::normalizer::Normalizer;
use crate::td3bc::TwinTarget;

/// A network and its Adam on the device.
type Trained = (DMlp, DAdam);

fn up((net, opt): &(crate::nn::Mlp, crate::nn::Adam), device: &Device) -> Trained {
    (DMlp::upload(net, device), DAdam::upload(opt, net, device))
}

fn down((net, opt): &Trained) -> Result<(crate::nn::Mlp, crate::nn::Adam)> {
    Ok((net.download()?, opt.download()?))
}

/// Goal-conditioned implicit V-learning on a burn device (see the module docs).
#[derive(Debug, Clone)]
pub struct BurnGcivl {
    config: GcivlConfig,
    normalizer: Normalizer,
    critic_normalizer: Option<Normalizer>,
    device: Device,
    norm: DNormalizer,
    /// The values' normaliser: the privileged critic's, else the actor's.
    value_norm: DNormalizer,
    actor: Trained,
    value1: Trained,
    value2: Trained,
    value1_target: DMlp,
    value2_target: DMlp,
    critic: Option<Trained>,
    teacher: Option<Trained>,
    total_it: u64,
}

/// One value network's expectile step towards `y` with per-row weights `w` (`[B, 1]` each).
/// Returns (loss, mean V).
fn value_step(net: &mut Trained, x: Tensor<2>, y: &Tensor<2>, w: &Tensor<2>, b: usize) -> Result<(f64, f64)> {
    let trace = net.0.forward(x);
    let diff = trace.out.clone() - y.clone();
    let loss = scalar(w.clone() * diff.clone() * diff.clone())? / b as f64;
    let mean_v = scalar(trace.out.clone())? / b as f64;
    let (grads, _) = net.0.backward(&trace, (w.clone() * diff).mul_scalar(2.0 / b as f32), true, false);
    net.1.step(&mut net.0, grads);
    Ok((loss, mean_v))
}

/// DDPG+BC's action gradient through `q` at `x` (whose last 3 columns, from `a_col`, are the
/// actions): `d(-lambda mean Q)/da` with `lambda = alpha / mean |Q|` (0 when alpha is 0).
/// Returns the gradient `[B, 3]`, lambda and mean Q.
fn q_action_gradient(q: &DMlp, x: Tensor<2>, alpha: f32, b: usize, a_col: usize) -> Result<(Tensor<2>, f32, f64)> {
    let trace = q.forward(x);
    let mean_q = scalar(trace.out.clone())? / b as f64;
    let lambda =
        if alpha == 0.0 { 0.0 } else { (f64::from(alpha) / (scalar(trace.out.clone().abs())? / b as f64)) as f32 };
    let dq = Tensor::<2>::full([b, 1], -lambda / b as f32, &trace.out.device());
    let (_, dx) = q.backward(&trace, dq, false, true);
    Ok((dx.expect("input gradient requested").narrow(1, a_col, 3), lambda, mean_q))
}

/// `mean (x - y)^2` over every element of `[B, 3]` tensors.
fn mse(x: &Tensor<2>, y: &Tensor<2>, n: f64) -> Result<f64> {
    let d = x.clone() - y.clone();
    Ok(scalar(d.clone() * d)? / n)
}

/// Applies the gradient `d_out` at `net`'s output (traced by `trace`) with its Adam.
fn descend(net: &mut Trained, trace: &Trace, d_out: Tensor<2>) {
    let (grads, _) = net.0.backward(trace, d_out, true, false);
    net.1.step(&mut net.0, grads);
}

impl BurnGcivl {
    /// The CPU agent's networks, optimiser state and step count, moved to `device`.
    pub fn from_cpu(agent: &Gcivl, device: &Device) -> Self {
        let s = agent.state();
        let normalizer = agent.normalizer().clone();
        let critic_normalizer = agent.critic_normalizer().cloned();
        let value_norm = DNormalizer::upload(critic_normalizer.as_ref().unwrap_or(&normalizer), device);
        Self {
            config: *agent.config(),
            norm: DNormalizer::upload(&normalizer, device),
            value_norm,
            normalizer,
            critic_normalizer,
            device: device.clone(),
            actor: (DMlp::upload(&s.actor, device), DAdam::upload(&s.actor_opt, &s.actor, device)),
            value1: (DMlp::upload(&s.value1, device), DAdam::upload(&s.value1_opt, &s.value1, device)),
            value2: (DMlp::upload(&s.value2, device), DAdam::upload(&s.value2_opt, &s.value2, device)),
            value1_target: DMlp::upload(&s.value1_target, device),
            value2_target: DMlp::upload(&s.value2_target, device),
            critic: s.critic.as_ref().map(|c| up(c, device)),
            teacher: s.teacher.as_ref().map(|t| up(t, device)),
            total_it: s.total_it,
        }
    }

    /// The same agent as a CPU [`Gcivl`] (for checkpoints, or to continue on the CPU).
    ///
    /// # Errors
    ///
    /// If the device's tensors cannot be read back.
    pub fn to_cpu(&self) -> Result<Gcivl> {
        let state = GcivlState {
            actor: self.actor.0.download()?,
            actor_opt: self.actor.1.download()?,
            value1: self.value1.0.download()?,
            value1_opt: self.value1.1.download()?,
            value2: self.value2.0.download()?,
            value2_opt: self.value2.1.download()?,
            value1_target: self.value1_target.download()?,
            value2_target: self.value2_target.download()?,
            critic: self.critic.as_ref().map(down).transpose()?,
            teacher: self.teacher.as_ref().map(down).transpose()?,
            total_it: self.total_it,
        };
        Ok(Gcivl::from_parts(self.config, self.normalizer.clone(), self.critic_normalizer.clone(), state))
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The embedding dimension d (the actor's inputs).
    pub fn dim(&self) -> usize {
        self.normalizer.dim()
    }

    /// The dimension of the values' inputs: the privileged critic's, else [`dim`](Self::dim).
    pub fn critic_dim(&self) -> usize {
        self.critic_normalizer.as_ref().map_or(self.dim(), Normalizer::dim)
    }

    /// One update, as [`Gcivl::step`].
    ///
    /// # Errors
    ///
    /// As [`Gcivl::step`]; device read errors.
    pub fn step(&mut self, batch: &Batch) -> Result<Metrics> {
        check_plain("BurnGcivl", self.critic_normalizer.is_some(), batch, self.dim())?;
        self.update(batch, batch)
    }

    /// One update of an agent with a privileged critic, as [`Gcivl::step_privileged`].
    ///
    /// # Errors
    ///
    /// As [`Gcivl::step_privileged`]; device read errors.
    pub fn step_privileged(&mut self, batch: &Batch, critic_batch: &Batch) -> Result<Metrics> {
        check_privileged(
            "BurnGcivl",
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
        let (sp, b, c) = (STACK_LEN * p, batch.len(), self.config);
        let dev = &self.device;
        let col = |v: &ndarray::Array1<f32>| upload(v.to_vec(), [b, 1], dev);
        let (s, ga) = (self.norm.apply(batch.states.view()), self.norm.apply(batch.actor_goals.view()));
        let vn = &self.value_norm;
        let (s2, gc) = (vn.apply(critic_batch.next_states.view()), vn.apply(critic_batch.goals.view()));
        let (cs, cga) = if self.critic_normalizer.is_some() {
            (vn.apply(critic_batch.states.view()), vn.apply(critic_batch.actor_goals.view()))
        } else {
            (s.clone(), ga.clone())
        };
        let (r, term) = (col(&critic_batch.rewards), col(&critic_batch.terminated));
        let a = upload(batch.actions.as_standard_layout().iter().copied().collect(), [b, 3], dev);
        let target = |v: Tensor<2>| {
            (r.clone() + (term.clone().neg().add_scalar(1.0) * v).mul_scalar(c.gamma))
                .clamp(c.target_range[0], c.target_range[1])
        };
        let combine = |v1: Tensor<2>, v2: Tensor<2>| match c.twin_target {
            TwinTarget::Min => v1.min_pair(v2),
            TwinTarget::Mean => (v1 + v2).mul_scalar(0.5),
        };

        // Targets at s' and s, one 2B-row pass per target network; [s, gc] is also the online
        // values' input.
        let x_now = Tensor::cat(vec![cs.clone(), gc.clone()], 1);
        let x_target = Tensor::cat(vec![Tensor::cat(vec![s2.clone(), gc.clone()], 1), x_now.clone()], 0);
        let (t1, t2) = (self.value1_target.forward(x_target.clone()).out, self.value2_target.forward(x_target).out);
        let (t1n, t1c) = (t1.clone().narrow(0, 0, b), t1.narrow(0, b, b));
        let (t2n, t2c) = (t2.clone().narrow(0, 0, b), t2.narrow(0, b, b));
        let (y1, y2) = (target(t1n.clone()), target(t2n.clone()));
        let yq = target(combine(t1n, t2n));
        // Expectile weights |tau - 1(A < 0)|.
        let adv = yq.clone() - (t1c + t2c).mul_scalar(0.5);
        let w = adv.greater_equal_elem(0.0).float().mul_scalar(2.0 * c.expectile - 1.0).add_scalar(1.0 - c.expectile);

        // AWR's advantage V(s', g) - V(s, g) from the online values before this update.
        let awr = if c.extraction == Extraction::Awr {
            let x_adv = Tensor::cat(
                vec![Tensor::cat(vec![cs.clone(), cga.clone()], 1), Tensor::cat(vec![s2.clone(), cga.clone()], 1)],
                0,
            );
            let v = (self.value1.0.forward(x_adv.clone()).out + self.value2.0.forward(x_adv).out).mul_scalar(0.5);
            let adv = v.clone().narrow(0, b, b) - v.narrow(0, 0, b);
            let weights = adv.clone().mul_scalar(c.temperature / (1.0 - c.gamma)).exp().clamp_max(c.max_weight);
            Some((adv, weights))
        } else {
            None
        };

        let (loss1, mean_v) = value_step(&mut self.value1, x_now.clone(), &y1, &w, b)?;
        let (loss2, _) = value_step(&mut self.value2, x_now, &y2, &w, b)?;

        let mut metrics = Metrics::new();
        let n = (b * 3) as f64;
        let actor_trace = self.actor.0.forward(Tensor::cat(vec![s, ga], 1));
        let pi = actor_trace.out.clone();
        let dpi = match (awr, &mut self.critic) {
            (Some((adv, weights)), _) => {
                let err = pi.clone() - a.clone();
                let we = weights.clone().expand([b, 3]);
                metrics.insert("actor_loss".into(), scalar(we.clone() * err.clone() * err.clone())? / n);
                metrics.insert("bc_mse".into(), mse(&pi, &a, n)?);
                metrics.insert("actor_adv".into(), scalar(adv)? / b as f64);
                metrics.insert("actor_weight".into(), scalar(weights)? / b as f64);
                (we * err).mul_scalar(2.0 / n as f32)
            }
            (None, Some(q)) => {
                // The critic on the data's actions, regressed onto the in-sample target.
                let q_trace = q.0.forward(Tensor::cat(vec![cs.clone(), gc, a.clone()], 1));
                let diff = q_trace.out.clone() - yq;
                let critic_loss = scalar(diff.clone() * diff.clone())? / b as f64;
                let mean_q = scalar(q_trace.out.clone())? / b as f64;
                descend(q, &q_trace, diff.mul_scalar(2.0 / b as f32));
                // With a teacher: its action (before its own step) blends into the target.
                let (bc_target, alpha) = match (&mut self.teacher, c.teacher) {
                    (Some(t), Some(tc)) => {
                        let t_trace = t.0.forward(Tensor::cat(vec![cs.clone(), cga.clone()], 1));
                        let pt = t_trace.out.clone();
                        let blended = a.clone().mul_scalar(1.0 - tc.blend) + pt.clone().mul_scalar(tc.blend);
                        let (dq_dpt, lambda_t, _) = q_action_gradient(
                            &q.0,
                            Tensor::cat(vec![cs.clone(), cga.clone(), pt.clone()], 1),
                            c.alpha,
                            b,
                            sp + p,
                        )?;
                        let dpt = dq_dpt + (pt.clone() - a.clone()).mul_scalar(2.0 / n as f32);
                        metrics.insert("teacher_bc_mse".into(), mse(&pt, &a, n)?);
                        metrics.insert("teacher_lambda".into(), f64::from(lambda_t));
                        descend(t, &t_trace, dpt);
                        (blended, tc.student_alpha.unwrap_or(c.alpha))
                    }
                    _ => (a.clone(), c.alpha),
                };
                let (dq_dpi, lambda, mean_qpi) =
                    q_action_gradient(&q.0, Tensor::cat(vec![cs, cga, pi.clone()], 1), alpha, b, sp + p)?;
                let fit = mse(&pi, &bc_target, n)?;
                metrics.insert("critic_loss".into(), critic_loss);
                metrics.insert("mean_q".into(), mean_q);
                metrics.insert("lambda".into(), f64::from(lambda));
                metrics.insert("actor_loss".into(), -f64::from(lambda) * mean_qpi + fit);
                metrics.insert("bc_mse".into(), mse(&pi, &a, n)?);
                if self.teacher.is_some() {
                    metrics.insert("distill_mse".into(), fit);
                }
                dq_dpi + (pi - bc_target).mul_scalar(2.0 / n as f32)
            }
            (None, None) => {
                return Err(Error::config("extraction", "ddpg-bc", "the agent's state has no critic network"));
            }
        };
        descend(&mut self.actor, &actor_trace, dpi);
        self.value1_target.polyak(&self.value1.0, c.tau);
        self.value2_target.polyak(&self.value2.0, c.tau);
        self.total_it += 1;

        metrics.insert("value_loss".into(), loss1 + loss2);
        metrics.insert("mean_v".into(), mean_v);
        metrics.insert("target_v".into(), scalar(y1)? / b as f64);
        metrics.insert("reward".into(), critic_batch.rewards.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64);
        debug_assert_eq!(d, self.dim());
        Ok(metrics)
    }

    fn actions(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        let b = states.nrows();
        let x = Tensor::cat(vec![self.norm.apply(states), self.norm.apply(goals)], 1);
        let a = download(self.actor.0.forward(x).out.clamp(-1.0, 1.0))?;
        Ok(Array2::from_shape_vec((b, 3), a).expect("3 per row"))
    }
}

impl OfflineAgent for BurnGcivl {
    fn update(&mut self, batch: &Batch, _rng: &mut dyn Rng) -> Result<Metrics> {
        self.step(batch)
    }

    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        let d = self.dim();
        let s = ArrayView2::from_shape((1, state.len()), state).expect("one row");
        let g = ArrayView2::from_shape((1, goal.len()), goal).expect("one row");
        check_pair("BurnGcivl::act state and goal", s, g, d)?;
        let a = self.actions(s, g)?;
        Action::clamped(a[[0, 0]], a[[0, 1]], a[[0, 2]])
    }

    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        check_pair("BurnGcivl::act_batch inputs", states, goals, self.dim())?;
        self.actions(states, goals)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.to_cpu()?.save(dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        let mut cpu = self.to_cpu()?;
        cpu.load(dir)?;
        *self = Self::from_cpu(&cpu, &self.device);
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.total_it
    }

    fn name(&self) -> String {
        "gcivl".into()
    }
}
