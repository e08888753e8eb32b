//! A run directory as the stages after training read it: its checkpoints ranked by FQE
//! (`ranking.json`, kept while the checkpoints and settings are the same), the best of them, and
//! a trained policy loaded with the checks that it fits the dataset it will see.
//!
//! ```no_run
//! # fn main() -> minav_core::Result<()> {
//! use minav_core::processed::{ProcessedDataset, ProcessedMeta};
//! use minav_rl::run::{Policy, rank_run};
//!
//! let data = ProcessedDataset::load("quickstart/localized".as_ref())?;
//! let run = std::path::Path::new("quickstart/run");
//! let selection = rank_run(&data, run, &minav_rl::FqeConfig::default(), None, false, &mut |_, _| {})?;
//! println!("FQE's choice: {}", selection.ranking.ranking[0].checkpoint.display());
//! let policy = Policy::best_of(run, &data.meta)?;
//! # let _ = policy;
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use minav_core::processed::{ProcessedDataset, ProcessedMeta};
use minav_core::{Error, OfflineAgent, Result};

use crate::train::{DATASET_STAMP, DatasetStamp, TrainConfig, check_dataset, list_checkpoints, run_config};
use crate::{BatchSampler, FqeConfig, HindsightGoalSampler, Ranking};

/// The file in a run directory that holds its FQE ranking.
pub const RANKING: &str = "ranking.json";

/// The checkpoint directories of the run in `run`, by step.
///
/// # Errors
///
/// [`Error::Io`] naming the directory that cannot be read.
pub fn checkpoints(run: &Path) -> Result<Vec<PathBuf>> {
    Ok(list_checkpoints(run)?.into_iter().map(|(_, dir)| dir).collect())
}

/// The best checkpoint of the run's [`RANKING`] (written by [`rank_run`]).
///
/// # Errors
///
/// [`Error::Io`] when the run has no ranking (the message says to rank it first),
/// [`Error::Json`] when the file is not a ranking, [`Error::Inconsistent`] when it ranks
/// nothing.
pub fn best_checkpoint(run: &Path) -> Result<PathBuf> {
    let path = run.join(RANKING);
    if !path.is_file() {
        return Err(Error::io(
            &path,
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "the run has no ranking; rank its checkpoints with FQE first (`select`, minav_rl::run::rank_run), \
                 or name a checkpoint",
            ),
        ));
    }
    let ranking: Ranking = minav_core::files::read_json(&path)?;
    ranking.ranking.first().map(|r| r.checkpoint.clone()).ok_or_else(|| Error::Inconsistent {
        path,
        field: "ranking".into(),
        reason: "ranks no checkpoint".into(),
    })
}

/// The ranking kept at `path` (a run's [`RANKING`]) if it ranks exactly `checkpoints` with
/// `config`, with a privileged critic or without as asked, also when the run directory was
/// moved or copied since (its checkpoints are then found by name, and the file is rewritten
/// with their new paths; [`Ranking::relocated`]), and each checkpoint still holds the bytes it
/// was ranked with ([`Ranking::same_content`]). FQE is seeded, so fitting it again would give
/// the same scores. `None` for a missing or unreadable file, one made for other checkpoints,
/// contents or settings, or one that kept no contents: the caller fits and replaces it.
///
/// # Errors
///
/// If a checkpoint cannot be read, or a relocated ranking cannot be written back.
pub fn kept_ranking(
    path: &Path,
    checkpoints: &[PathBuf],
    config: &FqeConfig,
    privileged_critic: bool,
) -> Result<Option<Ranking>> {
    let Ok(previous) = minav_core::files::read_json::<Ranking>(path) else { return Ok(None) };
    let Some(kept) = previous.relocated(checkpoints).filter(|r| r.ranks(checkpoints, config, privileged_critic)) else {
        return Ok(None);
    };
    if !kept.same_content()? {
        return Ok(None);
    }
    if kept != previous {
        minav_core::files::write_json(path, &kept)?;
    }
    Ok(Some(kept))
}

