//! GCIVL: the weights of its two losses, expectile regression reaching the expectile it is
//! asked for, the conformance kit, exact save/load/resume through the training loop,
//! checkpoint errors, thread independence, and learning on a task with a known optimal policy.

use std::ops::ControlFlow;

use minav_core::testing::check_agent;
use minav_core::{Batch, OfflineAgent, RewardConfig};
use minav_rl::gcivl::{Extraction, awr_weight, expectile_weight};
use minav_rl::testing_data::{line_dataset, line_reach};
use minav_rl::train::{Algorithm, TrainConfig, checkpoint_dir, train};
use minav_rl::{BatchSampler, Gcivl, GcivlConfig, HindsightConfig, HindsightGoalSampler, Normalizer};
use ndarray::{Array1, Array2};
use proptest::prelude::*;
use rand::SeedableRng;

fn rng(seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed)
}

fn small(d: usize, seed: u64) -> Gcivl {
    small_with(d, seed, Extraction::Awr)
}

fn small_with(d: usize, seed: u64, extraction: Extraction) -> Gcivl {
    let data = line_dataset(3, 20, d);
    Gcivl::new(
        GcivlConfig { hidden: 16, seed, threads: 1, extraction, ..GcivlConfig::default() },
        Normalizer::fit(data.embeddings.view()).unwrap(),
    )
    .unwrap()
}

#[test]
fn loss_weights() {
    assert_eq!(expectile_weight(0.0, 0.9), 0.9);
    assert_eq!(expectile_weight(0.3, 0.9), 0.9);
    assert!((expectile_weight(-1e-6, 0.9) - 0.1).abs() < 1e-6);
    // One step of progress is worth 1 - gamma of value: an advantage of 0.01 at gamma 0.99 is
    // one step, weighted exp(beta * 1).
    assert!((awr_weight(0.001, 0.99, 1.0, 100.0) - 0.1f32.exp()).abs() < 1e-4);
    assert!((awr_weight(-0.01, 0.99, 2.0, 100.0) - (-2.0f32).exp()).abs() < 1e-5);
    assert_eq!(awr_weight(0.05, 0.99, 10.0, 100.0), 100.0, "clipped at max_weight");
    assert_eq!(awr_weight(0.05, 0.99, 0.0, 100.0), 1.0, "temperature 0 is plain behaviour cloning");
}

proptest! {
    #[test]
    fn awr_weights_are_positive_bounded_and_monotone(a in -1.0f32..1.0, b in -1.0f32..1.0, t in 0.0f32..20.0) {
        let (wa, wb) = (awr_weight(a, 0.99, t, 100.0), awr_weight(b, 0.99, t, 100.0));
        prop_assert!((0.0..=100.0).contains(&wa));
        if a <= b { prop_assert!(wa <= wb); }
    }
}

/// A batch where one (state, goal) pair ends in the goal (return 1) or not (return 0) with
/// equal frequency: the tau-expectile of that Bernoulli(1/2) is tau itself.
fn coin_batch(d: usize) -> Batch {
    let b = 64;
    let s = Array2::from_elem((b, 4 * d), 0.5);
    let g = Array2::from_elem((b, d), 0.25);
    Batch {
        states: s.clone(),
        actions: Array2::zeros((b, 3)),
        rewards: Array1::from_iter((0..b).map(|i| (i % 2) as f32)),
        next_states: s,
        terminated: Array1::from_elem(b, 1.0),
        goals: g.clone(),
        actor_goals: g,
    }
}

#[test]
fn expectile_regression_reaches_the_expectile() {
    let d = 4;
    let batch = coin_batch(d);
    for tau in [0.5f32, 0.7, 0.9] {
        let optim = minav_rl::nn::AdamConfig { lr: 1e-3, ..Default::default() };
        let cfg = GcivlConfig { hidden: 16, threads: 1, expectile: tau, value_optim: optim, ..GcivlConfig::default() };
        let mut agent = Gcivl::new(cfg, Normalizer::identity(d)).unwrap();
        for _ in 0..1500 {
            agent.step(&batch).unwrap();
        }
        let v = agent.value(batch.states.view(), batch.goals.view()).unwrap()[0];
        assert!((v - tau).abs() < 0.02, "expectile {tau}: V = {v}");
    }
}

