//! Fitted Q-evaluation: the analytic value on a chain, the next-state rule (d3rlpy#93), a good
//! policy ranked above a bad one, also with the critic on pose features.

use std::cell::RefCell;
use std::path::Path;

use minav_core::{Action, Batch, Metrics, OfflineAgent, Result, RewardConfig};
use minav_rl::testing_data::line_dataset;
use minav_rl::train::pose_dataset;
use minav_rl::{
    BatchSampler, EvalPairs, Fqe, FqeConfig, HindsightConfig, HindsightGoalSampler, Normalizer, PoseFeatureConfig,
    Ranked, Ranking, Td3Bc, Td3BcConfig, paired_difference, select, select_with_critic,
};
use ndarray::{Array1, Array2, ArrayView2};
use rand::{Rng, SeedableRng};

/// A policy that always drives forward, and remembers the states it was asked about.
#[derive(Default)]
struct Forward {
    seen: RefCell<Vec<Vec<f32>>>,
}

impl OfflineAgent for Forward {
    fn update(&mut self, _b: &Batch, _r: &mut dyn Rng) -> Result<Metrics> {
        Ok(Metrics::new())
    }
    fn act(&self, _s: &[f32], _g: &[f32]) -> Result<Action> {
        Action::new(1.0, 0.0, 0.0)
    }
    fn act_batch(&self, states: ArrayView2<'_, f32>, _goals: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        self.seen.borrow_mut().extend(states.rows().into_iter().map(|r| r.to_vec()));
        Ok(Array2::from_shape_fn((states.nrows(), 3), |(_, j)| if j == 0 { 1.0 } else { 0.0 }))
    }
    fn save(&self, _d: &Path) -> Result<()> {
        Ok(())
    }
    fn load(&mut self, _d: &Path) -> Result<()> {
        Ok(())
    }
    fn steps(&self) -> u64 {
        0
    }
}

/// A chain of 6 one-hot states; moving forward from state i reaches i + 1, and reaching state 5
/// (the goal) pays 1 and terminates. Under "always forward", Q(s_i, forward) = gamma^(4 - i).
fn chain_batch() -> (Batch, usize) {
    let d = 6;
    let onehot = |i: usize| (0..d).map(|j| if j == i { 1.0f32 } else { 0.0 }).collect::<Vec<_>>();
    let stack = |i: usize| (0..4).flat_map(|k| onehot((i + 1 + k).saturating_sub(4))).collect::<Vec<_>>();
    let n = 5;
    let mut b = Batch {
        states: Array2::zeros((n, 4 * d)),
        actions: Array2::zeros((n, 3)),
        rewards: Array1::zeros(n),
        next_states: Array2::zeros((n, 4 * d)),
        terminated: Array1::zeros(n),
        goals: Array2::zeros((n, d)),
        actor_goals: Array2::zeros((n, d)),
    };
    for i in 0..n {
        b.states.row_mut(i).assign(&Array1::from(stack(i)));
        b.next_states.row_mut(i).assign(&Array1::from(stack(i + 1)));
        b.actions[[i, 0]] = 1.0;
        b.goals.row_mut(i).assign(&Array1::from(onehot(5)));
        b.actor_goals.row_mut(i).assign(&Array1::from(onehot(5)));
        if i == 4 {
            b.rewards[i] = 1.0;
            b.terminated[i] = 1.0;
        }
    }
    (b, d)
}

#[test]
fn fqe_recovers_the_analytic_value_of_a_chain() {
    let (batch, d) = chain_batch();
    let gamma = 0.9f32;
    let cfg = FqeConfig {
        hidden: 32,
        gamma,
        optim: minav_rl::nn::AdamConfig { lr: 1e-3, ..Default::default() },
        target_update_interval: 50,
        threads: 1,
        ..FqeConfig::default()
    };
    let mut fqe = Fqe::new(cfg, Normalizer::identity(d)).unwrap();
    let policy = Forward::default();
    for _ in 0..4000 {
        let next = policy.act_batch(batch.next_states.view(), batch.goals.view()).unwrap();
        fqe.update_with(&batch, next.as_slice().unwrap()).unwrap();
    }
    let states: Vec<f32> = batch.states.iter().copied().collect();
    let goals: Vec<f32> = batch.goals.iter().copied().collect();
    let q = fqe.q(&states, &goals, &[1.0, 0.0, 0.0].repeat(5), 5);
    for (i, &qi) in q.iter().enumerate() {
        let want = gamma.powi(4 - i as i32);
        assert!((qi - want).abs() < 0.03, "Q(s_{i}) = {qi}, analytic {want}");
    }
}

