//! The safety layer every command passes through, for any [`Robot`].
//!
//! - Commands are checked: NaN and infinities are rejected (the robot is stopped and an error
//!   returned), finite values are clamped to [-1, 1] ([`SafetyLayer::command_raw`]).
//! - Translation towards an obstacle nearer than `stop_distance_m` is stopped at once (a hard
//!   [`Robot::stop`], then the rotation-only command), while rotation and motion away stay
//!   allowed ([`safe_action`]). With a range [`Scan`], "towards" means the rays within
//!   `sector_half_width_deg` of the direction of travel, and a direction no ray covers counts
//!   as blocked; with only a nearest distance, every translation except straight backwards is
//!   stopped; with no range at all, every translation is stopped, unless the config says
//!   `drive_without_ranges` (a robot on a stand).
//! - Optionally (`slide_distance_m > 0`), translation pointing at a nearby wall is first steered
//!   along and away from it ([`slide_action`]), so a policy that heads for a goal behind a wall
//!   slides around it instead of standing at it. The stop still applies to the steered command.
//! - A watchdog commands a stop when no command has arrived for `watchdog_timeout_s` of the
//!   robot's clock.
//! - Dropping the layer stops the robot.
//!
//! The layer checks each action against the latest observation, at the action rate. A hardware
//! driver checks every command it streams (at the command rate) once more against its freshest
//! ranges with a [`CommandGuard`], which also stops translation on a range reading older than
//! the sensor's age limit. [`stop_distance_for`] sizes the stop distance from a robot's
//! footprint, top speed and braking.

use minav_core::{Action, Error, Observation, Result, Robot, Scan, VelocityLimits};
use serde::{Deserialize, Serialize};

/// The safety layer's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Translation towards an obstacle nearer than this (from the robot's centre) is stopped.
    /// Default 0.35 m.
    pub stop_distance_m: f32,
    /// Half-width of the sector around the direction of travel that counts as "towards".
    /// Default 60 degrees.
    pub sector_half_width_deg: f32,
    /// With no command for this long (robot clock), the robot is stopped. Default 0.5 s.
    pub watchdog_timeout_s: f64,
    /// Steer translation off the nearest obstacle when it is nearer than this and the
    /// translation points within the sector at it ([`slide_action`]); 0 turns it off. Needs a
    /// range [`Scan`] and sideways motion (`vy_mps > 0`). Default 0 (off: the method's plain
    /// stop); 0.40 m (the stop distance plus 5 cm) is what `docs/results.md` measured.
    pub slide_distance_m: f32,
    /// Let translation through when the robot reports no obstacle range at all. Nothing then
    /// stops the robot before an obstacle: only for a robot on a stand. Default false (no range,
    /// no translation).
    pub drive_without_ranges: bool,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stop_distance_m: 0.35,
            sector_half_width_deg: 60.0,
            watchdog_timeout_s: 0.5,
            slide_distance_m: 0.0,
            drive_without_ranges: false,
        }
    }
}

/// The stop distance, measured from where the ranges are measured, that halts a robot before
/// its body touches an obstacle: the distance from the range sensor to the body's edge in the
/// direction of travel (`edge_m`), what the robot covers at `top_speed_mps` before a stop
/// takes effect (`reaction_s`: the age limit of a range reading plus a command period), its
/// braking distance at `braking_mps2`, and `margin_m`.
pub fn stop_distance_for(edge_m: f64, top_speed_mps: f64, reaction_s: f64, braking_mps2: f64, margin_m: f64) -> f32 {
    let braking = if braking_mps2 > 0.0 { top_speed_mps * top_speed_mps / (2.0 * braking_mps2) } else { f64::INFINITY };
    (edge_m + top_speed_mps * reaction_s + braking + margin_m) as f32
}

