//! The burn TD3+BC against the PyTorch fixture and against the faer CPU path, on burn's `flex`
//! CPU backend and on every GPU backend the build has (`.ci/run` runs the `wgpu` build on a
//! software Vulkan device).

mod common;

use common::{agent_config, burn_devices as devices, close, dims, load, set};
use minav_core::{ComputeDevice, OfflineAgent, RewardConfig};
use minav_rl::testing_data::line_dataset;
use minav_rl::{
    BatchSampler, BurnTd3Bc, HindsightConfig, HindsightGoalSampler, Normalizer, Td3Bc, Td3BcConfig, burn_device,
};
use rand::SeedableRng;

#[test]
fn four_updates_match_pytorch_on_burn() {
    for (name, device) in devices() {
        four_updates_match_pytorch_on(&name.to_string(), &device);
    }
}

fn four_updates_match_pytorch_on(name: &str, device: &burn::tensor::Device) {
    let (t, meta) = load();
    let (d, b, steps) = dims(&meta);
    let (config, normalizer) = agent_config(&t, &meta);
    let mut cpu = Td3Bc::new(config, normalizer).unwrap();
    for (prefix, net) in cpu.state_mut().nets_mut() {
        set(net, &format!("init.{prefix}"), &t);
    }
    let mut agent = BurnTd3Bc::from_cpu(&cpu, device);
    let batch = common::batch(&t, d, b);
    let noise = &t["noise"].1;
    for k in 0..steps {
        let m = agent.update_with_noise(&batch, &noise[k * b * 3..(k + 1) * b * 3]).unwrap();
        let want = f64::from(t["expected.critic_loss"].1[k]);
        assert!(
            close(m["critic_loss"], want, 1e-5),
            "{name}, step {k}: critic loss {} vs PyTorch {want}",
            m["critic_loss"]
        );
        let want_actor = t["expected.actor_loss"].1[k];
        if !want_actor.is_nan() {
            assert!(
                close(m["actor_loss"], f64::from(want_actor), 1e-5),
                "{name}, step {k}: actor loss {} vs {want_actor}",
                m["actor_loss"]
            );
        }
    }
    let back = agent.to_cpu().unwrap();
    assert_eq!(back.steps(), steps as u64);
    let mut worst = 0.0f64;
    for (prefix, net) in back.state().nets() {
        for (key, v, _) in net.named() {
            for (i, (&x, &y)) in v.iter().zip(&t[&format!("expected.{prefix}.{key}")].1).enumerate() {
                worst = worst.max((f64::from(x) - f64::from(y)).abs());
                assert!(close(f64::from(x), f64::from(y), 1e-5), "{prefix}.{key}[{i}]: {x} vs PyTorch {y}");
            }
        }
    }
    eprintln!("burn on {name} vs PyTorch: largest weight difference {worst:e}");
}

#[test]
fn burn_follows_the_cpu_path_and_round_trips() {
    for (name, device) in devices() {
        follows_the_cpu_path_on(&name.to_string(), &device);
    }
}

