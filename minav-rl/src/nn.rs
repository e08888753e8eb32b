//! Small fully connected networks with hand-written gradients, on faer matrix products.
//!
//! Everything is f32 and row-major: a batch is `[B, in]`, a Linear weight is PyTorch's
//! `[out, in]`, so checkpoints load in PyTorch as they are. Initialisation follows
//! `torch.nn.Linear` (weights and biases uniform in +-1/sqrt(in)); Adam follows `torch.optim.Adam`
//! step for step (bias corrections, eps added after the square root).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::RngExt;

/// faer's product `dst (+)= lhs rhs`, run sequentially when `dst` is a vector (one row or one
/// column): faer parallelises those products over the reduction dimension, so their sums (and
/// everything trained from them, FQE's single critic first) depended on the thread count.
/// Matrix-matrix products split only the output, so they stay parallel and exact.
fn product(dst: MatMut<'_, f32>, accum: Accum, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>, par: Par) {
    let par = if dst.nrows() == 1 || dst.ncols() == 1 { Par::Seq } else { par };
    matmul(dst, accum, lhs, rhs, 1.0f32, par);
}

/// y = x W^T + b for a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    /// `[out, in]`, row-major.
    pub weight: Vec<f32>,
    /// `[out]`.
    pub bias: Vec<f32>,
}

impl Linear {
    /// A layer initialised like `torch.nn.Linear`: U(-1/sqrt(in), 1/sqrt(in)) for all parameters.
    pub fn new(inputs: usize, outputs: usize, rng: &mut dyn rand::Rng) -> Self {
        let k = 1.0 / (inputs as f32).sqrt();
        let weight = (0..inputs * outputs).map(|_| rng.random_range(-k..k)).collect();
        let bias = (0..outputs).map(|_| rng.random_range(-k..k)).collect();
        Self { inputs, outputs, weight, bias }
    }

    /// `y[B, out] = x[B, in] W^T + b`.
    pub fn forward(&self, x: &[f32], batch: usize, y: &mut [f32], par: Par) {
        debug_assert_eq!(x.len(), batch * self.inputs);
        debug_assert_eq!(y.len(), batch * self.outputs);
        for row in y.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.bias);
        }
        let xm = MatRef::from_row_major_slice(x, batch, self.inputs);
        let wt = MatRef::from_row_major_slice(&self.weight, self.outputs, self.inputs).transpose();
        let ym = MatMut::from_row_major_slice_mut(y, batch, self.outputs);
        product(ym, Accum::Add, xm, wt, par);
    }

    /// Accumulates `dW += dy^T x` and `db += sum_rows dy` into `grad`.
    pub fn backward_params(&self, x: &[f32], dy: &[f32], batch: usize, grad: &mut LinearGrad, par: Par) {
        let xm = MatRef::from_row_major_slice(x, batch, self.inputs);
        let dym = MatRef::from_row_major_slice(dy, batch, self.outputs);
        let dw = MatMut::from_row_major_slice_mut(&mut grad.weight, self.outputs, self.inputs);
        product(dw, Accum::Add, dym.transpose(), xm, par);
        for row in dy.chunks_exact(self.outputs) {
            for (g, &d) in grad.bias.iter_mut().zip(row) {
                *g += d;
            }
        }
    }

    /// `dx[B, in] = dy[B, out] W`, written into `dx` (resized; its allocation is reused).
    pub fn backward_input(&self, dy: &[f32], batch: usize, dx: &mut Vec<f32>, par: Par) {
        self.backward_input_cols(dy, batch, 0..self.inputs, dx, par);
    }

    /// Only the input columns `cols` of dx: `dx[B, cols] = dy W[:, cols]`.
    pub fn backward_input_cols(
        &self,
        dy: &[f32],
        batch: usize,
        cols: std::ops::Range<usize>,
        dx: &mut Vec<f32>,
        par: Par,
    ) {
        let n = cols.len();
        dx.resize(batch * n, 0.0);
        let dym = MatRef::from_row_major_slice(dy, batch, self.outputs);
        let w = MatRef::from_row_major_slice(&self.weight, self.outputs, self.inputs).subcols(cols.start, n);
        let dxm = MatMut::from_row_major_slice_mut(dx, batch, n);
        product(dxm, Accum::Replace, dym, w, par);
    }
}

/// Gradients of a [`Linear`].
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGrad {
    /// `[out, in]`.
    pub weight: Vec<f32>,
    /// `[out]`.
    pub bias: Vec<f32>,
}