impl SafetyConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(self.stop_distance_m.is_finite() && self.stop_distance_m >= 0.0) {
            return Err(Error::config("stop_distance_m", self.stop_distance_m, "must be finite and >= 0"));
        }
        if !(self.sector_half_width_deg > 0.0 && self.sector_half_width_deg <= 180.0) {
            return Err(Error::config("sector_half_width_deg", self.sector_half_width_deg, "must be in (0, 180]"));
        }
        if !(self.slide_distance_m.is_finite() && self.slide_distance_m >= 0.0) {
            return Err(Error::config("slide_distance_m", self.slide_distance_m, "must be finite and >= 0"));
        }
        if !(self.watchdog_timeout_s.is_finite() && self.watchdog_timeout_s > 0.0) {
            return Err(Error::config("watchdog_timeout_s", self.watchdog_timeout_s, "must be finite and > 0"));
        }
        Ok(())
    }
}

/// The action steered off walls: when the nearest obstacle of `scan` is nearer than
/// `config.slide_distance_m` and the translation points within the sector at it (the cosine
/// between them above cos(sector half-width)), the part of the translation towards it is
/// dropped and a push away from it added (cos(sector half-width) of the speed), so the robot
/// slides along the wall instead of standing at it. Rotation is kept. Unchanged when sliding is
/// off, without a scan, or for a robot that cannot move sideways.
pub fn slide_action(action: Action, scan: Option<&Scan>, limits: &VelocityLimits, config: &SafetyConfig) -> Action {
    let Some(scan) = scan else { return action };
    if config.slide_distance_m <= 0.0 || limits.vy_mps <= 0.0 || limits.vx_mps <= 0.0 {
        return action;
    }
    let [vx, vy, _] = action.to_velocity(limits);
    let speed = vx.hypot(vy);
    let nearest = scan.ranges_m.iter().enumerate().filter(|(_, r)| !r.is_nan()).min_by(|a, b| a.1.total_cmp(b.1));
    let Some((i, &r)) = nearest else { return action };
    if speed == 0.0 || r >= config.slide_distance_m {
        return action;
    }
    let bearing = f64::from(scan.angle(i));
    let (ox, oy) = (bearing.cos(), bearing.sin());
    let toward = (vx * ox + vy * oy) / speed;
    let sector_cos = f64::from(config.sector_half_width_deg).to_radians().cos();
    if toward <= sector_cos {
        return action;
    }
    let k = toward + sector_cos;
    let (sx, sy) = (vx - k * speed * ox, vy - k * speed * oy);
    Action::clamped((sx / limits.vx_mps) as f32, (sy / limits.vy_mps) as f32, action.wz())
        .expect("finite components stay valid once clamped")
}

/// The action the layer lets through, given what the robot last saw: the translation steered
/// off walls when sliding is on ([`slide_action`]), then translation towards an obstacle nearer
/// than the stop distance zeroed; rotation is kept.
pub fn safe_action(
    action: Action,
    scan: Option<&Scan>,
    nearest_m: Option<f32>,
    limits: &VelocityLimits,
    config: &SafetyConfig,
) -> Action {
    let action = slide_action(action, scan, limits, config);
    let [vx, vy, wz] = action.to_velocity(limits);
    if vx == 0.0 && vy == 0.0 {
        return action;
    }
    let blocked = match (scan, nearest_m) {
        (Some(scan), _) => {
            let (bearing, half) = (vy.atan2(vx) as f32, config.sector_half_width_deg.to_radians());
            !scan.covers(bearing, half) || scan.nearest_within(bearing, half) < config.stop_distance_m
        }
        (None, Some(d)) => d < config.stop_distance_m && !(vx < 0.0 && vy == 0.0),
        (None, None) => !config.drive_without_ranges,
    };
    let _ = wz;
    if blocked { Action::new(0.0, 0.0, action.wz()).expect("zero translation keeps a valid yaw rate") } else { action }
}

