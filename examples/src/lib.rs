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
    use anyhow::Context;
    let Some(p) = path else { return Ok(defaults) };
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    let file: toml::Table = toml::from_str(&text).with_context(|| format!("{}", p.display()))?;
    let mut merged = toml::Table::try_from(&defaults).context("the default config as TOML")?;
    merge_tables(&mut merged, file);
    merged.try_into().with_context(|| format!("{}", p.display()))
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
        use anyhow::{Context, bail};
        use minav_robots::go2::{Go2Config, Go2Robot};
        use minav_robots::limo::{LimoConfig, LimoRobot};
        match self.robot.as_str() {
            "sim" => Ok(None),
            "go2" => {
                let mut config: Go2Config = load_config(self.robot_config.as_deref()).context("--robot-config")?;
                if self.iface.is_some() {
                    config.iface = self.iface.clone();
                }
                println!("joining DDS domain {} for the Go2 (waiting for its state)...", config.domain);
                Ok(Some(Box::new(Go2Robot::open(config, None)?)))
            }
            "limo" => {
                let mut config: LimoConfig = load_config(self.robot_config.as_deref()).context("--robot-config")?;
                if let Some(p) = &self.port {
                    config.port = p.clone();
                }
                if self.lidar_port.is_some() {
                    config.lidar_port = self.lidar_port.clone();
                }
                if config.lidar_port.is_none() {
                    bail!(
                        "--robot limo needs --lidar-port (e.g. /dev/ydlidar): without the LiDAR the safety layer cannot stop before obstacles (set lidar_port in --robot-config to override)"
                    );
                }
                let Some(device) = &self.camera else {
                    bail!("--robot limo needs --camera /dev/videoN (the colour camera streaming MJPEG)");
                };
                let (h, w) = parse_size(&self.capture_size).context("--capture-size")?;
                let camera = open_v4l2(device, w, h)?;
                Ok(Some(Box::new(LimoRobot::open(config, camera)?)))
            }
            other => bail!("--robot {other}: unknown robot (sim, go2 or limo)"),
        }
    }
}

#[cfg(all(target_os = "linux", target_pointer_width = "64"))]
fn open_v4l2(device: &str, width: u32, height: u32) -> anyhow::Result<Box<dyn minav_robots::camera::FrameSource>> {
    Ok(Box::new(minav_robots::v4l2::V4l2Camera::open(device, width, height)?))
}

#[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
fn open_v4l2(device: &str, _: u32, _: u32) -> anyhow::Result<Box<dyn minav_robots::camera::FrameSource>> {
    anyhow::bail!("--camera {device}: V4L2 capture is built only for 64-bit Linux")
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
    /// minav-encoders feature of that name).
    #[arg(long, default_value = "cpu")]
    pub device: String,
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
) -> Box<dyn minav_core::ArrivalTest + '_> {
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
        use anyhow::Context;
        let checkpoint = match (&self.run, &self.checkpoint) {
            (_, Some(c)) => c.clone(),
            (Some(run), None) => stages::best_checkpoint(run)?,
            (None, None) => anyhow::bail!("give --run RUN (its ranking.json's best checkpoint) or --checkpoint DIR"),
        };
        let (encoder, meta) = stages::dataset_encoder(encoder, &self.data)?;
        let agent = minav_rl::checkpoint::load_agent(&checkpoint, None)
            .with_context(|| format!("loading the checkpoint {}", checkpoint.display()))?;
        let arrival_dir = match (&self.arrival, &self.run) {
            _ if self.no_arrival_head => None,
            (Some(dir), _) => Some(dir.clone()),
            (None, Some(run)) => Some(run.join("arrival")).filter(|d| d.join("arrival.json").exists()),
            (None, None) => None,
        };
        let arrival = match arrival_dir {
            Some(dir) => {
                let head = stages::load_arrival(&dir, &meta, self.arrival_threshold)?;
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

    /// The options that rebuild the weight-free encoder a dataset's encoder identity names
    /// ([`stages::encoder_flags`]), or `None` for an encoder that needs its weights named.
    ///
    /// # Errors
    ///
    /// If the identity's flags do not parse (a malformed identity).
    pub fn for_identity(identity: &str) -> anyhow::Result<Option<Self>> {
        let Some(flags) = stages::encoder_flags(identity) else { return Ok(None) };
        Ok(Some(Self::parse_flags(&flags.split_whitespace().collect::<Vec<_>>())?))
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

    /// Builds the chosen encoder; the second value says whether it gives patch tokens.
    ///
    /// # Errors
    ///
    /// If an option is missing or invalid, or the model cannot be loaded.
    pub fn build(&self) -> anyhow::Result<(Box<dyn minav_core::Encoder>, bool)> {
        use anyhow::{Context, bail};
        use minav_encoders::{Dinov3Encoder, Dinov3Options, PixelEncoder, PixelEncoderConfig, PreprocessConfig};
        let (height, width) = parse_size(&self.size).context("--size")?;
        let preprocess = PreprocessConfig { height, width, ..Default::default() };
        Ok(match self.name() {
            "pixel" => {
                let (height, width) = parse_size(&self.pixel_grid).context("--pixel-grid")?;
                (Box::new(PixelEncoder::new(PixelEncoderConfig { width, height, color: true })?), false)
            }
            "histogram" => {
                let config = minav_encoders::HistogramEncoderConfig {
                    bands: self.histogram_bands,
                    ..parse_histogram(&self.histogram)?
                };
                (Box::new(minav_encoders::HistogramEncoder::new(config)?), false)
            }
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
            other => bail!("--encoder {other}: unknown encoder (pixel, histogram, dinov3 or onnx)"),
        })
    }

    /// The settings as JSON, for a stage's `meta.json`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "encoder": self.name(), "dinov3_dir": self.dinov3_dir, "dinov3_config": self.dinov3_config,
            "dinov3_weights": self.dinov3_weights, "onnx_model": self.onnx_model,
            "onnx_patches_output": self.onnx_patches_output, "size": self.size, "device": self.device,
            "batch": self.batch, "pixel_grid": self.pixel_grid, "histogram": self.histogram,
            "histogram_bands": self.histogram_bands,
        })
    }
}

/// The figures of `docs/results.md`, drawn from the numbers in `docs/figures/figures.toml`
/// (the `figures` example writes them; a test checks the committed PNGs are what they draw).
pub mod figures {
    use std::path::Path;

    use anyhow::{Context, Result, bail};
    use minav_core::RgbImage;
    use minav_rl::plot::{BarChart, LineChart, render_bars, render_lines};
    use serde::Deserialize;

    /// Every figure's size, pixels.
    pub const SIZE: (u32, u32) = (800, 420);

