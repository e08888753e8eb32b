//! The built-in maze simulator: a [`Robot`] that needs no hardware, GPU or weights.
//!
//! A 2D grid world from an ASCII [`Layout`] (built-in `simple`, `standard`, `complex`, or a
//! file), a disc robot with holonomic body-frame (vx, vy, wz) commands that slides along walls
//! and never enters them, a ray-cast first-person RGB camera with a distinct procedural texture
//! on every wall face, a ray-cast planar LiDAR, odometry (ground truth plus optional drift), the
//! ground-truth pose, and shortest collision-free path lengths for the best possible time T*.
//!
//! Time is simulated: [`Robot::wait_until`] steps the physics at the command rate through the
//! [`CommandStreamer`], as fast as the CPU allows. The same config and seed give bit-identical
//! observations and poses.
//!
//! ```
//! use minav_core::{Action, Robot};
//! use minav_robots::sim::{SimConfig, SimRobot};
//!
//! let mut sim = SimRobot::new(SimConfig { layout: "simple".into(), seed: 3, ..SimConfig::default() })?;
//! let start = sim.true_pose();
//! sim.command(Action::new(1.0, 0.0, 0.0)?)?;
//! let t = sim.now_s();
//! sim.wait_until(t + 1.0)?; // one simulated second, no sleeping
//! let obs = sim.observe()?;
//! assert_eq!((obs.frame.width(), obs.frame.height()), (224, 224));
//! assert!(sim.true_pose().distance(&start) > 0.1);
//! # Ok::<(), minav_core::Error>(())
//! ```

pub mod coverage;
pub mod eval;
pub mod generate;
pub mod geometry;
pub mod layout;
pub mod odometry;
pub mod path;
pub mod render;

use minav_core::{Action, Error, Observation, Pose2, Result, RgbImage, Robot, Scan, VelocityLimits};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

pub use geometry::{Face, Grid, Hit};
pub use layout::{Layout, LayoutError};
pub use odometry::{Odometer, OdometryModel};
pub use path::PathPlanner;
pub use render::{CameraConfig, Renderer};

use crate::streamer::{CommandStreamer, StreamerConfig};

/// The simulated LiDAR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    /// Rays over 360 degrees, the first straight ahead, counter-clockwise. Default 180.
    pub rays: u32,
    /// Maximum range, metres; beyond it a ray reads infinity. Default 8.
    pub max_range_m: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self { rays: 180, max_range_m: 8.0 }
    }
}

/// Configuration of [`SimRobot`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// A built-in layout name (`simple`, `standard`, `complex`), a generated one
    /// (`random:rooms:SEED`, `random:maze:SEED`, optionally `:ROWSxCOLS`; [`generate`]) or a layout
    /// file. Default `simple`.
    pub layout: String,
    /// Cell size, metres. Default 1.
    pub cell_m: f64,
    /// Robot radius, metres. Default 0.2.
    pub radius_m: f64,
    /// Velocity limits. Default 0.5 m/s, 0.5 m/s, 1.0 rad/s.
    pub limits: VelocityLimits,
    /// The camera.
    pub camera: CameraConfig,
    /// The LiDAR.
    pub lidar: LidarConfig,
    /// Action and command rates and smoothing (physics steps at the command rate).
    pub streamer: StreamerConfig,
    /// Relative standard deviation of the executed velocity per physics step. Default 0.
    pub actuation_noise: f64,
    /// Relative standard deviation of odometry's displacement per physics step. Default 0
    /// (odometry equals ground truth).
    pub odometry_drift: f64,
    /// How odometry errs over a run: scale errors, heading bias and walk, slip at walls
    /// ([`OdometryModel`]; presets `exact`, `go2`, `limo`, `harsh`). Default exact (left out of
    /// files).
    #[serde(skip_serializing_if = "OdometryModel::is_exact")]
    pub odometry: OdometryModel,
    /// The start pose; default the centre of the layout's `S` cell (or its first free cell),
    /// facing east.
    pub start: Option<Pose2>,
    /// Seed of every random thing (noise, lighting, textures). Default 0.
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            layout: "simple".into(),
            cell_m: 1.0,
            radius_m: 0.2,
            limits: VelocityLimits::default(),
            camera: CameraConfig::default(),
            lidar: LidarConfig::default(),
            streamer: StreamerConfig::default(),
            actuation_noise: 0.0,
            odometry_drift: 0.0,
            odometry: OdometryModel::exact(),
            start: None,
            seed: 0,
        }
    }
}

