//! The DINOv3 checkpoint layout (`model.safetensors` in the Hub key names), checked tensor by
//! tensor before anything is built from it.

use std::collections::BTreeMap;
use std::path::Path;

use minav_core::{Error, Result};
use safetensors::{Dtype, SafeTensors};

use super::config::Dinov3Config;

/// A float32 tensor read from the checkpoint, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    /// The shape as stored (PyTorch layout: Linear weights are `[out, in]`).
    pub shape: Vec<usize>,
    /// The values.
    pub data: Vec<f32>,
}

/// Whether a checkpoint tensor must be present.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presence {
    /// The forward pass reads it.
    Required,
    /// Accepted (and shape-checked) when present, never read: `embeddings.mask_token`.
    Optional,
}

/// Every tensor a checkpoint of `config` holds, in Hub key names (`layer.N.…`), with its shape.
pub fn expected_tensors(config: &Dinov3Config) -> Vec<(String, Vec<usize>, Presence)> {
    use Presence::*;
    let (d, i, p, c, r) = (
        config.hidden_size,
        config.intermediate_size,
        config.patch_size,
        config.num_channels,
        config.num_register_tokens,
    );
    let mut out = vec![
        ("embeddings.cls_token".to_string(), vec![1, 1, d], Required),
        ("embeddings.mask_token".to_string(), vec![1, 1, d], Optional),
        ("embeddings.patch_embeddings.weight".to_string(), vec![d, c, p, p], Required),
        ("embeddings.patch_embeddings.bias".to_string(), vec![d], Required),
    ];
    if r > 0 {
        out.push(("embeddings.register_tokens".to_string(), vec![1, r, d], Required));
    }
    for l in 0..config.num_hidden_layers {
        let mut push = |name: &str, shape: Vec<usize>, on: bool| {
            if on {
                out.push((format!("layer.{l}.{name}"), shape, Required));
            }
        };
        push("norm1.weight", vec![d], true);
        push("norm1.bias", vec![d], true);
        for (proj, bias) in [("q_proj", config.query_bias), ("k_proj", config.key_bias), ("v_proj", config.value_bias)]
        {
            push(&format!("attention.{proj}.weight"), vec![d, d], true);
            push(&format!("attention.{proj}.bias"), vec![d], bias);
        }
        push("attention.o_proj.weight", vec![d, d], true);
        push("attention.o_proj.bias", vec![d], config.proj_bias);
        push("layer_scale1.lambda1", vec![d], true);
        push("norm2.weight", vec![d], true);
        push("norm2.bias", vec![d], true);
        if config.use_gated_mlp {
            push("mlp.gate_proj.weight", vec![i, d], true);
            push("mlp.gate_proj.bias", vec![i], config.mlp_bias);
        }
        push("mlp.up_proj.weight", vec![i, d], true);
        push("mlp.up_proj.bias", vec![i], config.mlp_bias);
        push("mlp.down_proj.weight", vec![d, i], true);
        push("mlp.down_proj.bias", vec![d], config.mlp_bias);
        push("layer_scale2.lambda1", vec![d], true);
    }
    out.push(("norm.weight".to_string(), vec![d], Required));
    out.push(("norm.bias".to_string(), vec![d], Required));
    out
}

/// The file key `name` in Hub naming: transformers 5 keeps its blocks under `model.layer.N.`
/// in memory, and such a file is accepted too.
fn hub_name(name: &str) -> &str {
    match name.strip_prefix("model.") {
        Some(rest) if rest.starts_with("layer.") => rest,
        _ => name,
    }
}

fn shape_str(shape: &[usize]) -> String {
    format!("{shape:?}")
}

fn to_f32(path: &Path, key: &str, dtype: Dtype, bytes: &[u8]) -> Result<Vec<f32>> {
    let bad = |reason: String| Error::Inconsistent { path: path.to_path_buf(), field: key.to_string(), reason };
    Ok(match dtype {
        Dtype::F32 => bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
        Dtype::F16 => bytes.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        Dtype::BF16 => bytes.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        other => return Err(bad(format!("dtype {other:?}; this loader reads F32, F16 and BF16"))),
    })
}

