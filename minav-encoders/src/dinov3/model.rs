//! The DINOv3 ViT forward pass on burn tensors, in the order of the reference implementation
//! (Hugging Face `transformers`' `DINOv3ViTModel`).

use std::collections::BTreeMap;

use burn::tensor::activation::{gelu, gelu_approximate, relu, silu};
use burn::tensor::module::{attention, layer_norm, linear};
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Device, Tensor, TensorData};
use minav_core::{Error, Result};

use super::config::{Activation, Dinov3Config};
use super::rope::rope_tables;
use super::weights::{HostDense, HostTensor, block_dense, fused_dense, prefix_tokens, take};

/// A Linear layer with its weight stored `[in, out]` (burn's layout) and an optional bias.
#[derive(Debug, Clone)]
struct Dense {
    weight: Tensor<2>,
    bias: Option<Tensor<1>>,
}

impl Dense {
    fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        linear(x, self.weight.clone(), self.bias.clone())
    }
}

#[derive(Debug, Clone)]
struct Norm {
    gamma: Tensor<1>,
    beta: Tensor<1>,
    eps: f64,
}

impl Norm {
    fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        layer_norm(x, self.gamma.clone(), Some(self.beta.clone()), self.eps)
    }
}

#[derive(Debug, Clone)]
struct Block {
    norm1: Norm,
    /// q, k and v fused into one `[D, 3D]` product; absent biases are zeros.
    qkv: Dense,
    o_proj: Dense,
    scale1: Tensor<3>,
    norm2: Norm,
    /// `up`, or `[gate | up]` fused for SwiGLU.
    up: Dense,
    down: Dense,
    scale2: Tensor<3>,
}

/// Builds burn tensors from checked host tensors, consuming them.
struct Builder<'a> {
    tensors: BTreeMap<String, HostTensor>,
    device: &'a Device,
}

impl Builder<'_> {
    fn tensor<const D: usize>(&self, data: Vec<f32>, shape: [usize; D]) -> Tensor<D> {
        Tensor::from_data(TensorData::new(data, shape), self.device)
    }

    fn vector(&mut self, key: &str) -> Tensor<1> {
        let data = take(&mut self.tensors, key).data;
        let n = data.len();
        self.tensor(data, [n])
    }

    /// A `[D]` vector as `[1, 1, D]` for broadcasting over tokens.
    fn scale(&mut self, key: &str) -> Tensor<3> {
        let data = take(&mut self.tensors, key).data;
        let n = data.len();
        self.tensor(data, [1, 1, n])
    }

    fn dense(&self, host: HostDense) -> Dense {
        let bias = host.bias.map(|b| self.tensor(b, [host.outputs]));
        Dense { weight: self.tensor(host.weight, [host.inputs, host.outputs]), bias }
    }

    fn norm(&mut self, prefix: &str, eps: f64) -> Norm {
        Norm { gamma: self.vector(&format!("{prefix}.weight")), beta: self.vector(&format!("{prefix}.bias")), eps }
    }
}

/// The output of one forward pass, on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct Dinov3Output {
    /// Images in the batch.
    pub batch: usize,
    /// Tokens per image: 1 + registers + grid_h x grid_w.
    pub tokens: usize,
    /// Embedding width.
    pub dim: usize,
    /// Patch grid rows.
    pub grid_h: usize,
    /// Patch grid columns.
    pub grid_w: usize,
    /// `last_hidden_state`, `[batch, tokens, dim]` row-major, every token after the final norm,
    /// ordered CLS, registers, patches row by row.
    pub last_hidden_state: Vec<f32>,
}