impl SimConfig {
    /// Checks every field except the layout (checked when it is parsed).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(Error::config("cell_m", self.cell_m, "must be finite and > 0"));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0 && self.radius_m < 0.5 * self.cell_m) {
            return Err(Error::config("radius_m", self.radius_m, "must be > 0 and below half a cell"));
        }
        self.limits.validate()?;
        let c = &self.camera;
        if c.width == 0 || c.height == 0 || c.width > 4096 || c.height > 4096 {
            return Err(Error::config("camera.width/height", (c.width, c.height), "must be in 1..=4096"));
        }
        if !(c.hfov_deg > 1.0 && c.hfov_deg < 179.0) {
            return Err(Error::config("camera.hfov_deg", c.hfov_deg, "must be in (1, 179)"));
        }
        if !(c.height_m.is_finite() && c.height_m > 0.0) {
            return Err(Error::config("camera.height_m", c.height_m, "must be finite and > 0"));
        }
        if !(c.lighting_noise.is_finite() && c.lighting_noise >= 0.0) {
            return Err(Error::config("camera.lighting_noise", c.lighting_noise, "must be finite and >= 0"));
        }
        if self.lidar.rays == 0 {
            return Err(Error::config("lidar.rays", self.lidar.rays, "must be >= 1"));
        }
        if !(self.lidar.max_range_m.is_finite() && self.lidar.max_range_m > 0.0) {
            return Err(Error::config("lidar.max_range_m", self.lidar.max_range_m, "must be finite and > 0"));
        }
        self.streamer.validate()?;
        for (field, v) in [("actuation_noise", self.actuation_noise), ("odometry_drift", self.odometry_drift)] {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(Error::config(field, v, "must be in [0, 1)"));
            }
        }
        self.odometry.validate()
    }
}

/// The simulated robot.
#[derive(Debug)]
pub struct SimRobot {
    config: SimConfig,
    grid: Grid,
    renderer: Renderer,
    planner: PathPlanner,
    pose: Pose2,
    odometer: Odometer,
    t: f64,
    streamer: CommandStreamer,
    rng: rand::rngs::ChaCha8Rng,
    frame: RgbImage,
}

impl SimRobot {
    /// A simulator from a config; the layout is read from `config.layout`.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a bad field, an unknown or malformed layout (naming its line
    /// and column), or a start pose inside a wall.
    pub fn new(config: SimConfig) -> Result<Self> {
        let layout = Layout::builtin_or_file(&config.layout)?;
        Self::with_layout(layout, config)
    }

