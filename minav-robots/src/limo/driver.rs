//! The Limo driver over its serial ports (feature `limo`).

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use minav_core::clock::monotonic_s;
use minav_core::{Action, Error, Observation, Pose2, Result, Robot, Scan, VelocityLimits};
use serde::{Deserialize, Serialize};
use serialport::TTYPort;

use super::lidar::{LidarMounting, PacketDecoder, Revolutions};
use super::protocol::{
    DEFAULT_FAULT_MASK, DecoderStats, FrameDecoder, Message, Motion, MotionMode, Odometry, SystemState, map_velocity,
};
use crate::camera::FrameSource;
use crate::safety::{CommandGuard, SafetyConfig, stop_distance_for};
use crate::streamer::{DriverStream, StreamerConfig, StreamerThread};

/// Everything the Limo driver needs to know. The defaults are the Jetson Nano's UART at
/// 460800 baud, no LiDAR, the motion mode the base reports, and conservative limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimoConfig {
    /// The chassis serial port. Default `/dev/ttyTHS1` (`/dev/ttyUSB0` on an IPC).
    pub port: String,
    /// The chassis baud rate. Default 460800.
    pub baud: u32,
    /// The LiDAR's serial port (`/dev/ydlidar`), or none to run without one (the safety layer
    /// then has no obstacle stop: only do that on a test stand).
    pub lidar_port: Option<String>,
    /// The LiDAR's baud rate. Default 115200.
    pub lidar_baud: u32,
    /// How the LiDAR is mounted (front sector offset, range limits).
    pub lidar: LidarMounting,
    /// Force a motion mode instead of the one the base reports.
    pub motion_mode: Option<MotionMode>,
    /// The velocities an action component of 1 stands for. Default 0.5 m/s, 0.5 m/s,
    /// 1.0 rad/s (the base's no-load maximum is 1 m/s).
    pub limits: VelocityLimits,
    /// Motion commands per second (at least 20). Default 50.
    pub command_rate_hz: f64,
    /// Actions per second the streamer ramps between. Default 5.
    pub action_rate_hz: f64,
    /// With no valid chassis frame for this long the driver stops and reports. Default 0.5 s.
    pub feedback_timeout_s: f64,
    /// With no LiDAR revolution for this long the driver stops and reports. Default 1.0 s.
    pub lidar_timeout_s: f64,
    /// A LiDAR revolution older than this no longer lets translation through: every command the
    /// driver streams is checked against the latest revolution ([`CommandGuard`]). Default
    /// 0.3 s (the YDLIDAR turns at 6-12 Hz).
    pub lidar_max_age_s: f64,
    /// The obstacle stop every streamed command is checked against (and the safety layer's
    /// default for this robot): [`LimoConfig::default_safety`]. Without a LiDAR the driver lets
    /// no translation through unless `drive_without_ranges` is set.
    pub safety: SafetyConfig,
    /// How long to wait for the first chassis frame (and LiDAR revolution) when opening.
    /// Default 2 s.
    pub startup_timeout_s: f64,
    /// Error bits of the system state that stop the driver. Default
    /// [`DEFAULT_FAULT_MASK`].
    pub fault_mask: u16,
}

impl Default for LimoConfig {
    fn default() -> Self {
        Self {
            port: "/dev/ttyTHS1".into(),
            baud: 460_800,
            lidar_port: None,
            lidar_baud: 115_200,
            lidar: LidarMounting::default(),
            motion_mode: None,
            limits: VelocityLimits { vx_mps: 0.5, vy_mps: 0.5, wz_radps: 1.0 },
            command_rate_hz: 50.0,
            action_rate_hz: 5.0,
            feedback_timeout_s: 0.5,
            lidar_timeout_s: 1.0,
            lidar_max_age_s: 0.3,
            safety: Self::default_safety(),
            startup_timeout_s: 2.0,
            fault_mask: DEFAULT_FAULT_MASK,
        }
    }
}