/// All tensors of a checkpoint file, checked against `config`'s inventory and keyed by Hub name.
///
/// Errors name the file and the key: a missing tensor, one the architecture has no place for, a
/// shape that differs from the config's (both shapes given), a key present under both
/// `layer.N.` and `model.layer.N.`, an unsupported dtype, or non-finite values.
pub fn load_tensors(path: &Path, config: &Dinov3Config) -> Result<BTreeMap<String, HostTensor>> {
    read_checkpoint(path, config).map(|c| c.tensors)
}

/// A checkpoint read by [`read_checkpoint`]: its checked tensors and the file's SHA-256.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// The tensors, keyed by Hub name, as [`load_tensors`] returns them.
    pub tensors: BTreeMap<String, HostTensor>,
    /// SHA-256 of the whole file, hex.
    pub sha256: String,
}

/// [`load_tensors`] and the file's SHA-256 in one pass over the file, which is read tensor by
/// tensor: besides the tensors (as float32) it holds only the header and the largest tensor's
/// stored bytes, never the whole file. Every tensor's name and shape is checked against the
/// inventory before its data is read.
///
/// # Errors
///
/// As [`load_tensors`]; [`Error::Corrupt`] for a file whose header cannot be read or whose
/// length differs from what its header describes.
pub fn read_checkpoint(path: &Path, config: &Dinov3Config) -> Result<Checkpoint> {
    use sha2::Digest;
    use std::io::Read;
    let corrupt = |offset: u64, reason: String| Error::Corrupt { path: path.to_path_buf(), offset, reason };
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut reader = std::io::BufReader::with_capacity(1 << 20, file);
    let mut hasher = sha2::Sha256::new();
    let mut prefix = [0u8; 8];
    reader.read_exact(&mut prefix).map_err(|e| corrupt(0, format!("not a readable safetensors file: {e}")))?;
    let n = u64::from_le_bytes(prefix);
    if n.saturating_add(8) > len {
        return Err(corrupt(0, format!("not a readable safetensors file: a header of {n} bytes in a file of {len}")));
    }
    let mut header = vec![0u8; n as usize];
    reader.read_exact(&mut header).map_err(|e| corrupt(8, format!("reading the header: {e}")))?;
    hasher.update(prefix);
    hasher.update(&header);
    let meta: safetensors::tensor::Metadata = serde_json::from_slice(&header)
        .map_err(|e| corrupt(8, format!("not a readable safetensors file: header: {e}")))?;
    let data_start = 8 + n;
    if data_start + meta.data_len() as u64 != len {
        return Err(corrupt(
            data_start,
            format!(
                "not a readable safetensors file: the header describes {} bytes of tensor data, the file holds {}",
                meta.data_len(),
                len - data_start
            ),
        ));
    }
    let mut inventory = Inventory::new(path, config);
    let mut buf = Vec::new();
    // In the file's order (the metadata checked that the tensors lie back to back).
    for name in meta.offset_keys() {
        let info = meta.info(&name).expect("a key of this metadata");
        inventory.check_shape(&name, &info.shape)?;
        let (start, end) = info.data_offsets;
        buf.resize(end - start, 0);
        reader
            .read_exact(&mut buf)
            .map_err(|e| corrupt(data_start + start as u64, format!("reading tensor {name}: {e}")))?;
        hasher.update(&buf);
        inventory.insert(&name, info.dtype, &buf)?;
    }
    let sha256 = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok(Checkpoint { tensors: inventory.finish()?, sha256 })
}

/// [`load_tensors`] on bytes already in memory; `path` names them in errors.
pub fn parse_tensors(bytes: &[u8], path: &Path, config: &Dinov3Config) -> Result<BTreeMap<String, HostTensor>> {
    let file = SafeTensors::deserialize(bytes).map_err(|e| Error::Corrupt {
        path: path.to_path_buf(),
        offset: 0,
        reason: format!("not a readable safetensors file: {e}"),
    })?;
    let mut inventory = Inventory::new(path, config);
    let mut names: Vec<&str> = file.names();
    names.sort_unstable();
    for name in names {
        let view = file.tensor(name).map_err(|e| inventory.inconsistent(name, e.to_string()))?;
        inventory.check_shape(name, view.shape())?;
        inventory.insert(name, view.dtype(), view.data())?;
    }
    inventory.finish()
}

