//! TD3+BC on a burn device: the same update as [`Td3Bc`], step for step, with the same
//! hand-written gradients and Adam, on burn tensors, so it runs on burn's CPU backend (`flex`,
//! always built) and on a GPU with this crate's `wgpu` or `cuda` feature.
//!
//! [`BurnTd3Bc`] converts to and from [`Td3Bc`] (weights, Adam moments, step count), so
//! checkpoints are the same files whichever device trained them, and a run can move between
//! devices. On the CPU the faer path ([`Td3Bc`]) is faster; this one is for GPUs. Results agree
//! with the CPU path to float rounding (checked against the PyTorch fixture and against
//! [`Td3Bc`] in `tests/burn_agent.rs`), not bit for bit.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use minav_core::{Action, Batch, ComputeDevice, Error, Metrics, OfflineAgent, Result};
use ndarray::{Array2, ArrayView2};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::nn::{Adam, AdamConfig, Linear, Mlp, Output};
use crate::td3bc::{Td3Bc, Td3BcConfig, Td3BcState, TwinTarget};
use crate::{Normalizer, checkpoint};

/// The burn device for `device` (`None` for the faer CPU path, [`Td3Bc`]), or an error naming
/// the feature this build of minav-rl lacks.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a GPU whose feature is not built.
pub fn burn_device(device: ComputeDevice) -> Result<Option<Device>> {
    match device {
        ComputeDevice::Cpu => Ok(None),
        ComputeDevice::BurnCpu => Ok(Some(Device::flex())),
        #[cfg(feature = "wgpu")]
        ComputeDevice::Wgpu => Ok(Some(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))),
        #[cfg(feature = "cuda")]
        ComputeDevice::Cuda(i) => Ok(Some(Device::cuda(i))),
        #[allow(unreachable_patterns)]
        other => Err(other.not_built("minav-rl")),
    }
}

pub(crate) fn upload(data: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, shape), device)
}

pub(crate) fn download(t: Tensor<2>) -> Result<Vec<f32>> {
    let err = |e: String| Error::plugin("reading an agent's tensor from the device", e);
    t.try_into_data().map_err(|e| err(format!("{e:?}")))?.try_into_vec::<f32>().map_err(|e| err(format!("{e:?}")))
}

pub(crate) fn scalar(t: Tensor<2>) -> Result<f64> {
    Ok(f64::from(download(t.sum().reshape([1, 1]))?[0]))
}

/// A linear layer's parameters on the device: weight `[out, in]`, bias `[1, out]`.
#[derive(Debug, Clone)]
struct DLinear {
    w: Tensor<2>,
    b: Tensor<2>,
}

#[derive(Debug, Clone)]
pub(crate) struct DMlp {
    layers: Vec<DLinear>,
    output: Output,
}

/// Inputs of each layer (post-activation) and the output, for the backward pass.
pub(crate) struct Trace {
    acts: Vec<Tensor<2>>,
    pub(crate) out: Tensor<2>,
}

impl DMlp {
    pub(crate) fn upload(net: &Mlp, device: &Device) -> Self {
        let layers = net
            .layers
            .iter()
            .map(|l| DLinear {
                w: upload(l.weight.clone(), [l.outputs, l.inputs], device),
                b: upload(l.bias.clone(), [1, l.outputs], device),
            })
            .collect();
        Self { layers, output: net.output }
    }

    pub(crate) fn download(&self) -> Result<Mlp> {
        let layers = self
            .layers
            .iter()
            .map(|l| {
                let [outputs, inputs] = l.w.dims();
                Ok(Linear { inputs, outputs, weight: download(l.w.clone())?, bias: download(l.b.clone())? })
            })
            .collect::<Result<_>>()?;
        Ok(Mlp { layers, output: self.output })
    }