/// Regression test for the bug d3rlpy fixed in #93: the target's action must be the policy's
/// action at the *next* state.
#[test]
fn fqe_asks_the_policy_about_next_states() {
    let data = line_dataset(3, 20, 6);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let cfg = FqeConfig { hidden: 8, steps: 1, batch_size: 16, threads: 1, seed: 4, ..FqeConfig::default() };
    let mut fqe = Fqe::new(cfg, Normalizer::identity(6)).unwrap();
    let policy = Forward::default();
    fqe.fit(&policy, &batches, &mut |_, _| {}).unwrap();
    // Rebuild the same batch (fit seeds step 0 with step_seed(seed, 0)).
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(minav_rl::train::step_seed(4, 0));
    let batch = batches.sample(16, &mut rng).unwrap();
    let seen = policy.seen.borrow();
    assert_eq!(seen.len(), 16);
    for (row, s) in seen.iter().enumerate() {
        assert_eq!(s, &batch.next_states.row(row).to_vec(), "row {row}: FQE must evaluate pi at s'");
    }
}

/// A policy that moves away from every goal.
struct Away(Td3Bc);

impl OfflineAgent for Away {
    fn update(&mut self, _b: &Batch, _r: &mut dyn Rng) -> Result<Metrics> {
        Ok(Metrics::new())
    }
    fn act(&self, s: &[f32], g: &[f32]) -> Result<Action> {
        let a = self.0.act(s, g)?;
        Action::new(-a.vx(), 0.0, 0.0)
    }
    fn save(&self, _d: &Path) -> Result<()> {
        Ok(())
    }
    fn load(&mut self, _d: &Path) -> Result<()> {
        Ok(())
    }
    fn steps(&self) -> u64 {
        0
    }
}

/// The line dataset (8-dimensional embeddings) the ranking tests share, the default hindsight
/// sampler and the dataset's normaliser.
fn line_setup() -> (usize, minav_core::processed::ProcessedDataset, HindsightGoalSampler, Normalizer) {
    let d = 8;
    let data = line_dataset(60, 80, d);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let normalizer = Normalizer::fit(data.embeddings.view()).unwrap();
    (d, data, sampler, normalizer)
}

/// TD3+BC trained on the line dataset's batches (it moves towards goals), and FQE's settings for
/// scoring it.
fn good_line_policy(batches: &BatchSampler<'_>, normalizer: &Normalizer) -> (Td3Bc, FqeConfig) {
    let mut good = Td3Bc::new(
        Td3BcConfig { hidden: 64, threads: 1, seed: 5, alpha: 30.0, ..Td3BcConfig::default() },
        normalizer.clone(),
    )
    .unwrap();
    let mut r = rand::rngs::ChaCha8Rng::seed_from_u64(6);
    for _ in 0..3000 {
        let b = batches.sample(128, &mut r).unwrap();
        good.update(&b, &mut r).unwrap();
    }
    let cfg = FqeConfig {
        hidden: 64,
        steps: 3000,
        batch_size: 128,
        threads: 1,
        optim: minav_rl::nn::AdamConfig { lr: 3e-4, ..Default::default() },
        ..FqeConfig::default()
    };
    (good, cfg)
}

#[test]
fn fqe_ranks_a_good_policy_above_a_bad_one() {
    let (_, data, sampler, normalizer) = line_setup();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let (good, cfg) = good_line_policy(&batches, &normalizer);
    let bad = Away(good.clone());
    let pairs = EvalPairs::draw(&batches, &data.embeddings, 128, 1);
    let score = |p: &dyn OfflineAgent| {
        let mut fqe = Fqe::new(cfg, normalizer.clone()).unwrap();
        fqe.fit(p, &batches, &mut |_, _| {}).unwrap();
        fqe.score(p, &pairs).unwrap()
    };
    let (sg, sb) = (score(&good), score(&bad));
    assert!(sg > sb, "good {sg} should score above bad {sb}");
}

