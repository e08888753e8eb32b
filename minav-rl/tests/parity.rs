//! Numerical parity with PyTorch: four TD3+BC updates from the same initial weights, batch and
//! target noise match `tools/make_td3bc_fixture.py` (torch 2.15.0) to 1e-5 relative + 1e-6
//! absolute on every weight and on both losses.

use std::collections::HashMap;

use minav_core::{Batch, Metrics};
use minav_rl::nn::Mlp;
use minav_rl::{Normalizer, Td3Bc, Td3BcConfig};
use ndarray::{Array1, Array2};
use safetensors::SafeTensors;

/// Tensors by name: (shape, values).
type Tensors = HashMap<String, (Vec<usize>, Vec<f32>)>;

fn load() -> (Tensors, HashMap<String, String>) {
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

fn set(net: &mut Mlp, prefix: &str, t: &Tensors) {
    let names: Vec<(String, Vec<usize>)> = net.named().into_iter().map(|(n, _, s)| (n, s)).collect();
    for (p, (name, shape)) in net.params_mut().into_iter().zip(names) {
        let (s, v) = &t[&format!("{prefix}.{name}")];
        assert_eq!(s, &shape, "{prefix}.{name}");
        *p = v.clone();
    }
}

/// The fixture's fixed batch.
fn fixture_batch(t: &Tensors, d: usize, b: usize) -> Batch {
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

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-6 + 1e-5 * b.abs()
}

#[test]
fn four_updates_match_pytorch() {
    let (t, meta) = load();
    let cfg: serde_json::Value = serde_json::from_str(&meta["config"]).unwrap();
    let dims: serde_json::Value = serde_json::from_str(&meta["dims"]).unwrap();
    let (d, b, steps) = (
        dims["d"].as_u64().unwrap() as usize,
        dims["batch"].as_u64().unwrap() as usize,
        dims["steps"].as_u64().unwrap() as usize,
    );
    let normalizer = Normalizer { mean: t["init.normalizer.mean"].1.clone(), std: t["init.normalizer.std"].1.clone() };
    let config = Td3BcConfig {
        hidden: cfg["hidden"].as_u64().unwrap() as usize,
        alpha: cfg["alpha"].as_f64().unwrap() as f32,
        threads: 1,
        ..Td3BcConfig::default()
    };
    let mut agent = Td3Bc::new(config, normalizer).unwrap();
    for (prefix, net) in agent.state_mut().nets_mut() {
        set(net, &format!("init.{prefix}"), &t);
    }
    let batch = fixture_batch(&t, d, b);
    let noise = &t["noise"].1;
    let (critic_want, actor_want) = (&t["expected.critic_loss"].1, &t["expected.actor_loss"].1);
    for k in 0..steps {
        let m: Metrics = agent.update_with_noise(&batch, &noise[k * b * 3..(k + 1) * b * 3]).unwrap();
        assert!(
            close(m["critic_loss"], f64::from(critic_want[k])),
            "step {k} critic loss {} vs {}",
            m["critic_loss"],
            critic_want[k]
        );
        if actor_want[k].is_nan() {
            assert!(!m.contains_key("actor_loss"), "no actor update at step {k}");
        } else {
            assert!(
                close(m["actor_loss"], f64::from(actor_want[k])),
                "step {k} actor loss {} vs {}",
                m["actor_loss"],
                actor_want[k]
            );
        }
    }
    let mut worst = 0.0f64;
    for (prefix, net) in agent.state().nets() {
        for (name, v, _) in net.named() {
            let want = &t[&format!("expected.{prefix}.{name}")].1;
            for (i, (&x, &y)) in v.iter().zip(want).enumerate() {
                worst = worst.max((f64::from(x) - f64::from(y)).abs());
                assert!(close(f64::from(x), f64::from(y)), "{prefix}.{name}[{i}]: {x} vs PyTorch {y}");
            }
        }
    }
    assert!(worst < 1e-5, "largest weight difference {worst:e}");
}

#[test]
fn one_fqe_update_matches_pytorch() {
    use minav_rl::{Fqe, FqeConfig};
    let (t, meta) = load();
    let dims: serde_json::Value = serde_json::from_str(&meta["dims"]).unwrap();
    let (d, b) = (dims["d"].as_u64().unwrap() as usize, dims["batch"].as_u64().unwrap() as usize);
    let normalizer = Normalizer { mean: t["init.normalizer.mean"].1.clone(), std: t["init.normalizer.std"].1.clone() };
    let mut fqe = Fqe::new(FqeConfig { hidden: 8, threads: 1, ..FqeConfig::default() }, normalizer).unwrap();
    set(fqe.critic_mut(), "fqe.init", &t);
    set(fqe.target_mut(), "fqe.init", &t);
    let batch = fixture_batch(&t, d, b);
    let loss = fqe.update_with(&batch, &t["fqe.next_actions"].1).unwrap();
    assert!(close(loss, f64::from(t["fqe.expected.loss"].1[0])), "loss {loss} vs {}", t["fqe.expected.loss"].1[0]);
    for (name, v, _) in fqe.critic().named() {
        for (i, (&x, &y)) in v.iter().zip(&t[&format!("fqe.expected.{name}")].1).enumerate() {
            assert!(close(f64::from(x), f64::from(y)), "fqe {name}[{i}]: {x} vs PyTorch {y}");
        }
    }
}