/// The activation after the last layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// None (a Q value).
    Identity,
    /// tanh (an action in [-1, 1]).
    Tanh,
}

/// Linear layers with ReLU between them.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// The layers, first to last.
    pub layers: Vec<Linear>,
    /// The output activation.
    pub output: Output,
}

/// What a forward pass keeps for the backward pass, plus scratch space for it. Reusing one
/// cache across updates keeps every buffer allocated once: large per-update allocations cost
/// more in page faults than the matrix products they feed.
#[derive(Debug, Clone, Default)]
pub struct Cache {
    /// The input of each layer (`acts[0]` is the network input), post-activation.
    acts: Vec<Vec<f32>>,
    /// The network output.
    out: Vec<f32>,
    batch: usize,
    /// Two gradient buffers that the backward pass alternates between.
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
}

impl Cache {
    /// The network output of the last forward pass, `[B, out]`.
    pub fn output(&self) -> &[f32] {
        &self.out
    }
}

/// Gradients of an [`Mlp`], one per layer.
#[derive(Debug, Clone, PartialEq)]
pub struct MlpGrad {
    /// Per layer.
    pub layers: Vec<LinearGrad>,
}

impl MlpGrad {
    /// Sets every gradient to zero.
    pub fn zero(&mut self) {
        for l in &mut self.layers {
            l.weight.fill(0.0);
            l.bias.fill(0.0);
        }
    }
}

impl Mlp {
    /// A network with the given widths (`[in, hidden..., out]`), initialised like PyTorch.
    pub fn new(widths: &[usize], output: Output, rng: &mut dyn rand::Rng) -> Self {
        let layers = widths.windows(2).map(|w| Linear::new(w[0], w[1], rng)).collect();
        Self { layers, output }
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.layers.last().expect("at least one layer").outputs
    }

    /// Zero gradients shaped like this network.
    pub fn zero_grad(&self) -> MlpGrad {
        MlpGrad {
            layers: self
                .layers
                .iter()
                .map(|l| LinearGrad { weight: vec![0.0; l.weight.len()], bias: vec![0.0; l.bias.len()] })
                .collect(),
        }
    }

    /// The forward pass on `x` (`[B, in]`), keeping what backward needs in `cache`.
    pub fn forward(&self, x: &[f32], batch: usize, cache: &mut Cache, par: Par) {
        cache.batch = batch;
        cache.acts.resize(self.layers.len(), Vec::new());
        cache.acts[0].clear();
        cache.acts[0].extend_from_slice(x);
        for (i, layer) in self.layers.iter().enumerate() {
            let last = i + 1 == self.layers.len();
            let mut y = if last { std::mem::take(&mut cache.out) } else { std::mem::take(&mut cache.acts[i + 1]) };
            y.resize(batch * layer.outputs, 0.0);
            layer.forward(&cache.acts[i], batch, &mut y, par);
            if last {
                if self.output == Output::Tanh {
                    y.iter_mut().for_each(|v| *v = v.tanh());
                }
                cache.out = y;
            } else {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
                cache.acts[i + 1] = y;
            }
        }
    }

    /// The forward pass without keeping a cache (allocates; use [`forward`](Self::forward) with a
    /// reused cache on hot paths).
    pub fn infer(&self, x: &[f32], batch: usize, par: Par) -> Vec<f32> {
        let mut cache = Cache::default();
        self.forward(x, batch, &mut cache, par);
        cache.out
    }

