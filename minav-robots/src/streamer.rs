//! The command streamer: action-rate targets (default 5 Hz) become a command-rate stream
//! (default 50 Hz) by linear interpolation from the previous target over one action period,
//! followed by a first-order low-pass with time constant tau (default 0.1 s).
//!
//! [`CommandStreamer`] is the pure state machine; the simulator steps it in simulated time to
//! drive its physics sub-steps, and a hardware driver runs it on its own thread with
//! [`StreamerThread`].

use minav_core::{Action, Error, Result};
use serde::{Deserialize, Serialize};

/// Rates and smoothing of the streamer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamerConfig {
    /// Targets per second. Default 5.
    pub action_rate_hz: f64,
    /// Commands per second. Default 50.
    pub command_rate_hz: f64,
    /// Low-pass time constant, seconds; 0 disables the filter. Default 0.1.
    pub time_constant_s: f64,
}

impl Default for StreamerConfig {
    fn default() -> Self {
        Self { action_rate_hz: 5.0, command_rate_hz: 50.0, time_constant_s: 0.1 }
    }
}

impl StreamerConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [("action_rate_hz", self.action_rate_hz), ("command_rate_hz", self.command_rate_hz)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, v, "must be finite and > 0"));
            }
        }
        if self.command_rate_hz < self.action_rate_hz {
            return Err(Error::config("command_rate_hz", self.command_rate_hz, "must be >= action_rate_hz"));
        }
        if !(self.time_constant_s.is_finite() && self.time_constant_s >= 0.0) {
            return Err(Error::config("time_constant_s", self.time_constant_s, "must be finite and >= 0"));
        }
        Ok(())
    }

    /// Seconds between commands.
    pub fn command_period_s(&self) -> f64 {
        1.0 / self.command_rate_hz
    }
}

/// Interpolates and smooths action targets into a command stream (normalised units).
#[derive(Debug, Clone, PartialEq)]
pub struct CommandStreamer {
    config: StreamerConfig,
    from: [f64; 3],
    target: [f64; 3],
    set_at_s: f64,
    output: [f64; 3],
}

impl CommandStreamer {
    /// A streamer at rest.
    ///
    /// # Errors
    ///
    /// As [`StreamerConfig::validate`].
    pub fn new(config: StreamerConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self { config, from: [0.0; 3], target: [0.0; 3], set_at_s: 0.0, output: [0.0; 3] })
    }

    /// The configuration.
    pub fn config(&self) -> &StreamerConfig {
        &self.config
    }

    /// The interpolated (unfiltered) command at time `t_s`.
    pub fn interpolated(&self, t_s: f64) -> [f64; 3] {
        let period = 1.0 / self.config.action_rate_hz;
        let k = ((t_s - self.set_at_s) / period).clamp(0.0, 1.0);
        std::array::from_fn(|i| self.from[i] + (self.target[i] - self.from[i]) * k)
    }

    /// A new target at time `t_s`; the ramp starts from where the interpolation is now.
    pub fn set_target(&mut self, action: Action, t_s: f64) {
        self.from = self.interpolated(t_s);
        self.target = action.to_array().map(f64::from);
        self.set_at_s = t_s;
    }

    /// The command for the period starting at `t_s`: one low-pass step of length
    /// `1 / command_rate_hz` towards the interpolated target (exact discretisation).
    pub fn step(&mut self, t_s: f64) -> [f64; 3] {
        let x = self.interpolated(t_s);
        let tau = self.config.time_constant_s;
        let alpha = if tau == 0.0 { 1.0 } else { 1.0 - (-self.config.command_period_s() / tau).exp() };
        for (o, xi) in self.output.iter_mut().zip(x) {
            *o += alpha * (xi - *o);
        }
        self.output
    }

    /// The last output.
    pub fn output(&self) -> [f64; 3] {
        self.output
    }

    /// Stops at once: target, ramp and filter state all go to zero.
    pub fn stop(&mut self) {
        self.from = [0.0; 3];
        self.target = [0.0; 3];
        self.output = [0.0; 3];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_and_converges() {
        let mut s = CommandStreamer::new(StreamerConfig { time_constant_s: 0.0, ..Default::default() }).unwrap();
        s.set_target(Action::new(1.0, 0.0, -0.5).unwrap(), 0.0);
        // Without the filter the output is the linear ramp: half way at 0.1 s.
        assert!((s.step(0.1)[0] - 0.5).abs() < 1e-12);
        assert!((s.step(0.3)[0] - 1.0).abs() < 1e-12);
        let mut f = CommandStreamer::new(StreamerConfig::default()).unwrap();
        f.set_target(Action::new(1.0, 0.0, 0.0).unwrap(), 0.0);
        let mut t = 0.0;
        let mut last = 0.0;
        for _ in 0..100 {
            let o = f.step(t)[0];
            assert!(o >= last - 1e-12 && o <= 1.0 + 1e-12, "monotone and bounded");
            last = o;
            t += 0.02;
        }
        assert!((last - 1.0).abs() < 1e-6, "converges: {last}");
        f.stop();
        assert_eq!(f.output(), [0.0; 3]);
        assert!(StreamerConfig { command_rate_hz: 1.0, ..Default::default() }.validate().is_err());
    }
}