    pub(crate) fn forward(&self, x: Tensor<2>) -> Trace {
        let n = self.layers.len();
        let mut acts = Vec::with_capacity(n);
        let mut h = x;
        for (i, l) in self.layers.iter().enumerate() {
            let [batch, _] = h.dims();
            let [out, _] = l.w.dims();
            let z = h.clone().matmul(l.w.clone().transpose()) + l.b.clone().expand([batch, out]);
            acts.push(h);
            h = if i + 1 < n {
                burn::tensor::activation::relu(z)
            } else {
                match self.output {
                    Output::Identity => z,
                    Output::Tanh => z.tanh(),
                }
            };
        }
        Trace { acts, out: h }
    }

    /// Back from `d_out` (the gradient at the output, after its activation): parameter
    /// gradients (weight, bias per layer, first layer first) when `params`, and the input
    /// gradient when `input`.
    pub(crate) fn backward(
        &self,
        trace: &Trace,
        d_out: Tensor<2>,
        params: bool,
        input: bool,
    ) -> (Vec<(Tensor<2>, Tensor<2>)>, Option<Tensor<2>>) {
        let n = self.layers.len();
        let mut dz = match self.output {
            Output::Identity => d_out,
            Output::Tanh => {
                let y = trace.out.clone();
                d_out * (y.clone() * y).neg().add_scalar(1.0)
            }
        };
        let mut grads = Vec::with_capacity(n);
        let mut dx = None;
        for i in (0..n).rev() {
            let l = &self.layers[i];
            let a = &trace.acts[i];
            if params {
                grads.push((dz.clone().transpose().matmul(a.clone()), dz.clone().sum_dim(0)));
            }
            if i > 0 || input {
                let da = dz.clone().matmul(l.w.clone());
                if i > 0 {
                    // Through the ReLU that produced this layer's input: its output is > 0
                    // exactly where it let the gradient through.
                    dz = da * a.clone().greater_elem(0.0).float();
                } else {
                    dx = Some(da);
                }
            }
        }
        grads.reverse();
        (grads, dx)
    }

    pub(crate) fn polyak(&mut self, source: &DMlp, tau: f32) {
        for (t, s) in self.layers.iter_mut().zip(&source.layers) {
            t.w = t.w.clone().mul_scalar(1.0 - tau) + s.w.clone().mul_scalar(tau);
            t.b = t.b.clone().mul_scalar(1.0 - tau) + s.b.clone().mul_scalar(tau);
        }
    }
}

/// Adam's moments on the device, in the order weight, bias per layer.
#[derive(Debug, Clone)]
pub(crate) struct DAdam {
    config: AdamConfig,
    step: u64,
    m: Vec<Tensor<2>>,
    v: Vec<Tensor<2>>,
}

impl DAdam {
    pub(crate) fn upload(opt: &Adam, net: &Mlp, device: &Device) -> Self {
        let shapes: Vec<[usize; 2]> = net.layers.iter().flat_map(|l| [[l.outputs, l.inputs], [1, l.outputs]]).collect();
        let up = |vs: &[Vec<f32>]| vs.iter().zip(&shapes).map(|(v, s)| upload(v.clone(), *s, device)).collect();
        Self { config: opt.config, step: opt.step, m: up(&opt.exp_avg), v: up(&opt.exp_avg_sq) }
    }

    pub(crate) fn download(&self) -> Result<Adam> {
        Ok(Adam {
            config: self.config,
            step: self.step,
            exp_avg: self.m.iter().map(|t| download(t.clone())).collect::<Result<_>>()?,
            exp_avg_sq: self.v.iter().map(|t| download(t.clone())).collect::<Result<_>>()?,
        })
    }

    /// `torch.optim.Adam`'s step, as [`Adam::step`].
    pub(crate) fn step(&mut self, net: &mut DMlp, grads: Vec<(Tensor<2>, Tensor<2>)>) {
        self.step += 1;
        let c = self.config;
        let (step_size, inv_bc2_sqrt) = c.step_scales(self.step);
        let params = net.layers.iter_mut().flat_map(|l| [&mut l.w, &mut l.b]);
        let grads = grads.into_iter().flat_map(|(w, b)| [w, b]);
        for (((p, g), m), v) in params.zip(grads).zip(&mut self.m).zip(&mut self.v) {
            *m = m.clone().mul_scalar(c.beta1) + g.clone().mul_scalar(1.0 - c.beta1);
            *v = v.clone().mul_scalar(c.beta2) + (g.clone() * g).mul_scalar(1.0 - c.beta2);
            let denom = v.clone().sqrt().mul_scalar(inv_bc2_sqrt).add_scalar(c.eps);
            *p = p.clone() - (m.clone() / denom).mul_scalar(step_size);
        }
    }
}

