//! Bench binary: TD3+BC updates per second at d = 384 (inputs 1920 / 1923), batch 256, widths
//! 512 and 256, on random data. One JSON line per width (median of 5 timed runs).
//! `cargo bench -p minav-rl --bench td3bc -- [--threads N] [--updates N] [--device D]`
//!
//! `--device burn-cpu` (or `wgpu`, `cuda:0` with minav-rl's features) times the burn path
//! (`BurnTd3Bc`) instead of the faer CPU path; every update reads its losses back, so the
//! device is synchronised and the rate is honest.
//!
//! `--recipe` times the update of `examples/configs/recipe-8h.toml` instead (one JSON line):
//! the agent, pose critic and batch size its `[train]` tables set, read from the file (GCIVL
//! with DDPG+BC extraction and a teacher, 256 wide, batch 256), the actor on d = 64 features
//! (the quickstart's whitened histograms), the values, critic and teacher on the pose features.
//! `--recipe-config FILE` reads another quickstart config; `--threads N` overrides its thread
//! count; `--device D` times it on a burn device (`BurnGcivl`).
//!
//! `--loop` times the recipe's whole training step instead, batches drawn from a synthetic
//! 18,000-frame dataset (d = 34, with poses) through the real samplers, two ways side by side:
//! drawing each step's batches and then updating on them, and `minav_rl::train::train` itself,
//! which draws the next step's batches on a thread of its own while the current step updates.
//! `--rounds R` rounds of each (default 7), alternated, `--updates N` updates per round; one
//! JSON line with the median rates and the median of the rounds' ratios.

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

/// A batch of `b` random transitions with states of `4 d` values and goals of `d`.
fn random_batch(b: usize, d: usize, rng: &mut rand::rngs::ChaCha8Rng) -> Batch {
    let mut m = |r: usize, c: usize, lo: f32, hi: f32| Array2::from_shape_fn((r, c), |_| rng.random_range(lo..hi));
    Batch {
        states: m(b, 4 * d, -1.0, 1.0),
        actions: m(b, 3, -1.0, 1.0),
        rewards: Array1::zeros(b),
        next_states: m(b, 4 * d, -1.0, 1.0),
        terminated: Array1::zeros(b),
        goals: m(b, d, -1.0, 1.0),
        actor_goals: m(b, d, -1.0, 1.0),
    }
}