/// Checks a forward pass's input: its length, at least one whole patch, finite values.
pub(crate) fn check_input(
    config: &Dinov3Config,
    pixel_values: &[f32],
    batch: usize,
    height: usize,
    width: usize,
) -> Result<()> {
    let (c, p) = (config.num_channels, config.patch_size);
    if pixel_values.len() != batch * c * height * width {
        return Err(Error::shape(
            "DINOv3 pixel_values",
            format!("[{batch}, {c}, {height}, {width}] = {} values", batch * c * height * width),
            pixel_values.len(),
        ));
    }
    if batch == 0 || height < p || width < p {
        return Err(Error::shape(
            "DINOv3 input",
            format!("at least one image of at least {p}x{p} pixels"),
            format!("{batch} images of {height}x{width}"),
        ));
    }
    minav_core::error::ensure_finite("DINOv3 pixel_values", pixel_values)
}

/// DINOv3 ViT weights on a burn device, ready to run.
#[derive(Debug)]
pub struct Dinov3Model {
    config: Dinov3Config,
    device: Device,
    /// `[C p p, D]`: the patch Conv2d as a product over unfolded patches.
    patch: Dense,
    /// CLS then registers, `[1, 1 + R, D]`.
    prefix: Tensor<3>,
    blocks: Vec<Block>,
    norm: Norm,
    rope: Option<((usize, usize), Tensor<4>, Tensor<4>)>,
}

impl Dinov3Model {
    /// Builds the model from tensors checked by [`super::weights::load_tensors`] for `config`,
    /// consuming them tensor by tensor (the checkpoint and the model are never held whole at
    /// once).
    pub fn new(config: Dinov3Config, tensors: BTreeMap<String, HostTensor>, device: Device) -> Self {
        let mut b = Builder { tensors, device: &device };
        let eps = config.layer_norm_eps;
        // Conv2d OIHW [D, C, p, p] is [D, C p p] row-major: the unfold order (c, ky, kx).
        let patch = fused_dense(
            &mut b.tensors,
            &["embeddings.patch_embeddings.weight"],
            &[Some("embeddings.patch_embeddings.bias")],
        );
        let patch = b.dense(patch);
        let prefix = prefix_tokens(&mut b.tensors, &config);
        let prefix = b.tensor(prefix, [1, config.num_prefix_tokens(), config.hidden_size]);
        let blocks = (0..config.num_hidden_layers)
            .map(|l| {
                let k = |name: &str| format!("layer.{l}.{name}");
                let dense = block_dense(&mut b.tensors, &config, l);
                Block {
                    norm1: b.norm(&k("norm1"), eps),
                    qkv: b.dense(dense.qkv),
                    o_proj: b.dense(dense.o_proj),
                    scale1: b.scale(&k("layer_scale1.lambda1")),
                    norm2: b.norm(&k("norm2"), eps),
                    up: b.dense(dense.up),
                    down: b.dense(dense.down),
                    scale2: b.scale(&k("layer_scale2.lambda1")),
                }
            })
            .collect();
        let norm = b.norm("norm", eps);
        Self { config, device, patch, prefix, blocks, norm, rope: None }
    }

    /// The architecture.
    pub fn config(&self) -> &Dinov3Config {
        &self.config
    }

