//! # minav-rl
//!
//! The learning half of minav: hindsight goal relabelling ([`HindsightGoalSampler`]), batch
//! assembly from a processed dataset ([`BatchSampler`]), goal-conditioned TD3+BC ([`Td3Bc`]) and
//! implicit V-learning ([`Gcivl`], optionally with a privileged critic that learns on
//! [`PoseFeatures`] of the recorded poses while the actor sees images), their checkpoints in
//! PyTorch layout ([`checkpoint`]), the training loop ([`train()`]), and fitted Q-evaluation with
//! checkpoint selection ([`fqe`]). A run directory's checkpoints are ranked once and the best
//! policy loaded back, checked against its dataset, by [`run`]; every setting of the pipeline
//! from exploration to navigation is one value, [`recipe::Recipe`], with the quickstart's
//! configuration and the paper's method as presets.
//!
//! The networks are small MLPs with hand-written gradients on faer matrix products ([`nn`]):
//! the method's actor and critics are three- and four-layer ReLU MLPs, for which a direct
//! implementation is faster on a laptop CPU than a general autodiff framework, and easy to check
//! against PyTorch. Each update also runs on a burn device, a GPU with the `wgpu` or `cuda`
//! feature ([`BurnTd3Bc`], [`BurnGcivl`], and FQE's fit with [`FqeConfig::device`]), chosen by
//! a config's `device`; checkpoints are the same files on every device.
//!
//! ## Example: train on a dataset and act
//!
//! ```
//! use minav_core::{OfflineAgent, RewardConfig};
//! use minav_core::processed::ProcessedDataset;
//! use minav_rl::{BatchSampler, HindsightConfig, HindsightGoalSampler, Normalizer, Td3Bc, Td3BcConfig};
//! use rand::SeedableRng;
//! # fn dataset() -> ProcessedDataset { minav_rl::testing_data::line_dataset(4, 30, 8) }
//! let data: ProcessedDataset = dataset(); // e.g. ProcessedDataset::load(path)?
//! let sampler = HindsightGoalSampler::new(HindsightConfig::default())?;
//! let batches = BatchSampler::new(&data, &sampler, RewardConfig::default())?;
//! let config = Td3BcConfig { hidden: 32, ..Td3BcConfig::default() };
//! let mut agent = Td3Bc::new(config, Normalizer::fit(data.embeddings.view())?)?;
//! let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
//! for _ in 0..10 {
//!     let batch = batches.sample(64, &mut rng)?;
//!     agent.update(&batch, &mut rng)?;
//! }
//! let action = agent.act(&batches.state(5), data.embeddings.row(20).as_slice().unwrap())?;
//! assert!(action.vx().abs() <= 1.0);
//! # Ok::<(), minav_core::Error>(())
//! ```
//!
//! ## Errors
//!
//! Everything reports [`minav_core::Error`]; a checkpoint that does not fit names the tensor and
//! both shapes.

pub mod arrival;
pub mod batch;
pub mod burn_agent;
pub mod burn_gcivl;
pub mod checkpoint;
pub mod fqe;
pub mod gcivl;
pub mod nn;
pub mod normalizer;
pub mod plot;
pub mod recipe;
pub mod run;
/// Pose features, defined in `minav-core` (where the localizing encoder uses them too) and
/// re-exported here under their old path.
pub use minav_core::pose_features;
pub mod sampler;
#[cfg(feature = "sim")]
pub mod sim;
pub mod td3bc;
#[doc(hidden)]
pub mod testing_data;
pub mod train;

pub use arrival::{ArrivalHead, ArrivalHeadConfig};
pub use batch::BatchSampler;
pub use burn_agent::{BurnTd3Bc, burn_device};
pub use burn_gcivl::BurnGcivl;
pub use fqe::{EvalPairs, Fqe, FqeConfig, Lead, Ranked, Ranking, paired_difference, select, select_with_critic};
pub use gcivl::{Extraction, Gcivl, GcivlConfig, TeacherConfig};
pub use minav_core::pose_features::{PoseFeatureConfig, PoseFeatures};
pub use normalizer::Normalizer;
pub use sampler::{FutureOffset, GoalMixture, HindsightConfig, HindsightGoalSampler};
pub use td3bc::{Td3Bc, Td3BcConfig, TwinTarget};
pub use train::{Algorithm, CriticReward, TrainConfig, train};

/// The README's examples, compiled and run as doctests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
