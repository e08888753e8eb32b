//! DINOv3 ViT (S/16, L/16 and any other `dinov3_vit` checkpoint) as an [`Encoder`], in burn.
//!
//! Loads a Hugging Face checkpoint directory (`config.json` + `model.safetensors`, Hub key
//! layout) and matches `DINOv3ViTModel` in eval mode: the embedding is `pooler_output` (the CLS
//! token after the final LayerNorm), and the patch tokens after that norm feed the patch goal
//! filter. The architecture follows Hugging Face `transformers`' `DINOv3ViTModel`.

mod config;
mod model;
mod native;
mod rope;
mod weights;

use std::path::{Path, PathBuf};

use minav_core::encoder::Encoded;
use minav_core::{Encoder, Error, Result, RgbImage};
use ndarray::{Array2, Array3};
use serde::{Deserialize, Serialize};

pub use config::{Activation, Dinov3Config};
pub use model::{Dinov3Model, Dinov3Output};
pub use native::{NativeModel, erf_f32, exp_f32};
pub use rope::rope_tables;
pub use weights::{Checkpoint, HostTensor, Presence, expected_tensors, load_tensors, parse_tensors, read_checkpoint};

use crate::device::ComputeDevice;
use crate::preprocess::{PreprocessConfig, Preprocessor};

/// How a [`Dinov3Encoder`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Dinov3Options {
    /// Input size and normalisation (default 224 x 224, ImageNet statistics).
    pub preprocess: PreprocessConfig,
    /// Images per forward pass; bounds memory (activations grow linearly with it).
    pub batch_size: usize,
    /// Where the model runs.
    pub device: ComputeDevice,
}

impl Default for Dinov3Options {
    fn default() -> Self {
        Self { preprocess: PreprocessConfig::default(), batch_size: 8, device: ComputeDevice::Cpu }
    }
}

/// The forward pass an encoder runs.
#[derive(Debug)]
enum Backend {
    Native(Box<NativeModel>),
    Burn(Box<Dinov3Model>),
}

/// A DINOv3 ViT image encoder.
#[derive(Debug)]
pub struct Dinov3Encoder {
    model: Backend,
    config: Dinov3Config,
    preprocessor: Preprocessor,
    batch_size: usize,
    identity: String,
    weights_sha256: String,
    /// Where it was loaded from, when from files: [`Encoder::spec`].
    spec: Option<serde_json::Value>,
}

impl Dinov3Encoder {
    /// Loads `dir/config.json` and `dir/model.safetensors` (a Hub snapshot directory).
    pub fn from_dir(dir: &Path, options: Dinov3Options) -> Result<Self> {
        Self::from_files(&dir.join("config.json"), &dir.join("model.safetensors"), options)
    }

    /// Loads a `config.json` and a safetensors weight file.
    pub fn from_files(config: &Path, weights: &Path, options: Dinov3Options) -> Result<Self> {
        let config_path = config;
        let config = Dinov3Config::from_file(config)?;
        let checkpoint = read_checkpoint(weights, &config)?;
        let mut encoder = Self::from_tensors(config, checkpoint.tensors, checkpoint.sha256, options)?;
        encoder.spec = crate::stack::EncoderSpec::Dinov3 {
            config: std::path::absolute(config_path).map_err(|e| Error::io(config_path, e))?,
            weights: std::path::absolute(weights).map_err(|e| Error::io(weights, e))?,
            options,
        }
        .to_json();
        Ok(encoder)
    }

    /// Builds the encoder from checked tensors (see [`load_tensors`]), which it lays out and
    /// consumes; `weights_id` names the weights in [`Encoder::identity`].
    pub fn from_tensors(
        config: Dinov3Config,
        tensors: std::collections::BTreeMap<String, HostTensor>,
        weights_id: String,
        options: Dinov3Options,
    ) -> Result<Self> {
        if options.batch_size == 0 {
            return Err(Error::config("batch_size", 0, "must be > 0"));
        }
        let p = config.patch_size as u32;
        let pre = options.preprocess;
        if pre.height < p || pre.width < p {
            return Err(Error::config(
                "size",
                format!("{}x{}", pre.height, pre.width),
                format!("must be at least one {p}x{p} patch"),
            ));
        }
        let preprocessor = Preprocessor::new(pre)?;
        let device = crate::device::burn_device(options.device)?;
        let identity = format!(
            "dinov3-d{}-l{}-{}x{}-{}",
            config.hidden_size,
            config.num_hidden_layers,
            pre.height,
            pre.width,
            &weights_id[..weights_id.len().min(16)]
        );
        let model = match device {
            None => Backend::Native(Box::new(NativeModel::new(config.clone(), tensors))),
            Some(device) => Backend::Burn(Box::new(Dinov3Model::new(config.clone(), tensors, device))),
        };
        Ok(Self {
            model,
            config,
            preprocessor,
            batch_size: options.batch_size,
            identity,
            weights_sha256: weights_id,
            spec: None,
        })
    }