    /// The burn device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn rope(&mut self, grid: (usize, usize)) -> (Tensor<4>, Tensor<4>) {
        if let Some((g, cos, sin)) = &self.rope
            && *g == grid
        {
            return (cos.clone(), sin.clone());
        }
        let hd = self.config.head_dim();
        let (cos, sin) = rope_tables(grid.0, grid.1, hd, self.config.rope_theta);
        let n = grid.0 * grid.1;
        let cos = Tensor::from_data(TensorData::new(cos, [1, 1, n, hd]), &self.device);
        let sin = Tensor::from_data(TensorData::new(sin, [1, 1, n, hd]), &self.device);
        self.rope = Some((grid, cos.clone(), sin.clone()));
        (cos, sin)
    }

    /// `last_hidden_state` for `pixel_values`, `[batch, C, height, width]` row-major and already
    /// normalised. Rows and columns past the last whole patch are ignored, as in the Conv2d.
    pub fn forward(&mut self, pixel_values: &[f32], batch: usize, height: usize, width: usize) -> Result<Dinov3Output> {
        check_input(&self.config, pixel_values, batch, height, width)?;
        let p = self.config.patch_size;
        let (gh, gw) = (height / p, width / p);
        let x = self.tokens(pixel_values, batch, height, width);
        let (cos, sin) = self.rope((gh, gw));
        let mut x = x;
        for block in &self.blocks {
            x = self.block(block, x, &cos, &sin);
        }
        let x = self.norm.forward(x);
        let [b, n, d] = x.dims();
        let read_error = |e: String| Error::plugin("reading the DINOv3 output from the device", e);
        let last_hidden_state = x
            .try_into_data()
            .map_err(|e| read_error(format!("{e:?}")))?
            .try_into_vec::<f32>()
            .map_err(|e| read_error(format!("{e:?}")))?;
        Ok(Dinov3Output { batch: b, tokens: n, dim: d, grid_h: gh, grid_w: gw, last_hidden_state })
    }

    /// Step 1 and 3: patch embedding and the CLS/register prefix, `[B, N, D]`.
    fn tokens(&self, pixel_values: &[f32], batch: usize, height: usize, width: usize) -> Tensor<3> {
        let (c, p, d) = (self.config.num_channels, self.config.patch_size, self.config.hidden_size);
        let (gh, gw) = (height / p, width / p);
        let x: Tensor<4> =
            Tensor::from_data(TensorData::new(pixel_values.to_vec(), [batch, c, height, width]), &self.device);
        let x = x.slice([0..batch, 0..c, 0..gh * p, 0..gw * p]);
        let patches =
            x.reshape([batch, c, gh, p, gw, p]).permute([0, 2, 4, 1, 3, 5]).reshape([batch, gh * gw, c * p * p]);
        let patches = self.patch.forward(patches);
        let prefix = self.prefix.clone().expand([batch, self.config.num_prefix_tokens(), d]);
        Tensor::cat(vec![prefix, patches], 1)
    }

    fn block(&self, block: &Block, x: Tensor<3>, cos: &Tensor<4>, sin: &Tensor<4>) -> Tensor<3> {
        let [b, n, d] = x.dims();
        let heads = self.config.num_attention_heads;
        let hd = self.config.head_dim();
        let prefix = self.config.num_prefix_tokens();
        let y = block.norm1.forward(x.clone());
        let qkv = block.qkv.forward(y).reshape([b, n, 3, heads, hd]).permute([2, 0, 3, 1, 4]);
        let part = |i: usize| qkv.clone().narrow(0, i, 1).reshape([b, heads, n, hd]);
        let rotate = |t: Tensor<4>| {
            let pre = t.clone().narrow(2, 0, prefix);
            let pat = t.narrow(2, prefix, n - prefix);
            let half = hd / 2;
            let first = pat.clone().narrow(3, 0, half);
            let second = pat.clone().narrow(3, half, half);
            let rotated = Tensor::cat(vec![second.neg(), first], 3);
            let pat = pat * cos.clone() + rotated * sin.clone();
            Tensor::cat(vec![pre, pat], 2)
        };
        let (q, k, v) = (rotate(part(0)), rotate(part(1)), part(2));
        let attn = attention(q, k, v, None, None, AttentionModuleOptions::default());
        let attn = attn.swap_dims(1, 2).reshape([b, n, d]);
        let x = x + block.o_proj.forward(attn) * block.scale1.clone();
        let y = block.norm2.forward(x.clone());
        let h = block.up.forward(y);
        let h = if self.config.use_gated_mlp {
            let i = self.config.intermediate_size;
            let gate = h.clone().narrow(2, 0, i);
            let up = h.narrow(2, i, i);
            self.activate(gate) * up
        } else {
            self.activate(h)
        };
        x + block.down.forward(h) * block.scale2.clone()
    }

    fn activate(&self, x: Tensor<3>) -> Tensor<3> {
        match self.config.activation {
            Activation::Gelu => gelu(x),
            Activation::GeluTanh => gelu_approximate(x),
            Activation::Silu => silu(x),
            Activation::Relu => relu(x),
        }
    }
}