/// A [`Normalizer`]'s mean and standard deviation on the device.
#[derive(Debug, Clone)]
pub(crate) struct DNormalizer {
    mean: Tensor<2>,
    std: Tensor<2>,
    device: Device,
}

impl DNormalizer {
    pub(crate) fn upload(n: &Normalizer, device: &Device) -> Self {
        let d = n.dim();
        Self {
            mean: upload(n.mean.clone(), [1, d], device),
            std: upload(n.std.clone(), [1, d], device),
            device: device.clone(),
        }
    }

    /// `(x - mean) / std` (as [`Normalizer::apply`]) over each d-wide block of the rows of `a`
    /// (`[B, k d]`), uploaded.
    pub(crate) fn apply(&self, a: ArrayView2<'_, f32>) -> Tensor<2> {
        let (b, w) = a.dim();
        let [_, d] = self.mean.dims();
        let rows = b * (w / d);
        let x = upload(a.as_standard_layout().iter().copied().collect(), [rows, d], &self.device);
        ((x - self.mean.clone().expand([rows, d])) / self.std.clone().expand([rows, d])).reshape([b, w])
    }
}

/// Goal-conditioned TD3+BC on a burn device (see the module docs).
#[derive(Debug, Clone)]
pub struct BurnTd3Bc {
    config: Td3BcConfig,
    normalizer: Normalizer,
    device: Device,
    norm: DNormalizer,
    actor: DMlp,
    actor_target: DMlp,
    critic1: DMlp,
    critic2: DMlp,
    critic1_target: DMlp,
    critic2_target: DMlp,
    actor_opt: DAdam,
    critic1_opt: DAdam,
    critic2_opt: DAdam,
    total_it: u64,
}

impl BurnTd3Bc {
    /// The CPU agent's networks, optimiser state and step count, moved to `device`.
    pub fn from_cpu(agent: &Td3Bc, device: &Device) -> Self {
        let s = agent.state();
        let n = agent.normalizer();
        Self {
            config: *agent.config(),
            normalizer: n.clone(),
            device: device.clone(),
            norm: DNormalizer::upload(n, device),
            actor: DMlp::upload(&s.actor, device),
            actor_target: DMlp::upload(&s.actor_target, device),
            critic1: DMlp::upload(&s.critic1, device),
            critic2: DMlp::upload(&s.critic2, device),
            critic1_target: DMlp::upload(&s.critic1_target, device),
            critic2_target: DMlp::upload(&s.critic2_target, device),
            actor_opt: DAdam::upload(&s.actor_opt, &s.actor, device),
            critic1_opt: DAdam::upload(&s.critic1_opt, &s.critic1, device),
            critic2_opt: DAdam::upload(&s.critic2_opt, &s.critic2, device),
            total_it: s.total_it,
        }
    }