impl LimoConfig {
    /// The Limo's obstacle stop: the LiDAR sits on top, about 0.1 m behind the body's front
    /// edge, so the stop distance ([`stop_distance_for`]) is that, plus 0.16 m covered at the
    /// default 0.5 m/s while a revolution ages to the 0.3 s limit and one 50 Hz command goes
    /// out, plus 0.125 m of braking at 1 m/s^2, plus a 0.1 m margin: 0.485 m from the sensor.
    pub fn default_safety() -> SafetyConfig {
        SafetyConfig { stop_distance_m: stop_distance_for(0.1, 0.5, 0.3 + 0.02, 1.0, 0.1), ..SafetyConfig::default() }
    }

    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        self.limits.validate()?;
        self.lidar.validate()?;
        self.safety.validate()?;
        if !(self.command_rate_hz.is_finite() && self.command_rate_hz >= 20.0) {
            return Err(Error::config(
                "command_rate_hz",
                self.command_rate_hz,
                "must be >= 20 (the base needs a steady stream)",
            ));
        }
        for (field, v) in [
            ("feedback_timeout_s", self.feedback_timeout_s),
            ("lidar_timeout_s", self.lidar_timeout_s),
            ("lidar_max_age_s", self.lidar_max_age_s),
            ("startup_timeout_s", self.startup_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, v, "must be finite and > 0"));
            }
        }
        if self.baud == 0 || self.lidar_baud == 0 {
            return Err(Error::config("baud", self.baud.min(self.lidar_baud), "must be > 0"));
        }
        self.streamer().validate()
    }

    fn streamer(&self) -> StreamerConfig {
        StreamerConfig {
            action_rate_hz: self.action_rate_hz,
            command_rate_hz: self.command_rate_hz,
            ..Default::default()
        }
    }
}

/// What the driver knows about the base now.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LimoStatus {
    /// The last system state.
    pub system: Option<SystemState>,
    /// The last motion state (measured velocities).
    pub motion: Option<Motion>,
    /// Chassis frame decoder counters (good frames, bad checksums, skipped bytes).
    pub chassis: DecoderStats,
    /// LiDAR packets dropped for a bad check code.
    pub lidar_bad_checks: u64,
    /// LiDAR revolutions received.
    pub lidar_revolutions: u64,
    /// Commands the motion mode could only partly execute (lateral velocity on a
    /// differential base, turning on the spot with Ackermann).
    pub reduced_commands: u64,
}

#[derive(Default)]
struct State {
    status: LimoStatus,
    yaw: Option<f64>,
    odometry: Odometry,
    last_motion_s: Option<f64>,
    last_feedback_s: Option<f64>,
    chassis_error: Option<String>,
    scan: Option<Scan>,
    last_scan_s: Option<f64>,
    lidar_error: Option<String>,
}

type Shared = Arc<Mutex<State>>;

fn lock(s: &Shared) -> MutexGuard<'_, State> {
    s.lock().unwrap_or_else(|p| p.into_inner())
}

/// Why the base must not move now, if anything.
fn health(s: &State, config: &LimoConfig, now: f64) -> Result<()> {
    if let Some(e) = &s.chassis_error {
        return Err(Error::Robot(e.clone()));
    }
    match s.last_feedback_s {
        Some(t) if now - t <= config.feedback_timeout_s => {}
        Some(t) => {
            return Err(Error::Robot(format!(
                "Limo chassis on {}: no valid frame for {:.2} s (timeout {} s); stopped",
                config.port,
                now - t,
                config.feedback_timeout_s
            )));
        }
        None => return Err(Error::Robot(format!("Limo chassis on {}: no frame received yet", config.port))),
    }
    if let Some(sys) = s.status.system
        && sys.is_fault(config.fault_mask)
    {
        return Err(Error::Robot(format!(
            "Limo chassis on {} reports: {}; stopped",
            config.port,
            sys.errors().join(", ")
        )));
    }
    if let Some(lp) = &config.lidar_port {
        if let Some(e) = &s.lidar_error {
            return Err(Error::Robot(e.clone()));
        }
        match s.last_scan_s {
            Some(t) if now - t <= config.lidar_timeout_s => {}
            _ => {
                return Err(Error::Robot(format!(
                    "Limo LiDAR on {lp}: no revolution for over {} s; stopped",
                    config.lidar_timeout_s
                )));
            }
        }
    }
    Ok(())
}

