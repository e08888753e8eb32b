//! [`OnnxEncoder`]: any image model exported to ONNX, run by onnxruntime (feature `onnx`).
//!
//! onnxruntime is loaded at run time (ort's `load-dynamic`): nothing is downloaded at build
//! time, and the library can come from anywhere. The simplest source is the `onnxruntime`
//! Python wheel (`pip install onnxruntime`), which ships `onnxruntime/capi/libonnxruntime.so.X`.
//! [`find_onnxruntime`] looks, in order, at [`OnnxConfig::library`], the `ORT_DYLIB_PATH`
//! environment variable (the full path of the library file, not its folder), and the wheel of
//! the `python3` on `PATH`. `tools/export_dinov3_onnx.py` exports a DINOv3 checkpoint.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use minav_core::encoder::Encoded;
use minav_core::{Encoder, Error, Result, RgbImage};
use ndarray::{Array2, Array3};
use ort::session::Session;
use ort::value::Tensor;
use serde::{Deserialize, Serialize};

use crate::preprocess::{PreprocessConfig, Preprocessor};

/// How an [`OnnxEncoder`] reads its model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnnxConfig {
    /// The `.onnx` file.
    pub model: PathBuf,
    /// The onnxruntime shared library; `None` searches as [`find_onnxruntime`] describes.
    pub library: Option<PathBuf>,
    /// Input name; `None` takes the model's first input. It must take `[batch, 3, H, W]` f32.
    pub input: Option<String>,
    /// Embedding output; `None` takes `pooler_output` when the model has one, else its first
    /// output. A `[batch, D]` output is the embedding; from `[batch, tokens, D]` token 0 (CLS).
    pub output: Option<String>,
    /// An optional `[batch, tokens, D]` output whose tokens after `prefix_tokens` are the
    /// patch features for the patch goal filter (`last_hidden_state` for DINOv3).
    pub patches_output: Option<String>,
    /// Tokens before the patches in `patches_output` (5 for DINOv3: CLS and 4 registers).
    pub prefix_tokens: usize,
    /// Input size and normalisation.
    pub preprocess: PreprocessConfig,
    /// Images per call.
    pub batch_size: usize,
    /// onnxruntime intra-op threads; 0 lets onnxruntime choose.
    pub threads: usize,
}

impl Default for OnnxConfig {
    fn default() -> Self {
        Self {
            model: PathBuf::new(),
            library: None,
            input: None,
            output: None,
            patches_output: None,
            prefix_tokens: 5,
            preprocess: PreprocessConfig::default(),
            batch_size: 8,
            threads: 0,
        }
    }
}

/// Where the onnxruntime library is: `explicit`, else `$ORT_DYLIB_PATH`, else the `onnxruntime`
/// wheel of the `python3` on `PATH`. The error says how to provide one.
pub fn find_onnxruntime(explicit: Option<&Path>) -> Result<PathBuf> {
    let check = |p: PathBuf, source: &str| {
        if p.is_file() {
            Ok(p)
        } else {
            Err(Error::config(
                "library",
                p.display().to_string(),
                format!(
                    "{source} does not name an existing file (it must be the library file, e.g. .../onnxruntime/capi/libonnxruntime.so.1.32.0, not a folder)"
                ),
            ))
        }
    };
    if let Some(p) = explicit {
        return check(p.to_path_buf(), "the configured onnxruntime library");
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return check(PathBuf::from(p), "ORT_DYLIB_PATH");
    }
    const PROBE: &str = "import glob, os, onnxruntime; \
        c = sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), 'capi', '*onnxruntime.*'))); \
        c = [p for p in c if 'providers' not in p and 'pybind' not in p]; print(c[-1] if c else '')";
    if let Ok(out) = std::process::Command::new("python3").args(["-c", PROBE]).output() {
        let path = String::from_utf8_lossy(&out.stdout).trim().to_string();
        if out.status.success() && !path.is_empty() {
            return check(PathBuf::from(path), "the python3 onnxruntime wheel");
        }
    }
    Err(Error::config(
        "library",
        "none found",
        "onnxruntime is loaded at run time: `pip install onnxruntime`, or set ORT_DYLIB_PATH to the library file",
    ))
}

