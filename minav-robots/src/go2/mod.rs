//! The Unitree Go2 over DDS: its message types with a CDR codec that reads both XCDR1 and
//! XCDR2 ([`cdr`], [`msg`], always compiled), and with feature `go2` RustDDS adapters
//! (`dds`) and the driver `Go2Robot`.
//!
//! Facts and their sources are in the repository's `specs/robots.md` section 1; what is
//! UNCONFIRMED there (the encapsulation Cyclone writes, the meaning of the range topic, the
//! LiDAR cloud's frame) is tolerated or configurable here.

pub mod cdr;
pub mod msg;

#[cfg(feature = "go2")]
pub mod dds;
#[cfg(feature = "go2")]
mod driver;
#[cfg(feature = "go2")]
pub use driver::{CloudSector, Go2Config, Go2Robot, RangeSource};