/// The check a hardware driver makes on every command it streams, at the command rate: the
/// command (normalised units) goes through [`safe_action`] against the freshest range reading,
/// and a reading older than `max_range_age_s` (or none) stops translation like an obstacle
/// does, unless the robot has no range sensor and the config allows driving without one.
/// Rotation always passes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandGuard {
    /// The stop distance, sector and override.
    pub config: SafetyConfig,
    /// The robot's limits (the commands' scale).
    pub limits: VelocityLimits,
    /// The oldest range reading that still counts, seconds.
    pub max_range_age_s: f64,
    /// False for a robot with no range sensor configured.
    pub has_ranges: bool,
}

impl CommandGuard {
    /// `command` as it may go out, given the freshest `reading` (a scan and its age, seconds).
    pub fn check(&self, command: [f64; 3], reading: Option<(&Scan, f64)>) -> [f64; 3] {
        if command[0] == 0.0 && command[1] == 0.0 {
            return command;
        }
        let fresh = reading.filter(|(_, age)| *age <= self.max_range_age_s).map(|(scan, _)| scan);
        let config =
            SafetyConfig { drive_without_ranges: self.config.drive_without_ranges && !self.has_ranges, ..self.config };
        let Ok(action) = Action::clamped(command[0] as f32, command[1] as f32, command[2] as f32) else {
            return [0.0; 3];
        };
        let safe = safe_action(action, fresh, None, &self.limits, &config);
        // Rotation always passes as it came; only translation is changed.
        if safe == action { command } else { [f64::from(safe.vx()), f64::from(safe.vy()), command[2]] }
    }
}

/// Wraps a robot so that every command passes the checks of this module.
#[derive(Debug)]
pub struct SafetyLayer<R: Robot> {
    inner: Option<R>,
    config: SafetyConfig,
    scan: Option<Scan>,
    nearest_m: Option<f32>,
    last_command_s: f64,
    watchdog_stopped: bool,
    last_executed: Action,
    interventions: u64,
}

impl<R: Robot> SafetyLayer<R> {
    /// Wraps `robot`; the watchdog starts counting now.
    ///
    /// # Errors
    ///
    /// As [`SafetyConfig::validate`].
    pub fn new(robot: R, config: SafetyConfig) -> Result<Self> {
        config.validate()?;
        let now = robot.now_s();
        Ok(Self {
            inner: Some(robot),
            config,
            scan: None,
            nearest_m: None,
            last_command_s: now,
            watchdog_stopped: false,
            last_executed: Action::ZERO,
            interventions: 0,
        })
    }

    fn robot(&self) -> &R {
        self.inner.as_ref().expect("present until drop")
    }

    fn robot_mut(&mut self) -> &mut R {
        self.inner.as_mut().expect("present until drop")
    }

    /// The wrapped robot.
    pub fn inner(&self) -> &R {
        self.robot()
    }

    /// The wrapped robot, mutably (commands sent through it bypass the layer).
    pub fn inner_mut(&mut self) -> &mut R {
        self.robot_mut()
    }

    /// Unwraps the robot without stopping it.
    pub fn into_inner(mut self) -> R {
        self.inner.take().expect("present until drop")
    }

    /// The configuration.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// The last action actually executed.
    pub fn last_executed(&self) -> Action {
        self.last_executed
    }

    /// How many commands the obstacle stop (or the slide) has changed.
    pub fn interventions(&self) -> u64 {
        self.interventions
    }

    /// Observes once and refuses a robot that reports no obstacle range (neither a scan nor a
    /// nearest distance), on which every translation would be stopped, unless the config says
    /// `drive_without_ranges`: call it before collecting or driving, so that a robot without
    /// a range sensor fails at once, saying so.
    ///
    /// # Errors
    ///
    /// The robot's observation error, and [`Error::InvalidConfig`] for a robot without ranges.
    pub fn ensure_ranges(&mut self) -> Result<()> {
        let obs = self.observe()?;
        if obs.scan.is_none() && obs.nearest_obstacle_m.is_none() && !self.config.drive_without_ranges {
            return Err(Error::config(
                "drive_without_ranges",
                false,
                format!(
                    "{} reports no obstacle range, so the safety layer cannot stop it before an obstacle; give it a \
                     range sensor, or set drive_without_ranges = true in the safety config (only for a robot on a stand)",
                    self.robot().name()
                ),
            ));
        }
        Ok(())
    }