/// A ranking says which checkpoints and FQE config it ranks, so a caller can reuse it.
#[test]
fn a_ranking_knows_what_it_ranks() {
    let (a, b) =
        (std::path::PathBuf::from("run/checkpoints/step-1"), std::path::PathBuf::from("run/checkpoints/step-2"));
    let config = FqeConfig::default();
    let ranked = |c: &std::path::PathBuf| Ranked {
        checkpoint: c.clone(),
        policy_steps: 1,
        score: 0.5,
        scores: vec![0.5],
        final_loss: 0.1,
        checkpoint_sha256: None,
    };
    let ranking = Ranking {
        schema: "minav.ranking".into(),
        config,
        privileged_critic: false,
        ranking: vec![ranked(&b), ranked(&a)],
    };
    assert!(ranking.ranks(&[a.clone(), b.clone()], &config, false), "any order");
    assert!(!ranking.ranks(std::slice::from_ref(&a), &config, false), "a checkpoint fewer");
    assert!(!ranking.ranks(&[a.clone(), b.clone(), "run/checkpoints/step-3".into()], &config, false), "one more");
    assert!(!ranking.ranks(&[a.clone(), b.clone()], &config, true), "a privileged critic");
    let other = FqeConfig { steps: config.steps + 1, ..config };
    assert!(!ranking.ranks(&[a.clone(), b.clone()], &other, false), "another config");
    let threads = FqeConfig { threads: config.threads + 3, ..config };
    assert!(ranking.ranks(&[a.clone(), b.clone()], &threads, false), "the thread count changes no score");

    // The same run, moved: the ranking follows the checkpoints by name, order and scores kept.
    let (a2, b2) = (
        std::path::PathBuf::from("moved/run/checkpoints/step-1"),
        std::path::PathBuf::from("/abs/run/checkpoints/step-2"),
    );
    assert!(!ranking.ranks(&[a2.clone(), b2.clone()], &config, false), "other paths");
    let moved = ranking.relocated(&[a2.clone(), b2.clone()]).unwrap();
    assert!(moved.ranks(&[a2.clone(), b2.clone()], &config, false));
    assert_eq!(moved.ranking.iter().map(|r| &r.checkpoint).collect::<Vec<_>>(), [&b2, &a2]);
    assert_eq!(moved, Ranking { ranking: vec![ranked(&b2), ranked(&a2)], ..ranking.clone() });
    assert_eq!(ranking.relocated(std::slice::from_ref(&a2)), None, "a checkpoint fewer");
    assert_eq!(ranking.relocated(&[a2.clone(), "moved/run/checkpoints/step-3".into()]), None, "another name");
    assert_eq!(ranking.relocated(&[a2.clone(), a.clone()]), None, "one name twice");
    let twice = Ranking { ranking: vec![ranked(&a), ranked(&a)], ..ranking.clone() };
    assert_eq!(twice.relocated(&[a2, b2]), None, "a ranking naming one checkpoint twice");
}

