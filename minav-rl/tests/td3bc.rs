//! TD3+BC: the conformance kit, exact save/load and resume, checkpoint errors, and learning on a
//! task with a known optimal policy.

use minav_core::testing::check_agent;
use minav_core::{OfflineAgent, RewardConfig};
use minav_rl::testing_data::{line_dataset, line_reach};
use minav_rl::{BatchSampler, HindsightConfig, HindsightGoalSampler, Normalizer, Td3Bc, Td3BcConfig};
use rand::SeedableRng;

fn rng(seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed)
}

fn small(d: usize, seed: u64) -> Td3Bc {
    let data = line_dataset(3, 20, d);
    Td3Bc::new(
        Td3BcConfig { hidden: 16, seed, threads: 1, ..Td3BcConfig::default() },
        Normalizer::fit(data.embeddings.view()).unwrap(),
    )
    .unwrap()
}

#[test]
fn passes_the_conformance_kit() {
    let data = line_dataset(4, 20, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let batch = bs.sample(16, &mut rng(0)).unwrap();
    check_agent(&mut || Box::new(small(6, 3)), &batch, 5).unwrap();
}

#[test]
fn load_then_continue_equals_never_stopping() {
    let data = line_dataset(4, 25, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let batches: Vec<_> = {
        let mut r = rng(1);
        (0..12).map(|_| bs.sample(32, &mut r).unwrap()).collect()
    };
    let mut straight = small(6, 4);
    let mut r1 = rng(2);
    for b in &batches {
        straight.update(b, &mut r1).unwrap();
    }
    let mut first = small(6, 4);
    let mut r2 = rng(2);
    for b in &batches[..7] {
        first.update(b, &mut r2).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    first.save(dir.path()).unwrap();
    let mut resumed = small(6, 99); // different init: everything must come from the checkpoint
    resumed.load(dir.path()).unwrap();
    assert_eq!(resumed.state(), first.state(), "save -> load is the identity");
    assert_eq!(resumed.normalizer(), first.normalizer());
    for b in &batches[7..] {
        resumed.update(b, &mut r2).unwrap();
    }
    assert_eq!(resumed.state(), straight.state(), "resumed training matches never stopping, bit for bit");
    assert_eq!(resumed.steps(), 12);
}

#[test]
fn bad_checkpoints_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let agent = small(6, 1);
    agent.save(dir.path()).unwrap();
    // Another dimension.
    let mut other = small(5, 1);
    let err = other.load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("d = 5") && err.contains("d = 6"), "{err}");
    // A damaged tensor file.
    let model = dir.path().join("model.safetensors");
    let mut bytes = std::fs::read(&model).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&model, &bytes).unwrap();
    let mut a = small(6, 1);
    let err = a.load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("model.safetensors"), "{err}");
    // A missing directory.
    assert!(a.load(&dir.path().join("absent")).unwrap_err().to_string().contains("absent"));
    // An unknown schema version.
    agent.save(dir.path()).unwrap();
    let meta = dir.path().join("agent.json");
    std::fs::write(&meta, std::fs::read_to_string(&meta).unwrap().replace("\"version\": 1", "\"version\": 3")).unwrap();
    assert!(a.load(dir.path()).unwrap_err().to_string().contains("v3"));
    // Bad configs.
    assert!(
        Td3Bc::new(Td3BcConfig { gamma: 1.0, ..Td3BcConfig::default() }, Normalizer::identity(4))
            .unwrap_err()
            .to_string()
            .contains("gamma")
    );
    assert!(Td3Bc::new(Td3BcConfig { policy_freq: 0, ..Td3BcConfig::default() }, Normalizer::identity(4)).is_err());
    for bad in [[1.0, 0.0], [0.0, 0.0], [f32::NAN, 1.0]] {
        let cfg = Td3BcConfig { target_range: bad, ..Td3BcConfig::default() };
        assert!(Td3Bc::new(cfg, Normalizer::identity(4)).unwrap_err().to_string().contains("target_range"));
    }
}

#[test]
fn td_targets_are_clipped_to_the_range_of_returns() {
    use minav_rl::td3bc::td_target;
    let unit = [0.0, 1.0];
    assert_eq!(td_target(0.0, 0.0, 0.99, -0.5, unit), 0.0);
    assert_eq!(td_target(1.0, 1.0, 0.99, 7.0, unit), 1.0);
    assert_eq!(td_target(0.0, 0.0, 0.5, 0.5, unit), 0.25);
    assert_eq!(td_target(0.0, 0.0, 0.99, -0.5, [f32::NEG_INFINITY, f32::INFINITY]), -0.495);
}