    /// Back-propagates `d_out` (dL/d output, `[B, out]`) through the last forward pass:
    /// accumulates parameter gradients into `grad` (if given) and, if asked, returns dL/d input
    /// (borrowed from the cache's scratch space).
    pub fn backward<'c>(
        &self,
        cache: &'c mut Cache,
        d_out: &[f32],
        grad: Option<&mut MlpGrad>,
        want_dx: bool,
        par: Par,
    ) -> Option<&'c [f32]> {
        let cols = want_dx.then(|| 0..self.inputs());
        self.backward_cols(cache, d_out, grad, cols, par)
    }

    /// As [`backward`](Self::backward), returning dL/d input only for the input columns `cols`
    /// (`[B, cols.len()]`), which skips most of the first layer's product when few are needed.
    pub fn backward_cols<'c>(
        &self,
        cache: &'c mut Cache,
        d_out: &[f32],
        mut grad: Option<&mut MlpGrad>,
        cols: Option<std::ops::Range<usize>>,
        par: Par,
    ) -> Option<&'c [f32]> {
        let batch = cache.batch;
        let Cache { acts, out, grad_a, grad_b, .. } = cache;
        let (mut dy, mut dx) = (grad_a, grad_b);
        dy.clear();
        dy.extend_from_slice(d_out);
        if self.output == Output::Tanh {
            for (d, &y) in dy.iter_mut().zip(out.iter()) {
                *d *= 1.0 - y * y;
            }
        }
        for i in (0..self.layers.len()).rev() {
            let layer = &self.layers[i];
            if let Some(g) = grad.as_deref_mut() {
                layer.backward_params(&acts[i], dy, batch, &mut g.layers[i], par);
            }
            if i == 0 {
                let cols = cols?;
                layer.backward_input_cols(dy, batch, cols, dx, par);
                return Some(&dx[..]);
            }
            layer.backward_input(dy, batch, dx, par);
            // Through the ReLU that produced acts[i]. A select, not a conditional store: it
            // vectorises, and the branchy form took an eighth of a GCIVL update.
            for (d, &a) in dx.iter_mut().zip(&acts[i]) {
                *d = if a <= 0.0 { 0.0 } else { *d };
            }
            std::mem::swap(&mut dy, &mut dx);
        }
        None
    }

    /// All parameters as (name suffix, values) in PyTorch `nn.Sequential` naming: Linear `k`
    /// sits at index `2k` (`0.weight`, `0.bias`, `2.weight`, ...).
    pub fn named(&self) -> Vec<(String, &Vec<f32>, Vec<usize>)> {
        let mut out = Vec::new();
        for (k, l) in self.layers.iter().enumerate() {
            out.push((format!("{}.weight", 2 * k), &l.weight, vec![l.outputs, l.inputs]));
            out.push((format!("{}.bias", 2 * k), &l.bias, vec![l.outputs]));
        }
        out
    }

    /// Mutable parameters in the order of [`named`](Self::named).
    pub fn params_mut(&mut self) -> Vec<&mut Vec<f32>> {
        self.layers.iter_mut().flat_map(|l| [&mut l.weight, &mut l.bias]).collect()
    }

    /// Soft update towards `source`: `self <- tau source + (1 - tau) self`, in parallel chunks.
    pub fn polyak(&mut self, source: &Mlp, tau: f32) {
        use rayon::prelude::*;
        for (t, s) in self.layers.iter_mut().zip(&source.layers) {
            for (dst, src) in [(&mut t.weight, &s.weight), (&mut t.bias, &s.bias)] {
                dst.par_chunks_mut(1 << 14).zip(src.par_chunks(1 << 14)).for_each(|(d, s)| {
                    pulp::Arch::new().dispatch(|| {
                        for (a, &b) in d.iter_mut().zip(s) {
                            *a = tau * b + (1.0 - tau) * *a;
                        }
                    });
                });
            }
        }
    }
}

/// Adam's hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// beta1.
    pub beta1: f32,
    /// beta2.
    pub beta2: f32,
    /// eps, added after the square root.
    pub eps: f32,
    /// A cosine decay of the learning rate from `lr` to `cosine.final_lr` over `cosine.steps`
    /// steps, then constant (SGDR's schedule without restarts, Loshchilov and Hutter 2017).
    /// Default none: `lr` throughout.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cosine: Option<CosineDecay>,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 3e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8, cosine: None }
    }
}

impl AdamConfig {
    /// Step `step`'s (counted from 1) multipliers of `torch.optim.Adam`: the step size
    /// `lr_at(step) / (1 - beta1^step)` on the first moment and `1 / sqrt(1 - beta2^step)` on the
    /// second moment's root. Both Adams ([`Adam`] and the burn devices') take them from here.
    pub fn step_scales(&self, step: u64) -> (f32, f32) {
        let bc1 = 1.0 - self.beta1.powi(step as i32);
        let bc2 = 1.0 - self.beta2.powi(step as i32);
        (self.lr_at(step) / bc1, 1.0 / bc2.sqrt())
    }

