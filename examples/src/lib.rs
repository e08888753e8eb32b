//! Helpers shared by the minav examples.

pub mod figures;
pub mod quickstart;
pub mod stages;

pub use minav_encoders::{DatasetEncoder, EncoderSpec};
pub use stages::{load_arrival, sim_world, train_arrival};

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

/// A progress line on standard error: percentage, rate and time left. On a terminal it is redrawn
/// in place at most ten times a second; otherwise (a log file, a pipe, CI) a plain line is
/// written every [`Progress::LOG_EVERY`] and once more where the work ended (done, or stopped:
/// [`Progress::finish`]), so long stages leave a trace in their logs without flooding them.
pub struct Progress {
    what: String,
    total: u64,
    started: std::time::Instant,
    last_draw: std::time::Instant,
    tty: bool,
    /// The last count reported (none before the first), and the last one written as a whole
    /// line (not on a terminal).
    last_done: Option<u64>,
    logged: Option<u64>,
}

/// Locks `m`, also after a thread panicked while holding it (a progress line shared by
/// evaluation threads stays usable).
pub fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Progress {
    /// How often a line is written when standard error is not a terminal.
    pub const LOG_EVERY: std::time::Duration = std::time::Duration::from_secs(60);
    /// How often the line is redrawn on a terminal.
    const REDRAW_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

    /// A progress line for `total` units of `what`.
    pub fn new(what: &str, total: u64) -> Self {
        use std::io::IsTerminal;
        Self::with_terminal(what, total, std::io::stderr().is_terminal(), std::time::Instant::now())
    }

    fn with_terminal(what: &str, total: u64, tty: bool, now: std::time::Instant) -> Self {
        Self { what: what.into(), total, started: now, last_draw: now, tty, last_done: None, logged: None }
    }

    /// Sets the total (for stages that learn it late).
    pub fn set_total(&mut self, total: u64) {
        self.total = total;
    }

    /// [`set_total`](Self::set_total) and [`update`](Self::update) at once, for work whose
    /// total is known only once it starts.
    pub fn set(&mut self, done: u64, total: u64) {
        self.set_total(total);
        self.update(done);
    }

    /// Reports `done` units.
    pub fn update(&mut self, done: u64) {
        if let Some(text) = self.poll(done, std::time::Instant::now()) {
            eprint!("{text}");
        }
    }

    /// What to write for `done` units at `now`, if anything: the redrawn line on a terminal, a
    /// whole line elsewhere (the finished count only once).
    fn poll(&mut self, done: u64, now: std::time::Instant) -> Option<String> {
        self.last_done = Some(done);
        let finished = done >= self.total;
        let every = if self.tty { Self::REDRAW_EVERY } else { Self::LOG_EVERY };
        let due = now.duration_since(self.last_draw) >= every;
        if !(due || finished) || (!self.tty && self.logged == Some(done)) {
            return None;
        }
        self.last_draw = now;
        Some(self.draw(done, now))
    }

    fn draw(&mut self, done: u64, now: std::time::Instant) -> String {
        let line = self.line(done, now);
        if self.tty {
            format!("\r{line}")
        } else {
            self.logged = Some(done);
            format!("{}\n", line.trim_end())
        }
    }

    /// What [`finish`](Self::finish) writes at `now`: the newline on a terminal; elsewhere the
    /// last count reported, unless that line was written already or nothing was reported (a
    /// stage that found its work done).
    fn closing(&mut self, now: std::time::Instant) -> Option<String> {
        match self.last_done {
            _ if self.tty => Some("\n".into()),
            Some(done) if self.logged != Some(done) => Some(self.draw(done, now)),
            _ => None,
        }
    }

    fn line(&self, done: u64, now: std::time::Instant) -> String {
        let secs = now.duration_since(self.started).as_secs_f64();
        let rate = done as f64 / secs.max(1e-9);
        let left = if rate > 0.0 { (self.total.saturating_sub(done)) as f64 / rate } else { f64::NAN };
        format!(
            "{}: {done}/{} ({:.0}%), {rate:.0}/s, {left:.0} s left   ",
            self.what,
            self.total,
            100.0 * done as f64 / self.total.max(1) as f64
        )
    }

    /// Ends the line on a terminal; elsewhere writes the last count reported, so a log shows
    /// where the work ended.
    pub fn finish(&mut self) {
        if let Some(text) = self.closing(std::time::Instant::now()) {
            eprint!("{text}");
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
/// The file's values are merged over the defaults table by table, so a file that sets one field
/// of a nested table keeps the defaults of its other fields (see [`load_config_over`]).
///
/// # Errors
///
/// If the file cannot be read or does not match `T`.
pub fn load_config<T>(path: Option<&std::path::Path>) -> anyhow::Result<T>
where
    T: serde::de::DeserializeOwned + serde::Serialize + Default,
{
    load_config_over(T::default(), path)
}

/// Reads a TOML config file merged over `defaults`: every key the file sets replaces the
/// default's, nested tables are merged key by key, and keys `T` does not have are errors.
///
/// # Errors
///
/// If the file cannot be read, is not TOML, or does not match `T`.
pub fn load_config_over<T>(defaults: T, path: Option<&std::path::Path>) -> anyhow::Result<T>
where
    T: serde::de::DeserializeOwned + serde::Serialize,
{
    load_configs_over(defaults, path.as_slice())
}

/// One line for a person: how far the recorded and the corrected poses lie from the truth.
pub fn truth_line(
    recorded: &minav_core::metrics::TrajectoryError,
    corrected: &minav_core::metrics::TrajectoryError,
) -> String {
    format!(
        "poses off the truth: {:.3} m rms as recorded, {:.3} m corrected ({:.3} and {:.3} m after the best rigid alignment)",
        recorded.rms_m, corrected.rms_m, recorded.aligned_rms_m, corrected.aligned_rms_m
    )
}

/// Whether the poses of the recording in `dir` drift: a robot's odometry does; a simulator's
/// poses are exact unless it recorded them with a drifting odometry model (`--odometry`), in
/// which case its records carry the true pose beside them.
///
/// # Errors
///
/// The recording's read errors (a missing or unreadable `meta.json` or first segment).
pub fn poses_drift(dir: &std::path::Path) -> anyhow::Result<bool> {
    use anyhow::Context;
    let reader = minav_core::recording::RecordingReader::open(dir)
        .with_context(|| format!("reading the recording {}", dir.display()))?;
    if !reader.meta().robot.starts_with("sim:") {
        return Ok(true);
    }
    match reader.records().next() {
        Some(first) => Ok(first?.true_pose.is_some()),
        None => Ok(false),
    }
}

/// Reads TOML config files merged over `defaults` in order: each file is merged over the
/// defaults and the files before it as [`load_config_over`] merges one, so a later file wins
/// where two set the same key (a table set to `false` in a later file switches off one an
/// earlier file or the defaults had on; see `minav_core::switch`).
///
/// # Errors
///
/// If a file cannot be read, is not TOML, or does not match `T` once merged; the error names
/// the first file after which the merged config no longer matches.
pub fn load_configs_over<T, P>(defaults: T, paths: &[P]) -> anyhow::Result<T>
where
    T: serde::de::DeserializeOwned + serde::Serialize,
    P: AsRef<std::path::Path>,
{
    use anyhow::Context;
    let mut merged = toml::Table::try_from(&defaults).context("the default config as TOML")?;
    let mut config = defaults;
    for p in paths {
        let p = p.as_ref();
        let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let file: toml::Table = toml::from_str(&text).with_context(|| format!("{}", p.display()))?;
        merge_tables(&mut merged, file);
        config = merged.clone().try_into().with_context(|| format!("{}", p.display()))?;
    }
    Ok(config)
}

fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The robot options shared by `collect` and `navigate`: the simulator, a Unitree Go2 over
/// DDS or an AgileX Limo over its serial ports.
#[derive(clap::Args, Debug, Clone)]
pub struct RobotArgs {
    /// Which robot: sim (the built-in simulator), go2 (DDS) or limo (serial).
    #[arg(long, default_value = "sim")]
    pub robot: String,
    /// Go2: the network interface wired to the robot (the laptop at 192.168.123.99/24), e.g.
    /// eth0. Default: every interface.
    #[arg(long)]
    pub iface: Option<String>,
    /// Limo: the chassis serial port [default: /dev/ttyTHS1, or the config's].
    #[arg(long)]
    pub port: Option<String>,
    /// Limo: the LiDAR serial port (EAI X2L), e.g. /dev/ydlidar. Required unless the config
    /// names one: without it the safety layer cannot stop before obstacles.
    #[arg(long)]
    pub lidar_port: Option<String>,
    /// Simulator: the camera size HEIGHTxWIDTH. Limo: the camera device streaming MJPEG,
    /// e.g. /dev/video0 (required for the Limo). Go2: unused (the front camera comes over DDS).
    #[arg(long)]
    pub camera: Option<String>,
    /// Limo: the MJPEG capture size HEIGHTxWIDTH asked of the camera.
    #[arg(long, default_value = "480x640")]
    pub capture_size: String,
    /// A TOML file of driver settings over the defaults (Go2Config or LimoConfig fields:
    /// limits, timeouts, LiDAR mounting, motion mode...).
    #[arg(long)]
    pub robot_config: Option<std::path::PathBuf>,
    /// A TOML file of safety settings (SafetyConfig fields: stop_distance_m,
    /// sector_half_width_deg, watchdog_timeout_s, slide_distance_m, drive_without_ranges) over
    /// the robot's own: the simulator's 0.35 m stop, the Go2's 0.425 m and the Limo's 0.485 m
    /// from the LiDAR (`minav_robots::spec::RobotSpec::safety`). The driver checks every
    /// command it streams against it. examples/configs/safety-slide.toml slides off walls.
    #[arg(long)]
    pub safety: Option<std::path::PathBuf>,
}

impl RobotArgs {
    /// The hardware robot the options name, or `None` for `sim` (the caller builds the
    /// simulator with its own options).
    ///
    /// # Errors
    ///
    /// An unknown robot, a bad driver config, a missing camera or LiDAR port, or the driver's
    /// failure to reach the robot.
    pub fn hardware(&self) -> anyhow::Result<Option<Box<dyn minav_core::Robot>>> {
        use anyhow::Context;
        let Some(spec) = self.spec()? else { return Ok(None) };
        let safety = self.safety_over(spec.safety())?;
        let spec = spec.with_safety(safety);
        if let minav_robots::spec::RobotSpec::Go2(config) = &spec {
            println!("joining DDS domain {} for the Go2 (waiting for its state)...", config.domain);
        }
        Ok(Some(spec.open().with_context(|| format!("opening the {}", spec.kind()))?))
    }

    /// The safety layer's settings: `--safety` over the robot's own (the driver's, for a
    /// hardware robot; `minav_robots::spec::RobotSpec::safety`), checked.
    ///
    /// # Errors
    ///
    /// A bad robot option or driver config, or a `--safety` file that does not read or check.
    pub fn safety_config(&self) -> anyhow::Result<minav_robots::safety::SafetyConfig> {
        self.safety_over(self.spec()?.map_or_else(Default::default, |s| s.safety()))
    }

    /// `--safety` over `base`, checked.
    fn safety_over(
        &self,
        base: minav_robots::safety::SafetyConfig,
    ) -> anyhow::Result<minav_robots::safety::SafetyConfig> {
        use anyhow::Context;
        let config: minav_robots::safety::SafetyConfig =
            load_config_over(base, self.safety.as_deref()).context("--safety")?;
        config.validate().context("--safety")?;
        Ok(config)
    }

    /// The hardware robot the options name, as data (`minav_robots::spec::RobotSpec`), or
    /// `None` for `sim`.
    ///
    /// # Errors
    ///
    /// An unknown robot, a bad driver config, a missing camera or LiDAR port.
    pub fn spec(&self) -> anyhow::Result<Option<minav_robots::spec::RobotSpec>> {
        use anyhow::{Context, bail};
        use minav_robots::go2::Go2Config;
        use minav_robots::limo::LimoConfig;
        use minav_robots::spec::{LimoSpec, RobotSpec};
        match self.robot.as_str() {
            "sim" => Ok(None),
            "go2" => {
                let mut config: Go2Config = load_config(self.robot_config.as_deref()).context("--robot-config")?;
                if self.iface.is_some() {
                    config.iface = self.iface.clone();
                }
                Ok(Some(RobotSpec::Go2(config)))
            }
            "limo" => {
                let mut driver: LimoConfig = load_config(self.robot_config.as_deref()).context("--robot-config")?;
                if let Some(p) = &self.port {
                    driver.port = p.clone();
                }
                if self.lidar_port.is_some() {
                    driver.lidar_port = self.lidar_port.clone();
                }
                if driver.lidar_port.is_none() {
                    bail!(
                        "--robot limo needs --lidar-port (e.g. /dev/ydlidar): without the LiDAR the safety layer cannot stop before obstacles (set lidar_port in --robot-config to override)"
                    );
                }
                let Some(device) = &self.camera else {
                    bail!("--robot limo needs --camera /dev/videoN (the colour camera streaming MJPEG)");
                };
                let (h, w) = parse_size(&self.capture_size).context("--capture-size")?;
                Ok(Some(RobotSpec::Limo(LimoSpec { driver, camera: device.clone(), capture: [w, h] })))
            }
            other => bail!("--robot {other}: unknown robot (sim, go2 or limo)"),
        }
    }
}

/// The encoder options shared by the stages that turn images into embeddings.
#[derive(clap::Args, Debug, Clone)]
pub struct EncoderArgs {
    /// The encoder: histogram or pixel (weight-free), dinov3 (needs --dinov3-config and
    /// --dinov3-weights, or --dinov3-dir) or onnx (needs --onnx-model). Default: histogram;
    /// the stages that read a processed dataset's encoder (navigate, evaluate) default to the
    /// dataset's own when it is weight-free.
    #[arg(long)]
    pub encoder: Option<String>,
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
    /// examples' feature of that name: `--features wgpu`) [default: cpu, or the dataset's].
    #[arg(long)]
    pub device: Option<minav_core::ComputeDevice>,
    /// Images per forward pass (dinov3, onnx).
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Pixel encoder: the grid HEIGHTxWIDTH each image is averaged down to.
    #[arg(long, default_value = "8x8")]
    pub pixel_grid: String,
    /// Histogram encoder: STRIPSxHUESxVALUES, the vertical strips and the hue and brightness
    /// bins of each strip's colour histogram (`minav_encoders::HistogramEncoder`).
    #[arg(long, default_value = "4x16x3")]
    pub histogram: String,
    /// Histogram encoder: bands by distance from the image's middle row, each with its own
    /// histograms (1: none).
    #[arg(long, default_value_t = 1)]
    pub histogram_bands: u32,
    /// Histogram encoder: column bins of the floor line appended to the histograms, the
    /// nearness of the wall in each direction (0: none; `minav_encoders::floor_line`).
    #[arg(long, default_value_t = 0)]
    pub floor_line: u32,
}

/// The `--recipe` option the stages share: a stage given one takes its settings from it
/// (`minav_rl::recipe::Recipe`), and options on the command line win over it.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RecipeArgs {
    /// Take this stage's settings from a recipe: quickstart (the configuration the quickstart
    /// runs), method (the paper's TD3+BC on the features as encoded), or a TOML file of recipe
    /// fields over the quickstart's. Default: the stage's own defaults.
    #[arg(long)]
    pub recipe: Option<String>,
}

impl RecipeArgs {
    /// The recipe named, settled; `None` without `--recipe`.
    ///
    /// # Errors
    ///
    /// A file that cannot be read or is not a recipe, or a recipe that does not settle.
    pub fn load(&self) -> anyhow::Result<Option<minav_rl::recipe::Recipe>> {
        use anyhow::Context;
        use minav_rl::recipe::{PRESETS, Recipe};
        let Some(name) = &self.recipe else { return Ok(None) };
        let recipe = if PRESETS.contains(&name.as_str()) {
            Recipe::named(name)?
        } else {
            let path = std::path::Path::new(name);
            if !path.is_file() {
                anyhow::bail!("--recipe {name}: neither a preset ({}) nor a file", PRESETS.join(", "));
            }
            Recipe::quickstart().merged_file(path)?
        };
        Ok(Some(recipe.settled().with_context(|| format!("--recipe {name}"))?))
    }
}

/// Which trained policy to run, and the dataset whose encoder it was trained on: the options
/// `navigate` and `evaluate` share.
#[derive(clap::Args, Debug, Clone)]
pub struct PolicyArgs {
    /// The processed dataset the policy was trained on (for its encoder).
    #[arg(long)]
    pub data: std::path::PathBuf,
    /// A run directory: its ranking.json's best checkpoint is used.
    #[arg(long, conflicts_with = "checkpoint")]
    pub run: Option<std::path::PathBuf>,
    /// One checkpoint directory (run/checkpoints/step-N).
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// A learned arrival test (from the `arrival` stage) that declares arrival instead of the
    /// similarity threshold. Default: the run's `arrival/` when `--run` has one.
    #[arg(long)]
    pub arrival: Option<std::path::PathBuf>,
    /// Declare arrival by the similarity threshold even when the run has an arrival head.
    #[arg(long, conflicts_with = "arrival")]
    pub no_arrival_head: bool,
    /// The arrival head's probability threshold (default: the one it was trained with).
    #[arg(long)]
    pub arrival_threshold: Option<f32>,
    /// With an arrival head: also require the similarity to the goal to reach this.
    #[arg(long)]
    pub arrival_min_similarity: Option<f32>,
    /// With an arrival head: declare arrival when the head fires or the similarity reaches the
    /// threshold (`delta_done`), whichever comes first.
    #[arg(long, conflicts_with = "arrival_min_similarity")]
    pub arrival_or_similarity: bool,
}

/// A loaded policy with the encoder its dataset was made with.
pub struct Policy {
    /// The checkpoint directory.
    pub checkpoint: std::path::PathBuf,
    /// The agent (TD3+BC or GCIVL, as the checkpoint's `agent.json` says).
    pub agent: Box<dyn minav_core::OfflineAgent>,
    /// The dataset's encoder (with its fitted mean and whitening).
    pub encoder: Box<dyn minav_core::Encoder>,
    /// The dataset's meta.json.
    pub meta: minav_core::processed::ProcessedMeta,
    /// The learned arrival test and its directory, if one is used.
    pub arrival: Option<(std::path::PathBuf, minav_rl::ArrivalHead)>,
    /// How the head combines with the similarity (`--arrival-min-similarity`,
    /// `--arrival-or-similarity`).
    pub arrival_with: WithSimilarity,
}

/// How a learned arrival head combines with the similarity threshold.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum WithSimilarity {
    /// The head alone.
    #[default]
    Alone,
    /// The head, and S at least this.
    AtLeast(f32),
    /// The head, or S >= `delta_done`.
    OrThreshold,
}

/// The arrival test: the learned `head` if there is one (combined with the similarity as
/// `with` says), else S >= `delta_done`.
pub fn arrival_test(
    head: Option<&minav_rl::ArrivalHead>,
    with: WithSimilarity,
    delta_done: f32,
) -> Box<dyn minav_core::ArrivalTest + Sync + '_> {
    use minav_core::SimilarityArrival;
    let threshold = SimilarityArrival { delta_done };
    match (head, with) {
        (Some(head), WithSimilarity::AtLeast(s)) => {
            Box::new(minav_core::Both(head, SimilarityArrival { delta_done: s }))
        }
        (Some(head), WithSimilarity::OrThreshold) => Box::new(minav_core::Either(threshold, head)),
        (Some(head), WithSimilarity::Alone) => Box::new(head),
        (None, _) => Box::new(threshold),
    }
}