    /// A figures file: line charts and bar charts, each with the PNG it is drawn into.
    #[derive(Debug, Clone, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Figures {
        /// The line charts (and scatters).
        #[serde(default)]
        pub lines: Vec<Figure<LineChart>>,
        /// The bar charts.
        #[serde(default)]
        pub bars: Vec<Figure<BarChart>>,
    }

    /// One figure: its file name (a plain `.png` name), where its numbers come from, and the chart.
    #[derive(Debug, Clone, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Figure<C> {
        /// The PNG's file name, beside the figures file.
        pub file: String,
        /// The section of `docs/results.md` the numbers are copied from.
        pub source: String,
        /// What is drawn.
        pub chart: C,
    }

    /// Reads a figures file.
    ///
    /// # Errors
    ///
    /// If it cannot be read or is not a figures file (the error names it).
    pub fn load(path: &Path) -> Result<Figures> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("{}: not a figures file", path.display()))
    }

    /// Every figure, drawn: its file name and image, in the file's order (line charts first).
    ///
    /// # Errors
    ///
    /// A file name that is not a plain `.png` name or is used twice, or a chart the renderer
    /// refuses (the error names the figure).
    pub fn render(figures: &Figures) -> Result<Vec<(String, RgbImage)>> {
        let (w, h) = SIZE;
        let lines = figures.lines.iter().map(|f| (&f.file, render_lines(&f.chart, w, h)));
        let bars = figures.bars.iter().map(|f| (&f.file, render_bars(&f.chart, w, h)));
        let mut drawn: Vec<(String, RgbImage)> = Vec::new();
        for (file, image) in lines.chain(bars) {
            let plain = !file.is_empty() && file.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
            if !plain || !file.ends_with(".png") {
                bail!("figure {file:?}: the file must be a plain name ending in .png");
            }
            if drawn.iter().any(|(f, _)| f == file) {
                bail!("figure {file:?} appears twice");
            }
            drawn.push((file.clone(), image.with_context(|| format!("figure {file}"))?));
        }
        Ok(drawn)
    }
}

/// Pieces the stage examples share: `meta.json` files, JSON output, simulator collection,
/// coverage, the fitted encoder and the dataset's encoder, reports.
pub mod stages {
    use std::path::Path;

    use anyhow::{Context, Result, bail};
    use minav_core::Encoder;
    use minav_core::recording::RecordingReader;
    use minav_encoders::CenteredEncoder;
    use ndarray_npy::{ReadNpyExt, WriteNpyExt};

    /// The file a fitted encoder mean is kept in, inside the processed dataset.
    pub const ENCODER_MEAN: &str = "encoder_mean.npy";