/// The checks of a checkpoint's tensors against a config's inventory, tensor by tensor.
struct Inventory<'a> {
    path: &'a Path,
    config: &'a Dinov3Config,
    expected: BTreeMap<String, (Vec<usize>, Presence)>,
    found: BTreeMap<String, HostTensor>,
}

impl<'a> Inventory<'a> {
    fn new(path: &'a Path, config: &'a Dinov3Config) -> Self {
        let expected = expected_tensors(config).into_iter().map(|(k, s, p)| (k, (s, p))).collect();
        Self { path, config, expected, found: BTreeMap::new() }
    }

    fn inconsistent(&self, name: &str, reason: String) -> Error {
        Error::Inconsistent { path: self.path.to_path_buf(), field: name.to_string(), reason }
    }

    /// The file key `name` has a place in the architecture, with this shape.
    fn check_shape(&self, name: &str, shape: &[usize]) -> Result<()> {
        let config = self.config;
        let Some((want, _)) = self.expected.get(hub_name(name)) else {
            return Err(self.inconsistent(
                name,
                format!(
                    "unexpected tensor: the config ({} layers, {} registers, gated MLP {}, biases q/k/v/o/mlp {}/{}/{}/{}/{}) has no place for it",
                    config.num_hidden_layers,
                    config.num_register_tokens,
                    config.use_gated_mlp,
                    config.query_bias,
                    config.key_bias,
                    config.value_bias,
                    config.proj_bias,
                    config.mlp_bias
                ),
            ));
        };
        if shape != want.as_slice() {
            return Err(Error::shape(
                format!("{}: tensor {name}", self.path.display()),
                shape_str(want),
                shape_str(shape),
            ));
        }
        Ok(())
    }

    /// Converts and keeps the tensor `name` (whose shape [`Self::check_shape`] checked).
    fn insert(&mut self, name: &str, dtype: Dtype, bytes: &[u8]) -> Result<()> {
        let key = hub_name(name);
        let shape = self.expected[key].0.clone();
        let data = to_f32(self.path, name, dtype, bytes)?;
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: format!("{}: tensor {name}", self.path.display()), index: i });
        }
        if self.found.insert(key.to_string(), HostTensor { shape, data }).is_some() {
            return Err(self.inconsistent(name, format!("{key} is stored twice (as layer.N. and model.layer.N.)")));
        }
        Ok(())
    }

    /// The tensors, once every required one is present.
    fn finish(self) -> Result<BTreeMap<String, HostTensor>> {
        for (key, (shape, presence)) in &self.expected {
            if *presence == Presence::Required && !self.found.contains_key(key) {
                return Err(self.inconsistent(key, format!("missing tensor (expected shape {})", shape_str(shape))));
            }
        }
        Ok(self.found)
    }
}

/// A Linear layer on the host, weight `[inputs, outputs]` row-major (transposed from PyTorch).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct HostDense {
    pub weight: Vec<f32>,
    pub bias: Option<Vec<f32>>,
    pub inputs: usize,
    pub outputs: usize,
}

/// Removes the checked tensor `key` from `tensors` (layout consumes the checkpoint as it goes,
/// so that the checkpoint and the laid-out model are not held whole at once).
pub(crate) fn take(tensors: &mut BTreeMap<String, HostTensor>, key: &str) -> HostTensor {
    tensors.remove(key).unwrap_or_else(|| panic!("checked tensor {key} missing"))
}

/// The PyTorch `[out, in]` weights `weights` concatenated along `out` as one `[in, sum(out)]`
/// layer (q, k, v fused; gate and up fused), absent biases as zeros (no bias if all absent).
/// The keys were checked by [`load_tensors`]; they are removed from `tensors`.
pub(crate) fn fused_dense(
    tensors: &mut BTreeMap<String, HostTensor>,
    weights: &[&str],
    biases: &[Option<&str>],
) -> HostDense {
    let host = |k: &str| tensors.get(k).unwrap_or_else(|| panic!("checked tensor {k} missing"));
    let inputs = host(weights[0]).shape[1..].iter().product::<usize>();
    let outs: Vec<usize> = weights.iter().map(|k| host(k).shape[0]).collect();
    let total: usize = outs.iter().sum();
    let mut w = vec![0.0f32; inputs * total];
    let mut col = 0;
    for (key, &out) in weights.iter().zip(&outs) {
        let t = take(tensors, key);
        for o in 0..out {
            for i in 0..inputs {
                w[i * total + col + o] = t.data[o * inputs + i];
            }
        }
        col += out;
    }
    let bias = (!biases.iter().all(Option::is_none)).then(|| {
        let mut b = Vec::with_capacity(total);
        for (key, &out) in biases.iter().zip(&outs) {
            match key {
                Some(k) => b.extend_from_slice(&take(tensors, k).data),
                None => b.extend(std::iter::repeat_n(0.0, out)),
            }
        }
        b
    });
    HostDense { weight: w, bias, inputs, outputs: total }
}

