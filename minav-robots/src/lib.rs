//! # minav-robots
//!
//! Robots for minav, and what every robot needs around it:
//!
//! - [`sim`]: the built-in maze simulator, a [`minav_core::Robot`] that needs no hardware,
//!   GPU or weights, with ground truth for evaluation; [`sim::eval`] runs a policy on seeded
//!   (start, goal photo) pairs and scores it (success, false arrivals, time, STL, a map).
//! - [`safety`]: the safety layer every command passes through (NaN rejection, clamping, the
//!   obstacle stop that still allows rotation and retreat, the watchdog, stop on drop).
//! - [`streamer`]: action-rate targets to a smoothed command-rate stream.
//!
//! - [`limo`]: the AgileX Limo's chassis frame codec and X2L LiDAR decoder, and with feature
//!   `limo` the serial driver `limo::LimoRobot`.
//! - [`go2`]: the Unitree Go2's DDS messages with an XCDR1/XCDR2 codec, and with feature `go2`
//!   the DDS driver `go2::Go2Robot` (RustDDS).
//! - [`camera`]: the [`camera::FrameSource`] trait hardware drivers take their frames from.
//!
//! ## Example: the simulator behind the safety layer
//!
//! ```
//! use minav_core::{Action, Robot};
//! use minav_robots::safety::{SafetyConfig, SafetyLayer};
//! use minav_robots::sim::{SimConfig, SimRobot};
//!
//! let sim = SimRobot::new(SimConfig::default())?;
//! let mut robot = SafetyLayer::new(sim, SafetyConfig::default())?;
//! for _ in 0..100 {
//!     robot.observe()?;                       // the layer keeps the latest scan
//!     robot.command(Action::new(1.0, 0.0, 0.0)?)?; // full speed ahead, into a wall eventually
//!     let t = robot.now_s() + 0.2;
//!     robot.wait_until(t)?;
//! }
//! let sim = robot.inner();
//! let pose = sim.true_pose();
//! assert!(sim.grid().clearance(pose.x, pose.y) > 0.2, "stopped before touching the wall");
//! # Ok::<(), minav_core::Error>(())
//! ```
//!
//! ## Crate features
//!
//! - `limo` (off by default): the Limo driver, with the `serialport` dependency (built without
//!   libudev, so nothing beyond Rust is needed).
//! - `go2` (off by default): the Go2 driver, with the `rustdds` dependency (pure Rust).
//!
//! ## Errors
//!
//! Everything reports [`minav_core::Error`]; a layout that does not parse is a
//! [`sim::LayoutError`] (converted to `Error::InvalidConfig` naming the line and column).

pub mod camera;
pub mod go2;
pub mod limo;
pub mod safety;
pub mod sim;
pub mod spec;
pub mod streamer;
#[cfg(all(feature = "limo", target_os = "linux", target_pointer_width = "64"))]
pub mod v4l2;

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
