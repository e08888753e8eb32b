//! The DINOv3 forward pass on the CPU without burn: faer matrix products (multi-threaded for
//! the big ones), attention per (image, head) in parallel, and SIMD element-wise kernels. Same
//! arithmetic as [`super::model`]; it exists because it is about twice as fast on a laptop CPU.

use std::collections::BTreeMap;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use minav_core::{Error, Result};
use rayon::prelude::*;

use super::config::{Activation, Dinov3Config};
use super::model::Dinov3Output;
use super::rope::rope_tables;
use super::weights::{HostDense, HostTensor, block_dense, fused_dense, prefix_tokens, take};

struct Block {
    norm1: (Vec<f32>, Vec<f32>),
    qkv: HostDense,
    o_proj: HostDense,
    scale1: Vec<f32>,
    norm2: (Vec<f32>, Vec<f32>),
    up: HostDense,
    down: HostDense,
    scale2: Vec<f32>,
}

type RopeCache = ((usize, usize), Vec<f32>, Vec<f32>);

/// DINOv3 weights laid out for the native CPU forward pass.
pub struct NativeModel {
    config: Dinov3Config,
    patch: HostDense,
    prefix: Vec<f32>,
    blocks: Vec<Block>,
    norm: (Vec<f32>, Vec<f32>),
    /// The patch grid and its RoPE (cos, sin) tables.
    rope: Option<RopeCache>,
}

impl std::fmt::Debug for NativeModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NativeModel").field("config", &self.config).finish_non_exhaustive()
    }
}

/// `y = x W + b` for `x` `[rows, in]`, into `y` `[rows, out]`.
fn dense(layer: &HostDense, x: &[f32], rows: usize, y: &mut Vec<f32>, par: Par) {
    y.clear();
    match &layer.bias {
        Some(b) => (0..rows).for_each(|_| y.extend_from_slice(b)),
        None => y.resize(rows * layer.outputs, 0.0),
    }
    let xm = MatRef::from_row_major_slice(x, rows, layer.inputs);
    let wm = MatRef::from_row_major_slice(&layer.weight, layer.inputs, layer.outputs);
    let ym = MatMut::from_row_major_slice_mut(y, rows, layer.outputs);
    matmul(ym, Accum::Add, xm, wm, 1.0f32, par);
}

/// LayerNorm of every `d`-wide row of `x` into `y` (biased variance, accumulated in f64).
fn layer_norm(x: &[f32], d: usize, (gamma, beta): &(Vec<f32>, Vec<f32>), eps: f64, y: &mut Vec<f32>) {
    y.resize(x.len(), 0.0);
    y.par_chunks_mut(d).zip(x.par_chunks(d)).for_each(|(out, row)| {
        let mean = row.iter().map(|&v| f64::from(v)).sum::<f64>() / d as f64;
        let var = row.iter().map(|&v| (f64::from(v) - mean).powi(2)).sum::<f64>() / d as f64;
        let inv = (1.0 / (var + eps).sqrt()) as f32;
        let mean = mean as f32;
        for (((o, &v), &g), &b) in out.iter_mut().zip(row).zip(gamma).zip(beta) {
            *o = (v - mean) * inv * g + b;
        }
    });
}

/// `x += t * scale` row by row (`scale` is `[d]`).
fn add_scaled(x: &mut [f32], t: &[f32], scale: &[f32]) {
    let d = scale.len();
    x.par_chunks_mut(d).zip(t.par_chunks(d)).for_each(|(x, t)| {
        for ((x, &t), &s) in x.iter_mut().zip(t).zip(scale) {
            *x += t * s;
        }
    });
}

/// e^x in f32 (Cephes `expf`: range reduction by ln 2 and a degree-5 polynomial, relative
/// error about 1e-7), branch-free and free of float-to-int conversions, so that loops over it
/// vectorise: `n = round(x log2 e)` and `2^n` both come from the bits of `x log2 e + 1.5 * 2^23`.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const SHIFT: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer in the low bits
    let x = x.clamp(-87.3, 88.0);
    let t = x * std::f32::consts::LOG2_E + SHIFT;
    let n = t - SHIFT;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let mut p = 1.987_569_2e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // The low bits of t hold n + 0x400000; shifting (n + 127) into the exponent drops the rest.
    y * f32::from_bits(t.to_bits().wrapping_add(127) << 23)
}