/// With a critic on pose features (a privileged run's), FQE still ranks the good policy above
/// the bad one, the policy is asked about its own (image) next states, the ranking says so, and
/// a critic dataset of other frames is refused.
#[test]
fn fqe_with_a_critic_on_pose_features() {
    let (d, data, sampler, normalizer) = line_setup();
    let poses = pose_dataset(&data, &PoseFeatureConfig::default()).unwrap();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let critic = BatchSampler::new(&poses, &sampler, RewardConfig::default()).unwrap();
    let critic_normalizer = Normalizer::fit(poses.embeddings.view()).unwrap();
    let (good, cfg) = good_line_policy(&batches, &normalizer);
    let bad = Away(good.clone());
    let pairs = EvalPairs::draw(&batches, &data.embeddings, 128, 1);
    let critic_pairs = EvalPairs::draw(&critic, &poses.embeddings, 128, 1);
    let score = |p: &dyn OfflineAgent| {
        let mut fqe = Fqe::new(cfg, critic_normalizer.clone()).unwrap();
        fqe.fit_with_critic(p, &batches, Some(&critic), &mut |_, _| {}).unwrap();
        fqe.score_with_critic(p, &pairs, Some(&critic_pairs)).unwrap()
    };
    let (sg, sb) = (score(&good), score(&bad));
    assert!(sg > sb, "good {sg} should score above bad {sb}");

    let policy = Forward::default();
    let mut fqe =
        Fqe::new(FqeConfig { steps: 2, batch_size: 16, hidden: 8, threads: 1, ..cfg }, critic_normalizer.clone())
            .unwrap();
    fqe.fit_with_critic(&policy, &batches, Some(&critic), &mut |_, _| {}).unwrap();
    let seen = policy.seen.borrow();
    assert_eq!(seen.len(), 32);
    assert!(seen.iter().all(|s| s.len() == 4 * d), "the policy sees its own embeddings, not the critic's");

    let dir = tempfile::tempdir().unwrap();
    let good_dir = dir.path().join("good");
    good.save(&good_dir).unwrap();
    let small = FqeConfig { steps: 20, batch_size: 16, hidden: 8, threads: 1, eval_pairs: 8, ..cfg };
    let mut load = |p: &Path| minav_rl::checkpoint::load_agent(p, Some(1));
    let ranking = select_with_critic(
        std::slice::from_ref(&good_dir),
        &mut load,
        &batches,
        Some(&critic),
        &small,
        None,
        &mut |_, _, _| {},
    )
    .unwrap();
    assert!(ranking.privileged_critic);
    assert!(
        !select(std::slice::from_ref(&good_dir), &mut load, &batches, &small, None, &mut |_, _, _| {})
            .unwrap()
            .privileged_critic
    );
    let other = pose_dataset(&line_dataset(59, 80, d), &PoseFeatureConfig::default()).unwrap();
    let other = BatchSampler::new(&other, &sampler, RewardConfig::default()).unwrap();
    let err = select_with_critic(&[good_dir], &mut load, &batches, Some(&other), &small, None, &mut |_, _, _| {})
        .unwrap_err();
    assert!(err.to_string().contains("FQE critic dataset"), "{err}");
}

#[test]
fn fqe_config_names_its_bad_field() {
    use minav_rl::nn::{AdamConfig, CosineDecay};
    assert!(FqeConfig::default().validate().is_ok());
    let decaying = AdamConfig { cosine: Some(CosineDecay { steps: 10, final_lr: 0.0 }), ..AdamConfig::default() };
    assert!(FqeConfig { optim: decaying, ..FqeConfig::default() }.validate().is_ok());
    let adam = |optim: AdamConfig| FqeConfig { optim, ..FqeConfig::default() };
    for (bad, field) in [
        (FqeConfig { gamma: 1.0, ..FqeConfig::default() }, "gamma"),
        (FqeConfig { hidden: 0, ..FqeConfig::default() }, "hidden"),
        (FqeConfig { target_update_interval: 0, ..FqeConfig::default() }, "target_update_interval"),
        (FqeConfig { repeats: 0, ..FqeConfig::default() }, "repeats"),
        (adam(AdamConfig { lr: 0.0, ..AdamConfig::default() }), "optim"),
        // The optimiser's betas and eps are checked as the agents' are.
        (adam(AdamConfig { beta1: 1.0, ..AdamConfig::default() }), "optim"),
        (adam(AdamConfig { beta2: f32::NAN, ..AdamConfig::default() }), "optim"),
        (adam(AdamConfig { eps: 0.0, ..AdamConfig::default() }), "optim"),
        // And so is a learning-rate schedule: no steps, or an end above the start.
        (adam(AdamConfig { cosine: Some(CosineDecay { steps: 0, final_lr: 0.0 }), ..AdamConfig::default() }), "optim"),
        (adam(AdamConfig { cosine: Some(CosineDecay { steps: 10, final_lr: 1.0 }), ..AdamConfig::default() }), "optim"),
        (
            adam(AdamConfig { cosine: Some(CosineDecay { steps: 10, final_lr: f32::NAN }), ..AdamConfig::default() }),
            "optim",
        ),
    ] {
        let err = bad.validate().unwrap_err();
        assert!(matches!(err, minav_core::Error::InvalidConfig { .. }) && err.to_string().contains(field), "{err}");
    }
}

