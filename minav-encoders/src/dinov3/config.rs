//! `config.json` of a DINOv3 ViT checkpoint, read as transformers reads it.

use std::path::Path;

use minav_core::{Error, Result};
use serde::{Deserialize, Serialize};

/// The feed-forward activation named by `hidden_act`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `gelu`: the exact erf form (ViT-S, B, L).
    Gelu,
    /// `gelu_new`, `gelu_pytorch_tanh`, `gelu_fast`: the tanh approximation.
    GeluTanh,
    /// `silu` / `swish` (the SwiGLU models).
    Silu,
    /// `relu`.
    Relu,
}

impl Activation {
    fn parse(name: &str) -> Result<Self> {
        Ok(match name {
            "gelu" => Self::Gelu,
            "gelu_new" | "gelu_pytorch_tanh" | "gelu_fast" => Self::GeluTanh,
            "silu" | "swish" => Self::Silu,
            "relu" => Self::Relu,
            other => {
                return Err(Error::config(
                    "hidden_act",
                    other,
                    "supported: gelu, gelu_new, gelu_pytorch_tanh, gelu_fast, silu, swish, relu",
                ));
            }
        })
    }
}

/// `patch_size` is an int in the Hub files, or a `[h, w]` pair.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum PatchSize {
    One(usize),
    Two([usize; 2]),
}

/// The keys of `config.json` the forward pass uses, with transformers' defaults for missing
/// ones (`DINOv3ViTConfig`); unknown keys are ignored.
#[derive(Debug, Clone, Deserialize)]
#[serde(default)]
struct RawConfig {
    model_type: Option<String>,
    patch_size: PatchSize,
    hidden_size: usize,
    intermediate_size: usize,
    num_hidden_layers: usize,
    num_attention_heads: usize,
    hidden_act: String,
    layer_norm_eps: f64,
    rope_theta: f64,
    num_channels: usize,
    query_bias: bool,
    key_bias: bool,
    value_bias: bool,
    proj_bias: bool,
    mlp_bias: bool,
    use_gated_mlp: bool,
    num_register_tokens: usize,
}

impl Default for RawConfig {
    fn default() -> Self {
        Self {
            model_type: None,
            patch_size: PatchSize::One(16),
            hidden_size: 384,
            intermediate_size: 1536,
            num_hidden_layers: 12,
            num_attention_heads: 6,
            hidden_act: "gelu".into(),
            layer_norm_eps: 1e-5,
            rope_theta: 100.0,
            num_channels: 3,
            query_bias: true,
            key_bias: false,
            value_bias: true,
            proj_bias: true,
            mlp_bias: true,
            use_gated_mlp: false,
            num_register_tokens: 0,
        }
    }
}

/// A validated DINOv3 ViT architecture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dinov3Config {
    /// Square patch side in pixels (16 for every released model).
    pub patch_size: usize,
    /// Embedding width D (384 for ViT-S, 1024 for ViT-L).
    pub hidden_size: usize,
    /// Feed-forward width I.
    pub intermediate_size: usize,
    /// Number of transformer blocks L.
    pub num_hidden_layers: usize,
    /// Attention heads; `hidden_size / heads` must be a multiple of 4 for the 2-D RoPE.
    pub num_attention_heads: usize,
    /// Feed-forward activation.
    pub activation: Activation,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
    /// RoPE base period.
    pub rope_theta: f64,
    /// Input channels (3).
    pub num_channels: usize,
    /// Whether q, k, v, the attention output and the MLP have biases.
    pub query_bias: bool,
    /// See `query_bias` (false in every released model).
    pub key_bias: bool,
    /// See `query_bias`.
    pub value_bias: bool,
    /// See `query_bias`.
    pub proj_bias: bool,
    /// See `query_bias`.
    pub mlp_bias: bool,
    /// SwiGLU feed-forward (`down(act(gate(x)) * up(x))`) instead of `down(act(up(x)))`.
    pub use_gated_mlp: bool,
    /// Register ("storage") tokens after CLS (4 in every released model).
    pub num_register_tokens: usize,
}

impl Dinov3Config {
    /// Parses `config.json` text; `origin` names it in errors.
    pub fn from_json_str(text: &str, origin: &Path) -> Result<Self> {
        let raw: RawConfig =
            serde_json::from_str(text).map_err(|reason| Error::Json { path: origin.to_path_buf(), reason })?;
        if let Some(t) = raw.model_type.as_deref()
            && t != "dinov3_vit"
        {
            return Err(Error::config("model_type", t, "this encoder reads DINOv3 ViT checkpoints (\"dinov3_vit\")"));
        }
        let patch_size = match raw.patch_size {
            PatchSize::One(p) => p,
            PatchSize::Two([h, w]) if h == w => h,
            PatchSize::Two(hw) => return Err(Error::config("patch_size", hw, "only square patches are supported")),
        };
        let config = Self {
            patch_size,
            hidden_size: raw.hidden_size,
            intermediate_size: raw.intermediate_size,
            num_hidden_layers: raw.num_hidden_layers,
            num_attention_heads: raw.num_attention_heads,
            activation: Activation::parse(&raw.hidden_act)?,
            layer_norm_eps: raw.layer_norm_eps,
            rope_theta: raw.rope_theta,
            num_channels: raw.num_channels,
            query_bias: raw.query_bias,
            key_bias: raw.key_bias,
            value_bias: raw.value_bias,
            proj_bias: raw.proj_bias,
            mlp_bias: raw.mlp_bias,
            use_gated_mlp: raw.use_gated_mlp,
            num_register_tokens: raw.num_register_tokens,
        };
        config.validate()?;
        Ok(config)
    }