/// The dense layers of one block, fused as both forward passes use them.
pub(crate) struct BlockDense {
    pub qkv: HostDense,
    pub o_proj: HostDense,
    pub up: HostDense,
    pub down: HostDense,
}

/// Block `l`'s layers: q/k/v fused into `[D, 3D]`, and `[gate | up]` fused for SwiGLU.
pub(crate) fn block_dense(tensors: &mut BTreeMap<String, HostTensor>, config: &Dinov3Config, l: usize) -> BlockDense {
    let k = |name: &str| format!("layer.{l}.{name}");
    let opt = |name: &str, on: bool| on.then(|| k(name));
    let (qb, kb, vb) = (
        opt("attention.q_proj.bias", config.query_bias),
        opt("attention.k_proj.bias", config.key_bias),
        opt("attention.v_proj.bias", config.value_bias),
    );
    let qkv = fused_dense(
        tensors,
        &[&k("attention.q_proj.weight"), &k("attention.k_proj.weight"), &k("attention.v_proj.weight")],
        &[qb.as_deref(), kb.as_deref(), vb.as_deref()],
    );
    let ob = opt("attention.o_proj.bias", config.proj_bias);
    let o_proj = fused_dense(tensors, &[&k("attention.o_proj.weight")], &[ob.as_deref()]);
    let (gw, gb) = (k("mlp.gate_proj.weight"), opt("mlp.gate_proj.bias", config.mlp_bias));
    let (uw, ub) = (k("mlp.up_proj.weight"), opt("mlp.up_proj.bias", config.mlp_bias));
    let up = if config.use_gated_mlp {
        fused_dense(tensors, &[&gw, &uw], &[gb.as_deref(), ub.as_deref()])
    } else {
        fused_dense(tensors, &[&uw], &[ub.as_deref()])
    };
    let db = opt("mlp.down_proj.bias", config.mlp_bias);
    let down = fused_dense(tensors, &[&k("mlp.down_proj.weight")], &[db.as_deref()]);
    BlockDense { qkv, o_proj, up, down }
}

/// CLS then the registers, `[(1 + R) * D]`.
pub(crate) fn prefix_tokens(tensors: &mut BTreeMap<String, HostTensor>, config: &Dinov3Config) -> Vec<f32> {
    let mut prefix = take(tensors, "embeddings.cls_token").data;
    if config.num_register_tokens > 0 {
        prefix.extend_from_slice(&take(tensors, "embeddings.register_tokens").data);
    }
    prefix
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inventories_match_the_released_models() {
        // The released checkpoints: ViT-S holds 211 tensors, ViT-L 415.
        assert_eq!(expected_tensors(&Dinov3Config::vit_small()).len(), 211);
        assert_eq!(expected_tensors(&Dinov3Config::vit_large()).len(), 415);
        let params: usize =
            expected_tensors(&Dinov3Config::vit_small()).iter().map(|(_, s, _)| s.iter().product::<usize>()).sum();
        assert_eq!(params, 21_596_544);
        let params: usize =
            expected_tensors(&Dinov3Config::vit_large()).iter().map(|(_, s, _)| s.iter().product::<usize>()).sum();
        assert_eq!(params, 303_129_600);
    }

    #[test]
    fn hub_names_strip_only_the_block_prefix() {
        assert_eq!(hub_name("model.layer.3.norm1.weight"), "layer.3.norm1.weight");
        assert_eq!(hub_name("layer.3.norm1.weight"), "layer.3.norm1.weight");
        assert_eq!(hub_name("model.norm.weight"), "model.norm.weight");
    }
}