impl WithSimilarity {
    /// From `--arrival-min-similarity` and `--arrival-or-similarity` (which exclude each other).
    pub fn of(min_similarity: Option<f32>, or_threshold: bool) -> Self {
        match (min_similarity, or_threshold) {
            (Some(s), _) => Self::AtLeast(s),
            (None, true) => Self::OrThreshold,
            (None, false) => Self::Alone,
        }
    }
}

impl PolicyArgs {
    /// Loads the checkpoint (`--checkpoint`, or the best of `--run`'s ranking) and the dataset's
    /// encoder built from `encoder` (checked against the dataset).
    ///
    /// # Errors
    ///
    /// If neither option is given, the ranking or checkpoint cannot be read, or the encoder
    /// differs from the dataset's.
    pub fn load(&self, encoder: &EncoderArgs) -> anyhow::Result<Policy> {
        let opened = encoder.open_dataset(&self.data)?;
        let meta = opened.meta().clone();
        match opened.live_codec() {
            Some(minav_core::processed::FrameCodec::Jpeg { quality: None }) => eprintln!(
                "warning: {} was made of JPEG frames of no standard quality; live images and the goal photo are \
                 encoded as they come, not as the frames were stored",
                self.data.display()
            ),
            None => eprintln!(
                "warning: {}'s meta.json does not say how its frames were stored and its recording is not where it \
                 names; live images and the goal photo are encoded as they come (process the recording again to \
                 record it)",
                self.data.display()
            ),
            Some(_) => {}
        }
        let encoder = opened.build()?;
        let minav_rl::run::Policy { checkpoint, agent } = match (&self.run, &self.checkpoint) {
            (_, Some(c)) => minav_rl::run::Policy::load(c, &meta)?,
            (Some(run), None) => minav_rl::run::Policy::best_of(run, &meta)?,
            (None, None) => anyhow::bail!("give --run RUN (its ranking.json's best checkpoint) or --checkpoint DIR"),
        };
        let arrival_dir = match (&self.arrival, &self.run) {
            _ if self.no_arrival_head => None,
            (Some(dir), _) => Some(dir.clone()),
            (None, Some(run)) => Some(run.join("arrival")).filter(|d| d.join("arrival.json").exists()),
            (None, None) => None,
        };
        let arrival = match arrival_dir {
            Some(dir) => {
                let head = load_arrival(&dir, &meta, self.arrival_threshold)?;
                Some((dir, head))
            }
            None if self.arrival_threshold.is_some()
                || self.arrival_min_similarity.is_some()
                || self.arrival_or_similarity =>
            {
                anyhow::bail!(
                    "--arrival-threshold, --arrival-min-similarity and --arrival-or-similarity need an arrival head \
                     (--arrival DIR, or a run with arrival/)"
                )
            }
            None => None,
        };
        let arrival_with = WithSimilarity::of(self.arrival_min_similarity, self.arrival_or_similarity);
        Ok(Policy { checkpoint, agent, encoder, meta, arrival, arrival_with })
    }
}