/// erf in f32 (Abramowitz and Stegun 7.1.26, absolute error under 1.5e-7, as PyTorch's
/// vectorised CPU erf), branch-free.
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = ((((1.061_405_4 * t - 1.453_152_1) * t + 1.421_413_8) * t - 0.284_496_74) * t + 0.254_829_6) * t;
    (1.0 - poly * exp_f32(-z * z)).copysign(x)
}

/// Runs `f` over `x` in place, compiled for the widest SIMD the CPU has (pulp dispatch). `F`
/// is a function item, so `f` is inlined into the vectorised loop.
fn map_in_place<F: Fn(f32) -> f32 + Copy + Send + Sync>(x: &mut [f32], f: F) {
    struct Map<'a, F> {
        x: &'a mut [f32],
        f: F,
    }
    impl<F: Fn(f32) -> f32> pulp::WithSimd for Map<'_, F> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _simd: S) {
            let f = self.f;
            for v in self.x.iter_mut() {
                *v = f(*v);
            }
        }
    }
    x.par_chunks_mut(16 * 1024).for_each(|chunk| pulp::Arch::new().dispatch(Map { x: chunk, f }));
}

/// The activation over `x` in place.
fn activate(x: &mut [f32], activation: Activation) {
    match activation {
        Activation::Gelu => map_in_place(x, gelu),
        Activation::GeluTanh => map_in_place(x, gelu_tanh),
        Activation::Silu => map_in_place(x, silu),
        Activation::Relu => map_in_place(x, relu),
    }
}

#[inline(always)]
fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_f32(x * std::f32::consts::FRAC_1_SQRT_2))
}

#[inline(always)]
fn gelu_tanh(x: f32) -> f32 {
    // tanh(u) = 1 - 2 / (e^{2u} + 1)
    let u = 0.797_884_6 * (x + 0.044_715 * x * x * x);
    0.5 * x * (2.0 - 2.0 / (exp_f32(2.0 * u) + 1.0))
}

#[inline(always)]
fn silu(x: f32) -> f32 {
    x / (1.0 + exp_f32(-x))
}

#[inline(always)]
fn relu(x: f32) -> f32 {
    x.max(0.0)
}

/// Softmax of one row in place (lane-wise max and sum so every pass vectorises).
fn softmax_row(row: &mut [f32]) {
    struct Softmax<'a>(&'a mut [f32]);
    impl pulp::WithSimd for Softmax<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _simd: S) {
            let row = self.0;
            let mut lanes = [f32::NEG_INFINITY; 8];
            let mut chunks = row.chunks_exact(8);
            for c in &mut chunks {
                for (l, &v) in lanes.iter_mut().zip(c) {
                    *l = l.max(v);
                }
            }
            let max = chunks.remainder().iter().chain(&lanes).copied().fold(f32::NEG_INFINITY, f32::max);
            for v in row.iter_mut() {
                *v = exp_f32(*v - max);
            }
            let mut sums = [0.0f32; 8];
            let mut chunks = row.chunks_exact(8);
            for c in &mut chunks {
                for (s, &v) in sums.iter_mut().zip(c) {
                    *s += v;
                }
            }
            let sum: f32 = chunks.remainder().iter().chain(&sums).sum();
            let inv = 1.0 / sum;
            for v in row.iter_mut() {
                *v *= inv;
            }
        }
    }
    pulp::Arch::new().dispatch(Softmax(row));
}

impl NativeModel {
    /// Lays out tensors checked by [`super::weights::load_tensors`] for `config`, consuming
    /// them tensor by tensor (the checkpoint and the model are never held whole at once).
    pub fn new(config: Dinov3Config, mut tensors: BTreeMap<String, HostTensor>) -> Self {
        let t = &mut tensors;
        let vec = |t: &mut BTreeMap<String, HostTensor>, k: String| take(t, &k).data;
        let norm = |t: &mut BTreeMap<String, HostTensor>, p: &str| {
            (vec(t, format!("{p}.weight")), vec(t, format!("{p}.bias")))
        };
        let patch =
            fused_dense(t, &["embeddings.patch_embeddings.weight"], &[Some("embeddings.patch_embeddings.bias")]);
        let prefix = prefix_tokens(t, &config);
        let blocks = (0..config.num_hidden_layers)
            .map(|l| {
                let d = block_dense(t, &config, l);
                Block {
                    norm1: norm(t, &format!("layer.{l}.norm1")),
                    qkv: d.qkv,
                    o_proj: d.o_proj,
                    scale1: vec(t, format!("layer.{l}.layer_scale1.lambda1")),
                    norm2: norm(t, &format!("layer.{l}.norm2")),
                    up: d.up,
                    down: d.down,
                    scale2: vec(t, format!("layer.{l}.layer_scale2.lambda1")),
                }
            })
            .collect();
        let norm = norm(t, "norm");
        Self { prefix, patch, blocks, norm, config, rope: None }
    }

