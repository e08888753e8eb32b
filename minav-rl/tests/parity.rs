//! Numerical parity with PyTorch: four TD3+BC updates from the same initial weights, batch and
//! target noise match `tools/make_td3bc_fixture.py` (torch 2.15.0) to 1e-5 relative + 1e-6
//! absolute on every weight and on both losses.

mod common;

use common::{agent_config, batch as fixture_batch, dims, load, set};
use minav_core::Metrics;
use minav_rl::Td3Bc;

fn close(a: f64, b: f64) -> bool {
    common::close(a, b, 1e-5)
}

#[test]
fn four_updates_match_pytorch() {
    let (t, meta) = load();
    let (d, b, steps) = dims(&meta);
    let (config, normalizer) = agent_config(&t, &meta);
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
    let (d, b, _) = dims(&meta);
    let (_, normalizer) = agent_config(&t, &meta);
    // The reference does not clip its targets.
    let unclipped = [f32::NEG_INFINITY, f32::INFINITY];
    let cfg = FqeConfig { hidden: 8, threads: 1, target_range: unclipped, ..FqeConfig::default() };
    let mut fqe = Fqe::new(cfg, normalizer).unwrap();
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