#[test]
fn passes_the_conformance_kit() {
    let data = line_dataset(4, 20, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let batch = bs.sample(16, &mut rng(0)).unwrap();
    for extraction in [Extraction::Awr, Extraction::DdpgBc] {
        check_agent(&mut || Box::new(small_with(6, 3, extraction)), &batch, 5).unwrap();
    }
}

fn cfg(steps: u64) -> TrainConfig {
    cfg_with(steps, Extraction::Awr)
}

fn cfg_with(steps: u64, extraction: Extraction) -> TrainConfig {
    TrainConfig {
        steps,
        batch_size: 32,
        checkpoint_every: 10,
        log_every: 5,
        seed: 3,
        algorithm: Algorithm::Gcivl,
        gcivl: GcivlConfig { hidden: 16, threads: 1, extraction, ..GcivlConfig::default() },
        ..TrainConfig::default()
    }
}

#[test]
fn training_stops_resumes_and_reloads_exactly() {
    let pose = |steps| TrainConfig {
        pose_critic: Some(minav_rl::PoseFeatureConfig::default()),
        ..cfg_with(steps, Extraction::DdpgBc)
    };
    let teacher = |steps| {
        let mut c = pose(steps);
        c.gcivl.teacher = Some(minav_rl::TeacherConfig { blend: 0.5, student_alpha: Some(1.0) });
        c
    };
    for (cfg, keys) in [
        (
            &(|steps| cfg_with(steps, Extraction::Awr)) as &dyn Fn(u64) -> TrainConfig,
            ["value_loss", "mean_v", "actor_loss", "actor_weight", "bc_mse"],
        ),
        (&|steps| cfg_with(steps, Extraction::DdpgBc), ["value_loss", "mean_v", "actor_loss", "critic_loss", "lambda"]),
        // With a privileged critic on the line's poses (its own test: tests/privileged.rs).
        (&pose, ["value_loss", "mean_v", "actor_loss", "critic_loss", "lambda"]),
        // And a teacher on those poses (tests/privileged.rs).
        (&teacher, ["value_loss", "actor_loss", "teacher_bc_mse", "teacher_lambda", "distill_mse"]),
    ] {
        stop_resume_reload(cfg, keys);
    }
}

fn stop_resume_reload(cfg: &dyn Fn(u64) -> TrainConfig, keys: [&str; 5]) {
    let extraction = cfg(0).gcivl.extraction;
    let data = line_dataset(4, 30, 6);
    let straight = tempfile::tempdir().unwrap();
    train(&data, straight.path(), &cfg(30), &mut |_| ControlFlow::Continue(())).unwrap();
    let log = std::fs::read_to_string(straight.path().join("metrics.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    for key in keys {
        assert!(first.get(key).is_some(), "{extraction:?}: metrics line lacks {key}: {first}");
    }
    let split = tempfile::tempdir().unwrap();
    train(&data, split.path(), &cfg(30), &mut |p| {
        if p.step >= 15 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .unwrap();
    let s = train(&data, split.path(), &cfg(30), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.resumed_from, s.steps), (15, 30));
    let a = minav_rl::checkpoint::load_gcivl(&checkpoint_dir(straight.path(), 30), None).unwrap();
    let b = minav_rl::checkpoint::load_gcivl(&checkpoint_dir(split.path(), 30), None).unwrap();
    assert_eq!(a.state(), b.state(), "{extraction:?}: resumed training matches one uninterrupted run bit for bit");
    assert_eq!(a.normalizer(), b.normalizer());
    assert_eq!(a.critic_normalizer(), b.critic_normalizer());
    assert_eq!(a.critic_normalizer().is_some(), cfg(0).pose_critic.is_some());
    assert_eq!(a.state().critic.is_some(), extraction == Extraction::DdpgBc);
    assert_eq!(a.state().teacher.is_some(), cfg(0).gcivl.teacher.is_some());

    // Any checkpoint loads as an agent by its schema, and acts as the concrete type does.
    let any = minav_rl::checkpoint::load_agent(&checkpoint_dir(straight.path(), 30), None).unwrap();
    assert_eq!((any.name().as_str(), any.steps()), ("gcivl", 30));
    let state = vec![0.3f32; 24];
    let goal = vec![0.1f32; 6];
    assert_eq!(any.act(&state, &goal).unwrap(), a.act(&state, &goal).unwrap());

    // A TD3+BC run directory cannot be resumed as GCIVL (its config differs).
    let err = train(
        &data,
        split.path(),
        &TrainConfig { algorithm: Algorithm::Td3bc, pose_critic: None, ..cfg(40) },
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("another config"), "{err}");
}

#[test]
fn bad_checkpoints_and_configs_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let agent = small(6, 1);
    agent.save(dir.path()).unwrap();
    let mut other = small(5, 1);
    let err = other.load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("d = 5") && err.contains("d = 6"), "{err}");
    // A TD3+BC loader refuses a GCIVL checkpoint, naming both schemas.
    let err = minav_rl::checkpoint::load(dir.path(), None).unwrap_err().to_string();
    assert!(err.contains("minav.gcivl") && err.contains("minav.td3bc"), "{err}");
    // A tensor renamed: reported missing by name.
    let model = dir.path().join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    let needle = b"value2_target.0.bias";
    let at = bytes.windows(needle.len()).position(|w| w == needle).unwrap();
    let mut damaged = bytes.clone();
    damaged[at] = b'w';
    std::fs::write(&model, &damaged).unwrap();
    let err = small(6, 1).load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("value2_target.0.bias") && err.contains("missing"), "{err}");
    // An unknown schema.
    std::fs::write(&model, &bytes).unwrap();
    let meta = dir.path().join("agent.json");
    std::fs::write(&meta, std::fs::read_to_string(&meta).unwrap().replace("minav.gcivl", "minav.other")).unwrap();
    let err = minav_rl::checkpoint::load_agent(dir.path(), None).err().unwrap().to_string();
    assert!(err.contains("minav.other"), "{err}");
    for (bad, field) in [
        (GcivlConfig { expectile: 1.0, ..GcivlConfig::default() }, "expectile"),
        (GcivlConfig { temperature: f32::NAN, ..GcivlConfig::default() }, "temperature"),
        (GcivlConfig { max_weight: 0.0, ..GcivlConfig::default() }, "max_weight"),
        (GcivlConfig { alpha: -1.0, ..GcivlConfig::default() }, "alpha"),
        (GcivlConfig { target_range: [1.0, 0.0], ..GcivlConfig::default() }, "target_range"),
    ] {
        let err = Gcivl::new(bad, Normalizer::identity(4)).unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
    // Non-finite inputs are named, not acted on.
    let mut state = vec![0.1f32; 24];
    state[7] = f32::NAN;
    let err = agent.act(&state, &[0.0; 6]).unwrap_err().to_string();
    assert!(err.contains("states") && err.contains('7'), "{err}");
    let err = agent.act(&[0.1; 24], &[0.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("goals"), "{err}");
    // GCIVL runs on every device (the burn path, BurnGcivl, off the faer CPU).
    let on_gpu = TrainConfig { device: minav_core::ComputeDevice::BurnCpu, ..cfg(10) };
    on_gpu.validate().unwrap();
}

#[test]
fn does_not_depend_on_the_thread_count() {
    let d = 32;
    let data = line_dataset(8, 100, d);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let normalizer = Normalizer::fit(data.embeddings.view()).unwrap();
    let run = |threads: usize, extraction| {
        let cfg = GcivlConfig { hidden: 256, threads, seed: 2, extraction, ..GcivlConfig::default() };
        let mut agent = Gcivl::new(cfg, normalizer.clone()).unwrap();
        let mut r = rng(9);
        for _ in 0..6 {
            let b = batches.sample(256, &mut r).unwrap();
            agent.update(&b, &mut r).unwrap();
        }
        agent
    };
    for e in [Extraction::Awr, Extraction::DdpgBc] {
        assert!(run(1, e).state() == run(2, e).state(), "GCIVL ({e:?}): networks differ between 1 and 2 threads");
    }
}

/// On the line task (as TD3+BC's test), the policy trained from random walks reaches far goals
/// far more often than a random policy, with either extraction.
#[test]
fn learns_to_reach_goals_on_a_line() {
    // AWR at OGBench's defaults; DDPG+BC at the alpha TD3+BC's line test uses.
    learns_the_line(GcivlConfig { hidden: 64, threads: 1, seed: 5, ..GcivlConfig::default() });
    learns_the_line(GcivlConfig {
        hidden: 64,
        threads: 1,
        seed: 5,
        extraction: Extraction::DdpgBc,
        alpha: 30.0,
        ..GcivlConfig::default()
    });
}

fn learns_the_line(cfg: GcivlConfig) {
    let d = 8;
    let data = line_dataset(60, 80, d);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let bs = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let mut agent = Gcivl::new(cfg, Normalizer::fit(data.embeddings.view()).unwrap()).unwrap();
    let mut r = rng(6);
    for _ in 0..3000 {
        let b = bs.sample(128, &mut r).unwrap();
        agent.update(&b, &mut r).unwrap();
    }
    let (trained, random) = line_reach(&agent, d);
    let what = cfg.extraction;
    println!("GCIVL ({what:?}) on the line: trained {trained}/60, random {random}/60");
    assert!(trained >= 40 && trained >= 3 * random.max(1), "{what:?}: trained {trained}/60, random {random}/60");
}