fn open_port(path: &str, baud: u32, what: &str) -> Result<TTYPort> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(50))
        .open_native()
        .map_err(|e| Error::Robot(format!("cannot open the Limo {what} port {path} at {baud} baud: {e}")))
}

fn write_message(port: &Mutex<TTYPort>, m: Message, path: &str) -> Result<()> {
    let mut p = port.lock().unwrap_or_else(|p| p.into_inner());
    p.write_all(&m.to_frame().encode())
        .and_then(|()| p.flush())
        .map_err(|e| Error::Robot(format!("Limo chassis port {path}: write failed: {e}")))
}

fn spawn_reader(
    name: &str,
    mut port: TTYPort,
    stop: Arc<AtomicBool>,
    mut on_bytes: impl FnMut(&[u8]) + Send + 'static,
    on_error: impl FnOnce(String) + Send + 'static,
) -> Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let mut buf = [0u8; 512];
            while !stop.load(Ordering::Relaxed) {
                match port.read(&mut buf) {
                    Ok(0) => return on_error("the port closed (end of file)".into()),
                    Ok(n) => on_bytes(&buf[..n]),
                    Err(e)
                        if e.kind() == std::io::ErrorKind::TimedOut || e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return on_error(e.to_string()),
                }
            }
        })
        .map_err(|e| Error::Robot(format!("cannot start the {name} thread: {e}")))
}

/// An AgileX Limo on its serial ports, implementing [`Robot`].
///
/// Opening sends the control-mode frame (0x421) that enables serial control before anything
/// else, waits for the base's first frame to learn its motion mode (and the LiDAR's first
/// revolution), then streams motion commands (0x111) at `command_rate_hz` from a
/// [`StreamerThread`]. Odometry integrates the reported motion state with the IMU yaw.
///
/// The driver stops the base (a zero command, and no further motion commands) and reports an
/// error when the chassis falls silent, reports a fault, or its port vanishes, and when the
/// LiDAR falls silent; it never replays an old command. Wrap it in
/// [`SafetyLayer`](crate::safety::SafetyLayer) for the obstacle stop and watchdog; dropping
/// it sends a zero command.
pub struct LimoRobot {
    config: LimoConfig,
    mode: MotionMode,
    shared: Shared,
    stream: DriverStream,
    camera: Box<dyn FrameSource>,
    stop: Arc<AtomicBool>,
    readers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for LimoRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LimoRobot").field("port", &self.config.port).field("mode", &self.mode).finish_non_exhaustive()
    }
}

