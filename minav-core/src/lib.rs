//! # minav-core
//!
//! The crate every other `minav-*` crate builds on: the five traits a user implements to swap
//! in their own part ([`Encoder`], [`NoiseProcess`], [`GoalSampler`], [`OfflineAgent`],
//! [`Robot`]), the shared value types ([`Action`], [`Pose2`], [`RgbImage`], [`Observation`],
//! [`FrameStack`]), the goal similarity and sparse reward, the two on-disk formats between
//! pipeline stages ([`recording`] and [`processed`]), the evaluation [`metrics`], and the
//! [`collect`](loops::collect) and [`navigate`](loops::navigate) loops written against the traits only.
//! The navigate loop's arrival decision is pluggable too ([`ArrivalTest`]; the method's
//! [`SimilarityArrival`] by default, another through [`loops::navigate_until`]). Any encoder
//! can be looked up in the exploration ([`localize`]): its features become the
//! [`pose_features`] of where the recorded frames nearest each view were taken; a robot's
//! drifting odometry is first made one map by pose-graph optimisation with loop closures
//! ([`posegraph`]).
//!
//! minav learns image-goal navigation offline: a robot explores with pink noise, its frames are
//! turned into frozen features, goals are relabelled in hindsight, a TD3+BC policy is trained,
//! fitted Q-evaluation picks the checkpoint, and the policy drives to a goal given as one photo.
//!
//! ## Swapping in your own part
//!
//! Every trait is object safe and takes randomness as `&mut dyn Rng`, so a user's type slots in
//! as a `Box<dyn Trait>` or a `&mut dyn Trait` wherever a built-in one would. Here a user's
//! exploration noise (a slow sweep) drives a tiny user robot through the real collect loop,
//! into a real recording, which is read back:
//!
//! ```
//! use std::ops::ControlFlow;
//! use minav_core::{Action, NoiseProcess, Observation, Result, RgbImage, Robot, VelocityLimits};
//! use minav_core::clock::{Clock, ManualClock};
//! use minav_core::loops::{collect, CollectConfig};
//! use minav_core::recording::{RecordingMeta, RecordingReader, RecordingWriter};
//! use rand::{Rng, SeedableRng};
//!
//! /// A user's noise: a deterministic sweep of the yaw rate.
//! struct Sweep { t: u32 }
//! impl NoiseProcess for Sweep {
//!     fn dims(&self) -> usize { 3 }
//!     fn sample(&mut self, _rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
//!         self.t += 1;
//!         out.copy_from_slice(&[0.2, 0.0, ((self.t as f32) * 0.1).sin()]);
//!         Ok(())
//!     }
//! }
//!
//! /// A user's robot that sees a grey frame and runs on a manual clock.
//! struct Dummy { clock: ManualClock }
//! impl Robot for Dummy {
//!     fn observe(&mut self) -> Result<Observation> {
//!         Ok(Observation::new(self.clock.now_s(), RgbImage::filled(16, 16, [90, 90, 90])?))
//!     }
//!     fn command(&mut self, action: Action) -> Result<Action> { Ok(action) }
//!     fn stop(&mut self) -> Result<()> { Ok(()) }
//!     fn limits(&self) -> VelocityLimits { VelocityLimits::default() }
//!     fn now_s(&self) -> f64 { self.clock.now_s() }
//!     fn wait_until(&mut self, t_s: f64) -> Result<()> { self.clock.sleep_until(t_s); Ok(()) }
//! }
//!
//! let dir = tempfile::tempdir().unwrap();
//! let meta = RecordingMeta::new("dummy", "sweep", 5.0, VelocityLimits::default());
//! let mut writer = RecordingWriter::create(dir.path(), &meta)?;
//! let mut robot: Box<dyn Robot> = Box::new(Dummy { clock: ManualClock::new(0.0) });
//! let mut noise: Box<dyn NoiseProcess> = Box::new(Sweep { t: 0 });
//! let config = CollectConfig { total_steps: 25, steps_per_episode: 10, ..CollectConfig::default() };
//! let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
//! let summary = collect(&mut *robot, &mut *noise, &mut writer, &config, &mut rng, &mut |_| ControlFlow::Continue(()))?;
//! writer.finish()?;
//! assert_eq!((summary.steps, summary.episodes), (25, 3));
//!
//! let (records, report) = RecordingReader::open(dir.path())?.read_all()?;
//! assert_eq!(records.len(), 25);
//! assert!(report.torn_tail.is_none());
//! assert!((records[24].timestamp_s - 24.0 / 5.0).abs() < 1e-9); // simulated time, no sleeping
//! # Ok::<(), minav_core::Error>(())
//! ```
//!
//! ## Crate features
//!
//! - `testing` (off by default): the module `testing`, the conformance kit that checks any
//!   implementation of the five traits (and of `ArrivalTest`) against their contracts, a fake
//!   robot of plain kinematics (`testing::FakeRobot`) to drive loops and agents against without
//!   a simulator, and proptest strategies for the shared types. Enable it in your
//!   `[dev-dependencies]`.
//!
//! ## Errors
//!
//! One error enum, [`Error`], `#[non_exhaustive]`. A user implementation returns its own error
//! through [`Error::plugin`], which keeps it as the source.

pub mod agent;
pub mod aliasing;
pub mod arrival;
pub mod clock;
pub mod device;
pub mod encoder;
pub mod error;
pub mod files;
pub mod frame_stack;
pub mod goal;
pub mod localize;
pub mod loops;
pub mod metrics;
pub mod noise;
pub mod pose_features;
pub mod posegraph;
pub mod process;
pub mod processed;
pub mod readout;
pub mod recording;
pub mod reward;
pub mod robot;
pub mod switch;
#[cfg(feature = "testing")]
pub mod testing;
pub mod types;
pub mod waypoints;

pub use agent::{Batch, Metrics, OfflineAgent};
pub use arrival::{ArrivalTest, Both, Either, SimilarityArrival};
pub use device::ComputeDevice;
pub use encoder::{Encoded, Encoder, GoalFilter, GoalFilterConfig, JpegRoundTrip, PatchGoalFilter, PixelGoalFilter};
pub use error::{BoxError, Error, Result};
pub use frame_stack::{FrameStack, STACK_LEN};
pub use goal::{DatasetIndex, GoalRole, GoalSampler};
pub use noise::NoiseProcess;
pub use reward::{RewardConfig, similarity, sparse_reward};
pub use robot::Robot;
pub use types::{Action, Observation, Pose2, RgbImage, Scan, VelocityLimits};

/// The version of this crate, recorded in every `meta.json`.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
