//! The [`Robot`] trait: observe, command, stop.

use crate::clock::{Clock, WallClock};
use crate::error::Result;
use crate::types::{Action, Observation, VelocityLimits};

/// A robot the pipeline can drive: the simulator, a Go2, a Limo, or a user's own.
///
/// Contract (checked by `minav_core::testing::check_robot`): `observe` returns a frame and a
/// finite timestamp that never goes backwards; `command` accepts any valid [`Action`] and returns
/// the action actually executed (after the robot's own limits or safety layer), itself valid;
/// `stop` leaves the robot still; [`limits`](Robot::limits) are valid.
///
/// Time: the loops read [`now_s`](Robot::now_s) and wait with [`wait_until`](Robot::wait_until).
/// The defaults use the process's monotonic [`WallClock`], which is right for hardware; a
/// simulator overrides both to step its physics in simulated time instead of sleeping.
pub trait Robot {
    /// The latest observation.
    ///
    /// # Errors
    ///
    /// [`Error::Robot`](crate::Error::Robot) if the robot cannot be read (a silent peer, an
    /// unplugged device).
    fn observe(&mut self) -> Result<Observation>;

    /// Sends a normalised command and returns the action actually executed.
    ///
    /// # Errors
    ///
    /// [`Error::Robot`](crate::Error::Robot) if the command could not be delivered; the robot
    /// must then be stopped by the implementation.
    fn command(&mut self, action: Action) -> Result<Action>;

    /// Stops all motion.
    ///
    /// # Errors
    ///
    /// [`Error::Robot`](crate::Error::Robot) if the stop could not be delivered.
    fn stop(&mut self) -> Result<()>;

    /// The velocities an action component of 1 stands for.
    fn limits(&self) -> VelocityLimits;

    /// Prepares the robot (stand up, enable the chassis). Default: nothing.
    ///
    /// # Errors
    ///
    /// The implementation's failure.
    fn start(&mut self) -> Result<()> {
        Ok(())
    }

    /// Releases the robot (lie down, disable). Default: nothing.
    ///
    /// # Errors
    ///
    /// The implementation's failure.
    fn shutdown(&mut self) -> Result<()> {
        Ok(())
    }

    /// The robot's clock, seconds. Default: the monotonic wall clock.
    fn now_s(&self) -> f64 {
        WallClock.now_s()
    }

    /// Lets time pass until `t_s` on the robot's clock. Default: sleep on the wall clock.
    ///
    /// # Errors
    ///
    /// The implementation's failure (a simulator's physics step, say).
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        WallClock.sleep_until(t_s);
        Ok(())
    }

    /// A short name recorded in metadata. Default `"robot"`.
    fn name(&self) -> String {
        "robot".into()
    }
}

impl<R: Robot + ?Sized> Robot for &mut R {
    fn observe(&mut self) -> Result<Observation> {
        (**self).observe()
    }
    fn command(&mut self, action: Action) -> Result<Action> {
        (**self).command(action)
    }
    fn stop(&mut self) -> Result<()> {
        (**self).stop()
    }
    fn limits(&self) -> VelocityLimits {
        (**self).limits()
    }
    fn start(&mut self) -> Result<()> {
        (**self).start()
    }
    fn shutdown(&mut self) -> Result<()> {
        (**self).shutdown()
    }
    fn now_s(&self) -> f64 {
        (**self).now_s()
    }
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        (**self).wait_until(t_s)
    }
    fn name(&self) -> String {
        (**self).name()
    }
}

impl<R: Robot + ?Sized> Robot for Box<R> {
    fn observe(&mut self) -> Result<Observation> {
        (**self).observe()
    }
    fn command(&mut self, action: Action) -> Result<Action> {
        (**self).command(action)
    }
    fn stop(&mut self) -> Result<()> {
        (**self).stop()
    }
    fn limits(&self) -> VelocityLimits {
        (**self).limits()
    }
    fn start(&mut self) -> Result<()> {
        (**self).start()
    }
    fn shutdown(&mut self) -> Result<()> {
        (**self).shutdown()
    }
    fn now_s(&self) -> f64 {
        (**self).now_s()
    }
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        (**self).wait_until(t_s)
    }
    fn name(&self) -> String {
        (**self).name()
    }
}

/// A robot that can be interrupted from another thread (a Ctrl-C handler, a watchdog): it
/// passes everything through to `R`, but once its flag is set every command fails with
/// [`Error::Robot`](crate::Error::Robot), so that the collect and navigate loops end at once
/// and stop the robot on their way out.
///
/// ```
/// use std::sync::Arc;
/// use std::sync::atomic::{AtomicBool, Ordering};
/// use minav_core::robot::Interruptible;
/// use minav_core::testing::FakeRobot;
/// use minav_core::{Action, Pose2, Robot};
///
/// let flag = Arc::new(AtomicBool::new(false));
/// let mut robot = Interruptible::new(FakeRobot::new(Pose2::new(0.0, 0.0, 0.0)), flag.clone());
/// robot.command(Action::new(1.0, 0.0, 0.0)?)?;
/// flag.store(true, Ordering::SeqCst); // e.g. in a Ctrl-C handler
/// let e = robot.command(Action::new(1.0, 0.0, 0.0)?).unwrap_err();
/// assert!(e.to_string().contains("interrupted"));
/// assert_eq!(robot.inner().commands.len(), 1, "the second command never reached the robot");
/// # Ok::<(), minav_core::Error>(())
/// ```
#[derive(Debug)]
pub struct Interruptible<R> {
    inner: R,
    flag: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl<R: Robot> Interruptible<R> {
    /// `inner`, interrupted once `flag` is set.
    pub fn new(inner: R, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Self {
        Self { inner, flag }
    }

    /// The robot inside.
    pub fn inner(&self) -> &R {
        &self.inner
    }

    /// True once the flag is set.
    pub fn interrupted(&self) -> bool {
        self.flag.load(std::sync::atomic::Ordering::SeqCst)
    }
}

impl<R: Robot> Robot for Interruptible<R> {
    fn observe(&mut self) -> Result<Observation> {
        self.inner.observe()
    }
    fn command(&mut self, action: Action) -> Result<Action> {
        if self.interrupted() {
            return Err(crate::Error::Robot(format!("{}: interrupted", self.inner.name())));
        }
        self.inner.command(action)
    }
    fn stop(&mut self) -> Result<()> {
        self.inner.stop()
    }
    fn limits(&self) -> VelocityLimits {
        self.inner.limits()
    }
    fn start(&mut self) -> Result<()> {
        self.inner.start()
    }
    fn shutdown(&mut self) -> Result<()> {
        self.inner.shutdown()
    }
    fn now_s(&self) -> f64 {
        self.inner.now_s()
    }
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        self.inner.wait_until(t_s)
    }
    fn name(&self) -> String {
        self.inner.name()
    }
}