    /// The architecture.
    pub fn config(&self) -> &Dinov3Config {
        &self.config
    }

    /// `last_hidden_state` for normalised `pixel_values` `[batch, C, height, width]`; the same
    /// contract as [`super::Dinov3Model::forward`] (its input checks included).
    pub fn forward(&mut self, pixel_values: &[f32], batch: usize, height: usize, width: usize) -> Result<Dinov3Output> {
        let cfg = self.config.clone();
        let (c, p, d) = (cfg.num_channels, cfg.patch_size, cfg.hidden_size);
        super::model::check_input(&cfg, pixel_values, batch, height, width)?;
        let (gh, gw) = (height / p, width / p);
        let (hw, prefix) = (gh * gw, cfg.num_prefix_tokens());
        let n = prefix + hw;
        let rows = batch * n;
        let par = Par::rayon(rayon::current_num_threads());
        if self.rope.as_ref().is_none_or(|(g, _, _)| *g != (gh, gw)) {
            let (cos, sin) = rope_tables(gh, gw, cfg.head_dim(), cfg.rope_theta);
            self.rope = Some(((gh, gw), cos, sin));
        }
        let (_, cos, sin) = self.rope.as_ref().expect("set above");

        // Patch embedding: unfold in (channel, ky, kx) order, then one product.
        let cpp = c * p * p;
        let mut unfolded = vec![0.0f32; batch * hw * cpp];
        unfolded.par_chunks_mut(cpp).enumerate().for_each(|(row, out)| {
            let (b, t) = (row / hw, row % hw);
            let (r, col) = (t / gw, t % gw);
            for ch in 0..c {
                for ky in 0..p {
                    let src = ((b * c + ch) * height + r * p + ky) * width + col * p;
                    out[(ch * p + ky) * p..(ch * p + ky + 1) * p].copy_from_slice(&pixel_values[src..src + p]);
                }
            }
        });
        let mut emb = Vec::new();
        dense(&self.patch, &unfolded, batch * hw, &mut emb, par);
        drop(unfolded);
        let mut x = Vec::with_capacity(rows * d);
        for b in 0..batch {
            x.extend_from_slice(&self.prefix);
            x.extend_from_slice(&emb[b * hw * d..(b + 1) * hw * d]);
        }

        let (heads, hd) = (cfg.num_attention_heads, cfg.head_dim());
        let scale = (hd as f32).powf(-0.5);
        let (mut y, mut qkv, mut t, mut h) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut heads_out = vec![0.0f32; batch * heads * n * hd];
        let mut attn = vec![0.0f32; rows * d];
        for block in &self.blocks {
            layer_norm(&x, d, &block.norm1, cfg.layer_norm_eps, &mut y);
            dense(&block.qkv, &y, rows, &mut qkv, par);
            // RoPE on q and k of the patch tokens (NeoX half split), every head.
            qkv.par_chunks_mut(3 * d).enumerate().for_each(|(row, q_k_v)| {
                let tok = row % n;
                if tok < prefix {
                    return;
                }
                let (cs, sn) = (&cos[(tok - prefix) * hd..][..hd], &sin[(tok - prefix) * hd..][..hd]);
                let half = hd / 2;
                for part in 0..2 {
                    for head in 0..heads {
                        let v = &mut q_k_v[part * d + head * hd..][..hd];
                        for i in 0..half {
                            let (a, b) = (v[i], v[i + half]);
                            v[i] = a * cs[i] - b * sn[i];
                            v[i + half] = b * cs[i + half] + a * sn[i + half];
                        }
                    }
                }
            });
            // Attention per (image, head), each on one thread.
            heads_out.par_chunks_mut(n * hd).enumerate().for_each(|(task, out)| {
                let (b, head) = (task / heads, task % heads);
                let base = &qkv[b * n * 3 * d..(b + 1) * n * 3 * d];
                let q = MatRef::from_row_major_slice_with_stride(&base[head * hd..], n, hd, 3 * d);
                let k = MatRef::from_row_major_slice_with_stride(&base[d + head * hd..], n, hd, 3 * d);
                let v = MatRef::from_row_major_slice_with_stride(&base[2 * d + head * hd..], n, hd, 3 * d);
                let mut scores = vec![0.0f32; n * n];
                matmul(
                    MatMut::from_row_major_slice_mut(&mut scores, n, n),
                    Accum::Replace,
                    q,
                    k.transpose(),
                    scale,
                    Par::Seq,
                );
                scores.chunks_exact_mut(n).for_each(softmax_row);
                let s = MatRef::from_row_major_slice(&scores, n, n);
                matmul(MatMut::from_row_major_slice_mut(out, n, hd), Accum::Replace, s, v, 1.0f32, Par::Seq);
            });
            // Heads back to [rows, D].
            attn.par_chunks_mut(d).enumerate().for_each(|(row, out)| {
                let (b, tok) = (row / n, row % n);
                for head in 0..heads {
                    let src = &heads_out[((b * heads + head) * n + tok) * hd..][..hd];
                    out[head * hd..(head + 1) * hd].copy_from_slice(src);
                }
            });
            dense(&block.o_proj, &attn, rows, &mut t, par);
            add_scaled(&mut x, &t, &block.scale1);
            layer_norm(&x, d, &block.norm2, cfg.layer_norm_eps, &mut y);
            dense(&block.up, &y, rows, &mut h, par);
            let inner = if cfg.use_gated_mlp {
                // [gate | up] -> act(gate) * up, compacted into the first half of each row.
                let i = cfg.intermediate_size;
                let mut gated = vec![0.0f32; rows * i];
                gated.par_chunks_mut(i).zip(h.par_chunks(2 * i)).for_each(|(g, row)| {
                    g.copy_from_slice(&row[..i]);
                    activate(g, cfg.activation);
                    for (g, &u) in g.iter_mut().zip(&row[i..]) {
                        *g *= u;
                    }
                });
                gated
            } else {
                activate(&mut h, cfg.activation);
                std::mem::take(&mut h)
            };
            dense(&block.down, &inner, rows, &mut t, par);
            if !cfg.use_gated_mlp {
                h = inner;
            }
            add_scaled(&mut x, &t, &block.scale2);
        }
        layer_norm(&x, d, &self.norm, cfg.layer_norm_eps, &mut y);
        if let Some(i) = y.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "DINOv3 output".into(), index: i });
        }
        Ok(Dinov3Output { batch, tokens: n, dim: d, grid_h: gh, grid_w: gw, last_hidden_state: y })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_and_erf_are_accurate() {
        for i in -8730..=8800 {
            let x = i as f32 * 0.01;
            let e = f64::from(x).exp();
            assert!((f64::from(exp_f32(x)) - e).abs() <= 3e-7 * e, "exp({x})");
            if x.abs() <= 3.5 || x.abs() >= 3.9 {
                let erf = libm_erf(f64::from(x));
                assert!((f64::from(erf_f32(x)) - erf).abs() <= 3e-7, "erf({x}): {} vs {erf}", erf_f32(x));
            }
        }
        assert_eq!(exp_f32(-1000.0), exp_f32(-87.3));
        assert!(exp_f32(-87.3) > 0.0);
        assert!(exp_f32(1000.0).is_finite() && exp_f32(88.0) > 1e38);
    }

    /// erf in f64 by its series / continued fraction (test reference only).
    fn libm_erf(x: f64) -> f64 {
        // erf(x) = 2/sqrt(pi) * sum_n (-1)^n x^(2n+1) / (n! (2n+1)), accurate in f64 for
        // |x| <= 3.5; from |x| = 3.9 on, |erf(x)| is within 4e-8 of 1.
        if x.abs() > 3.5 {
            return x.signum();
        }
        let (mut term, mut sum) = (x, x);
        for n in 1..200 {
            term *= -x * x / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }
}