/// Fits FQE for every checkpoint of a run trained with `train` on `data` and writes the
/// ranking to `out` ([`select_with_critic`](crate::select_with_critic)): goals relabelled and
/// rewarded as in training, and for a run whose critic learned on pose features
/// (`train.pose_critic`), FQE critics on the same pose features. `threads` is passed to
/// [`load_agent`](crate::checkpoint::load_agent). `progress` gets the FQE updates done and
/// their total.
///
/// # Errors
///
/// If the samplers cannot be built (no valid goals, no poses for a pose critic) or FQE fails
/// for a checkpoint.
pub fn fit_ranking(
    data: &ProcessedDataset,
    train: &TrainConfig,
    checkpoints: &[PathBuf],
    fqe: &FqeConfig,
    threads: Option<usize>,
    out: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Ranking> {
    let sampler = HindsightGoalSampler::new(train.hindsight)?;
    let batches = BatchSampler::new(data, &sampler, train.reward)?;
    let pose_data = train.pose_critic.map(|pc| crate::train::pose_dataset(data, &pc)).transpose()?;
    let critic_batches =
        pose_data.as_ref().map(|p| crate::train::critic_sampler(data, p, &sampler, train)).transpose()?;
    let per_checkpoint = fqe.updates_per_checkpoint();
    let total = per_checkpoint * checkpoints.len() as u64;
    crate::select_with_critic(
        checkpoints,
        &mut |d| crate::checkpoint::load_agent(d, threads),
        &batches,
        critic_batches.as_ref(),
        fqe,
        Some(out),
        &mut |k, t, _| progress(k as u64 * per_checkpoint + t, total),
    )
}

/// What [`rank_run`] gives.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// The checkpoints, best first.
    pub ranking: Ranking,
    /// True if the run's ranking was kept rather than fitted again.
    pub kept: bool,
}

/// Ranks the checkpoints of the run in `run`, trained on `data`, by FQE with `fqe`, into the
/// run's [`RANKING`]: the ranking there is kept when it ranks the same checkpoints with the
/// same settings ([`kept_ranking`]; `refit` fits again anyway), else fitted
/// ([`fit_ranking`], with the run's own hindsight, reward and critic settings).
///
/// # Errors
///
/// [`Error::InvalidConfig`] when `data` is not the run's dataset, [`Error::Inconsistent`] when
/// the run has no checkpoints, and [`fit_ranking`]'s.
pub fn rank_run(
    data: &ProcessedDataset,
    run: &Path,
    fqe: &FqeConfig,
    threads: Option<usize>,
    refit: bool,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Selection> {
    check_dataset(run, data)?;
    let checkpoints = checkpoints(run)?;
    if checkpoints.is_empty() {
        return Err(Error::Inconsistent {
            path: run.join("checkpoints"),
            field: "checkpoints".into(),
            reason: "no checkpoints (checkpoints/step-N/agent.json) to rank".into(),
        });
    }
    let train = run_config(run)?;
    let out = run.join(RANKING);
    if !refit && let Some(ranking) = kept_ranking(&out, &checkpoints, fqe, train.pose_critic.is_some())? {
        return Ok(Selection { ranking, kept: true });
    }
    let ranking = fit_ranking(data, &train, &checkpoints, fqe, threads, &out, progress)?;
    Ok(Selection { ranking, kept: false })
}

/// A trained policy, loaded from its checkpoint.
pub struct Policy {
    /// The checkpoint directory it was loaded from.
    pub checkpoint: PathBuf,
    /// The agent, as the checkpoint's `agent.json` names it (TD3+BC or GCIVL).
    pub agent: Box<dyn OfflineAgent>,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy").field("checkpoint", &self.checkpoint).field("steps", &self.agent.steps()).finish()
    }
}

impl Policy {
    /// The best checkpoint of the run in `run` ([`best_checkpoint`]), checked against the
    /// dataset it will see ([`Policy::load`]).
    ///
    /// # Errors
    ///
    /// [`best_checkpoint`]'s and [`Policy::load`]'s.
    pub fn best_of(run: &Path, meta: &ProcessedMeta) -> Result<Self> {
        Self::load(&best_checkpoint(run)?, meta)
    }

    /// The checkpoint in `checkpoint` (`run/checkpoints/step-N`). When its run records the
    /// dataset it was trained on (`dataset.json`), that dataset's frames and dimension must be
    /// `meta`'s: a policy trained on another encoder's embeddings is refused here rather than
    /// driving on features it never saw.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the run's `dataset.json` for another dataset;
    /// [`load_agent`](crate::checkpoint::load_agent)'s.
    pub fn load(checkpoint: &Path, meta: &ProcessedMeta) -> Result<Self> {
        if let Some(run) = checkpoint.parent().and_then(Path::parent) {
            let stamp_path = run.join(DATASET_STAMP);
            if stamp_path.is_file() {
                let stamp: DatasetStamp = minav_core::files::read_json(&stamp_path)?;
                if (stamp.frames, stamp.dim) != (meta.frames, meta.dim) {
                    return Err(Error::config(
                        "dataset",
                        stamp_path.display().to_string(),
                        format!(
                            "the policy was trained on a dataset of {} frames of d = {}, and this one has {} frames of \
                             d = {} ({}); use the dataset it was trained on",
                            stamp.frames, stamp.dim, meta.frames, meta.dim, meta.encoder
                        ),
                    ));
                }
            }
        }
        let agent = crate::checkpoint::load_agent(checkpoint, None)?;
        Ok(Self { checkpoint: checkpoint.to_owned(), agent })
    }
}
