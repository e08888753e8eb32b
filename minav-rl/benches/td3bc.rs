//! Bench binary: TD3+BC updates per second at d = 384 (inputs 1920 / 1923), batch 256, widths
//! 512 and 256, on random data. One JSON line per width (median of 5 timed runs).
//! `cargo bench -p minav-rl --bench td3bc -- [--threads N] [--updates N] [--device D]`
//!
//! `--device burn-cpu` (or `wgpu`, `cuda:0` with minav-rl's features) times the burn path
//! (`BurnTd3Bc`) instead of the faer CPU path; every update reads its losses back, so the
//! device is synchronised and the rate is honest.

use std::time::Instant;

use minav_core::{Batch, OfflineAgent};
use minav_rl::{Normalizer, Td3Bc, Td3BcConfig};
use ndarray::{Array1, Array2};
use rand::{RngExt, SeedableRng};

/// The value after `name` on the command line.
fn arg_value(name: &str) -> Option<String> {
    let a: Vec<String> = std::env::args().collect();
    a.iter().position(|x| x == name).and_then(|i| a.get(i + 1)).cloned()
}

fn arg(name: &str, default: usize) -> usize {
    arg_value(name).and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// Peak resident memory of this process, MiB (Linux `VmHWM`).
fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Trains a few steps on a synthetic 36,000-frame ViT-L-sized dataset (d = 1024) through the
/// real batch sampler and prints the process's peak memory.
fn memory() {
    use minav_core::RewardConfig;
    use minav_rl::{BatchSampler, HindsightConfig, HindsightGoalSampler};
    let data = minav_rl::testing_data::line_dataset(18, 2000, 1024);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).expect("config");
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).expect("dataset");
    let mut agent = Td3Bc::new(
        Td3BcConfig { threads: 2, ..Td3BcConfig::default() },
        Normalizer::fit(data.embeddings.view()).expect("fit"),
    )
    .expect("config");
    let mut r = rand::rngs::ChaCha8Rng::seed_from_u64(1);
    for _ in 0..4 {
        let b = batches.sample(256, &mut r).expect("batch");
        agent.update(&b, &mut r).expect("update");
    }
    println!(
        "{{\"what\":\"peak_memory\",\"frames\":{},\"d\":1024,\"hidden\":512,\"batch\":256,\"peak_rss_mib\":{:.0}}}",
        data.len(),
        peak_rss_mib()
    );
}

fn main() {
    if std::env::args().any(|a| a == "--memory") {
        memory();
        return;
    }
    let threads = arg("--threads", 2);
    let device: minav_core::ComputeDevice = arg_value("--device")
        .map_or(Ok(minav_core::ComputeDevice::Cpu), |v| v.parse())
        .expect("--device: cpu, burn-cpu, wgpu or cuda:N");
    let burn = minav_rl::burn_device(device).expect("device");
    let label = match &burn {
        None => "minav-rl".to_string(),
        Some(_) => format!("minav-rl-{device}"),
    };
    let updates = arg("--updates", 20);
    let (d, b) = (384, 256);
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
    let mut m = |r: usize, c: usize, lo: f32, hi: f32| Array2::from_shape_fn((r, c), |_| rng.random_range(lo..hi));
    let batch = Batch {
        states: m(b, 4 * d, -1.0, 1.0),
        actions: m(b, 3, -1.0, 1.0),
        rewards: Array1::zeros(b),
        next_states: m(b, 4 * d, -1.0, 1.0),
        terminated: Array1::zeros(b),
        goals: m(b, d, -1.0, 1.0),
        actor_goals: m(b, d, -1.0, 1.0),
    };
    for hidden in [512, 256] {
        let cpu = Td3Bc::new(Td3BcConfig { hidden, threads, ..Td3BcConfig::default() }, Normalizer::identity(d))
            .expect("config");
        let mut agent: Box<dyn OfflineAgent> = match &burn {
            None => Box::new(cpu),
            Some(dev) => Box::new(minav_rl::BurnTd3Bc::from_cpu(&cpu, dev)),
        };
        let mut r = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..4 {
            agent.update(&batch, &mut r).expect("update");
        }
        let mut rates: Vec<f64> = (0..5)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..updates {
                    agent.update(&batch, &mut r).expect("update");
                }
                updates as f64 / t.elapsed().as_secs_f64()
            })
            .collect();
        rates.sort_by(f64::total_cmp);
        println!(
            "{{\"impl\":\"{label}\",\"hidden\":{hidden},\"d\":{d},\"batch\":{b},\"threads\":{threads},\"updates_per_s\":{:.2},\"min\":{:.2},\"max\":{:.2}}}",
            rates[2], rates[0], rates[4]
        );
    }
}
