//! The command streamer: action-rate targets (default 5 Hz) become a command-rate stream
//! (default 50 Hz) by linear interpolation from the previous target over one action period,
//! followed by a first-order low-pass with time constant tau (default 0.1 s).
//!
//! [`CommandStreamer`] is the pure state machine; the simulator steps it in simulated time to
//! drive its physics sub-steps, and a hardware driver steps it on its own thread.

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
