//! The AgileX Limo: the chassis's serial frame protocol, the EAI X2L LiDAR stream and (feature
//! `limo`) the driver that speaks both over serial ports.
//!
//! The codecs ([`protocol`], [`lidar`]) are plain functions and types, always compiled, so
//! they can be tested and reused without the serial dependency. Facts and their sources are in
//! the repository's `specs/robots.md` section 2; what is marked UNCONFIRMED there is
//! configurable here ([`lidar::LidarMounting`], the motion mode, the fault mask).

pub mod lidar;
pub mod protocol;

#[cfg(feature = "limo")]
mod driver;
#[cfg(feature = "limo")]
pub use driver::{LimoConfig, LimoRobot, LimoStatus};