impl LimoRobot {
    /// Opens the ports, enables serial control and starts streaming zero commands.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a bad config; [`Error::Robot`] when a port cannot be
    /// opened, the base sends nothing within `startup_timeout_s`, or it reports an unknown
    /// motion mode and none is configured.
    pub fn open(config: LimoConfig, camera: Box<dyn FrameSource>) -> Result<Self> {
        config.validate()?;
        let port = open_port(&config.port, config.baud, "chassis")?;
        let reader =
            port.try_clone_native().map_err(|e| Error::Robot(format!("Limo chassis port {}: {e}", config.port)))?;
        let writer = Arc::new(Mutex::new(port));
        let shared: Shared = Arc::default();
        let stop = Arc::new(AtomicBool::new(false));
        let (zero_writer, zero_port) = (writer.clone(), config.port.clone());
        let stream = DriverStream::new("Limo", move || {
            write_message(&zero_writer, Message::MotionCommand(Motion::default()), &zero_port)
        });
        let mut robot = Self {
            mode: MotionMode::Differential,
            shared: shared.clone(),
            stream,
            camera,
            stop: stop.clone(),
            readers: Vec::new(),
            config: config.clone(),
        };
        // Enable commanded control before any motion command.
        let announce_mecanum = config.motion_mode == Some(MotionMode::Mecanum);
        write_message(&writer, Message::ControlMode { mecanum: announce_mecanum }, &config.port)?;

        let (s1, s2) = (shared.clone(), shared.clone());
        let mut decoder = FrameDecoder::new();
        let mut frames = Vec::new();
        let path = config.port.clone();
        robot.readers.push(spawn_reader(
            "minav-limo-chassis",
            reader,
            stop.clone(),
            move |bytes| {
                frames.clear();
                decoder.push(bytes, &mut frames);
                let now = monotonic_s();
                let mut s = lock(&s1);
                s.status.chassis = decoder.stats();
                for f in &frames {
                    s.last_feedback_s = Some(now);
                    match Message::from_frame(f) {
                        Message::SystemState(sys) => s.status.system = Some(sys),
                        Message::Euler(e) => s.yaw = Some(e.yaw_rad()),
                        Message::MotionState(m) => {
                            let dt = s.last_motion_s.map_or(0.0, |t| (now - t).min(0.2));
                            let yaw = s.yaw;
                            s.odometry.update(m.linear_mps(), m.lateral_mps(), m.angular_radps(), yaw, dt);
                            s.last_motion_s = Some(now);
                            s.status.motion = Some(m);
                        }
                        _ => {}
                    }
                }
            },
            move |e| lock(&s2).chassis_error = Some(format!("Limo chassis port {path}: {e}; stopped")),
        )?);

        if let Some(lp) = config.lidar_port.clone() {
            let lport = open_port(&lp, config.lidar_baud, "LiDAR")?;
            let (s1, s2) = (shared.clone(), shared.clone());
            let mounting = config.lidar;
            let mut decoder = PacketDecoder::new();
            let mut revs = Revolutions::new();
            let mut packets = Vec::new();
            robot.readers.push(spawn_reader(
                "minav-limo-lidar",
                lport,
                stop.clone(),
                move |bytes| {
                    packets.clear();
                    decoder.push(bytes, &mut packets);
                    let done: Vec<Scan> =
                        packets.iter().filter_map(|p| revs.push(p)).map(|pts| mounting.scan(&pts)).collect();
                    let mut s = lock(&s1);
                    s.status.lidar_bad_checks = decoder.bad_checks();
                    if let Some(scan) = done.into_iter().last() {
                        s.scan = Some(scan);
                        s.last_scan_s = Some(monotonic_s());
                        s.status.lidar_revolutions += 1;
                    }
                },
                move |e| lock(&s2).lidar_error = Some(format!("Limo LiDAR port {lp}: {e}; stopped")),
            )?);
        }

        // Wait for the base (and the LiDAR) to speak.
        let deadline = monotonic_s() + config.startup_timeout_s;
        loop {
            let ready = {
                let s = lock(&shared);
                if let Some(e) = s.chassis_error.clone().or(s.lidar_error.clone()) {
                    return Err(Error::Robot(e));
                }
                s.status.system.is_some() && (config.lidar_port.is_none() || s.scan.is_some())
            };
            if ready {
                break;
            }
            if monotonic_s() > deadline {
                let s = lock(&shared);
                let what = if s.status.system.is_none() {
                    format!(
                        "no system state (0x211) from the Limo chassis on {}: is the base on and the port right?",
                        config.port
                    )
                } else {
                    format!("no revolution from the LiDAR on {}", config.lidar_port.as_deref().unwrap_or(""))
                };
                return Err(Error::Robot(format!("{what} (waited {} s)", config.startup_timeout_s)));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let reported = lock(&shared).status.system.and_then(|s| s.mode());
        robot.mode = match (config.motion_mode, reported) {
            (Some(m), _) | (None, Some(m)) => m,
            (None, None) => {
                let byte = lock(&shared).status.system.map_or(0xFF, |s| s.motion_mode);
                return Err(Error::Robot(format!(
                    "the Limo on {} reports motion mode {byte:#04x}, which is not differential, Ackermann or mecanum; set motion_mode in the config",
                    config.port
                )));
            }
        };
        if robot.mode == MotionMode::Mecanum && !announce_mecanum {
            write_message(&writer, Message::ControlMode { mecanum: true }, &config.port)?;
        }

        let (sink_shared, sink_writer, sink_config, mode) =
            (shared.clone(), writer.clone(), config.clone(), robot.mode);
        let limits = config.limits;
        let guard = CommandGuard {
            config: config.safety,
            limits,
            max_range_age_s: config.lidar_max_age_s,
            has_ranges: config.lidar_port.is_some(),
        };
        robot.stream.start(StreamerThread::spawn(config.streamer(), move |cmd| {
            let zero = Message::MotionCommand(Motion::default());
            if cmd == [0.0; 3] {
                return write_message(&sink_writer, zero, &sink_config.port);
            }
            let cmd = {
                let (s, now) = (lock(&sink_shared), monotonic_s());
                if let Err(e) = health(&s, &sink_config, now) {
                    drop(s);
                    let _ = write_message(&sink_writer, zero, &sink_config.port);
                    return Err(e);
                }
                let reading = s.scan.as_ref().zip(s.last_scan_s).map(|(scan, t)| (scan, now - t));
                guard.check(cmd, reading)
            };
            let m = map_velocity(mode, cmd[0] * limits.vx_mps, cmd[1] * limits.vy_mps, cmd[2] * limits.wz_radps);
            write_message(&sink_writer, Message::MotionCommand(m.command), &sink_config.port)
        })?);
        Ok(robot)
    }

    /// The motion mode in use (configured or reported).
    pub fn mode(&self) -> MotionMode {
        self.mode
    }

    /// The base's latest reported state and the driver's counters.
    pub fn status(&self) -> LimoStatus {
        lock(&self.shared).status.clone()
    }

    fn check(&mut self) -> Result<()> {
        self.stream.check(health(&lock(&self.shared), &self.config, monotonic_s()))
    }
}

impl Robot for LimoRobot {
    fn observe(&mut self) -> Result<Observation> {
        self.check()?;
        let frame = self.stream.frame(&mut *self.camera)?;
        let s = lock(&self.shared);
        let o = s.odometry;
        // The base's reported motion state: wheel odometry's velocities.
        let velocity =
            s.status.motion.map(|m| [m.linear_mps() as f32, m.lateral_mps() as f32, m.angular_radps() as f32]);
        Ok(Observation {
            pose: Some(Pose2::new(o.x, o.y, o.yaw)),
            nearest_obstacle_m: s.scan.as_ref().map(Scan::nearest),
            scan: s.scan.clone(),
            velocity,
            frame_captured_s: self.camera.captured_s(),
            ..Observation::new(self.now_s(), frame)
        })
    }

    fn command(&mut self, action: Action) -> Result<Action> {
        self.check()?;
        let l = self.config.limits;
        let [vx, vy, wz] = action.to_velocity(&l);
        let m = map_velocity(self.mode, vx, vy, wz);
        if m.reduced {
            lock(&self.shared).status.reduced_commands += 1;
        }
        let norm = |v: f64, lim: f64| if lim > 0.0 { (v / lim) as f32 } else { 0.0 };
        let executed = Action::clamped(
            norm(m.executed[0], l.vx_mps),
            norm(m.executed[1], l.vy_mps),
            norm(m.executed[2], l.wz_radps),
        )?;
        self.stream.set_target(action)?;
        Ok(executed)
    }

    fn stop(&mut self) -> Result<()> {
        self.stream.stop()
    }

    fn limits(&self) -> VelocityLimits {
        self.config.limits
    }

    fn name(&self) -> String {
        "limo".into()
    }
}

impl Drop for LimoRobot {
    fn drop(&mut self) {
        // The streamer sends a final zero when it stops, and one more goes out directly.
        self.stream.shutdown();
        self.stop.store(true, Ordering::Relaxed);
        for h in self.readers.drain(..) {
            let _ = h.join();
        }
    }
}