/// Repeated fits: the first is the single fit (same score, same pairs), a checkpoint's score is
/// the mean of its fits, the progress counts every fit's updates, and the lead over the
/// other checkpoint comes with an error only when there is more than one fit.
#[test]
fn repeated_fits_average_and_say_how_sure_the_lead_is() {
    let (_, data, sampler, normalizer) = line_setup();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let (good, cfg) = good_line_policy(&batches, &normalizer);
    let dir = tempfile::tempdir().unwrap();
    let (good_dir, bad_dir) = (dir.path().join("good"), dir.path().join("bad"));
    good.save(&good_dir).unwrap();
    // An untrained policy of the same shape.
    let bad =
        Td3Bc::new(Td3BcConfig { hidden: 64, threads: 1, seed: 11, ..Td3BcConfig::default() }, normalizer.clone())
            .unwrap();
    bad.save(&bad_dir).unwrap();
    let small = FqeConfig { steps: 300, batch_size: 32, hidden: 16, eval_pairs: 32, ..cfg };
    let dirs = [good_dir.clone(), bad_dir.clone()];
    let mut load = |p: &Path| minav_rl::checkpoint::load_agent(p, Some(1));
    let one = select(&dirs, &mut load, &batches, &small, None, &mut |_, _, _| {}).unwrap();
    let mut seen = Vec::new();
    let three = FqeConfig { repeats: 3, ..small };
    let out = dir.path().join("ranking.json");
    let many = select(&dirs, &mut load, &batches, &three, Some(&out), &mut |k, t, _| seen.push((k, t))).unwrap();
    for r in &many.ranking {
        let single = one.ranking.iter().find(|o| o.checkpoint == r.checkpoint).unwrap();
        assert_eq!(r.scores.len(), 3);
        assert_eq!(r.scores[0], single.score, "the first fit is the single fit");
        assert_eq!(single.scores, vec![single.score]);
        assert!((r.score - r.scores.iter().sum::<f64>() / 3.0).abs() < 1e-12);
        assert!(r.scores[1] != r.scores[0], "another seed, another fit");
    }
    // Each checkpoint reports updates from all three fits, in order.
    for k in 0..2 {
        let ts: Vec<u64> = seen.iter().filter(|s| s.0 == k).map(|s| s.1).collect();
        assert!(ts.windows(2).all(|w| w[0] < w[1]), "{ts:?}");
        assert!(*ts.last().unwrap() >= 2 * small.steps, "{ts:?}");
        assert!(*ts.last().unwrap() < three.updates_per_checkpoint(), "{ts:?}");
    }
    let leads = many.leads();
    assert_eq!(leads.len(), 1);
    assert_eq!(leads[0].over, many.ranking[1].checkpoint);
    assert!(leads[0].margin >= 0.0 && leads[0].se.is_some() && leads[0].resolved().is_some());
    let single = one.leads();
    assert_eq!((single.len(), single[0].se, single[0].resolved()), (1, None, None));
    // The scores travel through ranking.json, and an old ranking without them still loads.
    let back: Ranking = minav_core::files::read_json(&out).unwrap();
    assert_eq!(back, many);
    let mut old = serde_json::to_value(&one).unwrap();
    old["ranking"][0].as_object_mut().unwrap().remove("scores");
    old["ranking"][0].as_object_mut().unwrap().remove("checkpoint_sha256");
    old["config"].as_object_mut().unwrap().remove("repeats");
    let old: Ranking = serde_json::from_value(old).unwrap();
    assert!(old.ranking[0].scores.is_empty() && old.config == small);
    assert!(old.ranks(&dirs, &small, false) && !old.ranks(&dirs, &three, false));

    // Each score is kept with its checkpoint's content: the ranking holds for those bytes only.
    for r in &many.ranking {
        assert_eq!(
            r.checkpoint_sha256.as_deref(),
            Some(minav_core::files::sha256_of_dir(&r.checkpoint).unwrap().as_str())
        );
    }
    assert!(many.same_content().unwrap() && one.same_content().unwrap());
    assert!(!old.same_content().unwrap(), "a ranking without a digest");
    let retrained =
        Td3Bc::new(Td3BcConfig { hidden: 64, threads: 1, seed: 12, ..Td3BcConfig::default() }, normalizer.clone())
            .unwrap();
    retrained.save(&bad_dir).unwrap();
    assert!(!many.same_content().unwrap(), "a checkpoint replaced under its name");
    std::fs::remove_dir_all(&bad_dir).unwrap();
    let err = many.same_content().unwrap_err();
    assert!(err.to_string().contains("bad"), "{err}");
}