fn follows_the_cpu_path_on(name: &str, device: &burn::tensor::Device) {
    let d = 8;
    let data = line_dataset(6, 60, d);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let normalizer = Normalizer::fit(data.embeddings.view()).unwrap();
    let mut cpu =
        Td3Bc::new(Td3BcConfig { hidden: 32, threads: 1, seed: 3, ..Td3BcConfig::default() }, normalizer).unwrap();
    // Moving to the device and back is the identity.
    let there_and_back = BurnTd3Bc::from_cpu(&cpu, device).to_cpu().unwrap();
    assert_eq!(there_and_back.state(), cpu.state());
    let mut gpu = BurnTd3Bc::from_cpu(&cpu, device);
    let (mut r1, mut r2) = (rand::rngs::ChaCha8Rng::seed_from_u64(7), rand::rngs::ChaCha8Rng::seed_from_u64(7));
    for _ in 0..40 {
        let b1 = batches.sample(64, &mut r1).unwrap();
        let b2 = batches.sample(64, &mut r2).unwrap();
        let m1 = cpu.update(&b1, &mut r1).unwrap();
        let m2 = gpu.update(&b2, &mut r2).unwrap();
        assert!(
            close(m2["critic_loss"], m1["critic_loss"], 1e-3),
            "{name}: {} vs {}",
            m2["critic_loss"],
            m1["critic_loss"]
        );
    }
    let pairs = minav_rl::EvalPairs::draw(&batches, &data.embeddings, 32, 1);
    let a_cpu = cpu.act_batch(pairs.states.view(), pairs.goals.view()).unwrap();
    let a_gpu = gpu.act_batch(pairs.states.view(), pairs.goals.view()).unwrap();
    let worst = a_cpu.iter().zip(&a_gpu).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "{name}: actions after 40 updates differ by {worst}");
    let one = gpu.act(pairs.states.row(0).as_slice().unwrap(), pairs.goals.row(0).as_slice().unwrap()).unwrap();
    assert!((one.vx() - a_gpu[[0, 0]]).abs() < 1e-6);
    // Checkpoints are the CPU path's files: save on the device, load on the CPU.
    let dir = tempfile::tempdir().unwrap();
    gpu.save(dir.path()).unwrap();
    let loaded = minav_rl::checkpoint::load(dir.path(), Some(1)).unwrap();
    assert_eq!(loaded.steps(), 40);
    let a_loaded = loaded.act_batch(pairs.states.view(), pairs.goals.view()).unwrap();
    let worst = a_loaded.iter().zip(&a_gpu).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "the saved checkpoint acts as the device agent did, to rounding: {worst}");
    let kit_batch = batches.sample(16, &mut r1).unwrap();
    let fresh = Td3Bc::new(
        Td3BcConfig { hidden: 16, threads: 1, seed: 4, ..Td3BcConfig::default() },
        Normalizer::fit(data.embeddings.view()).unwrap(),
    )
    .unwrap();
    minav_core::testing::check_agent(&mut || Box::new(BurnTd3Bc::from_cpu(&fresh, device)), &kit_batch, 3)
        .unwrap_or_else(|v| panic!("{v:?}"));
}

#[test]
fn devices_parse_and_missing_features_are_named() {
    assert!(burn_device(ComputeDevice::Cpu).unwrap().is_none());
    #[cfg(not(feature = "wgpu"))]
    assert!(burn_device(ComputeDevice::Wgpu).unwrap_err().to_string().contains("`wgpu` feature"));
}

#[test]
fn the_training_loop_runs_on_burn_and_resumes_on_the_cpu() {
    use minav_rl::{TrainConfig, train};
    let d = 8;
    let data = line_dataset(4, 50, d);
    let run = tempfile::tempdir().unwrap();
    let agent = Td3BcConfig { hidden: 16, threads: 1, ..Td3BcConfig::default() };
    let base =
        TrainConfig { steps: 20, batch_size: 32, checkpoint_every: 10, log_every: 5, agent, ..TrainConfig::default() };
    let on_burn = TrainConfig { device: ComputeDevice::BurnCpu, ..base };
    let s = train(&data, run.path(), &on_burn, &mut |_| std::ops::ControlFlow::Continue(())).unwrap();
    assert_eq!(s.steps, 20);
    assert_eq!(s.checkpoints.len(), 2);
    // The same run continues on the CPU path from the burn checkpoint.
    let s = train(&data, run.path(), &TrainConfig { steps: 30, ..base }, &mut |_| std::ops::ControlFlow::Continue(()))
        .unwrap();
    assert_eq!((s.resumed_from, s.steps), (20, 30));
    // And matches, to rounding, a run that stayed on the CPU throughout.
    let cpu_run = tempfile::tempdir().unwrap();
    train(&data, cpu_run.path(), &TrainConfig { steps: 30, ..base }, &mut |_| std::ops::ControlFlow::Continue(()))
        .unwrap();
    let a = minav_rl::checkpoint::load(&minav_rl::train::checkpoint_dir(run.path(), 30), Some(1)).unwrap();
    let b = minav_rl::checkpoint::load(&minav_rl::train::checkpoint_dir(cpu_run.path(), 30), Some(1)).unwrap();
    let (wa, wb) = (&a.state().actor.layers[0].weight, &b.state().actor.layers[0].weight);
    let worst = wa.iter().zip(wb).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "burn-then-CPU vs CPU-only weights differ by {worst}");
}