/// Runs a [`CommandStreamer`] on its own thread against the wall clock, for hardware drivers
/// that need a steady command stream: every command period the thread hands the smoothed
/// command (normalised units) to `sink`. If `sink` fails the thread stops streaming and keeps
/// the error for [`last_error`](Self::last_error). Dropping the runner sends one zero command
/// and joins the thread.
pub struct StreamerThread {
    shared: std::sync::Arc<std::sync::Mutex<Shared>>,
    handle: Option<std::thread::JoinHandle<()>>,
}

struct Shared {
    streamer: CommandStreamer,
    running: bool,
    error: Option<String>,
    sent: u64,
}

impl std::fmt::Debug for StreamerThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamerThread").finish_non_exhaustive()
    }
}

impl StreamerThread {
    /// Starts streaming zeros at the command rate into `sink`.
    ///
    /// # Errors
    ///
    /// As [`StreamerConfig::validate`], or [`Error::Robot`] if the thread cannot be spawned.
    pub fn spawn(
        config: StreamerConfig,
        mut sink: impl FnMut([f64; 3]) -> Result<()> + Send + 'static,
    ) -> Result<Self> {
        let streamer = CommandStreamer::new(config)?;
        let shared =
            std::sync::Arc::new(std::sync::Mutex::new(Shared { streamer, running: true, error: None, sent: 0 }));
        let inner = shared.clone();
        let period = config.command_period_s();
        let handle = std::thread::Builder::new()
            .name("minav-streamer".into())
            .spawn(move || {
                let mut next = minav_core::clock::monotonic_s();
                loop {
                    let cmd = {
                        let mut s = inner.lock().unwrap_or_else(|p| p.into_inner());
                        if !s.running {
                            break;
                        }
                        s.streamer.step(minav_core::clock::monotonic_s())
                    };
                    if let Err(e) = sink(cmd) {
                        let mut s = inner.lock().unwrap_or_else(|p| p.into_inner());
                        s.error = Some(e.to_string());
                        s.running = false;
                        s.streamer.stop();
                        break;
                    }
                    inner.lock().unwrap_or_else(|p| p.into_inner()).sent += 1;
                    next += period;
                    let now = minav_core::clock::monotonic_s();
                    if next > now {
                        std::thread::sleep(std::time::Duration::from_secs_f64(next - now));
                    } else {
                        next = now;
                    }
                }
                let _ = sink([0.0; 3]);
            })
            .map_err(|e| Error::Robot(format!("cannot start the command streamer thread: {e}")))?;
        Ok(Self { shared, handle: Some(handle) })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A new target, ramped to over one action period from now.
    pub fn set_target(&self, action: Action) {
        self.lock().streamer.set_target(action, minav_core::clock::monotonic_s());
    }

    /// Zero at once (no ramp, no smoothing).
    pub fn stop_now(&self) {
        self.lock().streamer.stop();
    }

    /// True while the thread streams (false after a sink error).
    pub fn is_running(&self) -> bool {
        self.lock().running
    }

    /// The sink's error that stopped the thread, if any.
    pub fn last_error(&self) -> Option<String> {
        self.lock().error.clone()
    }

    /// Commands handed to the sink so far.
    pub fn sent(&self) -> u64 {
        self.lock().sent
    }
}

impl Drop for StreamerThread {
    fn drop(&mut self) {
        self.lock().running = false;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod thread_tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[test]
    fn streams_ramps_and_ends_with_zero() {
        let log: Arc<Mutex<Vec<[f64; 3]>>> = Arc::default();
        let sink_log = log.clone();
        let t = StreamerThread::spawn(StreamerConfig::default(), move |c| {
            sink_log.lock().unwrap().push(c);
            Ok(())
        })
        .unwrap();
        t.set_target(Action::new(1.0, 0.0, 0.5).unwrap());
        while t.sent() < 20 {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        drop(t);
        let log = log.lock().unwrap();
        assert!(log.len() >= 21);
        // Smoothed towards the target without overshoot, then a final zero on drop.
        assert!(log.iter().all(|c| (0.0..=1.0).contains(&c[0]) && (0.0..=0.5).contains(&c[2])));
        assert!(log[log.len() - 2][0] > 0.0);
        assert_eq!(*log.last().unwrap(), [0.0; 3]);
    }

    #[test]
    fn a_failing_sink_stops_the_stream_and_reports() {
        let t = StreamerThread::spawn(StreamerConfig::default(), |_| Err(Error::Robot("serial port vanished".into())))
            .unwrap();
        while t.is_running() {
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        assert!(t.last_error().unwrap().contains("vanished"));
    }
}

/// A hardware driver's command stream: its [`StreamerThread`] and a direct zero command, with
/// the checks every driver makes before an observation or a command. Dropping it stops the
/// thread (which sends a last zero) and sends one more zero directly.
#[cfg_attr(not(any(feature = "go2", feature = "limo")), allow(dead_code))]
pub(crate) struct DriverStream {
    thread: Option<StreamerThread>,
    zero: Box<dyn Fn() -> Result<()> + Send>,
    robot: &'static str,
}

#[cfg_attr(not(any(feature = "go2", feature = "limo")), allow(dead_code))]
impl DriverStream {
    /// No thread yet (it starts once the driver has checked its peer): `zero` sends a zero
    /// command to `robot` directly.
    pub(crate) fn new(robot: &'static str, zero: impl Fn() -> Result<()> + Send + 'static) -> Self {
        Self { thread: None, zero: Box::new(zero), robot }
    }

    /// Starts streaming through `thread`.
    pub(crate) fn start(&mut self, thread: StreamerThread) {
        self.thread = Some(thread);
    }

    /// Zero at once, without waiting or failing.
    pub(crate) fn halt(&self) {
        let _ = self.stop();
    }

    /// Zero at once; the error of the direct zero command, if it could not be sent.
    pub(crate) fn stop(&self) -> Result<()> {
        if let Some(t) = &self.thread {
            t.stop_now();
        }
        (self.zero)()
    }

    /// `health`, or the error that stopped the thread; on either the robot is halted.
    pub(crate) fn check(&self, health: Result<()>) -> Result<()> {
        let r = health.and_then(|()| match self.thread.as_ref().and_then(StreamerThread::last_error) {
            Some(e) => Err(Error::Robot(format!("the {} command stream stopped ({e})", self.robot))),
            None => Ok(()),
        });
        if r.is_err() {
            self.halt();
        }
        r
    }

    /// A new target for the stream.
    pub(crate) fn set_target(&self, action: Action) -> Result<()> {
        match &self.thread {
            Some(t) => {
                t.set_target(action);
                Ok(())
            }
            None => Err(Error::Robot(format!("the {} command streamer is not running", self.robot))),
        }
    }

    /// The camera's next frame; on its failure the robot is halted.
    pub(crate) fn frame(&self, camera: &mut dyn crate::camera::FrameSource) -> Result<minav_core::RgbImage> {
        camera.next_frame().inspect_err(|_| self.halt())
    }

    /// Stops the thread (its last zero) and sends one more zero directly. Idempotent.
    pub(crate) fn shutdown(&mut self) {
        self.thread = None;
        let _ = (self.zero)();
    }
}

impl Drop for DriverStream {
    fn drop(&mut self) {
        self.shutdown();
    }
}