    /// True once the watchdog has stopped the robot since the last command.
    pub fn watchdog_fired(&self) -> bool {
        self.watchdog_stopped
    }

    /// Sends raw components: NaN or infinite values stop the robot and are an error, finite
    /// values are clamped to [-1, 1], then the command goes through [`Robot::command`].
    ///
    /// # Errors
    ///
    /// [`Error::InvalidAction`] for a non-finite component (after stopping the robot).
    pub fn command_raw(&mut self, components: [f32; 3]) -> Result<Action> {
        match Action::clamped(components[0], components[1], components[2]) {
            Ok(a) => self.command(a),
            Err(e) => {
                let _ = self.robot_mut().stop();
                self.last_executed = Action::ZERO;
                Err(e)
            }
        }
    }

    fn check_watchdog(&mut self, now: f64) -> Result<()> {
        if !self.watchdog_stopped && now - self.last_command_s >= self.config.watchdog_timeout_s {
            self.robot_mut().stop()?;
            self.watchdog_stopped = true;
            self.last_executed = Action::ZERO;
        }
        Ok(())
    }
}

impl<R: Robot> Robot for SafetyLayer<R> {
    fn observe(&mut self) -> Result<Observation> {
        let now = self.robot().now_s();
        self.check_watchdog(now)?;
        let obs = self.robot_mut().observe()?;
        self.scan = obs.scan.clone();
        self.nearest_m = obs.nearest_obstacle_m;
        Ok(obs)
    }

    fn command(&mut self, action: Action) -> Result<Action> {
        let limits = self.robot().limits();
        let safe = safe_action(action, self.scan.as_ref(), self.nearest_m, &limits, &self.config);
        if safe != action {
            self.interventions += 1;
        }
        let stopped = safe.vx() == 0.0 && safe.vy() == 0.0 && (action.vx() != 0.0 || action.vy() != 0.0);
        if stopped {
            // A hard stop first, so no smoothing or ramp carries the robot on towards the obstacle.
            self.robot_mut().stop()?;
        }
        self.last_command_s = self.robot().now_s();
        self.watchdog_stopped = false;
        match self.robot_mut().command(safe) {
            Ok(executed) => {
                self.last_executed = executed;
                Ok(executed)
            }
            Err(e) => {
                let _ = self.robot_mut().stop();
                self.last_executed = Action::ZERO;
                Err(e)
            }
        }
    }

    fn stop(&mut self) -> Result<()> {
        self.last_executed = Action::ZERO;
        self.robot_mut().stop()
    }

    fn limits(&self) -> VelocityLimits {
        self.robot().limits()
    }

    fn start(&mut self) -> Result<()> {
        self.robot_mut().start()?;
        self.last_command_s = self.robot().now_s();
        self.watchdog_stopped = false;
        Ok(())
    }

    fn shutdown(&mut self) -> Result<()> {
        let _ = self.robot_mut().stop();
        self.robot_mut().shutdown()
    }

    fn now_s(&self) -> f64 {
        self.robot().now_s()
    }

    /// Waits, stopping the robot at the watchdog deadline if no command comes first.
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        let deadline = self.last_command_s + self.config.watchdog_timeout_s;
        if !self.watchdog_stopped && t_s >= deadline {
            self.robot_mut().wait_until(deadline)?;
            self.check_watchdog(deadline)?;
        }
        self.robot_mut().wait_until(t_s)
    }

    fn name(&self) -> String {
        self.robot().name()
    }
}

impl<R: Robot> Drop for SafetyLayer<R> {
    fn drop(&mut self) {
        if let Some(r) = self.inner.as_mut() {
            let _ = r.stop();
        }
    }
}