    /// Reads and parses a `config.json` file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json_str(&text, path)
    }

    /// Checks that the architecture is one the forward pass can run.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("patch_size", self.patch_size),
            ("hidden_size", self.hidden_size),
            ("intermediate_size", self.intermediate_size),
            ("num_hidden_layers", self.num_hidden_layers),
            ("num_attention_heads", self.num_attention_heads),
            ("num_channels", self.num_channels),
        ];
        for (field, v) in positive {
            if v == 0 {
                return Err(Error::config(field, v, "must be > 0"));
            }
        }
        if !self.hidden_size.is_multiple_of(self.num_attention_heads) {
            return Err(Error::config(
                "num_attention_heads",
                self.num_attention_heads,
                format!("must divide hidden_size {}", self.hidden_size),
            ));
        }
        if !self.head_dim().is_multiple_of(4) {
            return Err(Error::config(
                "num_attention_heads",
                self.num_attention_heads,
                format!(
                    "head_dim = hidden_size / heads = {} must be a multiple of 4 for the 2-D RoPE",
                    self.head_dim()
                ),
            ));
        }
        if !(self.layer_norm_eps.is_finite() && self.layer_norm_eps > 0.0) {
            return Err(Error::config("layer_norm_eps", self.layer_norm_eps, "must be finite and > 0"));
        }
        if !(self.rope_theta.is_finite() && self.rope_theta > 0.0) {
            return Err(Error::config("rope_theta", self.rope_theta, "must be finite and > 0"));
        }
        Ok(())
    }

    /// Channels per attention head.
    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }

    /// Tokens before the patches: CLS and the registers.
    pub fn num_prefix_tokens(&self) -> usize {
        1 + self.num_register_tokens
    }

    /// ViT-S/16 (`facebook/dinov3-vits16-pretrain-lvd1689m`).
    pub fn vit_small() -> Self {
        Self::from_json_str(r#"{"num_register_tokens": 4}"#, Path::new("<vit_small>")).expect("valid preset")
    }

    /// ViT-L/16 (`facebook/dinov3-vitl16-pretrain-lvd1689m`).
    pub fn vit_large() -> Self {
        Self::from_json_str(
            r#"{"hidden_size": 1024, "intermediate_size": 4096, "num_hidden_layers": 24,
                "num_attention_heads": 16, "num_register_tokens": 4}"#,
            Path::new("<vit_large>"),
        )
        .expect("valid preset")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_keys_default_and_unknown_keys_are_ignored() {
        let c =
            Dinov3Config::from_json_str(r#"{"out_features": ["stage12"], "apply_layernorm": true}"#, Path::new("c"))
                .unwrap();
        assert_eq!((c.hidden_size, c.num_hidden_layers, c.num_register_tokens), (384, 12, 0));
        assert_eq!(c.activation, Activation::Gelu);
        assert!(!c.key_bias);
        let c =
            Dinov3Config::from_json_str(r#"{"patch_size": [16, 16], "hidden_act": "silu"}"#, Path::new("c")).unwrap();
        assert_eq!((c.patch_size, c.activation), (16, Activation::Silu));
    }

    #[test]
    fn presets_have_the_released_shapes() {
        let s = Dinov3Config::vit_small();
        assert_eq!((s.hidden_size, s.num_attention_heads, s.head_dim(), s.num_prefix_tokens()), (384, 6, 64, 5));
        let l = Dinov3Config::vit_large();
        assert_eq!((l.hidden_size, l.num_hidden_layers, l.intermediate_size, l.head_dim()), (1024, 24, 4096, 64));
    }

    #[test]
    fn bad_configs_name_the_field() {
        for (json, field) in [
            (r#"{"hidden_act": "mish"}"#, "hidden_act"),
            (r#"{"hidden_size": 30, "num_attention_heads": 4}"#, "num_attention_heads"),
            (r#"{"hidden_size": 36, "num_attention_heads": 6}"#, "num_attention_heads"),
            (r#"{"patch_size": [16, 8]}"#, "patch_size"),
            (r#"{"model_type": "vit"}"#, "model_type"),
            (r#"{"num_hidden_layers": 0}"#, "num_hidden_layers"),
        ] {
            let e = Dinov3Config::from_json_str(json, Path::new("c")).unwrap_err().to_string();
            assert!(e.contains(field), "{json}: {e}");
        }
        let e = Dinov3Config::from_json_str("{not json", Path::new("dir/config.json")).unwrap_err().to_string();
        assert!(e.contains("dir/config.json"), "{e}");
    }
}