#[test]
fn a_paired_difference_of_known_scores() {
    let (m, se) = paired_difference(&[0.5, 0.7, 0.6], &[0.4, 0.5, 0.6]).unwrap();
    // Differences 0.1, 0.2, 0.0: mean 0.1, sd 0.1, se 0.1 / sqrt(3).
    assert!((m - 0.1).abs() < 1e-12);
    assert!((se.unwrap() - 0.1 / 3f64.sqrt()).abs() < 1e-12);
    assert_eq!(paired_difference(&[0.3], &[0.1]).unwrap().1, None);
    assert!(paired_difference(&[0.3], &[0.1, 0.2]).is_err());
    assert!(paired_difference(&[], &[]).is_err());
}

proptest::proptest! {
    /// A shift common to both fits of a pair cancels (the seed's share of the noise), swapping
    /// the two negates the mean and keeps the error, and the error is never negative.
    #[test]
    fn paired_differences_cancel_what_pairs_share(
        rows in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, -5.0f64..5.0), 2..12),
    ) {
        let a: Vec<f64> = rows.iter().map(|r| r.0).collect();
        let b: Vec<f64> = rows.iter().map(|r| r.1).collect();
        let (m, se) = paired_difference(&a, &b).unwrap();
        let a2: Vec<f64> = rows.iter().map(|r| r.0 + r.2).collect();
        let b2: Vec<f64> = rows.iter().map(|r| r.1 + r.2).collect();
        let (m2, se2) = paired_difference(&a2, &b2).unwrap();
        proptest::prop_assert!((m - m2).abs() < 1e-9 && (se.unwrap() - se2.unwrap()).abs() < 1e-9);
        let (mr, ser) = paired_difference(&b, &a).unwrap();
        proptest::prop_assert!((m + mr).abs() < 1e-12 && (se.unwrap() - ser.unwrap()).abs() < 1e-12);
        proptest::prop_assert!(se.unwrap() >= 0.0);
    }
}

/// A fit on a burn device (`flex`, and the GPUs the build has) is the faer fit to float
/// rounding: the same critic, the same score and final loss.
#[test]
fn a_fit_on_a_burn_device_is_the_cpu_fit() {
    use minav_core::ComputeDevice;
    let (_, data, sampler, normalizer) = line_setup();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let policy =
        Td3Bc::new(Td3BcConfig { hidden: 16, threads: 1, seed: 2, ..Td3BcConfig::default() }, normalizer.clone())
            .unwrap();
    let pairs = EvalPairs::draw(&batches, &data.embeddings, 64, 1);
    let cfg = FqeConfig {
        hidden: 32,
        steps: 250,
        batch_size: 64,
        threads: 1,
        target_update_interval: 50,
        ..FqeConfig::default()
    };
    let fit = |device| {
        let mut fqe = Fqe::new(FqeConfig { device, ..cfg }, normalizer.clone()).unwrap();
        let loss = fqe.fit(&policy, &batches, &mut |_, _| {}).unwrap();
        (fqe.score(&policy, &pairs).unwrap(), loss, fqe.critic().clone(), fqe.steps())
    };
    let (score, loss, critic, steps) = fit(ComputeDevice::Cpu);
    let mut devices = vec![ComputeDevice::BurnCpu];
    if cfg!(feature = "wgpu") {
        devices.push(ComputeDevice::Wgpu);
    }
    if cfg!(feature = "cuda") {
        devices.push(ComputeDevice::Cuda(0));
    }
    for device in devices {
        let (s, l, c, n) = fit(device);
        assert_eq!(n, steps, "{device}: steps");
        assert!((s - score).abs() < 1e-4 * (1.0 + score.abs()), "{device}: score {s} vs the CPU's {score}");
        assert!((l - loss).abs() < 1e-4 * (1.0 + loss.abs()), "{device}: final loss {l} vs the CPU's {loss}");
        let gap = c
            .named()
            .into_iter()
            .zip(critic.named())
            .flat_map(|((_, x, _), (_, y, _))| x.iter().zip(y.iter()).map(|(p, q)| (p - q).abs()).collect::<Vec<_>>())
            .fold(0.0f32, f32::max);
        assert!(gap < 1e-4, "{device}: critic weights differ by {gap}");
        eprintln!("FQE on {device}: score {s} (CPU {score}), largest weight difference {gap:e}");
    }
}
