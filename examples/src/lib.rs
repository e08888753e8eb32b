//! Helpers shared by the minav examples.

/// Runs an example's `main`, printing any error as one line (`error: what: why: cause`) on
/// standard error and exiting with status 1, without a backtrace even when `RUST_BACKTRACE` is set.
pub fn run(main: impl FnOnce() -> anyhow::Result<()>) {
    if let Err(e) = main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Writes an RGB image as an 8-bit PNG (`minav_rl::plot::write_png`).
///
/// # Errors
///
/// If the file cannot be created or written.
pub fn write_png(path: &std::path::Path, image: &minav_core::RgbImage) -> anyhow::Result<()> {
    Ok(minav_rl::plot::write_png(path, image)?)
}

/// Reads a PNG or JPEG file (by its first bytes) into RGB.
///
/// # Errors
///
/// If the file cannot be read or is neither format.
pub fn read_image(path: &std::path::Path) -> anyhow::Result<minav_core::RgbImage> {
    use anyhow::{Context, bail};
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return minav_core::RgbImage::from_jpeg(&bytes).with_context(|| format!("decoding {}", path.display()));
    }
    if !bytes.starts_with(b"\x89PNG") {
        bail!("{} is neither a PNG nor a JPEG file", path.display());
    }
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().with_context(|| format!("decoding {}", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size().context("PNG too large")?];
    let info = reader.next_frame(&mut buf).with_context(|| format!("decoding {}", path.display()))?;
    let data = &buf[..info.buffer_size()];
    let rgb: Vec<u8> = match info.color_type {
        png::ColorType::Rgb => data.to_vec(),
        png::ColorType::Rgba => data.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
        png::ColorType::Grayscale => data.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => data.chunks_exact(2).flat_map(|p| [p[0], p[0], p[0]]).collect(),
        png::ColorType::Indexed => bail!("{}: indexed PNG was not expanded", path.display()),
    };
    Ok(minav_core::RgbImage::new(info.width, info.height, rgb)?)
}

/// A progress line on standard error: percentage, rate and time left, redrawn at most ten times
/// a second (and only when standard error is a terminal, apart from the final line).
pub struct Progress {
    what: String,
    total: u64,
    started: std::time::Instant,
    last_draw: std::time::Instant,
    tty: bool,
}

impl Progress {
    /// A progress line for `total` units of `what`.
    pub fn new(what: &str, total: u64) -> Self {
        use std::io::IsTerminal;
        let now = std::time::Instant::now();
        Self { what: what.into(), total, started: now, last_draw: now, tty: std::io::stderr().is_terminal() }
    }

    /// Sets the total (for stages that learn it late).
    pub fn set_total(&mut self, total: u64) {
        self.total = total;
    }

    /// Reports `done` units.
    pub fn update(&mut self, done: u64) {
        if self.tty && (self.last_draw.elapsed().as_millis() >= 100 || done == self.total) {
            self.last_draw = std::time::Instant::now();
            eprint!("\r{}", self.line(done));
        }
    }

    fn line(&self, done: u64) -> String {
        let secs = self.started.elapsed().as_secs_f64();
        let rate = done as f64 / secs.max(1e-9);
        let left = if rate > 0.0 { (self.total.saturating_sub(done)) as f64 / rate } else { f64::NAN };
        format!(
            "{}: {done}/{} ({:.0}%), {rate:.0}/s, {left:.0} s left   ",
            self.what,
            self.total,
            100.0 * done as f64 / self.total.max(1) as f64
        )
    }

    /// Ends the line.
    pub fn finish(&mut self) {
        if self.tty {
            eprintln!();
        }
    }
}

/// Runs `f` once when the process receives SIGINT (Ctrl-C), instead of dying, so long stages can
/// stop cleanly; a second Ctrl-C exits at once.
pub fn on_ctrl_c(f: impl Fn() + Send + 'static) {
    let mut first = Some(f);
    let _ = ctrlc::set_handler(move || match first.take() {
        Some(f) => {
            eprintln!("\nstopping after the current step (Ctrl-C again to quit at once)");
            f();
        }
        None => std::process::exit(130),
    });
}

/// Reads a TOML config file into `T` (unknown keys are errors), or `T::default()` without one.
///
/// # Errors
///
/// If the file cannot be read or does not match `T`.
pub fn load_config<T: serde::de::DeserializeOwned + Default>(path: Option<&std::path::Path>) -> anyhow::Result<T> {
    use anyhow::Context;
    match path {
        None => Ok(T::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("{}", p.display()))
        }
    }
}