/// One line on how sure FQE's choice is, for rankings made with several fits per checkpoint
/// (`[fqe] repeats`): the checkpoints whose scores lie within twice the standard error of the
/// choice's lead over them (paired fit by fit), which FQE cannot tell from its choice. `None`
/// for one fit or one checkpoint.
pub fn describe_lead(ranking: &minav_rl::Ranking) -> Option<String> {
    let leads = ranking.leads();
    leads.first()?.se?;
    let name =
        |p: &std::path::Path| p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into());
    let best = &ranking.ranking[0];
    let head = format!("FQE's choice {} ({} fits each)", name(&best.checkpoint), best.scores.len());
    let ties: Vec<String> = leads
        .iter()
        .filter(|l| l.resolved() != Some(true))
        .map(|l| format!("{} ({:.4} +/- {:.4})", name(&l.over), l.margin, l.se.unwrap_or(f64::NAN)))
        .collect();
    Some(if ties.is_empty() {
        format!("{head} leads every other checkpoint by more than twice the standard error")
    } else {
        format!(
            "{head} cannot be told from {} of {}: {} (lead +/- standard error)",
            ties.len(),
            leads.len(),
            ties.join(", ")
        )
    })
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
        _ => anyhow::bail!("{text}: expected HEIGHTxWIDTH, e.g. 224x224"),
    }
}