/// The one onnxruntime environment of the process (onnxruntime allows only one).
static ENVIRONMENT: OnceLock<std::result::Result<(PathBuf, ort::environment::Environment), String>> = OnceLock::new();
static INIT: Mutex<()> = Mutex::new(());

fn environment(library: &Path) -> Result<ort::environment::Environment> {
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    let env = ENVIRONMENT.get_or_init(|| {
        let built = ort::init_from(library)
            .map_err(|e| format!("loading onnxruntime from {}: {e}", library.display()))?
            .with_name("minav")
            .build()
            .map_err(|e| format!("creating the onnxruntime environment: {e}"))?;
        Ok((library.to_path_buf(), built))
    });
    match env {
        Ok((_, env)) => Ok(env.clone()),
        Err(e) => Err(Error::plugin("onnxruntime", e.clone())),
    }
}

fn ort_error(what: impl std::fmt::Display, model: &Path) -> impl FnOnce(ort::Error) -> Error {
    let context = format!("{what} ({})", model.display());
    move |e| Error::plugin(context, e.to_string())
}

/// An [`Encoder`] running an ONNX image model.
pub struct OnnxEncoder {
    session: Session,
    config: OnnxConfig,
    preprocessor: Preprocessor,
    input: String,
    output: String,
    dim: usize,
    identity: String,
}

impl std::fmt::Debug for OnnxEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxEncoder").field("config", &self.config).field("dim", &self.dim).finish_non_exhaustive()
    }
}

impl OnnxEncoder {
    /// Loads the model, resolves the input and outputs, and runs one probe image to learn the
    /// embedding width.
    pub fn new(config: OnnxConfig) -> Result<Self> {
        if config.batch_size == 0 {
            return Err(Error::config("batch_size", 0, "must be > 0"));
        }
        let preprocessor = Preprocessor::new(config.preprocess)?;
        let bytes = std::fs::read(&config.model).map_err(|e| Error::io(&config.model, e))?;
        let sha = crate::sha256_hex(&bytes);
        let library = find_onnxruntime(config.library.as_deref())?;
        let env = environment(&library)?;
        let model = config.model.clone();
        let mut builder = Session::builder(&env).map_err(ort_error("creating an onnxruntime session", &model))?;
        if config.threads > 0 {
            builder = builder
                .with_intra_threads(config.threads)
                .map_err(|e| Error::plugin("onnxruntime threads", e.to_string()))?;
        }
        let session = builder.commit_from_memory(&bytes).map_err(ort_error("loading the ONNX model", &model))?;
        let names = |outlets: &[ort::value::Outlet]| outlets.iter().map(|o| o.name().to_string()).collect::<Vec<_>>();
        let (inputs, outputs) = (names(session.inputs()), names(session.outputs()));
        let pick = |wanted: &Option<String>, list: &[String], field: &'static str, fallback: Option<&str>| match wanted
        {
            Some(w) if list.contains(w) => Ok(w.clone()),
            Some(w) => Err(Error::config(field, w, format!("the model has {list:?}"))),
            None => {
                Ok(fallback.filter(|f| list.iter().any(|l| l == f)).map_or_else(|| list[0].clone(), str::to_string))
            }
        };
        if inputs.is_empty() || outputs.is_empty() {
            return Err(Error::config("model", model.display().to_string(), "has no inputs or no outputs"));
        }
        let input = pick(&config.input, &inputs, "input", None)?;
        let output = pick(&config.output, &outputs, "output", Some("pooler_output"))?;
        if let Some(p) = &config.patches_output {
            pick(&Some(p.clone()), &outputs, "patches_output", None)?;
        }
        let identity = format!("onnx-{}x{}-{}", config.preprocess.height, config.preprocess.width, &sha[..16]);
        let mut enc = Self { session, config, preprocessor, input, output, dim: 0, identity };
        let probe = RgbImage::filled(enc.config.preprocess.width, enc.config.preprocess.height, [128, 128, 128])?;
        enc.dim = enc.run(std::slice::from_ref(&probe), false)?.embeddings.ncols();
        Ok(enc)
    }

