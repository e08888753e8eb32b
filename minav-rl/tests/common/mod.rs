//! The PyTorch fixture (`testdata/td3bc_fixture.safetensors`, made by
//! `tools/make_td3bc_fixture.py`), shared by the parity tests of both TD3+BC paths, and the
//! helpers the burn and privileged-critic tests share.

#![allow(dead_code)]

use std::collections::HashMap;

use minav_core::Batch;
use minav_rl::nn::Mlp;
use minav_rl::{Normalizer, Td3BcConfig};
use ndarray::{Array1, Array2};
use safetensors::SafeTensors;

/// Tensors by name: (shape, values).
pub type Tensors = HashMap<String, (Vec<usize>, Vec<f32>)>;

/// The fixture's tensors and its metadata.
pub fn load() -> (Tensors, HashMap<String, String>) {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/td3bc_fixture.safetensors")).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = st
        .tensors()
        .into_iter()
        .map(|(k, v)| {
            (
                k,
                (
                    v.shape().to_vec(),
                    v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                ),
            )
        })
        .collect();
    (t, meta.metadata().clone().unwrap_or_default())
}

/// Sets `net`'s parameters from the fixture's `prefix.NAME` tensors, checking shapes.
pub fn set(net: &mut Mlp, prefix: &str, t: &Tensors) {
    let names: Vec<(String, Vec<usize>)> = net.named().into_iter().map(|(n, _, s)| (n, s)).collect();
    for (p, (name, shape)) in net.params_mut().into_iter().zip(names) {
        let (s, v) = &t[&format!("{prefix}.{name}")];
        assert_eq!(s, &shape, "{prefix}.{name}");
        *p = v.clone();
    }
}

/// The fixture's dimensions: (d, batch, steps).
pub fn dims(meta: &HashMap<String, String>) -> (usize, usize, usize) {
    let dims: serde_json::Value = serde_json::from_str(&meta["dims"]).unwrap();
    let get = |k: &str| dims[k].as_u64().unwrap() as usize;
    (get("d"), get("batch"), get("steps"))
}

/// The agent config and normaliser the fixture was made with (one thread).
pub fn agent_config(t: &Tensors, meta: &HashMap<String, String>) -> (Td3BcConfig, Normalizer) {
    let cfg: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
    let normalizer = Normalizer { mean: t["init.normalizer.mean"].1.clone(), std: t["init.normalizer.std"].1.clone() };
    let config = Td3BcConfig {
        hidden: cfg["hidden"].as_u64().unwrap() as usize,
        alpha: cfg["alpha"].as_f64().unwrap() as f32,
        // The reference does not clip its targets.
        target_range: [f32::NEG_INFINITY, f32::INFINITY],
        threads: 1,
        ..Td3BcConfig::default()
    };
    (config, normalizer)
}

/// The fixture's fixed batch.
pub fn batch(t: &Tensors, d: usize, b: usize) -> Batch {
    let m2 = |k: &str, cols: usize| Array2::from_shape_vec((b, cols), t[&format!("batch.{k}")].1.clone()).unwrap();
    Batch {
        states: m2("states", 4 * d),
        actions: m2("actions", 3),
        rewards: Array1::from(t["batch.rewards"].1.clone()),
        next_states: m2("next_states", 4 * d),
        terminated: Array1::from(t["batch.terminated"].1.clone()),
        goals: m2("goals", d),
        actor_goals: m2("actor_goals", d),
    }
}

/// `a` within 1e-6 absolute plus `rel` relative of `b`.
pub fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= 1e-6 + rel * b.abs()
}

/// Every burn device this build has: `flex`, wgpu with the `wgpu` feature, CUDA 0 with `cuda`.
pub fn burn_devices() -> Vec<(minav_core::ComputeDevice, burn::tensor::Device)> {
    use minav_core::ComputeDevice;
    let mut out = vec![ComputeDevice::BurnCpu];
    if cfg!(feature = "wgpu") {
        out.push(ComputeDevice::Wgpu);
    }
    if cfg!(feature = "cuda") {
        out.push(ComputeDevice::Cuda(0));
    }
    out.into_iter().map(|d| (d, minav_rl::burn_device(d).unwrap().expect("a burn device"))).collect()
}

/// `steps` pairs of batches of `size` from the line dataset (`episodes` of `len`, dimension
/// `d`): its transitions, and the same transitions and goals on the pose features `pose`; with
/// the two datasets' normalisers.
pub fn pose_paired_batches(
    (episodes, len, d): (usize, usize, usize),
    pose: &minav_rl::PoseFeatureConfig,
    size: usize,
    steps: usize,
) -> (Normalizer, Normalizer, Vec<(Batch, Batch)>) {
    use minav_rl::{BatchSampler, HindsightConfig, HindsightGoalSampler};
    use rand::SeedableRng;
    let rng = |seed: u64| rand::rngs::ChaCha8Rng::seed_from_u64(seed);
    let data = minav_rl::testing_data::line_dataset(episodes, len, d);
    let poses = minav_rl::train::pose_dataset(&data, pose).unwrap();
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let reward = minav_core::RewardConfig::default();
    let (a, b) =
        (BatchSampler::new(&data, &sampler, reward).unwrap(), BatchSampler::new(&poses, &sampler, reward).unwrap());
    let mut r = rng(1);
    let out = (0..steps)
        .map(|k| {
            let picks = a.draw(size, &mut r);
            (a.batch_for(&picks, &mut rng(k as u64)).unwrap(), b.batch_for(&picks, &mut rng(k as u64)).unwrap())
        })
        .collect();
    (Normalizer::fit(data.embeddings.view()).unwrap(), Normalizer::fit(poses.embeddings.view()).unwrap(), out)
}
