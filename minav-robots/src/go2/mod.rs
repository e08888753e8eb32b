//! The Unitree Go2 over DDS: its message types with a CDR codec that reads both XCDR1 and
//! XCDR2 ([`cdr`], [`msg`], always compiled), and with feature `go2` RustDDS adapters
//! (`dds`) and the driver `Go2Robot`.
//!
//! The wire facts come from Unitree's SDKs (`unitree_sdk2`, `unitree_sdk2_python`) and their
//! IDL; what they leave open (the encapsulation CycloneDDS writes, what a 0 on the range topic
//! means, the LiDAR cloud's frame) is tolerated or configurable here.

pub mod cdr;
pub mod msg;

#[cfg(feature = "go2")]
pub mod dds;
#[cfg(feature = "go2")]
mod driver;
#[cfg(feature = "go2")]
pub use driver::{CloudSector, Go2Config, Go2Robot, LinkStats, RangeSource, StreamStats};