    /// The architecture.
    pub fn config(&self) -> &Dinov3Config {
        &self.config
    }

    /// SHA-256 of the weight file, hex (or the id given to [`Dinov3Encoder::from_tensors`]).
    pub fn weights_sha256(&self) -> &str {
        &self.weights_sha256
    }

    /// The preprocessing settings.
    pub fn preprocess_config(&self) -> &PreprocessConfig {
        self.preprocessor.config()
    }

    /// `last_hidden_state` for already-normalised `pixel_values` `[batch, C, height, width]`
    /// (see [`Dinov3Model::forward`]), on this encoder's device.
    pub fn forward(&mut self, pixel_values: &[f32], batch: usize, height: usize, width: usize) -> Result<Dinov3Output> {
        match &mut self.model {
            Backend::Native(m) => m.forward(pixel_values, batch, height, width),
            Backend::Burn(m) => m.forward(pixel_values, batch, height, width),
        }
    }

    fn run(&mut self, images: &[RgbImage], patches: bool) -> Result<Encoded> {
        let d = self.dim();
        let pre = *self.preprocessor.config();
        let (h, w) = (pre.height as usize, pre.width as usize);
        let p = self.config.patch_size;
        let (np, prefix) = ((h / p) * (w / p), self.config.num_prefix_tokens());
        let mut embeddings = Array2::zeros((images.len(), d));
        let mut patch_out = patches.then(|| Array3::zeros((images.len(), np, d)));
        let mut done = 0;
        for chunk in images.chunks(self.batch_size) {
            let pixels = self.preprocessor.process_batch(chunk)?;
            let out = self.forward(&pixels, chunk.len(), h, w)?;
            for (i, tokens) in out.last_hidden_state.chunks_exact(out.tokens * d).enumerate() {
                embeddings.row_mut(done + i).assign(&ndarray::ArrayView1::from(&tokens[..d]));
                if let Some(pa) = patch_out.as_mut() {
                    let view = ndarray::ArrayView2::from_shape((np, d), &tokens[prefix * d..]).expect("token layout");
                    pa.index_axis_mut(ndarray::Axis(0), done + i).assign(&view);
                }
            }
            done += chunk.len();
        }
        Ok(Encoded { embeddings, patches: patch_out })
    }
}

impl Encoder for Dinov3Encoder {
    fn dim(&self) -> usize {
        self.config.hidden_size
    }

    fn identity(&self) -> String {
        self.identity.clone()
    }

    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        Ok(self.run(images, false)?.embeddings)
    }

    fn encode_with_patches(&mut self, images: &[RgbImage]) -> Result<Encoded> {
        self.run(images, true)
    }

    fn preferred_batch_size(&self) -> usize {
        self.batch_size
    }

    fn spec(&self) -> Option<serde_json::Value> {
        self.spec.clone()
    }
}

/// The directory a Hub snapshot of `repo` (e.g. `facebook/dinov3-vits16-pretrain-lvd1689m`)
/// has in the Hugging Face cache, if one is there: `$HF_HOME/hub/models--ORG--NAME/snapshots/*`
/// (default `~/.cache/huggingface`). minav never downloads weights itself.
pub fn hub_snapshot(repo: &str) -> Option<PathBuf> {
    let home = std::env::var_os("HF_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/huggingface")))?;
    let dir = home.join("hub").join(format!("models--{}", repo.replace('/', "--"))).join("snapshots");
    let mut snaps: Vec<PathBuf> = std::fs::read_dir(dir).ok()?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    snaps.sort();
    snaps.into_iter().rev().find(|s| s.join("config.json").is_file() && s.join("model.safetensors").is_file())
}