    /// The configuration.
    pub fn config(&self) -> &OnnxConfig {
        &self.config
    }

    fn run(&mut self, images: &[RgbImage], patches: bool) -> Result<Encoded> {
        let (h, w) = (self.config.preprocess.height as usize, self.config.preprocess.width as usize);
        let model = self.config.model.clone();
        let mut rows: Vec<f32> = Vec::new();
        let mut patch_rows: Vec<f32> = Vec::new();
        let mut patch_shape = (0, 0);
        let mut dim = 0;
        for chunk in images.chunks(self.config.batch_size) {
            let b = chunk.len();
            let pixels = self.preprocessor.process_batch(chunk)?;
            let tensor = Tensor::from_array(([b, 3, h, w], pixels)).map_err(ort_error("building the input", &model))?;
            let outputs = self
                .session
                .run(ort::inputs![self.input.as_str() => tensor])
                .map_err(ort_error("running the ONNX model", &model))?;
            let (shape, data) = outputs[self.output.as_str()]
                .try_extract_tensor::<f32>()
                .map_err(ort_error(format!("reading output {}", self.output), &model))?;
            let dims: Vec<usize> = shape.iter().map(|&d| d.max(0) as usize).collect();
            let d = match dims.as_slice() {
                [n, d] if *n == b => {
                    rows.extend_from_slice(data);
                    *d
                }
                [n, t, d] if *n == b && *t > 0 => {
                    for img in data.chunks_exact(t * d) {
                        rows.extend_from_slice(&img[..*d]);
                    }
                    *d
                }
                _ => {
                    return Err(Error::shape(
                        format!("{}: output {}", model.display(), self.output),
                        format!("[{b}, D] or [{b}, tokens, D]"),
                        format!("{dims:?}"),
                    ));
                }
            };
            if dim != 0 && d != dim {
                return Err(Error::shape(format!("{}: output width", model.display()), dim, d));
            }
            dim = d;
            if let (true, Some(name)) = (patches, self.config.patches_output.as_deref()) {
                let (shape, data) = outputs[name]
                    .try_extract_tensor::<f32>()
                    .map_err(ort_error(format!("reading output {name}"), &model))?;
                let pre = self.config.prefix_tokens;
                match **shape {
                    [n, t, d] if n as usize == b && t as usize > pre => {
                        let (t, d) = (t as usize, d as usize);
                        patch_shape = (t - pre, d);
                        for img in data.chunks_exact(t * d) {
                            patch_rows.extend_from_slice(&img[pre * d..]);
                        }
                    }
                    _ => {
                        return Err(Error::shape(
                            format!("{}: output {name}", model.display()),
                            format!("[{b}, more than {pre} tokens, D]"),
                            format!("{:?}", &**shape),
                        ));
                    }
                }
            }
        }
        let embeddings = Array2::from_shape_vec((images.len(), dim), rows).expect("rows per image");
        minav_core::error::ensure_finite("ONNX embeddings", embeddings.as_slice().expect("contiguous"))?;
        let patches = (patches && self.config.patches_output.is_some()).then(|| {
            Array3::from_shape_vec((images.len(), patch_shape.0, patch_shape.1), patch_rows).expect("patch rows")
        });
        Ok(Encoded { embeddings, patches })
    }
}

impl Encoder for OnnxEncoder {
    fn dim(&self) -> usize {
        self.dim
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
        self.config.batch_size
    }

    fn spec(&self) -> Option<serde_json::Value> {
        crate::stack::EncoderSpec::Onnx(self.config.clone()).to_json()
    }
}