/// The encoder options shared by the stages that turn images into embeddings.
#[derive(clap::Args, Debug, Clone)]
pub struct EncoderArgs {
    /// The encoder: pixel (weight-free), dinov3 (needs --dinov3-config and --dinov3-weights, or
    /// --dinov3-dir) or onnx (needs --onnx-model).
    #[arg(long, default_value = "pixel")]
    pub encoder: String,
    /// DINOv3: a Hugging Face snapshot directory holding config.json and model.safetensors.
    #[arg(long)]
    pub dinov3_dir: Option<std::path::PathBuf>,
    /// DINOv3: the checkpoint's config.json.
    #[arg(long)]
    pub dinov3_config: Option<std::path::PathBuf>,
    /// DINOv3: the checkpoint's model.safetensors.
    #[arg(long)]
    pub dinov3_weights: Option<std::path::PathBuf>,
    /// ONNX: the model file (see minav-encoders/tools/export_dinov3_onnx.py).
    #[arg(long)]
    pub onnx_model: Option<std::path::PathBuf>,
    /// ONNX: the `[batch, tokens, D]` output holding patch tokens (e.g. last_hidden_state).
    #[arg(long)]
    pub onnx_patches_output: Option<String>,
    /// Model input size HxW (dinov3, onnx).
    #[arg(long, default_value = "224x224")]
    pub size: String,
    /// Where dinov3 runs: cpu (native), burn-cpu, wgpu, cuda or cuda:N (GPUs need the
    /// minav-encoders feature of that name).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Images per forward pass (dinov3, onnx).
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
}

/// Parses `HxW` (e.g. `224x224`) into `(height, width)`.
///
/// # Errors
///
/// If the text is not two positive integers joined by `x`.
pub fn parse_size(text: &str) -> anyhow::Result<(u32, u32)> {
    let lower = text.to_ascii_lowercase();
    let parse = || {
        let (h, w) = lower.split_once('x')?;
        Some((h.trim().parse().ok()?, w.trim().parse().ok()?))
    };
    match parse() {
        Some((h, w)) if h > 0 && w > 0 => Ok((h, w)),
        _ => anyhow::bail!("--size {text}: expected HEIGHTxWIDTH, e.g. 224x224"),
    }
}

impl EncoderArgs {
    /// Builds the chosen encoder; the second value says whether it gives patch tokens.
    ///
    /// # Errors
    ///
    /// If an option is missing or invalid, or the model cannot be loaded.
    pub fn build(&self) -> anyhow::Result<(Box<dyn minav_core::Encoder>, bool)> {
        use anyhow::{Context, bail};
        use minav_encoders::{Dinov3Encoder, Dinov3Options, PixelEncoder, PixelEncoderConfig, PreprocessConfig};
        let (height, width) = parse_size(&self.size)?;
        let preprocess = PreprocessConfig { height, width, ..Default::default() };
        Ok(match self.encoder.as_str() {
            "pixel" => (Box::new(PixelEncoder::new(PixelEncoderConfig::default())?), false),
            "dinov3" => {
                let (config, weights) = match (&self.dinov3_dir, &self.dinov3_config, &self.dinov3_weights) {
                    (Some(dir), None, None) => (dir.join("config.json"), dir.join("model.safetensors")),
                    (None, Some(c), Some(w)) => (c.clone(), w.clone()),
                    _ => bail!("--encoder dinov3 needs --dinov3-config and --dinov3-weights, or --dinov3-dir"),
                };
                let options = Dinov3Options { preprocess, batch_size: self.batch, device: self.device.parse()? };
                let enc = Dinov3Encoder::from_files(&config, &weights, options)
                    .with_context(|| format!("loading DINOv3 from {} and {}", config.display(), weights.display()))?;
                (Box::new(enc), true)
            }
            "onnx" => {
                let Some(model) = &self.onnx_model else { bail!("--encoder onnx needs --onnx-model FILE") };
                let config = minav_encoders::OnnxConfig {
                    model: model.clone(),
                    patches_output: self.onnx_patches_output.clone(),
                    preprocess,
                    batch_size: self.batch,
                    ..Default::default()
                };
                let patches = config.patches_output.is_some();
                (Box::new(minav_encoders::OnnxEncoder::new(config)?), patches)
            }
            other => bail!("--encoder {other}: unknown encoder (pixel, dinov3 or onnx)"),
        })
    }

    /// The settings as JSON, for a stage's `meta.json`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "encoder": self.encoder, "dinov3_dir": self.dinov3_dir, "dinov3_config": self.dinov3_config,
            "dinov3_weights": self.dinov3_weights, "onnx_model": self.onnx_model,
            "onnx_patches_output": self.onnx_patches_output, "size": self.size, "device": self.device,
            "batch": self.batch,
        })
    }
}