    /// A simulator over an already parsed layout (`config.layout` is ignored).
    ///
    /// # Errors
    ///
    /// As [`SimRobot::new`].
    pub fn with_layout(layout: Layout, mut config: SimConfig) -> Result<Self> {
        config.validate()?;
        config.layout = layout.name().to_string();
        let grid = Grid::new(layout, config.cell_m);
        let renderer = Renderer::new(&grid, config.camera, render::mix64(config.seed ^ 0x5EED_7E47));
        let planner = PathPlanner::new(&grid, config.radius_m, config.cell_m / 20.0);
        let start = match config.start {
            Some(p) => p,
            None => {
                let (r, c) = grid.layout().start().unwrap_or_else(|| grid.layout().free_cells()[0]);
                let (x, y) = grid.cell_center(r, c);
                Pose2::new(x, y, 0.0)
            }
        };
        if !start.is_finite() || grid.disc_collides(start.x, start.y, config.radius_m) {
            return Err(Error::config(
                "start",
                start,
                "the start pose must be finite and leave the robot's disc clear of walls",
            ));
        }
        let streamer = CommandStreamer::new(config.streamer)?;
        let rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed);
        let frame = RgbImage::filled(config.camera.width, config.camera.height, [0, 0, 0])?;
        // The odometry's own draws, so that an exact odometer leaves every other draw as it was.
        let odometer = Odometer::new(config.odometry, start, render::mix64(config.seed ^ 0x0D0_3E7E));
        Ok(Self { config, grid, renderer, planner, pose: start, odometer, t: 0.0, streamer, rng, frame })
    }

    /// The configuration (with `layout` set to the parsed layout's name).
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The world geometry.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The ground-truth pose.
    pub fn true_pose(&self) -> Pose2 {
        self.pose
    }

    /// The odometry pose (ground truth plus drift).
    pub fn odometry(&self) -> Pose2 {
        self.odometer.pose()
    }

    /// Whether the odometry drifts from the truth (an odometry model or per-step drift is
    /// set); observations then carry the true pose beside it.
    pub fn odometry_drifts(&self) -> bool {
        !self.config.odometry.is_exact() || self.config.odometry_drift > 0.0
    }

    /// This run's odometer (its drawn errors).
    pub fn odometer(&self) -> &Odometer {
        &self.odometer
    }

    /// Teleports the robot (odometry too) and stops it.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if the disc would overlap a wall.
    pub fn set_pose(&mut self, pose: Pose2) -> Result<()> {
        if !pose.is_finite() || self.grid.disc_collides(pose.x, pose.y, self.config.radius_m) {
            return Err(Error::config("pose", pose, "the robot's disc must be clear of walls"));
        }
        self.pose = pose;
        self.odometer.reset(pose);
        self.streamer.stop();
        Ok(())
    }

    /// A uniformly random pose whose disc keeps `margin_m` beyond its radius from every wall.
    pub fn random_free_pose(&self, rng: &mut dyn rand::Rng, margin_m: f64) -> Pose2 {
        let cells = self.grid.layout().free_cells();
        let s = self.config.cell_m;
        loop {
            let (r, c) = cells[rng.random_range(0..cells.len())];
            let (cx, cy) = self.grid.cell_center(r, c);
            let x = cx + (rng.random::<f64>() - 0.5) * s;
            let y = cy + (rng.random::<f64>() - 0.5) * s;
            if !self.grid.disc_collides(x, y, self.config.radius_m + margin_m) {
                let yaw = (rng.random::<f64>() * 2.0 - 1.0) * std::f64::consts::PI;
                return Pose2::new(x, y, yaw);
            }
        }
    }

    /// The camera image at any pose, without lighting noise (for goal images).
    pub fn render(&self, pose: &Pose2) -> RgbImage {
        let mut img =
            RgbImage::filled(self.config.camera.width, self.config.camera.height, [0, 0, 0]).expect("validated size");
        self.renderer.render_into(&self.grid, pose, 1.0, &mut img);
        img
    }

    /// Renders into an existing image (no allocation when the size matches).
    pub fn render_into(&self, pose: &Pose2, out: &mut RgbImage) {
        self.renderer.render_into(&self.grid, pose, 1.0, out);
    }

    /// The LiDAR scan at any pose.
    pub fn scan_at(&self, pose: &Pose2) -> Scan {
        let n = self.config.lidar.rays as usize;
        let inc = std::f64::consts::TAU / n as f64;
        let max = self.config.lidar.max_range_m;
        let ranges_m = (0..n)
            .map(|i| match self.grid.raycast(pose.x, pose.y, pose.yaw + i as f64 * inc, max) {
                Some(h) if h.distance <= max => h.distance as f32,
                _ => f32::INFINITY,
            })
            .collect();
        Scan { angle_min_rad: 0.0, angle_increment_rad: inc as f32, ranges_m }
    }

    /// The shortest collision-free path length between two positions, metres (`None` if either
    /// is blocked or they are not connected).
    pub fn shortest_path_m(&self, from: &Pose2, to: &Pose2) -> Option<f64> {
        self.planner.length(&self.grid, (from.x, from.y), (to.x, to.y))
    }

    /// The shortest path as a polyline of positions.
    pub fn shortest_path(&self, from: &Pose2, to: &Pose2) -> Option<Vec<(f64, f64)>> {
        self.planner.path(&self.grid, (from.x, from.y), (to.x, to.y))
    }

    /// T*: the shortest path length divided by the top planar speed, seconds.
    pub fn shortest_time_s(&self, from: &Pose2, to: &Pose2) -> Option<f64> {
        self.shortest_path_m(from, to).map(|l| l / self.config.limits.top_speed_mps())
    }

    /// One physics step of `dt` seconds with normalised command `cmd`.
    fn physics_step(&mut self, cmd: [f64; 3], dt: f64) {
        let l = self.config.limits;
        let mut v = [cmd[0] * l.vx_mps, cmd[1] * l.vy_mps, cmd[2] * l.wz_radps];
        if self.config.actuation_noise > 0.0 {
            for vi in &mut v {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                *vi *= 1.0 + self.config.actuation_noise * z;
            }
        }
        let mid = self.pose.yaw + 0.5 * v[2] * dt;
        let (s, c) = mid.sin_cos();
        let (dx, dy) = ((v[0] * c - v[1] * s) * dt, (v[0] * s + v[1] * c) * dt);
        let (nx, ny) = self.grid.move_disc((self.pose.x, self.pose.y), (dx, dy), self.config.radius_m);
        let (mx, my) = (nx - self.pose.x, ny - self.pose.y);
        let dyaw = v[2] * dt;
        // Odometry: the true body-frame displacement, scaled by drift noise, integrated on its own heading.
        let (bx, by) = (mx * c + my * s, -mx * s + my * c);
        let mut d = [bx, by, dyaw];
        if self.config.odometry_drift > 0.0 {
            for di in &mut d {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                *di *= 1.0 + self.config.odometry_drift * z;
            }
        }
        // What a wall stopped of the commanded move, in the body frame (for slip).
        let (ux, uy) = (dx - mx, dy - my);
        self.odometer.step(d, [ux * c + uy * s, -ux * s + uy * c], dt);
        self.pose = Pose2::new(nx, ny, self.pose.yaw + dyaw);
    }
}

