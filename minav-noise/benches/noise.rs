//! Bench binary: steps per second of each noise kind through the `NoiseProcess` trait object.
//!
//! Prints one JSON line per kind: `{"impl":"rust",...,"steps_per_s":...}` (the median of 7 timed
//! runs of `--steps` steps each, after a warm-up). Run by `bench/compare.sh` beside the Python
//! reference; `cargo bench -p minav-noise --bench noise -- --steps 1000000 --seq-len 4096`.

use std::time::Instant;

use minav_core::NoiseProcess;
use minav_noise::{DimRange, NoiseKind};
use rand::SeedableRng;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    let steps = arg("--steps", 1 << 20);
    let seq_len = arg("--seq-len", 4096);
    let dims = arg("--dims", 3);
    let kinds: Vec<NoiseKind> =
        if std::env::args().any(|a| a == "--all") { NoiseKind::ALL.to_vec() } else { vec![NoiseKind::PinkUniform] };
    for kind in kinds {
        let mut noise: Box<dyn NoiseProcess> = kind.build(DimRange::unit(dims), seq_len).expect("valid config");
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        let mut out = vec![0f32; dims];
        let mut checksum = 0f64;
        noise.reset(&mut rng).expect("reset");
        for _ in 0..steps / 4 {
            noise.sample(&mut rng, &mut out).expect("sample");
        }
        let mut rates = Vec::new();
        for _ in 0..7 {
            let t = Instant::now();
            for _ in 0..steps {
                noise.sample(&mut rng, &mut out).expect("sample");
                checksum += f64::from(out[0]);
            }
            rates.push(steps as f64 / t.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        println!(
            "{{\"impl\":\"rust\",\"kind\":\"{kind}\",\"dims\":{dims},\"seq_len\":{seq_len},\"steps\":{steps},\"steps_per_s\":{:.0},\"min\":{:.0},\"max\":{:.0},\"checksum\":{checksum:.3}}}",
            rates[3], rates[0], rates[6]
        );
    }
}