    /// Writes `value` as pretty JSON, atomically (`minav_core::files::write_json`).
    ///
    /// # Errors
    ///
    /// If the file cannot be written (the error names it).
    pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
        Ok(minav_core::files::write_json(path, value)?)
    }

    /// The SHA-256 of a file, hex.
    ///
    /// # Errors
    ///
    /// If the file cannot be read.
    pub fn file_sha256(path: &Path) -> Result<String> {
        use sha2::Digest;
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        Ok(sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
    }

    /// Writes `dir/meta.json` for a stage: its name, config, minav's version, and the SHA-256 of
    /// each input file.
    ///
    /// # Errors
    ///
    /// If an input cannot be read or the file cannot be written.
    pub fn write_meta(dir: &Path, stage: &str, config: &serde_json::Value, inputs: &[&Path]) -> Result<()> {
        let mut hashes = serde_json::Map::new();
        for p in inputs {
            hashes.insert(p.display().to_string(), file_sha256(p)?.into());
        }
        write_json(
            &dir.join("meta.json"),
            &serde_json::json!({
                "schema": "minav.stage",
                "stage": stage,
                "minav_version": env!("CARGO_PKG_VERSION"),
                "config": config,
                "inputs_sha256": hashes,
            }),
        )
    }

    /// Collects `total_steps` of `noise` exploration in the simulator behind the safety layer into
    /// the recording `rec`, with a progress line; a complete recording already there is reused.
    ///
    /// # Errors
    ///
    /// If `rec` holds a recording of another length, or the simulator, noise or writer fails.
    pub fn collect_sim(
        rec: &Path,
        sim_config: &minav_robots::sim::SimConfig,
        noise: minav_noise::NoiseKind,
        total_steps: u64,
        steps_per_episode: u32,
        seed: u64,
    ) -> Result<()> {
        use minav_core::Robot;
        use minav_core::loops::{CollectConfig, collect};
        use minav_core::recording::{RecordingMeta, RecordingWriter};
        use minav_robots::safety::{SafetyConfig, SafetyLayer};
        use rand::SeedableRng;
        if rec.join("meta.json").exists() {
            let s = RecordingReader::open(rec)?.summary()?;
            if s.records == total_steps {
                println!("collect: reusing {} ({} steps)", rec.display(), s.records);
                return Ok(());
            }
            bail!(
                "{} holds {} steps, not the {total_steps} asked for; remove it or choose another output directory",
                rec.display(),
                s.records
            );
        }
        let mut robot =
            SafetyLayer::new(minav_robots::sim::SimRobot::new(sim_config.clone())?, SafetyConfig::default())?;
        let config = CollectConfig { total_steps, steps_per_episode, ..CollectConfig::default() };
        let mut process = noise.build(minav_noise::DimRange::unit(3), steps_per_episode.max(2) as usize)?;
        let mut meta = RecordingMeta::new(robot.name(), noise.as_str(), config.action_rate_hz, robot.limits());
        meta.seed = Some(seed);
        meta.config = serde_json::json!({"sim": sim_config, "collect": config, "safety": SafetyConfig::default()});
        let mut writer = RecordingWriter::create(rec, &meta)?;
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        let mut bar = crate::Progress::new("collect", total_steps);
        let s = collect(&mut robot, &mut *process, &mut writer, &config, &mut rng, &mut |p| {
            bar.update(p.done);
            std::ops::ControlFlow::Continue(())
        })?;
        bar.finish();
        writer.finish()?;
        println!("collected {} steps in {} episodes into {}", s.steps, s.episodes, rec.display());
        Ok(())
    }

    /// Loads the arrival head in `dir`, checked against the dataset it will see (same encoder and
    /// dimension), at `threshold` if given.
    ///
    /// # Errors
    ///
    /// If it cannot be read, was trained on another encoder's embeddings, or the threshold is
    /// not in (0, 1).
    pub fn load_arrival(
        dir: &Path,
        meta: &minav_core::processed::ProcessedMeta,
        threshold: Option<f32>,
    ) -> Result<minav_rl::ArrivalHead> {
        let head =
            minav_rl::ArrivalHead::load(dir).with_context(|| format!("loading the arrival head {}", dir.display()))?;
        if head.meta().encoder != meta.encoder || head.dim() != meta.dim {
            anyhow::bail!(
                "the arrival head {} was trained on {} embeddings (d = {}), but the dataset is {} (d = {})",
                dir.display(),
                head.meta().encoder,
                head.dim(),
                meta.encoder,
                meta.dim
            );
        }
        Ok(match threshold {
            Some(t) => head.with_threshold(t).context("--arrival-threshold")?,
            None => head,
        })
    }

    /// Trains an arrival head on `data` with a progress line, printing the loss and held-out
    /// scores every quarter of the way.
    ///
    /// # Errors
    ///
    /// [`minav_rl::arrival::ArrivalHead::train`]'s errors (a dataset without poses, a bad
    /// config).
    pub fn train_arrival(
        data: &minav_core::processed::ProcessedDataset,
        config: &minav_rl::arrival::ArrivalHeadConfig,
    ) -> Result<minav_rl::arrival::ArrivalHead> {
        let mut bar = crate::Progress::new("arrival", config.steps);
        let mut reports = 0u32;
        let head = minav_rl::arrival::ArrivalHead::train(data, config, &mut |p| {
            reports += 1;
            if reports.is_multiple_of(5) || p.step == p.steps {
                let held_out = p.validation.map_or_else(|| "no holdout".to_owned(), |v| format!("held out: {v}"));
                eprintln!("\rarrival step {}: loss {:.4}, {held_out}", p.step, p.loss);
            }
            bar.update(p.step);
        })?;
        bar.finish();
        Ok(head)
    }

    /// Writes an evaluation into `out`: `report.json` (schema, layout, success_rate,
    /// false_arrival_rate, mean_time_s, stl, eval, episodes, plus the keys of `extra`; its
    /// `arrival_test`, if any, names the arrival test in `report.md`),
    /// `report.md` (the summary and per-episode tables, then `extra_md`) and `map.png`.
    ///
    /// # Errors
    ///
    /// If a file cannot be written.
    pub fn write_eval_report(
        out: &Path,
        sim: &minav_robots::sim::SimRobot,
        title: &str,
        episodes: &[minav_robots::sim::eval::EpisodeReport],
        config: &minav_robots::sim::eval::EvalConfig,
        extra: serde_json::Value,
        extra_md: &str,
    ) -> Result<minav_robots::sim::eval::EvalSummary> {
        use minav_robots::sim::eval::{EvalSummary, render_map, report_markdown};
        let summary = EvalSummary::of(episodes);
        // The arrival test, as the caller described it in `extra` (else the method's).
        let arrival = extra.get("arrival_test").and_then(|v| v.as_str()).map_or_else(
            || {
                minav_core::ArrivalTest::describe(&minav_core::SimilarityArrival {
                    delta_done: config.navigate.reward.delta_done,
                })
            },
            str::to_owned,
        );
        let mut report = serde_json::json!({
            "schema": "minav.report", "layout": sim.config().layout,
            "success_rate": summary.success_rate, "false_arrival_rate": summary.false_arrival_rate,
            "mean_time_s": summary.mean_time_s, "stl": summary.stl, "timeouts": summary.timeouts,
            "eval": config, "episodes": episodes,
        });
        if let (Some(map), serde_json::Value::Object(more)) = (report.as_object_mut(), extra) {
            map.extend(more);
        }
        write_json(&out.join("report.json"), &report)?;
        let md = report_markdown(title, &summary, episodes, config, &arrival) + extra_md;
        let md_path = out.join("report.md");
        std::fs::write(&md_path, md).with_context(|| format!("writing {}", md_path.display()))?;
        crate::write_png(&out.join("map.png"), &render_map(sim, episodes, 40.0)?)?;
        Ok(summary)
    }

    /// One checkpoint's row for [`checkpoint_charts`]: its updates, FQE score, and the
    /// success and false-arrival rates (fractions) its evaluation measured.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct CheckpointRow {
        /// Policy updates at the checkpoint.
        pub steps: u64,
        /// FQE's score.
        pub fqe_score: f64,
        /// Success rate, 0 to 1.
        pub success_rate: f64,
        /// False-arrival rate, 0 to 1.
        pub false_arrival_rate: f64,
    }

    /// Two charts of a run's checkpoints: `checkpoints.png`, success and false arrivals (%)
    /// against the updates with FQE's choice (`chosen`, an index into `rows`) marked, and
    /// `fqe.png`, FQE's score against success (what FQE's rank correlation measures).
    /// Returns the two images, in that order, for the caller to write.
    ///
    /// # Errors
    ///
    /// If `chosen` is not a row, or a value is not finite (the chart names the series).
    pub fn checkpoint_charts(rows: &[CheckpointRow], chosen: usize) -> Result<[minav_core::RgbImage; 2]> {
        use minav_rl::plot::{LineChart, LineStyle, Series, render_lines};
        let Some(choice) = rows.get(chosen) else {
            bail!("the chosen checkpoint is row {chosen} of {}", rows.len());
        };
        let mut by_steps = rows.to_vec();
        by_steps.sort_by_key(|r| r.steps);
        let x: Vec<f64> = by_steps.iter().map(|r| r.steps as f64).collect();
        let percent = |f: fn(&CheckpointRow) -> f64| by_steps.iter().map(|r| 100.0 * f(r)).collect::<Vec<f64>>();
        let series =
            |name: &str, x: Vec<f64>, y: Vec<f64>, color, style| Series { name: name.into(), x, y, color, style };
        let (w, h) = crate::figures::SIZE;
        let over_steps = LineChart {
            title: "Checkpoints: success and false arrivals".into(),
            x_label: "updates".into(),
            y_label: "% of episodes".into(),
            x_range: None,
            y_range: None,
            series: vec![
                series("success", x.clone(), percent(|r| r.success_rate), [20, 90, 170], LineStyle::Solid),
                series("false arrivals", x, percent(|r| r.false_arrival_rate), [220, 60, 40], LineStyle::Dashed),
                series(
                    "FQE choice",
                    vec![choice.steps as f64],
                    vec![100.0 * choice.success_rate],
                    [0, 0, 0],
                    LineStyle::Points,
                ),
            ],
        };
        let scatter = LineChart {
            title: "FQE score against success, per checkpoint".into(),
            x_label: "FQE score".into(),
            y_label: "success %".into(),
            x_range: None,
            y_range: None,
            series: vec![series(
                "checkpoint",
                rows.iter().map(|r| r.fqe_score).collect(),
                rows.iter().map(|r| 100.0 * r.success_rate).collect(),
                [20, 90, 170],
                LineStyle::Points,
            )],
        };
        Ok([render_lines(&over_steps, w, h)?, render_lines(&scatter, w, h)?])
    }

    /// Normalised coverage entropies of a recording (specs/method.md "Coverage"): of the visited
    /// states (x, y, yaw), the executed actions, and the joint state-action histogram.
    #[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
    pub struct Coverage {
        /// State bins per metre in x and y.
        pub bins_per_m: f64,
        /// Over (x, y, yaw): `bins_per_m` bins per metre in x and y over the world's extent,
        /// [`COVERAGE_YAW_BINS`] in yaw.
        pub state: minav_core::metrics::EntropyReport,
        /// Over (v_x, v_y, omega_z): [`COVERAGE_ACTION_BINS`] bins each over [-1, 1].
        pub action: minav_core::metrics::EntropyReport,
        /// Over the six together.
        pub joint: minav_core::metrics::EntropyReport,
    }

    /// State bins per metre in x and y that `collect` and the quickstart report coverage with.
    pub const COVERAGE_BINS_PER_M: f64 = 2.0;
    /// Yaw bins of [`Coverage::state`], over [-pi, pi].
    pub const COVERAGE_YAW_BINS: usize = 12;
    /// Bins per action component of [`Coverage::action`], over [-1, 1].
    pub const COVERAGE_ACTION_BINS: usize = 10;

    impl Coverage {
        /// How the histograms are binned, for a report: "x, y at 2 bins/m, yaw 12 bins;
        /// actions 10 bins each".
        pub fn bins(&self) -> String {
            format!(
                "x, y at {} bins/m, yaw {COVERAGE_YAW_BINS} bins; actions {COVERAGE_ACTION_BINS} bins each",
                self.bins_per_m
            )
        }

        /// "state S, action A, joint J", each normalised entropy to three decimals, with the
        /// sample limit ([`EntropyReport::sample_limit`](minav_core::metrics::EntropyReport::sample_limit))
        /// of any histogram with more bins than samples, which it cannot exceed: the joint one of
        /// an hour's recording reaches at most 0.637.
        pub fn summary(&self) -> String {
            let one = |name: &str, r: &minav_core::metrics::EntropyReport| {
                let limit = r.sample_limit();
                if limit < 1.0 {
                    format!(
                        "{name} {:.3} (at most {limit:.3}: {} samples over {:.0} bins)",
                        r.normalized, r.samples, r.total_bins
                    )
                } else {
                    format!("{name} {:.3}", r.normalized)
                }
            };
            format!("{}, {}, {}", one("state", &self.state), one("action", &self.action), one("joint", &self.joint))
        }
    }

    /// The [`Coverage`] of the recording at `recording`, in a world `extent_m` (width, height)
    /// metres, `bins_per_m` state bins per metre.
    ///
    /// # Errors
    ///
    /// If the recording cannot be read, has no poses, or a value is not finite.
    pub fn coverage(recording: &Path, extent_m: (f64, f64), bins_per_m: f64) -> Result<Coverage> {
        use minav_core::metrics::{BinSpec, histogram_entropy};
        let mut rows = Vec::new();
        for record in RecordingReader::open(recording)?.records() {
            let r = record?;
            let Some(p) = r.pose else { bail!("{}: a record without a pose", recording.display()) };
            let a = r.executed.to_array();
            rows.extend([p.x, p.y, p.yaw, f64::from(a[0]), f64::from(a[1]), f64::from(a[2])]);
        }
        let n = rows.len() / 6;
        if n == 0 {
            bail!("{}: no records", recording.display());
        }
        let all = ndarray::Array2::from_shape_vec((n, 6), rows)?;
        let pi = std::f64::consts::PI;
        let bins = [
            BinSpec::new(0.0, extent_m.0, (extent_m.0 * bins_per_m).ceil().max(1.0) as usize)?,
            BinSpec::new(0.0, extent_m.1, (extent_m.1 * bins_per_m).ceil().max(1.0) as usize)?,
            BinSpec::new(-pi, pi, COVERAGE_YAW_BINS)?,
            BinSpec::new(-1.0, 1.0, COVERAGE_ACTION_BINS)?,
            BinSpec::new(-1.0, 1.0, COVERAGE_ACTION_BINS)?,
            BinSpec::new(-1.0, 1.0, COVERAGE_ACTION_BINS)?,
        ];
        use ndarray::s;
        Ok(Coverage {
            bins_per_m,
            state: histogram_entropy(all.slice(s![.., 0..3]), &bins[0..3])?,
            action: histogram_entropy(all.slice(s![.., 3..6]), &bins[3..6])?,
            joint: histogram_entropy(all.view(), &bins)?,
        })
    }

    /// The file a fitted whitening projection (`[k, d]`) is kept in, beside the mean.
    pub const ENCODER_PROJECTION: &str = "encoder_projection.npy";

    /// `inner` fitted to the recording: centred on its mean embedding, and PCA-whitened onto
    /// `whiten` components when given. Read from `processed/encoder_mean.npy` (and
    /// `encoder_projection.npy`) when they exist, else fitted on up to `frames` evenly spaced
    /// frames of the recording and saved there.
    ///
    /// # Errors
    ///
    /// If saved parts do not match the encoder, the recording has no frames, the fit fails, or a
    /// file cannot be read or written.
    pub fn fitted_encoder(
        inner: Box<dyn Encoder>,
        recording: &Path,
        processed: &Path,
        frames: usize,
        whiten: Option<minav_encoders::WhiteningConfig>,
    ) -> Result<Box<dyn Encoder>> {
        if processed.join(ENCODER_MEAN).exists() {
            let enc = load_fitted(inner, processed)?;
            let whitened = processed.join(ENCODER_PROJECTION).exists();
            if whitened != whiten.is_some() {
                bail!(
                    "{} holds an encoder fit {} whitening, but this run asks for one {}; use another output \
                     directory or the same settings",
                    processed.display(),
                    if whitened { "with" } else { "without" },
                    if whiten.is_some() { "with" } else { "without" }
                );
            }
            if let Some(cfg) = whiten
                && enc.dim() != cfg.components
            {
                bail!(
                    "{} holds an encoder whitened onto {} components, but this run asks for {}; use another \
                     output directory or the same settings",
                    processed.display(),
                    enc.dim(),
                    cfg.components
                );
            }
            return Ok(enc);
        }
        let reader = RecordingReader::open(recording)?;
        let total = reader.summary()?.records as usize;
        if total == 0 {
            bail!("{}: the recording has no frames to fit on", recording.display());
        }
        let stride = total.div_ceil(frames.max(1)).max(1);
        let mut images = Vec::new();
        for (i, record) in reader.records().enumerate() {
            if i % stride == 0 {
                images.push(record?.frame.decode()?);
            }
        }
        std::fs::create_dir_all(processed).with_context(|| format!("creating {}", processed.display()))?;
        match whiten {
            Some(cfg) => {
                let enc = minav_encoders::WhitenedEncoder::fit(inner, &images, &cfg)
                    .with_context(|| format!("whitening the encoder on {} frames", images.len()))?;
                write_npy(&processed.join(ENCODER_PROJECTION), enc.projection())?;
                write_npy(&processed.join(ENCODER_MEAN), &ndarray::Array1::from(enc.mean().to_vec()))?;
                Ok(Box::new(enc))
            }
            None => {
                let enc = CenteredEncoder::fit(inner, &images)?;
                write_npy(&processed.join(ENCODER_MEAN), &ndarray::Array1::from(enc.mean().to_vec()))?;
                Ok(Box::new(enc))
            }
        }
    }

    fn read_npy<A: ReadNpyExt>(path: &Path, what: &str) -> Result<A> {
        let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
        A::read_npy(std::io::BufReader::new(file)).with_context(|| format!("reading {} ({what})", path.display()))
    }

    fn write_npy<A: WriteNpyExt>(path: &Path, array: &A) -> Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        array.write_npy(std::io::BufWriter::new(file)).with_context(|| format!("writing {}", path.display()))
    }

    /// `inner` with the fit saved in `processed`: whitened when `encoder_projection.npy` is
    /// there, else centred on `encoder_mean.npy`.
    ///
    /// # Errors
    ///
    /// If a file cannot be read or does not match the encoder's dimension.
    pub fn load_fitted(inner: Box<dyn Encoder>, processed: &Path) -> Result<Box<dyn Encoder>> {
        let projection = processed.join(ENCODER_PROJECTION);
        let mean_path = processed.join(ENCODER_MEAN);
        if !projection.exists() {
            return load_centered(inner, &mean_path);
        }
        let w: ndarray::Array2<f32> = read_npy(&projection, "a 2-D float32 .npy")?;
        let mean: ndarray::Array1<f32> = read_npy(&mean_path, "a 1-D float32 .npy")?;
        let enc = minav_encoders::WhitenedEncoder::new(inner, mean.to_vec(), w)
            .with_context(|| format!("the encoder fit in {}", processed.display()))?;
        Ok(Box::new(enc))
    }

    /// The processed dataset's `meta.json`, without loading its arrays.
    ///
    /// # Errors
    ///
    /// If the file is missing or not a processed dataset's meta.
    pub fn processed_meta(processed: &Path) -> Result<minav_core::processed::ProcessedMeta> {
        let path = processed.join("meta.json");
        let bytes = std::fs::read(&path)
            .with_context(|| format!("reading {} (is {} a processed dataset?)", path.display(), processed.display()))?;
        serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: not a processed dataset's meta.json", path.display()))
    }

    /// The encoder a processed dataset was made with: built from `args` (or, when `args` names
    /// no encoder, from the dataset's own identity if that encoder needs no weights), with the
    /// dataset's saved fit (`encoder_mean.npy`, and `encoder_projection.npy` when whitened)
    /// when it has one, and checked against the identity and dimension the dataset records, so
    /// a policy never sees embeddings of another encoder.
    ///
    /// # Errors
    ///
    /// If the encoder cannot be built, or its identity or dimension differs from the dataset's.
    pub fn dataset_encoder(
        args: &crate::EncoderArgs,
        processed: &Path,
    ) -> Result<(Box<dyn Encoder>, minav_core::processed::ProcessedMeta)> {
        let meta = processed_meta(processed)?;
        // No --encoder given: the dataset's own, if it needs no weights.
        let inferred = match args.encoder {
            None => crate::EncoderArgs::for_identity(&meta.encoder)?,
            Some(_) => None,
        };
        let (mut encoder, _) = inferred.as_ref().unwrap_or(args).build()?;
        if processed.join(ENCODER_MEAN).exists() {
            encoder = load_fitted(encoder, processed)?;
        }
        if encoder.identity() != meta.encoder || encoder.dim() != meta.dim {
            bail!(
                "{} was encoded by {} (d = {}), but the encoder options give {} (d = {}); pass the \
                 options the dataset was processed with{}",
                processed.display(),
                meta.encoder,
                meta.dim,
                encoder.identity(),
                encoder.dim(),
                encoder_flags(&meta.encoder).map_or(String::new(), |f| format!(" ({f})"))
            );
        }
        Ok((encoder, meta))
    }

    /// The frame size of the recording a dataset came from (its meta's `source.recording`), as
    /// (height, width).
    ///
    /// # Errors
    ///
    /// If the meta names no recording, or it cannot be read or holds no frames.
    pub fn recorded_frame_size(meta: &minav_core::processed::ProcessedMeta) -> Result<(u32, u32)> {
        let rec = meta.source.get("recording").and_then(|v| v.as_str()).map(std::path::PathBuf::from);
        let size = rec
            .as_deref()
            .and_then(|r| minav_core::recording::RecordingReader::open(r).ok()?.summary().ok()?.frame_size);
        match size {
            Some((w, h)) => Ok((h, w)),
            None => bail!("cannot find the dataset's recording to read its frame size"),
        }
    }

    /// The command-line options that rebuild a weight-free encoder from a dataset's encoder
    /// identity (`pixel-8x8-rgb`, `hist-4x16x3`, or either inside a fitted identity such as
    /// `centered-<hash>-hist-4x16x3`); `None` for the others, which need their weights named.
    pub fn encoder_flags(identity: &str) -> Option<String> {
        let base = identity
            .rsplit_once("-pixel-")
            .map(|(_, b)| format!("pixel-{b}"))
            .or_else(|| identity.rsplit_once("-hist-").map(|(_, b)| format!("hist-{b}")));
        let base = base.as_deref().unwrap_or(identity);
        if let Some((w, h)) = base.strip_prefix("pixel-").and_then(|g| g.strip_suffix("-rgb")?.split_once('x')) {
            // The identity says WIDTHxHEIGHT, the option HEIGHTxWIDTH.
            return Some(format!("--encoder pixel --pixel-grid {h}x{w}"));
        }
        let bins = base.strip_prefix("hist-")?;
        Some(match bins.split_once("-b") {
            Some((bins, bands)) => format!("--encoder histogram --histogram {bins} --histogram-bands {bands}"),
            None => format!("--encoder histogram --histogram {bins}"),
        })
    }

    /// The simulated world (layout, seed) to evaluate a dataset's policies in: `layout` and
    /// `seed` where given, else those the dataset's recording was made in (its source robot
    /// `sim:LAYOUT` and seed). The seed sets the simulator's wall textures and lighting, so a
    /// policy driven in another seed's world sees walls it was never trained on.
    ///
    /// # Errors
    ///
    /// If one is not given and the dataset's recording did not come from the simulator (or does
    /// not say).
    pub fn sim_world(
        meta: &minav_core::processed::ProcessedMeta,
        layout: Option<&str>,
        seed: Option<u64>,
    ) -> Result<(String, u64)> {
        let robot = meta.source.get("robot").and_then(serde_json::Value::as_str);
        let recorded_layout = robot.and_then(|r| r.strip_prefix("sim:"));
        let recorded_seed = recorded_layout.and(meta.source.get("seed").and_then(serde_json::Value::as_u64));
        let what = || robot.map_or("an unknown robot".to_string(), |r| format!("robot {r}"));
        let layout = match (layout, recorded_layout) {
            (Some(l), _) => l.to_string(),
            (None, Some(l)) => l.to_string(),
            (None, None) => {
                bail!("the dataset was not recorded in the simulator ({}); pass --layout and --world-seed", what())
            }
        };
        let seed = match (seed, recorded_seed) {
            (Some(s), _) | (None, Some(s)) => s,
            (None, None) => {
                bail!("the dataset's recording names no simulator seed ({}); pass --world-seed", what())
            }
        };
        Ok((layout, seed))
    }

    /// The best checkpoint of `run/ranking.json` (written by `select`).
    ///
    /// # Errors
    ///
    /// If the file is missing, malformed or empty.
    pub fn best_checkpoint(run: &Path) -> Result<std::path::PathBuf> {
        let path = run.join("ranking.json");
        let bytes = std::fs::read(&path)
            .with_context(|| format!("reading {} (run `select` first, or pass --checkpoint)", path.display()))?;
        let ranking: minav_rl::Ranking =
            serde_json::from_slice(&bytes).with_context(|| format!("{}: not a ranking", path.display()))?;
        ranking
            .ranking
            .first()
            .map(|r| r.checkpoint.clone())
            .with_context(|| format!("{}: ranks nothing", path.display()))
    }

    /// The ranking kept at `path` (a run's `ranking.json`) if it ranks exactly `checkpoints`
    /// with `config`, with a privileged critic or without as asked, also when the run directory
    /// was moved or copied since (its checkpoints are then found by name, and the file is
    /// rewritten with their new paths; [`minav_rl::Ranking::relocated`]), and each checkpoint
    /// still holds the bytes it was ranked with ([`minav_rl::Ranking::same_content`]). FQE is
    /// seeded, so fitting it again would give the same scores. `None` for a missing or
    /// unreadable file, one made for other checkpoints, contents or settings, or one written
    /// before contents were kept: the caller fits and replaces it.
    ///
    /// # Errors
    ///
    /// If a checkpoint cannot be read, or a relocated ranking cannot be written back.
    pub fn kept_ranking(
        path: &Path,
        checkpoints: &[std::path::PathBuf],
        config: &minav_rl::FqeConfig,
        privileged_critic: bool,
    ) -> Result<Option<minav_rl::Ranking>> {
        let Ok(previous) = minav_core::files::read_json::<minav_rl::Ranking>(path) else { return Ok(None) };
        let Some(kept) = previous.relocated(checkpoints).filter(|r| r.ranks(checkpoints, config, privileged_critic))
        else {
            return Ok(None);
        };
        if !kept.same_content()? {
            return Ok(None);
        }
        if kept != previous {
            minav_core::files::write_json(path, &kept)?;
        }
        Ok(Some(kept))
    }

    /// Fits FQE for every checkpoint of a run trained with `train` on `ds` and writes the
    /// ranking to `out` (`minav_rl::select_with_critic`), with a progress bar: goals relabelled
    /// and rewarded as in training, and for a run whose critic learned on pose features
    /// (`train.pose_critic`), FQE critics on the same pose features. `threads` is passed to
    /// [`minav_rl::checkpoint::load_agent`].
    ///
    /// # Errors
    ///
    /// If the samplers cannot be built (no valid goals, no poses for a pose critic) or FQE
    /// fails for a checkpoint.
    pub fn fit_ranking(
        ds: &minav_core::processed::ProcessedDataset,
        train: &minav_rl::TrainConfig,
        checkpoints: &[std::path::PathBuf],
        fqe: &minav_rl::FqeConfig,
        threads: Option<usize>,
        out: &Path,
    ) -> Result<minav_rl::Ranking> {
        let sampler = minav_rl::HindsightGoalSampler::new(train.hindsight)?;
        let batches = minav_rl::BatchSampler::new(ds, &sampler, train.reward)?;
        let pose_ds = train.pose_critic.map(|pc| minav_rl::train::pose_dataset(ds, &pc)).transpose()?;
        let critic_batches =
            pose_ds.as_ref().map(|p| minav_rl::train::critic_sampler(ds, p, &sampler, train)).transpose()?;
        let per_checkpoint = fqe.updates_per_checkpoint();
        let mut bar = crate::Progress::new("fqe", per_checkpoint * checkpoints.len() as u64);
        let ranking = minav_rl::select_with_critic(
            checkpoints,
            &mut |d| minav_rl::checkpoint::load_agent(d, threads),
            &batches,
            critic_batches.as_ref(),
            fqe,
            Some(out),
            &mut |k, t, _| bar.update(k as u64 * per_checkpoint + t),
        )?;
        bar.finish();
        Ok(ranking)
    }

    /// A checkpoint's evaluation kept on disk (`cached_evaluation`): what it was made of, and
    /// its episodes, with their driven paths or without.
    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct CachedEvaluation {
        schema: String,
        key: serde_json::Value,
        paths: bool,
        episodes: Vec<minav_robots::sim::eval::EpisodeReport>,
    }

    const CACHED_EVALUATION_SCHEMA: &str = "minav.cached-evaluation";

    /// The episodes `evaluate` returns, kept at `path` under `key` (everything the result
    /// depends on: the checkpoint's content, encoder, pairs, evaluation and world config) so that
    /// a run started again does not drive them again. A file at `path` with the same key is
    /// read instead of calling `evaluate` (if `with_paths`, only one kept with its driven
    /// paths); any other, or one that does not read, is replaced. Without `with_paths` the
    /// episodes are kept without their paths (a few KB instead of MB), and returned without.
    /// Returns the episodes and whether they were read from `path`.
    ///
    /// # Errors
    ///
    /// `evaluate`'s, and if the file cannot be written.
    pub fn cached_evaluation(
        path: &Path,
        key: &serde_json::Value,
        with_paths: bool,
        evaluate: impl FnOnce() -> Result<Vec<minav_robots::sim::eval::EpisodeReport>>,
    ) -> Result<(Vec<minav_robots::sim::eval::EpisodeReport>, bool)> {
        let kept = std::fs::read(path)
            .ok()
            .and_then(|b| serde_json::from_slice::<CachedEvaluation>(&b).ok())
            .filter(|c| c.schema == CACHED_EVALUATION_SCHEMA && c.key == *key && (c.paths || !with_paths));
        if let Some(c) = kept {
            return Ok((c.episodes, true));
        }
        let mut episodes = evaluate()?;
        if !with_paths {
            for e in &mut episodes {
                e.path = Vec::new();
            }
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let cached =
            CachedEvaluation { schema: CACHED_EVALUATION_SCHEMA.into(), key: key.clone(), paths: with_paths, episodes };
        minav_core::files::write_json(path, &cached)?;
        Ok((cached.episodes, false))
    }

    /// `inner` centred on the mean saved at `path` (an `encoder_mean.npy`).
    ///
    /// # Errors
    ///
    /// If the file cannot be read or its length is not the encoder's dimension.
    pub fn load_centered(inner: Box<dyn Encoder>, path: &Path) -> Result<Box<dyn Encoder>> {
        let mean: ndarray::Array1<f32> = read_npy(path, "a 1-D float32 .npy")?;
        if mean.len() != inner.dim() {
            bail!("{}: a mean of {} values, but the encoder gives d = {}", path.display(), mean.len(), inner.dim());
        }
        Ok(Box::new(CenteredEncoder::new(inner, mean.to_vec()).with_context(|| path.display().to_string())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_charts_draw_two_figures_and_refuse_a_missing_choice_or_nan() {
        use stages::{CheckpointRow, checkpoint_charts};
        let row =
            |steps, fqe_score, success_rate| CheckpointRow { steps, fqe_score, success_rate, false_arrival_rate: 0.1 };
        let rows = [row(4000, 0.41, 0.05), row(2000, 0.40, 0.02), row(6000, 0.39, 0.04)];
        let [over_steps, scatter] = checkpoint_charts(&rows, 0).unwrap();
        assert_eq!((over_steps.width(), over_steps.height()), figures::SIZE);
        assert_eq!((scatter.width(), scatter.height()), figures::SIZE);
        // The choice is drawn: marking another checkpoint gives another image, and the scatter
        // does not depend on it.
        let [other, same] = checkpoint_charts(&rows, 2).unwrap();
        assert!(other != over_steps && same == scatter);
        let e = checkpoint_charts(&rows, 3).unwrap_err().to_string();
        assert!(e.contains("row 3 of 3"), "{e}");
        let e = format!("{:#}", checkpoint_charts(&[row(2000, f64::NAN, 0.1)], 0).unwrap_err());
        assert!(e.contains("checkpoint") && e.contains("NaN"), "{e}");
    }

    #[test]
    fn a_kept_ranking_is_reused_for_the_same_checkpoints_and_settings_only() {
        use std::path::PathBuf;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ranking.json");
        // Two checkpoint directories per run, the same bytes in both runs.
        let ckpts = |run: &str| -> Vec<PathBuf> {
            [2000u64, 4000]
                .iter()
                .map(|s| {
                    let c = dir.path().join(format!("{run}/checkpoints/step-{s:07}"));
                    std::fs::create_dir_all(&c).unwrap();
                    std::fs::write(c.join("model.safetensors"), s.to_le_bytes()).unwrap();
                    c
                })
                .collect()
        };
        let config = minav_rl::FqeConfig::default();
        let ranked = |c: &PathBuf, score| minav_rl::Ranked {
            checkpoint: c.clone(),
            policy_steps: 0,
            score,
            scores: vec![score],
            final_loss: 0.0,
            checkpoint_sha256: Some(minav_core::files::sha256_of_dir(c).unwrap()),
        };
        let old = ckpts("old");
        let ranking = minav_rl::Ranking {
            schema: "minav.ranking".into(),
            config,
            privileged_critic: false,
            ranking: vec![ranked(&old[1], 0.5), ranked(&old[0], 0.4)],
        };
        // Nothing there yet, or not a ranking: fit.
        assert!(stages::kept_ranking(&path, &old, &config, false).unwrap().is_none());
        std::fs::write(&path, "{").unwrap();
        assert!(stages::kept_ranking(&path, &old, &config, false).unwrap().is_none());
        minav_core::files::write_json(&path, &ranking).unwrap();
        assert_eq!(stages::kept_ranking(&path, &old, &config, false).unwrap().as_ref(), Some(&ranking));
        // Other settings, another critic, another set of checkpoints: fit again.
        let other = minav_rl::FqeConfig { steps: config.steps + 1, ..config };
        assert!(stages::kept_ranking(&path, &old, &other, false).unwrap().is_none());
        assert!(stages::kept_ranking(&path, &old, &config, true).unwrap().is_none());
        assert!(stages::kept_ranking(&path, &old[..1], &config, false).unwrap().is_none());
        // A moved run: the same ranking at the new paths, written back.
        let new = ckpts("new");
        let moved = stages::kept_ranking(&path, &new, &config, false).unwrap().unwrap();
        assert_eq!(moved.ranking.iter().map(|r| &r.checkpoint).collect::<Vec<_>>(), [&new[1], &new[0]]);
        assert_eq!(moved.ranking.iter().map(|r| r.score).collect::<Vec<_>>(), [0.5, 0.4]);
        let on_disk: minav_rl::Ranking = minav_core::files::read_json(&path).unwrap();
        assert_eq!(on_disk, moved);
        // A checkpoint rewritten under its name, or a ranking that kept no contents: fit again.
        std::fs::write(new[0].join("model.safetensors"), b"other").unwrap();
        assert!(stages::kept_ranking(&path, &new, &config, false).unwrap().is_none());
        let mut unkept = ranking.clone();
        unkept.ranking[0].checkpoint_sha256 = None;
        minav_core::files::write_json(&path, &unkept).unwrap();
        assert!(stages::kept_ranking(&path, &old, &config, false).unwrap().is_none());
    }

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
            source: serde_json::Value::Null,
            config: serde_json::Value::Null,
        };
        std::fs::write(dir.join("meta.json"), serde_json::to_vec(&meta).unwrap()).unwrap();
    }

    #[test]
    fn policies_are_evaluated_in_the_world_their_data_was_recorded_in() {
        let dir = tempfile::tempdir().unwrap();
        fake_dataset(dir.path(), "pixel", 3);
        let mut meta = stages::processed_meta(dir.path()).unwrap();
        meta.source = serde_json::json!({"robot": "sim:standard", "seed": 7});
        assert_eq!(stages::sim_world(&meta, None, None).unwrap(), ("standard".into(), 7));
        assert_eq!(stages::sim_world(&meta, Some("complex"), Some(2)).unwrap(), ("complex".into(), 2));
        assert_eq!(stages::sim_world(&meta, None, Some(0)).unwrap(), ("standard".into(), 0));
        // A robot's dataset: the world must be named.
        meta.source = serde_json::json!({"robot": "go2", "seed": 7});
        let e = stages::sim_world(&meta, None, None).unwrap_err().to_string();
        assert!(e.contains("go2") && e.contains("--layout") && e.contains("--world-seed"), "{e}");
        let e = stages::sim_world(&meta, Some("simple"), None).unwrap_err().to_string();
        assert!(e.contains("--world-seed") && !e.contains("--layout"), "{e}");
        assert_eq!(stages::sim_world(&meta, Some("simple"), Some(1)).unwrap(), ("simple".into(), 1));
        meta.source = serde_json::Value::Null;
        assert!(stages::sim_world(&meta, None, None).unwrap_err().to_string().contains("unknown robot"));
    }

    #[test]
    fn the_dataset_encoder_must_be_the_one_the_dataset_was_made_with() {
        let dir = tempfile::tempdir().unwrap();
        let (enc, _) = encoder_args(&["--encoder", "pixel"]).build().unwrap();
        fake_dataset(dir.path(), &enc.identity(), enc.dim());
        let (got, meta) =
            stages::dataset_encoder(&encoder_args(&["--encoder", "pixel", "--pixel-grid", "8x8"]), dir.path()).unwrap();
        assert_eq!((got.identity(), got.dim()), (meta.encoder.clone(), 192));
        // Another grid: a clear error naming both encoders.
        let e = format!(
            "{:#}",
            stages::dataset_encoder(&encoder_args(&["--encoder", "pixel", "--pixel-grid", "16x16"]), dir.path())
                .err()
                .unwrap()
        );
        assert!(e.contains("pixel-8x8-rgb") && e.contains("pixel-16x16-rgb") && e.contains("d = 768"), "{e}");
        assert!(e.contains("(--encoder pixel --pixel-grid 8x8)"), "the hint names the flags: {e}");
        // No --encoder: the dataset's own weight-free encoder.
        let (got, _) = stages::dataset_encoder(&encoder_args(&[]), dir.path()).unwrap();
        assert_eq!(got.identity(), "pixel-8x8-rgb");
        let other = tempfile::tempdir().unwrap();
        fake_dataset(other.path(), "hist-2x8x1-b2", 32);
        let (got, _) = stages::dataset_encoder(&encoder_args(&[]), other.path()).unwrap();
        assert_eq!((got.identity(), got.dim()), ("hist-2x8x1-b2".to_string(), 32));
        let e = format!(
            "{:#}",
            stages::dataset_encoder(&encoder_args(&["--encoder", "pixel"]), other.path()).err().unwrap()
        );
        assert!(e.contains("(--encoder histogram --histogram 2x8x1 --histogram-bands 2)"), "{e}");
        // One that needs weights is not guessed: the default encoder mismatches, by name.
        fake_dataset(other.path(), "dinov3-vits16", 384);
        let e = format!("{:#}", stages::dataset_encoder(&encoder_args(&[]), other.path()).err().unwrap());
        assert!(e.contains("dinov3-vits16") && e.contains("hist-4x16x3"), "{e}");
        // A saved mean centres the encoder; one of the wrong length is refused.
        let mean = ndarray::Array1::<f32>::from_elem(192, 0.01);
        {
            use ndarray_npy::WriteNpyExt;
            mean.write_npy(std::fs::File::create(dir.path().join(stages::ENCODER_MEAN)).unwrap()).unwrap();
        }
        let e = format!(
            "{:#}",
            stages::dataset_encoder(&encoder_args(&["--encoder", "pixel", "--pixel-grid", "8x8"]), dir.path())
                .err()
                .unwrap()
        );
        assert!(e.contains("centered-"), "the identity now names the centring, so the plain one mismatches: {e}");
        assert_eq!(
            stages::encoder_flags("centered-4f41-hist-4x16x3").as_deref(),
            Some("--encoder histogram --histogram 4x16x3")
        );
        assert_eq!(
            stages::encoder_flags("whitened32-a4ba-pixel-8x8-rgb").as_deref(),
            Some("--encoder pixel --pixel-grid 8x8")
        );
        assert_eq!(stages::encoder_flags("pixel-16x4-rgb").as_deref(), Some("--encoder pixel --pixel-grid 4x16"));
        assert_eq!(stages::encoder_flags("dinov3-vits16"), None);
        assert_eq!(
            stages::encoder_flags("centered-4f41-hist-4x16x3-b2").as_deref(),
            Some("--encoder histogram --histogram 4x16x3 --histogram-bands 2")
        );
        let e = format!(
            "{:#}",
            stages::load_centered(
                encoder_args(&["--encoder", "pixel", "--pixel-grid", "16x16"]).build().unwrap().0,
                &dir.path().join(stages::ENCODER_MEAN),
            )
            .err()
            .unwrap()
        );
        assert!(e.contains("192 values") && e.contains("d = 768"), "{e}");
    }

    /// A short simulator recording with 32x32 frames.
    fn tiny_recording(dir: &std::path::Path) {
        use minav_core::Robot;
        use rand::SeedableRng;
        let camera = minav_robots::sim::CameraConfig { width: 32, height: 32, ..Default::default() };
        let mut robot =
            minav_robots::sim::SimRobot::new(minav_robots::sim::SimConfig { camera, ..Default::default() }).unwrap();
        let mut noise = minav_noise::NoiseKind::PinkUniform.build(minav_noise::DimRange::unit(3), 100).unwrap();
        let meta = minav_core::recording::RecordingMeta::new(robot.name(), noise.name(), 5.0, robot.limits());
        let mut w = minav_core::recording::RecordingWriter::create(dir, &meta).unwrap();
        let cfg = minav_core::loops::CollectConfig { total_steps: 200, steps_per_episode: 100, ..Default::default() };
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        minav_core::loops::collect(&mut robot, &mut *noise, &mut w, &cfg, &mut rng, &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
        .unwrap();
        w.finish().unwrap();
    }

    #[test]
    fn a_fitted_encoder_is_saved_once_and_reloaded_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let (rec, processed) = (dir.path().join("rec"), dir.path().join("processed"));
        tiny_recording(&rec);
        let pixels = || encoder_args(&["--encoder", "pixel", "--pixel-grid", "8x8"]).build().unwrap().0;
        let whiten = Some(minav_encoders::WhiteningConfig { components: 16, eps_rel: 0.1 });
        let fitted = stages::fitted_encoder(pixels(), &rec, &processed, 50, whiten).unwrap();
        assert_eq!(fitted.dim(), 16);
        assert!(processed.join(stages::ENCODER_PROJECTION).exists());
        // Fitted again: the saved fit is reused, not refitted on other frames.
        let again = stages::fitted_encoder(pixels(), &rec, &processed, 7, whiten).unwrap();
        assert_eq!(again.identity(), fitted.identity());
        assert_eq!(stages::load_fitted(pixels(), &processed).unwrap().identity(), fitted.identity());
        // Asking for another component count over the saved fit is refused too.
        let eight = Some(minav_encoders::WhiteningConfig { components: 8, eps_rel: 0.1 });
        let e = format!("{:#}", stages::fitted_encoder(pixels(), &rec, &processed, 50, eight).err().unwrap());
        assert!(e.contains("onto 16 components") && e.contains("asks for 8"), "{e}");
        // Asking for a centred-only encoder over a whitened fit is refused, with the reason.
        let e = format!("{:#}", stages::fitted_encoder(pixels(), &rec, &processed, 50, None).err().unwrap());
        assert!(e.contains("with whitening") && e.contains("without"), "{e}");
        // Centred only, elsewhere.
        let other = dir.path().join("centred");
        let c = stages::fitted_encoder(pixels(), &rec, &other, 50, None).unwrap();
        assert_eq!(c.dim(), 192);
        assert!(c.identity().starts_with("centered-") && !other.join(stages::ENCODER_PROJECTION).exists());
        // Coverage of the same recording: entropies in (0, 1].
        let cov = stages::coverage(&rec, (10.0, 10.0), 2.0).unwrap();
        for h in [cov.state, cov.action, cov.joint] {
            assert!(h.normalized > 0.0 && h.normalized <= 1.0 && h.samples == 200, "{h:?}");
        }
        // 200 samples over 1,000 action bins or more: each entropy is printed with its limit.
        let line = cov.summary();
        for (name, h) in [("state", cov.state), ("action", cov.action), ("joint", cov.joint)] {
            let limit = format!("{name} {:.3} (at most {:.3}: 200 samples over", h.normalized, h.sample_limit());
            assert!(h.sample_limit() < 1.0 && line.contains(&limit), "{line}");
        }
        assert!(line.starts_with("state "), "{line}");
        assert_eq!(cov.bins(), "x, y at 2 bins/m, yaw 12 bins; actions 10 bins each");
    }

    #[test]
    fn missing_datasets_rankings_and_bad_options_are_one_line_errors() {
        let dir = tempfile::tempdir().unwrap();
        let e = format!("{:#}", stages::processed_meta(&dir.path().join("nope")).unwrap_err());
        assert!(e.contains("is ") && e.contains("nope") && e.contains("processed dataset"), "{e}");
        let e = format!("{:#}", stages::best_checkpoint(dir.path()).unwrap_err());
        assert!(e.contains("ranking.json") && e.contains("select"), "{e}");
        std::fs::write(dir.path().join("ranking.json"), b"{ not json").unwrap();
        let e = format!("{:#}", stages::best_checkpoint(dir.path()).unwrap_err());
        assert!(e.contains("not a ranking"), "{e}");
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

    fn episodes(n: usize) -> Vec<minav_robots::sim::eval::EpisodeReport> {
        use minav_core::Pose2;
        use minav_robots::sim::eval::{Ending, EpisodeReport, EvalPair};
        (0..n)
            .map(|i| EpisodeReport {
                pair: EvalPair {
                    start: Pose2::new(1.0, i as f64, 0.5),
                    goal: Pose2::new(2.0, 0.1, -0.25),
                    shortest_path_m: 1.0 + i as f64 / 3.0,
                },
                ending: if i % 2 == 0 { Ending::Success } else { Ending::Wandered },
                outcome: minav_core::metrics::EpisodeOutcome {
                    success: i % 2 == 0,
                    declared_arrival: i % 2 == 0,
                    time_s: 60.0 / (i + 1) as f64,
                    shortest_time_s: 1.0 / 3.0,
                },
                steps: 7 * i as u32,
                final_distance_m: 0.1 * i as f64,
                final_similarity: 0.8 + i as f32 / 7.0,
                path: (0..5).map(|k| Pose2::new(k as f64 / 3.0, 0.2, 0.1)).collect(),
            })
            .collect()
    }

    /// A kept evaluation is read back exactly, for the same key only; one kept without paths
    /// does not stand for one asked with them; a damaged file is driven again.
    #[test]
    fn evaluations_are_kept_under_their_key() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evaluations/step-1.json");
        let key = serde_json::json!({"checkpoint": "aa", "eval": {"episodes": 3}});
        let calls = std::cell::Cell::new(0);
        let drive = || {
            calls.set(calls.get() + 1);
            Ok(episodes(3))
        };
        let (first, kept) = stages::cached_evaluation(&path, &key, true, drive).unwrap();
        assert_eq!((first, kept, calls.get()), (episodes(3), false, 1));
        let (again, kept) = stages::cached_evaluation(&path, &key, true, drive).unwrap();
        assert_eq!((again, kept, calls.get()), (episodes(3), true, 1), "floats round-trip exactly");
        // Kept with paths, it also stands for a request without.
        assert!(stages::cached_evaluation(&path, &key, false, drive).unwrap().1);

        let other = serde_json::json!({"checkpoint": "ab", "eval": {"episodes": 3}});
        let (_, kept) = stages::cached_evaluation(&path, &other, false, drive).unwrap();
        assert_eq!((kept, calls.get()), (false, 2));
        let (short, kept) = stages::cached_evaluation(&path, &other, false, drive).unwrap();
        assert!(kept && short.iter().all(|e| e.path.is_empty()), "kept without paths");
        assert_eq!(short.len(), 3);
        let (full, kept) = stages::cached_evaluation(&path, &other, true, drive).unwrap();
        assert_eq!((full, kept, calls.get()), (episodes(3), false, 3), "paths asked: driven again");

        std::fs::write(&path, b"{\"schema\": \"minav.cached-evaluation\", \"key\":").unwrap();
        let (_, kept) = stages::cached_evaluation(&path, &other, true, drive).unwrap();
        assert_eq!((kept, calls.get()), (false, 4));
        // The evaluation's error is passed on, and nothing is kept.
        let failing = dir.path().join("failing.json");
        let err = stages::cached_evaluation(&failing, &key, true, || anyhow::bail!("simulator gone")).unwrap_err();
        assert!(err.to_string().contains("simulator gone") && !failing.exists());
    }
}