impl Robot for SimRobot {
    fn observe(&mut self) -> Result<Observation> {
        let gain = if self.config.camera.lighting_noise > 0.0 {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            (1.0 + self.config.camera.lighting_noise * z).max(0.05)
        } else {
            1.0
        };
        self.renderer.render_into(&self.grid, &self.pose, gain, &mut self.frame);
        let scan = self.scan_at(&self.pose);
        Ok(Observation {
            pose: Some(self.odometer.pose()),
            // The truth beside drifting odometry, for measuring its error.
            true_pose: self.odometry_drifts().then_some(self.pose),
            nearest_obstacle_m: Some(scan.nearest()),
            scan: Some(scan),
            ..Observation::new(self.t, self.frame.clone())
        })
    }

    fn command(&mut self, action: Action) -> Result<Action> {
        self.streamer.set_target(action, self.t);
        Ok(action)
    }

    fn stop(&mut self) -> Result<()> {
        self.streamer.stop();
        Ok(())
    }

    fn limits(&self) -> VelocityLimits {
        self.config.limits
    }

    fn now_s(&self) -> f64 {
        self.t
    }

    /// Steps the physics at the command rate until `t_s` (the last step is shortened to land on it).
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        if !t_s.is_finite() {
            return Err(Error::config("t_s", t_s, "wait_until needs a finite time"));
        }
        let period = self.config.streamer.command_period_s();
        while self.t < t_s - 1e-12 {
            let dt = period.min(t_s - self.t);
            let cmd = self.streamer.step(self.t);
            self.physics_step(cmd, dt);
            self.t += dt;
        }
        Ok(())
    }

    fn name(&self) -> String {
        format!("sim:{}", self.config.layout)
    }
}
