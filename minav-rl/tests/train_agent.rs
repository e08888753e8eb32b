//! `train_agent`: a user's own agent is trained, checkpointed, stopped and resumed by the same
//! loop as the built-in ones, and sees the same batches whether or not it was interrupted.

use std::ops::ControlFlow;
use std::path::Path;

use minav_core::{Action, Batch, Error, Metrics, OfflineAgent, Result};
use minav_rl::testing_data::line_dataset;
use minav_rl::train::{TrainConfig, list_checkpoints, train_agent};
use minav_rl::{HindsightConfig, HindsightGoalSampler};
use rand::Rng;

/// Remembers a digest of every batch it was given and one draw from the update's RNG.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Tally {
    seen: Vec<(u64, u32)>,
}

fn digest(batch: &Batch) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325_u64;
    for v in batch.states.iter().chain(batch.actions.iter()).chain(batch.actor_goals.iter()).chain(batch.rewards.iter())
    {
        h = (h ^ u64::from(v.to_bits())).wrapping_mul(0x1000_0000_01b3);
    }
    h
}

impl OfflineAgent for Tally {
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics> {
        self.seen.push((digest(batch), rng.next_u32()));
        let mut m = Metrics::new();
        m.insert("batch".into(), batch.len() as f64);
        Ok(m)
    }
    fn act(&self, _s: &[f32], _g: &[f32]) -> Result<Action> {
        Action::new(0.0, 0.0, 0.0)
    }
    fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        minav_core::files::write_json(&dir.join("tally.json"), self)
    }
    fn load(&mut self, dir: &Path) -> Result<()> {
        *self = minav_core::files::read_json(&dir.join("tally.json"))?;
        Ok(())
    }
    fn steps(&self) -> u64 {
        self.seen.len() as u64
    }
}

fn config() -> TrainConfig {
    TrainConfig { steps: 30, batch_size: 8, checkpoint_every: 10, log_every: 5, seed: 4, ..TrainConfig::default() }
}

#[test]
fn a_users_agent_is_checkpointed_stopped_and_resumed_with_the_same_batches() {
    let data = line_dataset(3, 25, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();

    let (whole, parts) = (dir.path().join("whole"), dir.path().join("parts"));
    let mut straight = Tally::default();
    let s = train_agent(&data, &sampler, &mut straight, &whole, &config(), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.steps, s.resumed_from, s.stopped_early), (30, 0, false));
    let steps: Vec<u64> = list_checkpoints(&whole).unwrap().iter().map(|c| c.0).collect();
    assert_eq!(steps, [10, 20, 30]);
    assert!(whole.join("metrics.jsonl").exists() && whole.join("dataset.json").exists());

    // Stopped at step 15 (a final checkpoint), then resumed by a fresh agent from the run.
    let mut first = Tally::default();
    let s = train_agent(&data, &sampler, &mut first, &parts, &config(), &mut |p| {
        if p.step >= 15 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .unwrap();
    assert_eq!((s.steps, s.stopped_early), (15, true));
    let mut resumed = Tally::default();
    let s = train_agent(&data, &sampler, &mut resumed, &parts, &config(), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.steps, s.resumed_from), (30, 15));
    assert_eq!(resumed, straight, "the same batches and RNG draws, step by step");
    assert_eq!(
        std::fs::read(parts.join("checkpoints/step-0000030/tally.json")).unwrap(),
        std::fs::read(whole.join("checkpoints/step-0000030/tally.json")).unwrap()
    );
}

#[test]
fn a_run_of_another_dataset_or_a_bad_loop_setting_is_refused() {
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let go = &mut |_: &minav_rl::train::TrainProgress| ControlFlow::Continue(());
    train_agent(&line_dataset(3, 25, 6), &sampler, &mut Tally::default(), &run, &config(), go).unwrap();
    let e = train_agent(&line_dataset(3, 26, 6), &sampler, &mut Tally::default(), &run, &config(), go).unwrap_err();
    assert!(e.to_string().contains("another dataset"), "{e}");
    let bad = TrainConfig { batch_size: 0, ..config() };
    let e = train_agent(&line_dataset(3, 25, 6), &sampler, &mut Tally::default(), &run, &bad, go).unwrap_err();
    assert!(e.to_string().contains("batch_size"), "{e}");
}