    /// The learning rate of step `step` (counted from 1): `lr` without a schedule; with
    /// [`cosine`](Self::cosine), `final_lr + (lr - final_lr) (1 + cos(pi min(step - 1, steps) /
    /// steps)) / 2`, so `lr` at the first step and `final_lr` from step `steps + 1` on.
    pub fn lr_at(&self, step: u64) -> f32 {
        match self.cosine {
            None => self.lr,
            Some(CosineDecay { steps, final_lr }) => {
                let progress = step.saturating_sub(1).min(steps) as f64 / steps.max(1) as f64;
                let (lr, lo) = (f64::from(self.lr), f64::from(final_lr));
                (lo + (lr - lo) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())) as f32
            }
        }
    }
}

/// [`AdamConfig::cosine`]: where the decay ends.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CosineDecay {
    /// Steps over which the learning rate falls, usually the run's `steps`.
    pub steps: u64,
    /// The learning rate at and after the end. Default 0.
    #[serde(default)]
    pub final_lr: f32,
}

/// Adam state for one network: first and second moments per parameter and the step count.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// The hyperparameters.
    pub config: AdamConfig,
    /// Steps taken.
    pub step: u64,
    /// First moments, per parameter tensor (in [`Mlp::named`] order).
    pub exp_avg: Vec<Vec<f32>>,
    /// Second moments, per parameter tensor.
    pub exp_avg_sq: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero moments for `net`.
    pub fn new(net: &Mlp, config: AdamConfig) -> Self {
        let zeros: Vec<Vec<f32>> = net.named().iter().map(|(_, v, _)| vec![0.0; v.len()]).collect();
        Self { config, step: 0, exp_avg: zeros.clone(), exp_avg_sq: zeros }
    }

    /// One step of `torch.optim.Adam` (no weight decay, no amsgrad) on `net` with `grad`,
    /// elementwise in parallel chunks (the result does not depend on the chunking).
    pub fn step(&mut self, net: &mut Mlp, grad: &MlpGrad) {
        use rayon::prelude::*;
        self.step += 1;
        let c = self.config;
        let (step_size, inv_bc2_sqrt) = c.step_scales(self.step);
        let grads: Vec<&Vec<f32>> = grad.layers.iter().flat_map(|g| [&g.weight, &g.bias]).collect();
        const CHUNK: usize = 1 << 14;
        for (((p, g), m), v) in net.params_mut().into_iter().zip(grads).zip(&mut self.exp_avg).zip(&mut self.exp_avg_sq)
        {
            p.par_chunks_mut(CHUNK)
                .zip(g.par_chunks(CHUNK))
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .for_each(|(((p, g), m), v)| {
                    // Compiled for the widest SIMD the CPU has (pulp's runtime dispatch); no fused
                    // multiply-adds are introduced, so the result is the same on every CPU.
                    pulp::Arch::new().dispatch(|| {
                        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                            *m = *m * c.beta1 + (1.0 - c.beta1) * g;
                            *v = *v * c.beta2 + (1.0 - c.beta2) * g * g;
                            let denom = v.sqrt() * inv_bc2_sqrt + c.eps;
                            *p -= step_size * *m / denom;
                        }
                    });
                });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Central differences on a tiny network match the analytic gradients.
    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
        for output in [Output::Identity, Output::Tanh] {
            let net = Mlp::new(&[4, 6, 5, 2], output, &mut rng);
            let batch = 3;
            let x: Vec<f32> = (0..batch * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
            let w: Vec<f32> = (0..batch * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
            // L = sum(w * net(x)).
            let loss = |n: &Mlp, x: &[f32]| -> f64 {
                n.infer(x, batch, Par::Seq).iter().zip(&w).map(|(a, b)| f64::from(a * b)).sum()
            };
            let mut cache = Cache::default();
            net.forward(&x, batch, &mut cache, Par::Seq);
            let mut grad = net.zero_grad();
            let dx = net.backward(&mut cache, &w, Some(&mut grad), true, Par::Seq).unwrap().to_vec();
            let h = 1e-3f32;
            for l in 0..net.layers.len() {
                for i in [0, net.layers[l].weight.len() / 2, net.layers[l].weight.len() - 1] {
                    let (mut a, mut b) = (net.clone(), net.clone());
                    a.layers[l].weight[i] += h;
                    b.layers[l].weight[i] -= h;
                    let num = (loss(&a, &x) - loss(&b, &x)) / (2.0 * f64::from(h));
                    let ana = f64::from(grad.layers[l].weight[i]);
                    assert!((num - ana).abs() < 2e-3 * (1.0 + ana.abs()), "layer {l} w[{i}]: {num} vs {ana}");
                }
                let (mut a, mut b) = (net.clone(), net.clone());
                a.layers[l].bias[0] += h;
                b.layers[l].bias[0] -= h;
                let num = (loss(&a, &x) - loss(&b, &x)) / (2.0 * f64::from(h));
                assert!((num - f64::from(grad.layers[l].bias[0])).abs() < 2e-3, "layer {l} bias");
            }
            for i in 0..x.len() {
                let (mut xa, mut xb) = (x.clone(), x.clone());
                xa[i] += h;
                xb[i] -= h;
                let num = (loss(&net, &xa) - loss(&net, &xb)) / (2.0 * f64::from(h));
                assert!((num - f64::from(dx[i])).abs() < 2e-3, "dx[{i}]: {num} vs {}", dx[i]);
            }
        }
    }

    #[test]
    fn adam_matches_a_hand_computed_first_step() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        let mut net = Mlp::new(&[1, 1], Output::Identity, &mut rng);
        let w0 = net.layers[0].weight[0];
        let mut opt = Adam::new(&net, AdamConfig { lr: 0.1, ..AdamConfig::default() });
        let mut g = net.zero_grad();
        g.layers[0].weight[0] = 0.5;
        opt.step(&mut net, &g);
        // First Adam step moves each parameter by lr * sign(g) (up to eps).
        assert!((net.layers[0].weight[0] - (w0 - 0.1)).abs() < 1e-6);
    }

    #[test]
    fn the_cosine_schedule_starts_at_lr_halves_midway_and_ends_at_final_lr() {
        let c =
            AdamConfig { lr: 1e-3, cosine: Some(CosineDecay { steps: 100, final_lr: 1e-4 }), ..AdamConfig::default() };
        assert_eq!(c.lr_at(1), 1e-3);
        assert!((c.lr_at(51) - 5.5e-4).abs() < 1e-9, "{}", c.lr_at(51));
        assert!((c.lr_at(101) - 1e-4).abs() < 1e-9);
        assert_eq!(c.lr_at(101), c.lr_at(10_000));
        assert_eq!(AdamConfig::default().lr_at(7), AdamConfig::default().lr);
    }

    proptest::proptest! {
        /// The cosine schedule never rises and stays between final_lr and lr.
        #[test]
        fn the_cosine_schedule_falls_from_lr_to_final_lr(
            lr in 1e-6f32..1.0, frac in 0.0f32..=1.0, steps in 1u64..100_000, t in 1u64..200_000,
        ) {
            let final_lr = lr * frac;
            let c = AdamConfig { lr, cosine: Some(CosineDecay { steps, final_lr }), ..AdamConfig::default() };
            let (now, next) = (c.lr_at(t), c.lr_at(t + 1));
            proptest::prop_assert!(next <= now, "step {t}: {now} then {next}");
            proptest::prop_assert!(final_lr * (1.0 - 1e-6) <= now && now <= lr, "step {t}: {now} outside {final_lr}..{lr}");
        }
    }

    /// In a config file the schedule is one inline table whose end defaults to 0; without it
    /// the serialised config is what it was before the schedule existed.
    #[test]
    fn the_cosine_schedule_reads_from_toml_and_is_left_out_when_off() {
        let c: AdamConfig = toml::from_str("lr = 1e-3\ncosine = { steps = 40000 }\n").unwrap();
        assert_eq!(c.cosine, Some(CosineDecay { steps: 40_000, final_lr: 0.0 }));
        assert!(toml::from_str::<AdamConfig>("cosine = { step = 4 }\n").is_err(), "unknown keys are refused");
        let off = serde_json::to_value(AdamConfig::default()).unwrap();
        assert_eq!(off.as_object().unwrap().keys().collect::<Vec<_>>(), ["beta1", "beta2", "eps", "lr"]);
    }

    /// Past its decay to 0 an Adam with the schedule leaves the weights where they are.
    #[test]
    fn adam_after_a_decay_to_zero_moves_nothing() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        let mut net = Mlp::new(&[2, 3, 1], Output::Identity, &mut rng);
        let config =
            AdamConfig { lr: 0.1, cosine: Some(CosineDecay { steps: 3, final_lr: 0.0 }), ..AdamConfig::default() };
        let mut opt = Adam::new(&net, config);
        let mut g = net.zero_grad();
        g.layers[0].weight[0] = 0.5;
        for _ in 0..3 {
            opt.step(&mut net, &g);
        }
        let before = net.clone();
        opt.step(&mut net, &g);
        assert_eq!(net, before);
    }
}