/// Parses `STRIPSxHUESxVALUES` (e.g. `4x16x3`) into a histogram encoder's config.
///
/// # Errors
///
/// If the text is not three positive integers joined by `x`.
pub fn parse_histogram(text: &str) -> anyhow::Result<minav_encoders::HistogramEncoderConfig> {
    let v: Vec<u32> = text.to_ascii_lowercase().split('x').filter_map(|s| s.trim().parse().ok()).collect();
    match v.as_slice() {
        [strips, hue_bins, value_bins] if text.split(['x', 'X']).count() == 3 && v.iter().all(|&n| n > 0) => {
            Ok(minav_encoders::HistogramEncoderConfig {
                strips: *strips,
                hue_bins: *hue_bins,
                value_bins: *value_bins,
                ..Default::default()
            })
        }
        _ => anyhow::bail!("--histogram {text}: expected STRIPSxHUESxVALUES, e.g. 4x16x3"),
    }
}

/// Parses a pose `x,y,yaw` (metres, radians).
///
/// # Errors
///
/// If the text is not three comma-separated finite numbers.
pub fn parse_pose(text: &str) -> anyhow::Result<minav_core::Pose2> {
    let v: Vec<f64> = text.split(',').filter_map(|s| s.trim().parse::<f64>().ok()).collect();
    match v.as_slice() {
        [x, y, yaw] if text.split(',').count() == 3 && v.iter().all(|a| a.is_finite()) => {
            Ok(minav_core::Pose2::new(*x, *y, *yaw))
        }
        _ => anyhow::bail!("{text}: expected a pose x,y,yaw (three numbers, metres and radians)"),
    }
}

