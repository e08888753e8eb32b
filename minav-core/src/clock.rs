//! Time: a monotonic wall clock for hardware and a manual clock for tests.
//!
//! The pipeline loops ask the robot for the time ([`Robot::now_s`](crate::Robot::now_s)) and
//! wait through it ([`Robot::wait_until`](crate::Robot::wait_until)). A hardware driver keeps the
//! defaults, which use [`WallClock`]; the simulator answers with its own simulated time and
//! steps its physics instead of sleeping, so the same loop runs at wall-clock rate on a robot
//! and as fast as the CPU allows in simulation.

use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// A source of time in seconds that can wait.
pub trait Clock {
    /// Seconds since the clock's epoch.
    fn now_s(&self) -> f64;
    /// Returns once `now_s() >= t_s` (at once if that time has passed).
    fn sleep_until(&mut self, t_s: f64);
}

impl<C: Clock + ?Sized> Clock for &mut C {
    fn now_s(&self) -> f64 {
        (**self).now_s()
    }
    fn sleep_until(&mut self, t_s: f64) {
        (**self).sleep_until(t_s)
    }
}

impl<C: Clock + ?Sized> Clock for Box<C> {
    fn now_s(&self) -> f64 {
        (**self).now_s()
    }
    fn sleep_until(&mut self, t_s: f64) {
        (**self).sleep_until(t_s)
    }
}

fn process_epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// Monotonic seconds since this process first asked for the time.
pub fn monotonic_s() -> f64 {
    process_epoch().elapsed().as_secs_f64()
}

/// The monotonic wall clock shared by the whole process; its epoch is the first call.
#[derive(Debug, Clone, Copy, Default)]
pub struct WallClock;

impl Clock for WallClock {
    fn now_s(&self) -> f64 {
        monotonic_s()
    }

    fn sleep_until(&mut self, t_s: f64) {
        let now = monotonic_s();
        if t_s.is_finite() && t_s > now {
            std::thread::sleep(Duration::from_secs_f64(t_s - now));
        }
    }
}

/// A clock that moves only when told: `sleep_until` jumps straight to the requested time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ManualClock {
    now_s: f64,
}

impl ManualClock {
    /// A clock reading `start_s`.
    pub fn new(start_s: f64) -> Self {
        Self { now_s: start_s }
    }

    /// Moves the clock forward by `dt_s` (negative values are ignored).
    pub fn advance(&mut self, dt_s: f64) {
        if dt_s > 0.0 {
            self.now_s += dt_s;
        }
    }
}

impl Clock for ManualClock {
    fn now_s(&self) -> f64 {
        self.now_s
    }

    fn sleep_until(&mut self, t_s: f64) {
        if t_s > self.now_s {
            self.now_s = t_s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_only_moves_forward() {
        let mut c = ManualClock::new(1.0);
        c.sleep_until(3.0);
        assert_eq!(c.now_s(), 3.0);
        c.sleep_until(2.0);
        assert_eq!(c.now_s(), 3.0);
        c.advance(-1.0);
        assert_eq!(c.now_s(), 3.0);
        c.advance(0.5);
        assert_eq!(c.now_s(), 3.5);
    }

    #[test]
    fn wall_clock_sleeps_at_least_until_the_deadline() {
        let mut c = WallClock;
        let target = c.now_s() + 0.02;
        c.sleep_until(target);
        assert!(c.now_s() >= target);
    }
}