/// The recipe's training step with its batches drawn (`--loop`): drawn and then updated on, in
/// turn, against `train`'s loop, which draws one step ahead on another thread. Both give the
/// same networks (`train` is checked against the sequential loop here, bit for bit).
fn training_loop(threads: Option<usize>, updates: usize, rounds: usize) {
    use minav_rl::train::{critic_sampler, pose_dataset, step_seed, train};
    use minav_rl::{BatchSampler, Gcivl, GcivlConfig, HindsightGoalSampler};
    let (train_config, pose) = recipe_config();
    let config = minav_rl::TrainConfig {
        gcivl: GcivlConfig { threads: threads.unwrap_or(train_config.gcivl.threads), ..train_config.gcivl },
        steps: updates as u64,
        checkpoint_every: updates as u64,
        log_every: updates as u64,
        ..train_config
    };
    let data = minav_rl::testing_data::line_dataset(40, 450, 34);
    let poses = pose_dataset(&data, &pose).expect("pose features");
    let sampler = HindsightGoalSampler::new(config.hindsight).expect("hindsight");
    let batches = BatchSampler::new(&data, &sampler, config.reward).expect("dataset");
    let critic = critic_sampler(&data, &poses, &sampler, &config).expect("critic dataset");
    let normalizer = |d: &minav_core::processed::ProcessedDataset| Normalizer::fit(d.embeddings.view()).expect("fit");
    let (n, p) = (normalizer(&data), normalizer(&poses));
    let sequential = || {
        let mut agent = Gcivl::with_privileged_critic(config.gcivl, n.clone(), p.clone()).expect("config");
        let t = Instant::now();
        for step in 0..config.steps {
            let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(step_seed(config.seed, step));
            let (batch, critic_batch) = batches.sample_paired(&critic, config.batch_size, &mut rng).expect("batch");
            agent.step_privileged(&batch, &critic_batch).expect("update");
        }
        (updates as f64 / t.elapsed().as_secs_f64(), agent)
    };
    let looped = || {
        let dir = tempfile::tempdir().expect("temporary directory");
        let mut rate = f64::NAN;
        train(&data, dir.path(), &config, &mut |p| {
            rate = p.steps_per_s;
            std::ops::ControlFlow::Continue(())
        })
        .expect("train");
        let step = minav_rl::train::checkpoint_dir(dir.path(), config.steps);
        (rate, minav_rl::checkpoint::load_gcivl(&step, None).expect("checkpoint"))
    };
    let (mut a, mut b, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds.max(1) {
        let (rate, agent) = sequential();
        let (looped_rate, trained) = looped();
        assert!(agent.state() == trained.state(), "train's loop and the sequential loop trained the same networks");
        a.push(rate);
        b.push(looped_rate);
        ratios.push(looped_rate / rate);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (a, b, ratio) = (median(&mut a), median(&mut b), median(&mut ratios));
    println!(
        "{{\"impl\":\"minav-rl-gcivl-recipe-loop\",\"frames\":{},\"threads\":{},\"rounds\":{},\"draw_then_update_per_s\":{a:.2},\"train_loop_per_s\":{b:.2},\"ratio\":{ratio:.3}}}",
        data.len(),
        config.gcivl.threads,
        ratios.len()
    );
}

/// Median, min and max of 5 timed runs of `updates` calls of `update`, after 4 untimed ones.
fn rates(updates: usize, update: &mut dyn FnMut()) -> [f64; 3] {
    for _ in 0..4 {
        update();
    }
    let mut rates: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..updates {
                update();
            }
            updates as f64 / t.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    [rates[2], rates[0], rates[4]]
}

/// The `[train]` tables of a quickstart config (`--recipe-config`, default the committed
/// `recipe-8h.toml`), read as the `train` stage reads them, and its pose critic's settings.
fn recipe_config() -> (minav_rl::TrainConfig, minav_rl::PoseFeatureConfig) {
    let path = arg_value("--recipe-config")
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/configs/recipe-8h.toml").to_string());
    let fail = |why: String| -> ! {
        eprintln!("error: {path}: {why}");
        std::process::exit(1)
    };
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| fail(e.to_string()));
    let mut table: toml::Table = toml::from_str(&text).unwrap_or_else(|e| fail(e.to_string()));
    let train = table.remove("train").unwrap_or_else(|| fail("no [train] table".into()));
    let config: minav_rl::TrainConfig = train.try_into().unwrap_or_else(|e| fail(format!("[train]: {e}")));
    match (config.algorithm, config.pose_critic) {
        (minav_rl::Algorithm::Gcivl, Some(pose)) => (config, pose),
        _ => fail("--recipe times GCIVL with a pose critic: set algorithm = \"gcivl\" and [train.pose_critic]".into()),
    }
}

/// The recipe's update (`--recipe`): its GCIVL agent with the privileged critic (and its
/// teacher where the recipe has one), on random batches, on `device` (`BurnGcivl` off the faer
/// CPU path).
fn recipe(threads: Option<usize>, updates: usize, device: minav_core::ComputeDevice) {
    use minav_rl::{Gcivl, GcivlConfig};
    let (train, pose) = recipe_config();
    let config = GcivlConfig { threads: threads.unwrap_or(train.gcivl.threads), ..train.gcivl };
    let (d, b, hidden, teacher) = (64, train.batch_size, config.hidden, config.teacher.is_some());
    let p = minav_rl::PoseFeatures::new(&pose).expect("pose features").dim();
    let cpu = Gcivl::with_privileged_critic(config, Normalizer::identity(d), Normalizer::identity(p)).expect("config");
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
    let batch = random_batch(b, d, &mut rng);
    let critic_batch = Batch { actions: batch.actions.clone(), ..random_batch(b, p, &mut rng) };
    let [median, min, max] = match minav_rl::burn_device(device).expect("device") {
        None => {
            let mut agent = cpu;
            rates(updates, &mut || {
                agent.step_privileged(&batch, &critic_batch).expect("update");
            })
        }
        Some(dev) => {
            let mut agent = minav_rl::BurnGcivl::from_cpu(&cpu, &dev);
            rates(updates, &mut || {
                agent.step_privileged(&batch, &critic_batch).expect("update");
            })
        }
    };
    let threads = config.threads;
    println!(
        "{{\"impl\":\"minav-rl-gcivl-recipe-{device}\",\"hidden\":{hidden},\"d\":{d},\"critic_d\":{p},\"batch\":{b},\"teacher\":{teacher},\"threads\":{threads},\"updates_per_s\":{median:.2},\"min\":{min:.2},\"max\":{max:.2}}}"
    );
}

fn main() {
    if std::env::args().any(|a| a == "--memory") {
        memory();
        return;
    }
    if std::env::args().any(|a| a == "--loop") {
        let threads = arg_value("--threads").map(|t| t.parse().expect("--threads: a count"));
        training_loop(threads, arg("--updates", 150), arg("--rounds", 7));
        return;
    }
    let device: minav_core::ComputeDevice = arg_value("--device")
        .map_or(Ok(minav_core::ComputeDevice::Cpu), |v| v.parse())
        .expect("--device: cpu, burn-cpu, wgpu or cuda:N");
    if std::env::args().any(|a| a == "--recipe") {
        recipe(arg_value("--threads").map(|t| t.parse().expect("--threads: a count")), arg("--updates", 20), device);
        return;
    }
    let threads = arg("--threads", 2);
    let burn = minav_rl::burn_device(device).expect("device");
    let label = match &burn {
        None => "minav-rl".to_string(),
        Some(_) => format!("minav-rl-{device}"),
    };
    let updates = arg("--updates", 20);
    let (d, b) = (384, 256);
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
    let batch = random_batch(b, d, &mut rng);
    for hidden in [512, 256] {
        let cpu = Td3Bc::new(Td3BcConfig { hidden, threads, ..Td3BcConfig::default() }, Normalizer::identity(d))
            .expect("config");
        let mut agent: Box<dyn OfflineAgent> = match &burn {
            None => Box::new(cpu),
            Some(dev) => Box::new(minav_rl::BurnTd3Bc::from_cpu(&cpu, dev)),
        };
        let mut r = rand::rngs::ChaCha8Rng::seed_from_u64(1);
        let [median, min, max] = rates(updates, &mut || {
            agent.update(&batch, &mut r).expect("update");
        });
        println!(
            "{{\"impl\":\"{label}\",\"hidden\":{hidden},\"d\":{d},\"batch\":{b},\"threads\":{threads},\"updates_per_s\":{median:.2},\"min\":{min:.2},\"max\":{max:.2}}}"
        );
    }
}