impl Default for EncoderArgs {
    /// Every option at its command-line default (no `--encoder`: [`EncoderArgs::DEFAULT_ENCODER`]).
    fn default() -> Self {
        EncoderArgs::parse_flags(&[]).expect("the defaults parse")
    }
}

impl EncoderArgs {
    /// The encoder used when `--encoder` is not given.
    pub const DEFAULT_ENCODER: &'static str = "histogram";

    /// The chosen encoder's name (`--encoder`, else [`Self::DEFAULT_ENCODER`]).
    pub fn name(&self) -> &str {
        self.encoder.as_deref().unwrap_or(Self::DEFAULT_ENCODER)
    }

    /// The options these command-line flags give (every other option at its default).
    fn parse_flags(flags: &[&str]) -> Result<Self, clap::Error> {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            encoder: EncoderArgs,
        }
        let cli = <Cli as clap::Parser>::try_parse_from(std::iter::once("minav").chain(flags.iter().copied()))?;
        Ok(cli.encoder)
    }

    /// The base encoder these options name, as the spec a processed dataset records.
    ///
    /// # Errors
    ///
    /// If an option is missing or does not parse.
    pub fn spec(&self) -> anyhow::Result<EncoderSpec> {
        use anyhow::{Context, bail};
        use minav_encoders::{Dinov3Options, PixelEncoderConfig, PreprocessConfig};
        let (height, width) = parse_size(&self.size).context("--size")?;
        let preprocess = PreprocessConfig { height, width, ..Default::default() };
        Ok(match self.name() {
            "pixel" => {
                let (height, width) = parse_size(&self.pixel_grid).context("--pixel-grid")?;
                EncoderSpec::Pixel(PixelEncoderConfig { width, height, color: true })
            }
            "histogram" => EncoderSpec::Histogram(minav_encoders::HistogramEncoderConfig {
                bands: self.histogram_bands,
                floor_line: self.floor_line,
                ..parse_histogram(&self.histogram)?
            }),
            "dinov3" => {
                let (config, weights) = match (&self.dinov3_dir, &self.dinov3_config, &self.dinov3_weights) {
                    (Some(dir), None, None) => (dir.join("config.json"), dir.join("model.safetensors")),
                    (None, Some(c), Some(w)) => (c.clone(), w.clone()),
                    _ => bail!("--encoder dinov3 needs --dinov3-config and --dinov3-weights, or --dinov3-dir"),
                };
                let options =
                    Dinov3Options { preprocess, batch_size: self.batch, device: self.device.unwrap_or_default() };
                EncoderSpec::Dinov3 { config, weights, options }
            }
            "onnx" => {
                let Some(model) = &self.onnx_model else { bail!("--encoder onnx needs --onnx-model FILE") };
                EncoderSpec::Onnx(minav_encoders::OnnxConfig {
                    model: model.clone(),
                    patches_output: self.onnx_patches_output.clone(),
                    preprocess,
                    batch_size: self.batch,
                    ..Default::default()
                })
            }
            other => bail!("--encoder {other}: unknown encoder (pixel, histogram, dinov3 or onnx)"),
        })
    }

    /// Builds the chosen encoder; the second value says whether it gives patch tokens.
    ///
    /// # Errors
    ///
    /// If an option is missing or invalid, or the model cannot be loaded.
    pub fn build(&self) -> anyhow::Result<(Box<dyn minav_core::Encoder>, bool)> {
        use anyhow::Context;
        let spec = self.spec()?;
        let encoder = spec.build().with_context(|| format!("building the {} encoder", self.name()))?;
        Ok((encoder, spec.gives_patches()))
    }

    /// The encoder of the processed dataset in `data` ([`DatasetEncoder`]), as the dataset
    /// records it, with the base these options name when `--encoder` is given, or with the
    /// weights found where `--dinov3-dir`, `--dinov3-weights` or `--onnx-model` say and on
    /// `--device` when only those are given.
    ///
    /// # Errors
    ///
    /// If `data` is not a processed dataset, or an option is missing or invalid.
    pub fn open_dataset(&self, data: &std::path::Path) -> anyhow::Result<DatasetEncoder> {
        let opened = DatasetEncoder::open(data)?;
        if self.encoder.is_some() {
            return Ok(opened.with_spec(self.spec()?));
        }
        let weights = self.dinov3_dir.as_deref().or(self.dinov3_weights.as_deref()).or(self.onnx_model.as_deref());
        let opened = match weights {
            Some(path) => opened.with_weights(path)?,
            None => opened,
        };
        Ok(match self.device {
            Some(device) => opened.on_device(device),
            None => opened,
        })
    }

    /// The settings as JSON, for a stage's `meta.json`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "encoder": self.name(), "dinov3_dir": self.dinov3_dir, "dinov3_config": self.dinov3_config,
            "dinov3_weights": self.dinov3_weights, "onnx_model": self.onnx_model,
            "onnx_patches_output": self.onnx_patches_output, "size": self.size, "device": self.device,
            "batch": self.batch, "pixel_grid": self.pixel_grid, "histogram": self.histogram,
            "histogram_bands": self.histogram_bands, "floor_line": self.floor_line,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lead_is_described_only_when_fits_were_repeated() {
        let ranked = |step: u64, scores: Vec<f64>| minav_rl::Ranked {
            checkpoint: format!("run/checkpoints/step-{step:07}").into(),
            policy_steps: step,
            score: scores.iter().sum::<f64>() / scores.len() as f64,
            scores,
            final_loss: 0.0,
            checkpoint_sha256: None,
        };
        let ranking = |rows| minav_rl::Ranking {
            schema: "minav.ranking".into(),
            config: minav_rl::FqeConfig::default(),
            privileged_critic: false,
            ranking: rows,
        };
        // Over 75k differences 0.10, 0.12, 0.08: a lead of 0.1 with an error of 0.0115.
        let sure = ranking(vec![ranked(90_000, vec![0.6, 0.62, 0.58]), ranked(75_000, vec![0.5, 0.5, 0.5])]);
        let line = describe_lead(&sure).unwrap();
        assert_eq!(
            line,
            "FQE's choice step-0090000 (3 fits each) leads every other checkpoint by more than twice the standard error"
        );
        // Over 60k differences 0.1, -0.08, 0.01: within the spread; over 30k resolved.
        let unsure = ranking(vec![
            ranked(15_000, vec![0.6, 0.42, 0.51]),
            ranked(60_000, vec![0.5, 0.5, 0.5]),
            ranked(30_000, vec![0.3, 0.2, 0.25]),
        ]);
        let line = describe_lead(&unsure).unwrap();
        assert_eq!(
            line,
            "FQE's choice step-0015000 (3 fits each) cannot be told from 1 of 2: step-0060000 (0.0100 +/- 0.0520) \
             (lead +/- standard error)"
        );
        assert_eq!(describe_lead(&ranking(vec![ranked(1, vec![0.6]), ranked(2, vec![0.5])])), None);
        assert_eq!(describe_lead(&ranking(vec![ranked(1, vec![0.6, 0.7])])), None);
    }

    #[test]
    fn progress_logs_whole_lines_when_not_a_terminal() {
        use std::time::Duration;
        let t0 = std::time::Instant::now();
        let mut p = Progress::with_terminal("fqe", 100, false, t0);
        // Nothing before the interval, then one whole line, then nothing until the next one.
        assert_eq!(p.poll(10, t0 + Duration::from_secs(5)), None);
        let line = p.poll(20, t0 + Progress::LOG_EVERY).expect("a line after LOG_EVERY");
        assert!(line.starts_with("fqe: 20/100 (20%)") && line.ends_with("left\n"), "{line:?}");
        assert!(!line.contains('\r'));
        assert_eq!(p.poll(30, t0 + Progress::LOG_EVERY + Duration::from_secs(1)), None);
        // The finished count is written at once, and only once.
        let done = p.poll(100, t0 + Progress::LOG_EVERY + Duration::from_secs(2)).expect("the final line");
        assert!(done.starts_with("fqe: 100/100 (100%)"), "{done:?}");
        assert_eq!(p.poll(100, t0 + 3 * Progress::LOG_EVERY), None);
        assert_eq!(p.closing(t0 + 3 * Progress::LOG_EVERY), None, "the final count is written already");
        // Work that reports its last count short of the total (every 100 steps, or stopped
        // early) ends with a line at that count.
        let mut p = Progress::with_terminal("fqe", 100, false, t0);
        assert_eq!(p.poll(99, t0 + Duration::from_secs(1)), None);
        let last = p.closing(t0 + Duration::from_secs(2)).expect("a closing line");
        assert!(last.starts_with("fqe: 99/100 (99%)") && last.ends_with('\n'), "{last:?}");
        assert_eq!(p.closing(t0 + Duration::from_secs(3)), None);
        // A stage that reports nothing (its work was done before) writes nothing.
        assert_eq!(Progress::with_terminal("train", 100, false, t0).closing(t0 + Duration::from_secs(1)), None);
    }

    #[test]
    fn progress_redraws_in_place_on_a_terminal() {
        use std::time::Duration;
        let t0 = std::time::Instant::now();
        let mut p = Progress::with_terminal("train", 4, true, t0);
        assert_eq!(p.poll(1, t0 + Duration::from_millis(50)), None);
        let line = p.poll(2, t0 + Duration::from_millis(150)).expect("a redraw after 100 ms");
        assert!(line.starts_with("\rtrain: 2/4 (50%)") && !line.ends_with('\n'), "{line:?}");
        assert!(p.poll(4, t0 + Duration::from_millis(160)).is_some(), "the finished count is drawn at once");
        assert_eq!(p.closing(t0 + Duration::from_millis(170)).as_deref(), Some("\n"));
    }

    #[derive(Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        a: u32,
        b: f64,
    }

    #[derive(Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Outer {
        name: String,
        inner: Inner,
    }

    fn file(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), text).unwrap();
        f
    }

    fn encoder_args(args: &[&str]) -> EncoderArgs {
        EncoderArgs::parse_flags(args).unwrap()
    }

    /// A processed dataset's meta.json (no arrays: the helpers read only the meta).
    fn fake_dataset(dir: &std::path::Path, encoder: &str, dim: usize) {
        let meta = minav_core::processed::ProcessedMeta {
            schema: "minav.processed".into(),
            version: 1,
            library_version: "0".into(),
            encoder: encoder.into(),
            dim,
            frames: 0,
            episodes: 0,
            goal_filter: "pixel-std".into(),
            ssd_threshold: 0.02,
            action_rate_hz: 5.0,
            actions: minav_core::processed::ActionSource::Executed,
            codec: None,
            encoder_spec: None,
            source: serde_json::Value::Null,
            config: serde_json::Value::Null,
        };
        std::fs::write(dir.join("meta.json"), serde_json::to_vec(&meta).unwrap()).unwrap();
    }

    #[test]
    fn policies_are_evaluated_in_the_world_their_data_was_recorded_in() {
        let dir = tempfile::tempdir().unwrap();
        fake_dataset(dir.path(), "pixel", 3);
        let mut meta = minav_core::processed::ProcessedMeta::read(dir.path()).unwrap();
        meta.source = serde_json::json!({"robot": "sim:standard", "seed": 7});
        assert_eq!(sim_world(&meta, None, None).unwrap(), ("standard".into(), 7));
        assert_eq!(sim_world(&meta, Some("complex"), Some(2)).unwrap(), ("complex".into(), 2));
        assert_eq!(sim_world(&meta, None, Some(0)).unwrap(), ("standard".into(), 0));
        // A robot's dataset: the world must be named.
        meta.source = serde_json::json!({"robot": "go2", "seed": 7});
        let e = sim_world(&meta, None, None).unwrap_err().to_string();
        assert!(e.contains("go2") && e.contains("--layout") && e.contains("--world-seed"), "{e}");
        let e = sim_world(&meta, Some("simple"), None).unwrap_err().to_string();
        assert!(e.contains("--world-seed") && !e.contains("--layout"), "{e}");
        assert_eq!(sim_world(&meta, Some("simple"), Some(1)).unwrap(), ("simple".into(), 1));
        meta.source = serde_json::Value::Null;
        assert!(sim_world(&meta, None, None).unwrap_err().to_string().contains("unknown robot"));
    }

    #[test]
    fn a_recipe_is_a_preset_or_a_file_over_the_quickstart() {
        use minav_rl::recipe::Recipe;
        let load = |name: Option<&str>| RecipeArgs { recipe: name.map(str::to_owned) }.load();
        assert_eq!(load(None).unwrap(), None);
        assert_eq!(load(Some("method")).unwrap(), Some(Recipe::method().settled().unwrap()));
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("r.toml");
        std::fs::write(&file, "seed = 9\n[train]\nsteps = 500\n").unwrap();
        let r = load(Some(file.to_str().unwrap())).unwrap().unwrap();
        assert_eq!((r.seed, r.train.seed, r.train.steps), (9, 9, 500), "settled: one seed");
        assert_eq!(r.fqe, Recipe::quickstart().fqe, "the rest is the quickstart's");
        let e = format!("{:#}", load(Some("fastest")).unwrap_err());
        assert!(e.contains("fastest") && e.contains("quickstart, method"), "{e}");
        std::fs::write(&file, "[train]\nstep = 500\n").unwrap();
        let e = format!("{:#}", load(Some(file.to_str().unwrap())).unwrap_err());
        assert!(e.contains("r.toml") && e.contains("step"), "{e}");
        std::fs::write(&file, "localize = false\n").unwrap();
        let e = format!("{:#}", load(Some(file.to_str().unwrap())).unwrap_err());
        assert!(e.contains("waypoints"), "waypoints without the lookup are refused: {e}");
    }

    #[test]
    fn missing_datasets_rankings_and_bad_options_are_one_line_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = format!("{:#}", encoder_args(&[]).open_dataset(&dir.path().join("nope")).unwrap_err());
        assert!(e.contains("is ") && e.contains("nope") && e.contains("processed dataset"), "{e}");
        let e = format!("{:#}", encoder_args(&["--encoder", "pixel", "--pixel-grid", "8"]).build().err().unwrap());
        assert!(e.contains("--pixel-grid") && e.contains("HEIGHTxWIDTH"), "{e}");
        let e = format!("{:#}", encoder_args(&["--encoder", "dinov3"]).build().err().unwrap());
        assert!(e.contains("--dinov3-config"), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
        for bad in ["4x16", "4x16x3x1", "4x0x3", "axbxc", ""] {
            let e =
                format!("{:#}", encoder_args(&["--encoder", "histogram", "--histogram", bad]).build().err().unwrap());
            assert!(e.contains("--histogram") && e.contains("STRIPSxHUESxVALUES"), "{bad}: {e}");
        }
        let e =
            format!("{:#}", encoder_args(&["--encoder", "histogram", "--histogram", "4x300x3"]).build().err().unwrap());
        assert!(e.contains("hue_bins"), "{e}");
        let (enc, patches) = encoder_args(&["--encoder", "histogram", "--histogram", "2X8x1"]).build().unwrap();
        assert_eq!((enc.identity(), enc.dim(), patches), ("hist-2x8x1".to_string(), 16, false));
        let args = ["--encoder", "histogram", "--histogram", "2x8x1", "--histogram-bands", "3"];
        let (enc, _) = encoder_args(&args).build().unwrap();
        assert_eq!((enc.identity(), enc.dim()), ("hist-2x8x1-b3".to_string(), 48));
        let args = ["--encoder", "histogram", "--histogram", "2x8x1", "--histogram-bands", "3", "--floor-line", "8"];
        let (enc, _) = encoder_args(&args).build().unwrap();
        assert_eq!((enc.identity(), enc.dim()), ("hist-2x8x1-b3-f8".to_string(), 56));
        // Its identity names the spec the flags give.
        assert_eq!(EncoderSpec::from_identity(&enc.identity()), Some(encoder_args(&args).spec().unwrap()));
        let e =
            format!("{:#}", encoder_args(&["--encoder", "histogram", "--floor-line", "300"]).build().err().unwrap());
        assert!(e.contains("floor_line"), "{e}");
    }

    #[test]
    fn the_dataset_encoder_is_the_datasets_own_unless_the_options_name_another() {
        let dir = tempfile::tempdir().unwrap();
        fake_dataset(dir.path(), "centered-0123abcd-hist-2x8x1", 16);
        let hist =
            minav_encoders::HistogramEncoderConfig { strips: 2, hue_bins: 8, value_bins: 1, ..Default::default() };
        let own = encoder_args(&[]).open_dataset(dir.path()).unwrap();
        assert_eq!(own.spec(), Some(&EncoderSpec::Histogram(hist)));
        let pixel = encoder_args(&["--encoder", "pixel", "--pixel-grid", "4x4"]);
        assert_eq!(pixel.open_dataset(dir.path()).unwrap().spec(), Some(&pixel.spec().unwrap()));
        // Weights for a weight-free dataset: refused, saying why.
        let e = format!("{:#}", encoder_args(&["--onnx-model", "m.onnx"]).open_dataset(dir.path()).unwrap_err());
        assert!(e.contains("weight-free"), "{e}");
    }

    #[test]
    fn poses_parse_or_say_what_is_expected() {
        assert_eq!(parse_pose("1.5, -2,0.25").unwrap(), minav_core::Pose2::new(1.5, -2.0, 0.25));
        for bad in ["", "1,2", "1,2,3,4", "1,x,3", "1,2,inf"] {
            assert!(format!("{:#}", parse_pose(bad).unwrap_err()).contains("x,y,yaw"), "{bad}");
        }
    }

    #[test]
    fn a_config_file_merges_over_the_defaults_table_by_table() {
        let defaults = || Outer { name: "d".into(), inner: Inner { a: 7, b: 0.5 } };
        let f = file("[inner]\nb = 2.0\n");
        let got = load_config_over(defaults(), Some(f.path())).unwrap();
        assert_eq!(got, Outer { name: "d".into(), inner: Inner { a: 7, b: 2.0 } }, "inner.a keeps its default");
        assert_eq!(load_config_over(defaults(), None).unwrap(), defaults());
        let e = format!("{:#}", load_config_over(defaults(), Some(file("[inner]\nc = 1\n").path())).unwrap_err());
        assert!(e.contains("unknown field") && e.contains('c'), "{e}");
        let e = format!("{:#}", load_config::<Outer>(Some(file("name = 3\n").path())).unwrap_err());
        assert!(e.contains("name") || e.contains("string"), "{e}");
    }

    #[test]
    fn waypoints_are_switched_on_by_a_table_and_need_a_localized_dataset() {
        use minav_core::waypoints::{WaypointConfig, WaypointHeading};
        use minav_robots::sim::eval::EvalConfig;
        let dir = tempfile::tempdir().unwrap();
        let load = |text: &str| {
            let path = dir.path().join("eval.toml");
            std::fs::write(&path, text).unwrap();
            load_config_over(EvalConfig::default(), Some(&path))
        };
        assert_eq!(load("seed = 4").unwrap().waypoints, None);
        assert_eq!(load("[waypoints]").unwrap().waypoints, Some(WaypointConfig::default()));
        let travel = load("[waypoints]\nheading = \"travel\"\nlookahead_m = 1.0").unwrap().waypoints.unwrap();
        assert_eq!((travel.heading, travel.lookahead_m), (WaypointHeading::Travel, 1.0));
        let on = EvalConfig { waypoints: Some(WaypointConfig::default()), ..EvalConfig::default() };
        let path = dir.path().join("off.toml");
        std::fs::write(&path, "waypoints = false").unwrap();
        assert_eq!(load_config_over(on, Some(&path)).unwrap().waypoints, None);
        assert!(load("[waypoints]\nlook_ahead = 1.0").is_err());
        let bad = load("[waypoints]\nlookahead_m = -1.0").unwrap();
        assert!(bad.validate().unwrap_err().to_string().contains("waypoints.lookahead_m"));
        // A dataset of image features has no places to read.
        let err = minav_core::localize::store::route_map(dir.path(), &WaypointConfig::default()).unwrap_err();
        assert!(err.to_string().contains("waypoints need a localized dataset"), "{err}");
    }
}