    /// The same agent as a CPU [`Td3Bc`] (for checkpoints, or to continue on the CPU).
    ///
    /// # Errors
    ///
    /// If the device's tensors cannot be read back.
    pub fn to_cpu(&self) -> Result<Td3Bc> {
        let state = Td3BcState {
            actor: self.actor.download()?,
            actor_target: self.actor_target.download()?,
            critic1: self.critic1.download()?,
            critic2: self.critic2.download()?,
            critic1_target: self.critic1_target.download()?,
            critic2_target: self.critic2_target.download()?,
            actor_opt: self.actor_opt.download()?,
            critic1_opt: self.critic1_opt.download()?,
            critic2_opt: self.critic2_opt.download()?,
            total_it: self.total_it,
        };
        Ok(Td3Bc::from_parts(self.config, self.normalizer.clone(), state))
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn dim(&self) -> usize {
        self.normalizer.dim()
    }

    /// One update with the given target-smoothing noise (`[B, 3]` standard normal draws), as
    /// [`Td3Bc::update_with_noise`].
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] for a batch or noise of the wrong dimensions; device read errors.
    pub fn update_with_noise(&mut self, batch: &Batch, noise: &[f32]) -> Result<Metrics> {
        batch.validate()?;
        let (b, d) = (batch.len(), self.dim());
        let sd = minav_core::STACK_LEN * d;
        if batch.goal_dim() != d || batch.state_dim() != sd {
            return Err(Error::shape(
                "BurnTd3Bc batch",
                format!("states of {sd} and goals of {d} values"),
                format!("{} and {}", batch.state_dim(), batch.goal_dim()),
            ));
        }
        if noise.len() != b * 3 {
            return Err(Error::shape("target noise", b * 3, noise.len()));
        }
        let c = self.config;
        let dev = &self.device;
        let col = |v: &ndarray::Array1<f32>| upload(v.to_vec(), [b, 1], dev);
        let (s, s2, gc, ga) = (
            self.norm.apply(batch.states.view()),
            self.norm.apply(batch.next_states.view()),
            self.norm.apply(batch.goals.view()),
            self.norm.apply(batch.actor_goals.view()),
        );
        let a = upload(batch.actions.as_standard_layout().iter().copied().collect(), [b, 3], dev);
        let (r, term) = (col(&batch.rewards), col(&batch.terminated));

        // Target: y = r + gamma (1 - terminated) min(Q1', Q2') (or their mean) at the smoothed
        // target action, clipped to the range of returns.
        let pi_t = self.actor_target.forward(Tensor::cat(vec![s2.clone(), gc.clone()], 1)).out;
        let z = upload(noise.to_vec(), [b, 3], dev).mul_scalar(c.policy_noise).clamp(-c.noise_clip, c.noise_clip);
        let a2 = (pi_t + z).clamp(-1.0, 1.0);
        let x2 = Tensor::cat(vec![s2, gc.clone(), a2], 1);
        let (q1_t, q2_t) = (self.critic1_target.forward(x2.clone()).out, self.critic2_target.forward(x2).out);
        let q_t = match c.twin_target {
            TwinTarget::Min => q1_t.min_pair(q2_t),
            TwinTarget::Mean => (q1_t + q2_t).mul_scalar(0.5),
        };
        let y =
            (r + (term.neg().add_scalar(1.0) * q_t).mul_scalar(c.gamma)).clamp(c.target_range[0], c.target_range[1]);

        // Critics: the sum of the two MSEs.
        let x = Tensor::cat(vec![s.clone(), gc, a.clone()], 1);
        let mut critic_loss = 0.0;
        let mut mean_q = 0.0;
        for (k, (net, opt)) in [(&mut self.critic1, &mut self.critic1_opt), (&mut self.critic2, &mut self.critic2_opt)]
            .into_iter()
            .enumerate()
        {
            let trace = net.forward(x.clone());
            let diff = trace.out.clone() - y.clone();
            critic_loss += scalar(diff.clone() * diff.clone())? / b as f64;
            if k == 0 {
                mean_q = scalar(trace.out.clone())? / b as f64;
            }
            let (grads, _) = net.backward(&trace, diff.mul_scalar(2.0 / b as f32), true, false);
            opt.step(net, grads);
        }
        let mut metrics = Metrics::new();
        metrics.insert("critic_loss".into(), critic_loss);
        metrics.insert("mean_q".into(), mean_q);
        metrics.insert("target_q".into(), scalar(y)? / b as f64);
        // The batch's rewards are on the host already: no device round trip for their mean.
        metrics.insert("reward".into(), batch.rewards.iter().map(|&v| f64::from(v)).sum::<f64>() / b as f64);

        self.total_it += 1;
        if self.total_it.is_multiple_of(c.policy_freq) {
            let actor_trace = self.actor.forward(Tensor::cat(vec![s.clone(), ga.clone()], 1));
            let pi = actor_trace.out.clone();
            let xq = Tensor::cat(vec![s, ga, pi.clone()], 1);
            let q_trace = self.critic1.forward(xq);
            let q = q_trace.out.clone();
            let mean_abs = scalar(q.clone().abs())? / b as f64;
            let lambda = (f64::from(c.alpha) / mean_abs) as f32;
            let mean_qpi = scalar(q)? / b as f64;
            let err = pi.clone() - a;
            let bc = scalar(err.clone() * err.clone())? / (b * 3) as f64;
            let dq = Tensor::<2>::full([b, 1], -lambda / b as f32, dev);
            let (_, dx) = self.critic1.backward(&q_trace, dq, false, true);
            let dq_dpi = dx.expect("input gradient requested").narrow(1, sd + d, 3);
            let dpi = dq_dpi + err.mul_scalar(2.0 / (b * 3) as f32);
            let (grads, _) = self.actor.backward(&actor_trace, dpi, true, false);
            self.actor_opt.step(&mut self.actor, grads);
            self.critic1_target.polyak(&self.critic1, c.tau);
            self.critic2_target.polyak(&self.critic2, c.tau);
            self.actor_target.polyak(&self.actor, c.tau);
            metrics.insert("actor_loss".into(), -f64::from(lambda) * mean_qpi + bc);
            metrics.insert("lambda".into(), f64::from(lambda));
            metrics.insert("bc_mse".into(), bc);
        }
        Ok(metrics)
    }