/// Target critics fixed at Q1' = 0.2 and Q2' = 0.6: unrewarded transitions get gamma x 0.2 with
/// the min (the default) and gamma x 0.4 with the mean; the burn agent agrees on both.
#[test]
fn twin_targets_combine_by_min_or_mean() {
    use minav_rl::{BurnTd3Bc, TwinTarget, burn_device};
    let data = line_dataset(4, 20, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let mut batch = bs.sample(32, &mut rng(5)).unwrap();
    batch.rewards.fill(0.0);
    batch.terminated.fill(0.0);
    let target = |twin: TwinTarget, burn: bool| {
        let cfg = Td3BcConfig { hidden: 16, threads: 1, twin_target: twin, ..Td3BcConfig::default() };
        let mut agent = Td3Bc::new(cfg, Normalizer::fit(data.embeddings.view()).unwrap()).unwrap();
        let st = agent.state_mut();
        for (net, v) in [(&mut st.critic1_target, 0.2), (&mut st.critic2_target, 0.6)] {
            let mut params = net.params_mut();
            let n = params.len();
            params[n - 2].fill(0.0);
            params[n - 1][0] = v;
        }
        let noise = vec![0.0; 32 * 3];
        let m = if burn {
            let device = burn_device(minav_core::ComputeDevice::BurnCpu).unwrap().unwrap();
            let mut b = BurnTd3Bc::from_cpu(&agent, &device);
            b.update_with_noise(&batch, &noise).unwrap()
        } else {
            agent.update_with_noise(&batch, &noise).unwrap()
        };
        m["target_q"]
    };
    for burn in [false, true] {
        assert!((target(TwinTarget::Min, burn) - 0.99 * 0.2).abs() < 1e-6, "burn {burn}");
        assert!((target(TwinTarget::Mean, burn) - 0.99 * 0.4).abs() < 1e-6, "burn {burn}");
    }
}

/// Target critics that say every far goal is worth -5 (the state the min of two critics drives
/// far values towards): with the default range every target stays in [0, 1]; unclipped, the
/// targets of unrewarded transitions go negative.
#[test]
fn negative_target_critics_give_targets_in_the_unit_range() {
    let data = line_dataset(4, 20, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let batch = bs.sample(64, &mut rng(4)).unwrap();
    let mean_target = |range: [f32; 2]| {
        let cfg = Td3BcConfig { hidden: 16, threads: 1, target_range: range, ..Td3BcConfig::default() };
        let mut agent = Td3Bc::new(cfg, Normalizer::fit(data.embeddings.view()).unwrap()).unwrap();
        let st = agent.state_mut();
        for net in [&mut st.critic1_target, &mut st.critic2_target] {
            let mut params = net.params_mut();
            let n = params.len();
            params[n - 2].fill(0.0); // the output layer's weights
            params[n - 1][0] = -5.0; // and its bias
        }
        let m = agent.update_with_noise(&batch, &vec![0.0; 64 * 3]).unwrap();
        m["target_q"]
    };
    let unrewarded = batch.rewards.iter().filter(|&&r| r == 0.0).count();
    assert!(unrewarded > 0);
    let clipped = mean_target([0.0, 1.0]);
    assert!((0.0..=1.0).contains(&clipped), "mean target {clipped}");
    assert!(mean_target([f32::NEG_INFINITY, f32::INFINITY]) < 0.0);
}

/// On a line whose embeddings are fixed features of position, the policy trained from random
/// walks reaches far-away goals far more often than a random policy (seeded, so deterministic).
#[test]
fn learns_to_reach_goals_on_a_line() {
    let d = 8;
    let data = line_dataset(60, 80, d);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    // Sparse goal reaching needs a larger RL weight than TD3+BC's 2.5 (CORL issue 25):
    // measured on this task, alpha 2.5 reached 31/60 goals, 10 reached 43/60, 30 reached 45/60
    // and, with other initial-weight seeds (11, 12, 13), 60/60.
    let cfg = Td3BcConfig { hidden: 64, threads: 1, seed: 5, alpha: 30.0, ..Td3BcConfig::default() };
    let mut agent = Td3Bc::new(cfg, Normalizer::fit(data.embeddings.view()).unwrap()).unwrap();
    let mut r = rng(6);
    for _ in 0..3000 {
        let b = bs.sample(128, &mut r).unwrap();
        agent.update(&b, &mut r).unwrap();
    }
    let (trained, random) = line_reach(&agent, d);
    assert!(trained >= 40 && trained >= 3 * random.max(1), "trained {trained}/60, random {random}/60");
}
