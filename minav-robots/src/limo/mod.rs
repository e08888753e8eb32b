//! The AgileX Limo: the chassis's serial frame protocol, the EAI X2L LiDAR stream and (feature
//! `limo`) the driver that speaks both over serial ports.
//!
//! The codecs ([`protocol`], [`lidar`]) are plain functions and types, always compiled, so
//! they can be tested and reused without the serial dependency. The wire facts come from
//! AgileX's `limo_ros` driver and EAI's X2 manual; what they leave open is configurable here
//! ([`lidar::LidarMounting`], the motion mode, the fault mask).

pub mod lidar;
pub mod protocol;

#[cfg(feature = "limo")]
mod driver;
#[cfg(feature = "limo")]
pub use driver::{LimoConfig, LimoRobot, LimoStatus};