    fn actions(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Vec<f32>> {
        let b = states.nrows();
        let x = Tensor::cat(vec![self.norm.apply(states), self.norm.apply(goals)], 1);
        let a = download(self.actor.forward(x).out.clamp(-1.0, 1.0))?;
        debug_assert_eq!(a.len(), b * 3);
        Ok(a)
    }
}

impl OfflineAgent for BurnTd3Bc {
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics> {
        // The same draws as Td3Bc::update, so a seed means the same noise on every device.
        let noise: Vec<f32> = (0..batch.len() * 3).map(|_| StandardNormal.sample(rng)).collect();
        self.update_with_noise(batch, &noise)
    }

    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        let d = self.dim();
        if state.len() != minav_core::STACK_LEN * d || goal.len() != d {
            return Err(Error::shape(
                "BurnTd3Bc::act state and goal",
                format!("{} and {d}", minav_core::STACK_LEN * d),
                format!("{} and {}", state.len(), goal.len()),
            ));
        }
        minav_core::error::ensure_finite("BurnTd3Bc::act state", state)?;
        minav_core::error::ensure_finite("BurnTd3Bc::act goal", goal)?;
        let s = ArrayView2::from_shape((1, state.len()), state).expect("one row");
        let g = ArrayView2::from_shape((1, d), goal).expect("one row");
        let a = self.actions(s, g)?;
        Action::clamped(a[0], a[1], a[2])
    }

    fn act_batch(&self, states: ArrayView2<'_, f32>, goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        let (b, d) = (states.nrows(), self.dim());
        if states.ncols() != minav_core::STACK_LEN * d || goals.dim() != (b, d) {
            return Err(Error::shape(
                "BurnTd3Bc::act_batch inputs",
                format!("[B, {}] and [B, {d}]", minav_core::STACK_LEN * d),
                format!("{:?} and {:?}", states.dim(), goals.dim()),
            ));
        }
        for (what, v) in [("states", states), ("goals", goals)] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFinite { what: format!("BurnTd3Bc::act_batch {what}"), index: i });
            }
        }
        Ok(Array2::from_shape_vec((b, 3), self.actions(states, goals)?).expect("3 per row"))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        checkpoint::save(&self.to_cpu()?, dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        let loaded = checkpoint::load(dir, None)?;
        checkpoint::check_fits(dir, (self.dim(), self.config.hidden), (loaded.dim(), loaded.config().hidden))?;
        *self = Self::from_cpu(&loaded, &self.device);
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.total_it
    }

    fn name(&self) -> String {
        "td3bc".into()
    }
}
